"""The solve: :func:`solve` checks its arguments, sets up the
:class:`~skfem_peel.problem.Problem` and steps along the load path.

Where each part lives:

* :mod:`skfem_peel.problem` — evaluation of a configuration (return map,
  forces, energy), residual, tangent, convergence scales;
* :mod:`skfem_peel.newton` — one increment's Newton iteration and its
  globalization (energy for the consistent formulation, residual norm with a
  consistent restart for the paper's);
* :mod:`skfem_peel.stepping` — equal and adaptive increments, cut-backs,
  detachment events, the checks that end a run;
* :mod:`skfem_peel.options` — names, defaults and ranges of the arguments.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Callable, Optional, Union

import numpy as np

from . import fast, limits
from .errors import SceneError, show
from .iterate import Settings, Stats
from .options import OPTIONS, check
from .problem import Problem, State

if TYPE_CHECKING:
    from .model import Model
    from .result import Result
    from .scene import Scene

_D = {k: o.default for k, o in OPTIONS.items()}


def solve(scene: Union[Scene, Model], increments: int = _D["increments"], formulation: str = _D["formulation"],
          tol: float = _D["tol"], max_iter: int = _D["max_iter"],
          max_cutbacks: int = _D["max_cutbacks"], tension_only: str = _D["tension_only"],
          regularization: float = _D["regularization"], max_step: Optional[float] = None,
          linear_solver: str = _D["linear_solver"], store: str = _D["store"],
          callback: Optional[Callable] = None, rtol: Optional[float] = None,
          force_rtol: float = _D["force_rtol"], substrate: str = _D["substrate"],
          on_row: Optional[Callable] = None) -> Result:
    """Solve the displacement-controlled peeling problem of ``scene``.

    Parameters
    ----------
    scene
        A :class:`~skfem_peel.Scene` (or an already compiled model).
    increments
        Number of equal increments of the load-path parameter from 0 to its
        end (1 for a straight ramp); with ``rtol``, the fewest increments
        (the largest step is ``1 / increments`` of the path).
    formulation
        "paper" (eq. 15, default: what the paper computes) or "consistent"
        (the energy-consistent criterion of docs/formulation.md, for which an
        increment is an energy minimization).
    tol, force_rtol
        Newton converges when ``||R_free||_2 <= min(tol, force_rtol F)``
        (``F`` the largest member force; the paper's ``tol = 1e-8`` applies
        to scenes whose forces are of order one, the relative one to soft
        scenes), or at the residual's round-off level if that is larger (stiff
        scenes).  See docs/solver.md.
    max_iter, max_cutbacks
        Newton iterations per attempt; how many times an increment may be
        halved when Newton fails.
    tension_only
        "stop": a member that ends an increment slack (it would be in
        compression) stops the run with status "slack"; "slack": it carries
        no force and the run goes on.
    substrate
        The substrate is rigid.  "stop": a free node that ends an increment
        below it stops the run with status "substrate", naming the node;
        "contact": free nodes meet it in frictionless unilateral contact
        (they rest on it and slide along it; ``Result.contact_nodes``).
    regularization
        Floor of the geometric stiffness, as a fraction of ``E A``, used only
        in the tangent (unloaded members at the flat start); the residual is
        exact, so converged states do not depend on it.
    max_step
        Largest nodal move of one Newton correction (default: the longest
        element), a guard against wild first iterations; a local relaxation
        of junctions that moves one farther is not kept either.
    linear_solver
        "auto" (QDLDL when installed, else SuperLU), "qdldl" or "superlu";
        see :mod:`skfem_peel.linsolve`.
    store
        "full" keeps positions and member fields of every increment;
        "history" keeps only prescribed-node data, peel lengths and statistics.
    callback
        ``callback(increment, state, evaluation, stats)`` after every increment.
    on_row
        ``on_row(result, row)`` after every row stored in the result (row 0,
        the undeformed state, included): what streams a run to disk
        (:class:`skfem_peel.stream.RunDirectory`); ``result.tail(row)`` is the
        newest row without the cost of the whole history.
    rtol
        Adaptive increments (default ``None``: equal ones): the step follows
        an estimate of the error of the piecewise-linear force-displacement
        curve of the prescribed nodes, kept at ``rtol`` times the largest
        reaction (docs/solver.md).

    Returns
    -------
    Result
        Everything computed, also when the run stops early: ``status`` is
        "completed" or says why it stopped (with ``message``): "diverged",
        "singular", "nan", "slack" (a member went into compression with
        ``tension_only="stop"``) or "substrate" (a free node went below the
        rigid substrate).

    Examples
    --------
    Case I of the double peel: both fronts end on the criterion (eq. 15) and
    the apex force balances the two arms' tension.

    >>> import numpy as np, skfem_peel as sp
    >>> scene, info = sp.build.double_peel("I")
    >>> res = sp.solve(scene, increments=50)
    >>> res.status
    'completed'
    >>> bool(np.all(np.abs(res.phi[-1]) < 1e-9 * 0.01))     # phi = 0 (J b = 0.01)
    True
    >>> N = res.strip_force(info["arms"][0])[-1]
    >>> theta = np.radians(res.peel_angle[-1, 0])
    >>> Rz = res.reaction(info["apex"])[-1, 2]
    >>> bool(abs(Rz - 2 * N * np.sin(theta)) < 1e-9 * Rz)
    True
    """
    from .result import Result
    from .scene import Scene
    from .stepping import run

    if isinstance(scene, (str, bytes)) or scene is None or not (
            hasattr(scene, "compile") or hasattr(scene, "peel_elem")):
        raise SceneError(f"solve: expected a Scene (or a compiled model), got "
                         f"{type(scene).__name__} {scene!r:.60}; load a scene file with "
                         "skfem_peel.load_scene")
    args = dict(increments=increments, formulation=formulation, tol=tol,
                max_iter=max_iter, max_cutbacks=max_cutbacks, tension_only=tension_only,
                regularization=regularization, max_step=max_step,
                linear_solver=linear_solver, store=store, rtol=rtol,
                force_rtol=force_rtol, substrate=substrate)
    a = {k: check(k, v) for k, v in args.items()}
    try:
        fast.enabled(1)                       # SKFEM_PEEL_KERNEL is readable
    except (ValueError, ImportError) as exc:
        raise SceneError(str(exc)) from None
    for name, fn in (("callback", callback), ("on_row", on_row)):
        if fn is not None and not callable(fn):
            raise SceneError(f"{name} = {show(fn)}: expected a callable or None")
    model = scene.compile() if isinstance(scene, Scene) else scene
    require_memory(model, a["increments"], a["store"])
    problem = Problem(model, a["formulation"], a["tension_only"], a["regularization"],
                      a["linear_solver"], substrate=a["substrate"])
    cfg = Settings(a["tol"], a["force_rtol"], a["max_iter"],
                   float(np.max(model.l0)) if a["max_step"] is None else a["max_step"])
    start = [State(0.0, model.X.copy(), np.zeros(model.npeel),
                   np.zeros(model.npeel, bool), np.zeros(model.nelems, bool))]
    state = start[0]
    ev0 = problem.evaluate(state.x, state.l_p, state.detached)
    result = Result(model, problem, a["store"])
    result.on_row = on_row
    stats0 = Stats()
    stats0.residuals.append(0.0)
    result._append(state, ev0, stats0, 0, np.zeros(0, np.int64))
    F0 = ev0.R[:, problem.presc_nodes].copy()
    # neither the first evaluation nor the first state is held through the run
    # (the run lets go of each state once the next is booked)
    del ev0, state
    try:
        return run(problem, result, start.pop(), F0, cfg, a["increments"], a["rtol"],
                   a["max_cutbacks"], callback)
    finally:
        result.on_row = None


def run_estimate(model: Model, increments: int, store: str = "full") -> "limits.Estimate":
    """Memory a solve of ``model`` over ``increments`` increments needs
    (:func:`skfem_peel.limits.run_estimate`)."""
    return limits.run_estimate(model.nelems, model.nnodes, model.npeel,
                               len(model.presc_dofs), increments, store)


def require_memory(model: Model, increments: int, store: str = "full") -> "limits.Estimate":
    """The :func:`run_estimate`; a :class:`SceneError` with it when the run
    cannot fit in memory (:func:`skfem_peel.limits.require`)."""
    est = run_estimate(model, increments, store)
    limits.require(est, f"a run of {increments:,} increments (store={store!r})",
                   "use fewer increments" + (" or store='history'"
                                             if store == "full" else ""))
    return est
