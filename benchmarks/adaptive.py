"""Adaptive load increments for displacement-controlled peeling (benchmark-side).

``skfem_peel.solve`` takes equal increments.  A force-displacement curve is
smooth except where a front starts or stops peeling (a kink), so equal steps
either waste work on the smooth parts or miss the kinks.  This driver takes
the step size from an estimate of the error of the piecewise-linear curve
that the increments draw: on a step of length ``h2`` after one of length
``h1`` with slopes ``s1``, ``s2`` (reactions of the prescribed nodes per unit
path parameter) the interpolation error is about ``h2^2 |F''| / 8`` with
``F'' ~ 2 (s2 - s1) / (h1 + h2)``, i.e.

    e = h2^2 |s2 - s1| / (4 (h1 + h2)),

compared with ``rtol * max |F|``.  A step with ``e`` above twice the target
is rejected and redone smaller (from the same converged state); the next
step is ``h2 * clip(0.9 sqrt(target / e), 0.2, 2)``.  At a kink ``e`` is
proportional to ``h``, so the steps shrink geometrically onto it.  The first
step is tiny (``1e-5`` of the path) and the steps grow from there: the first
step has no error estimate, and a curve can turn within a tiny displacement
at the start (a flat strip peels almost at once).

It drives skfem_peel's own increment solver (``skfem_peel.solver._advance``:
Newton with the return map, cutbacks, slack handling) with its
``Problem``/``State``/``Settings``, so it is not part of the public API and
may need updating when those internals change.
"""
import numpy as np


def solve_adaptive(model, rtol, tol=1e-8, formulation="paper", tension_only="slack",
                   linear_solver="auto", h0=None, h_min=None, max_steps=100000):
    """Solve ``model`` with adaptive increments; returns a dict with ``t``
    (path parameter of each converged step, 0 first), ``reactions`` (k, 3,
    n_prescribed_nodes), ``presc_nodes``, ``iterations`` (per accepted step),
    ``rejected`` (number of rejected steps) and ``newton_total`` (Newton
    iterations including rejected steps)."""
    from skfem_peel.solver import Problem, Settings, State, _advance

    m = model
    problem = Problem(m, formulation, tension_only, 1e-8, linear_solver)
    cfg = Settings(tol, 25, float(np.max(m.l0)), True)
    T = m.t_end
    h = T * 1e-5 if h0 is None else h0        # grows by up to 2x per step
    h_min = T * 1e-9 if h_min is None else h_min
    state = State(0.0, m.X.copy(), np.zeros(m.npeel), np.zeros(m.npeel, bool),
                  np.zeros(m.nelems, bool))
    presc = np.unique(problem.presc_node)
    ev = problem.evaluate(state.x, state)
    ts, Fs, its = [0.0], [ev.R[:, presc].copy()], [0]
    rejected, newton_total = 0, 0
    Fscale = 0.0
    for _ in range(max_steps):
        if state.t >= T * (1 - 1e-14):
            break
        tau = min(state.t + h, T)
        if T - tau < 0.01 * h:
            tau = T
        s, ev, st, _cuts = _advance(problem, state, tau, cfg, 8)
        newton_total += st.iterations
        F = ev.R[:, presc]
        h2 = tau - state.t
        Fscale = max(Fscale, float(np.linalg.norm(F)))
        if len(ts) >= 2 and Fscale > 0:
            h1 = ts[-1] - ts[-2]
            s1 = (Fs[-1] - Fs[-2]) / h1
            s2 = (F - Fs[-1]) / h2
            e = h2 ** 2 * float(np.linalg.norm(s2 - s1)) / (4.0 * (h1 + h2))
            target = rtol * Fscale
            if e > 2.0 * target and h2 > h_min:
                rejected += 1
                h = max(h2 * max(0.2, 0.9 * np.sqrt(target / e)), h_min)
                continue
            fac = 2.0 if e == 0 else min(2.0, max(0.2, 0.9 * np.sqrt(target / e)))
        else:
            fac = 1.0
        if hasattr(s, "velocity"):        # skfem_peel's secant predictor, as in solve()
            s.velocity = (s.x - state.x) / (s.t - state.t)
        state = s
        ts.append(tau)
        Fs.append(F.copy())
        its.append(st.iterations)
        h = max(h2 * fac, h_min)
    return dict(t=np.array(ts), reactions=np.array(Fs), presc_nodes=presc,
                iterations=np.array(its), rejected=rejected, newton_total=newton_total)
