"""Adaptive load increments for the work-precision study.

A thin adapter over ``skfem_peel.solve(..., rtol=...)`` (the adaptive
increments live in the solver since the second session; this file used to
hold the prototype): it returns the dict the study expects.  ``increments=1``
lets a step grow to the whole path, as the prototype did; the first step is
``1e-5`` of the path and steps at most double, see ``skfem_peel.solve``.
"""
import numpy as np


def solve_adaptive(model, rtol, tol=1e-8, formulation="paper", tension_only="slack",
                   linear_solver="auto", **solve_kwargs):
    """Solve ``model`` with adaptive increments; returns a dict with ``t``
    (path parameter of each converged step, 0 first), ``reactions`` (k, 3,
    n_prescribed_nodes), ``presc_nodes``, ``iterations`` (per accepted step),
    ``rejected`` (number of rejected steps) and ``newton_total`` (Newton
    iterations of the accepted steps)."""
    import skfem_peel as sp

    res = sp.solve(model, increments=1, rtol=rtol, tol=tol, formulation=formulation,
                   tension_only=tension_only, linear_solver=linear_solver, store="history",
                   **solve_kwargs)
    if not res.ok:
        raise RuntimeError(f"adaptive run failed: {res.message}")
    presc = res.prescribed_nodes
    R = res.reactions
    its = np.array(res.newton_iterations)
    return dict(t=res.t, reactions=R, presc_nodes=presc, iterations=its,
                rejected=res.rejected_steps, newton_total=int(its.sum()))
