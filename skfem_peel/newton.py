"""One increment's nonlinear solve (Table 1), globalized.

Both formulations iterate as the paper's Table 1 does: the junctions are
frozen while the return map (eqs. 17-22) finds the peel lengths from the last
converged ``l_p_n``, then the fronts are frozen while the consistent tangent
(eqs. 23-26) gives the Newton correction.  What decides whether a correction
is taken, and how much of it, is the *globalization*, built on a merit
function:

* ``formulation="consistent"``: the increment minimizes the incremental
  potential (:mod:`skfem_peel.problem`); the return map is its exact
  minimization over ``l_p``, so the iteration is Newton's method on the
  reduced potential ``Phi(x)``, a C1 function (tension only) that is convex
  while every ``lambda_e < e``.  The merit is the energy (:class:`Energy`): a
  Newton direction of a positive definite tangent lowers it, and a tangent that
  is not positive definite (beyond ``lambda_e = e``) is shifted until it is.
  This converges from any start to an equilibrium, quadratically near it.
* ``formulation="paper"``: eq. 15 with the force ``A tau / lambda_e`` has no
  potential, so the merit is the residual norm (:class:`Residual`).  When that
  iteration makes no progress from the predictor, it starts again from the
  consistent solution of the same increment (the two criteria agree to first
  order in strain) and, if that fails too, the criterion is blended from the
  consistent to the paper's in continuation steps (:func:`solve_paper`).

The merit functions and the line search are in
:mod:`skfem_peel.globalization`, the iterate and the convergence test in
:mod:`skfem_peel.iterate`.  Between steps, on large scenes, the junctions with
the largest residuals are relaxed locally (:mod:`skfem_peel.relax`).

Convergence: ``||R_free||_2 <= max(min(tol, force_rtol F), floor)`` with ``F``
the largest member force and ``floor`` the round-off level of the residual
(:meth:`Problem.roundoff`): the paper's absolute ``1e-8`` where forces are of
order one, relative to the forces on soft scenes, never below what floating
point resolves on stiff ones.

Every decision is logged on the ``skfem_peel`` loggers (DEBUG).
"""
import logging
from dataclasses import replace

import numpy as np

from . import relax
from .errors import SolveError
from .globalization import Damped, Energy, Natural, Residual, Stalled, first_direction, \
    line_search
from .iterate import Iterate, Summary, Settings, Stats, iterate, tolerance
from .peel import blend, phi_consistent
from .problem import Problem, State

logger = logging.getLogger(__name__)

__all__ = ["Settings", "Stats", "newton", "minimize", "solve_paper", "solve_increment"]

#: Whether an increment's start and every iterate are tried with the strips
#: of several segments straightened (:func:`_straighten`).
STRAIGHTEN = True
#: Iterations without the residual halving after which the paper's Newton
#: iteration from the predictor gives up and restarts from the consistent
#: solution of the increment.
PATIENCE = 8
#: Where the paper's Newton iteration starts: "predictor" (then the
#: consistent solution if it makes no progress), "consistent" (always) or
#: "auto" (:class:`PaperStart`): from the predictor until an increment needs
#: more than ``SWITCH_ITER`` iterations that way, then from the consistent
#: solution until an increment needs at most ``QUIET`` iterations that way.
PAPER_FIRST = "auto"
SWITCH_ITER = 12
QUIET = 6
#: Merit of the paper's Newton iteration: "natural" (Deuflhard's natural
#: monotonicity test) or "residual" (the residual norm).
PAPER_MERIT = "natural"
#: Iterations of the Levenberg-Marquardt fallback of the consistent Newton
#: iteration, in multiples of ``max_iter`` (0: no fallback).
DAMPED_ITER = 4


# -- local relaxation ----------------------------------------------------------------

#: Whether the iteration relaxes its worst junctions locally after every step
#: (:mod:`skfem_peel.relax`), and which: those whose residual is above
#: ``RELAX_HOT`` times the largest, on scenes with at least
#: ``RELAX_MIN_NODES`` free nodes (below that a global iteration costs less
#: than the relaxation's fixed costs).
RELAX = True
RELAX_HOT = 0.1
RELAX_MIN_NODES = 4000


def _relax(problem, state, it, stats, residual, max_step=np.inf):
    """Relax the junctions with the largest residuals locally
    (:mod:`skfem_peel.relax`); the relaxed iterate replaces ``it`` if it is
    better by the merit (energy, or residual norm for the paper's criterion)
    and moves no junction farther than ``max_step`` (the largest nodal move
    of a correction, :class:`~skfem_peel.iterate.Settings`)."""
    # residual norm at each node with a free DOF (no (3, nnodes) temporary)
    rn = np.sqrt(np.bincount(problem.free_node, it.r ** 2,
                             minlength=problem.model.nnodes))
    hot = np.nonzero(rn > RELAX_HOT * rn.max())[0]
    # (it is given up to the relaxation, which patches its arrays in place
    # and puts them back if the relaxed iterate is not kept)
    new = relax.of(problem).relaxed(state, it, hot, stats, residual, consume=True)
    if (new.finite() and relax.largest_move(it.x, new.x, hot) <= max_step
            and (new.norm < it.norm if residual else it.energy_change(new) <= 0)):
        return new
    new.restore()
    return it


def _relaxes(problem) -> bool:
    """Whether the iteration relaxes junctions locally in ``problem``."""
    return RELAX and problem.free_nodes.size >= RELAX_MIN_NODES


def _straighten(problem, state, it, stats, merit, warm=True):
    """The iterate with its strips of several segments straightened
    (:meth:`Problem.straightened`, at its peel lengths) where that is
    better by the merit; else ``it``.  A taut strip is straight and
    uniformly stretched, which its segments reach through Newton only by
    their small sideways stiffness, a segment at a time.  ``warm``: the
    evaluation's return map starts from the iterate's peel lengths."""
    xs = problem.straightened(it.x, state.l_p, it.ev.l_p)
    if xs is None:
        return it
    new = iterate(problem, state, xs, stats, l_p0=it.ev.l_p if warm else None)
    if new.finite() and merit.better(it, new):
        logger.debug("strips straightened")
        return new
    return it


# -- the iteration -----------------------------------------------------------------

def _start(problem, state, tau, stats, merit, x0=None):
    """First iterate of an increment: the last converged positions (Table 1)
    or the secant predictor ``x_n + v (t - t_n)``, whichever is better by the
    merit function; then, in scenes with strips of several segments, that
    start with every such strip straightened (:func:`_straighten`) where it
    is better still."""
    x = problem.copy_positions(state.x if x0 is None else x0)
    problem.place_prescribed(x, tau)
    it = iterate(problem, state, x, stats)
    if x0 is None and state.velocity is not None and problem.pattern is not None:
        # (every junction prescribed: the predictor is the same configuration)
        # only what the merit compares is kept of the first (memory: one
        # evaluation less held); it is evaluated again if it is the better
        first = Summary.of(it, merit.name == "energy")
        del it
        xp = problem.add_free(state.x, state.velocity * (tau - state.tau))
        problem.place_prescribed(xp, tau)
        itp = iterate(problem, state, xp, stats)
        if itp.finite() and (not first.finite() or merit.better(first, itp)):
            it = itp
        else:
            del itp
            it = iterate(problem, state, problem.copy_positions(x), stats)   # (x: read-only)
    if x0 is None and STRAIGHTEN and it.finite():
        it = _straighten(problem, state, it, stats, merit, warm=False)
    if not it.finite():
        raise SolveError("non-finite state at the start of the increment", status="nan")
    return it


def _worst(problem: Problem, r: np.ndarray) -> str:
    return problem.model.describe_dof(problem.free[int(np.argmax(np.abs(r)))])


def _converged_state(state, tau, it):
    it.ev.contact_nodes = it.ev.problem.c_nodes[it.on]
    return state.copy(tau=tau, x=it.x, l_p=it.ev.l_p, slack=it.ev.slack.copy())


def newton(problem: Problem, state: State, tau: float, cfg: Settings, merit_name: str,
           x0=None, patience: int = 0) -> tuple:
    """Solve the increment ending at ``tau`` from ``state`` by Newton's method
    globalized with the ``merit_name`` ("energy" or "residual") merit.

    ``patience`` > 0 gives up when the residual has not halved over that
    many iterations (the caller has a more robust start to try).  Returns the
    converged state, its evaluation and the :class:`Stats`, or raises
    :class:`SolveError` (status "diverged", "singular" or "nan") carrying
    what it cost in ``exc.stats``.
    """
    stats = Stats()
    try:
        return _newton(problem, state, tau, cfg, merit_name, x0, patience, stats)
    except SolveError as exc:
        exc.stats = stats
        raise
    finally:
        problem.linear.release()


def _newton(problem, state, tau, cfg, merit_name, x0, patience, stats):
    merit = {"energy": Energy, "damped": Damped, "residual": Residual,
             "natural": Natural}[merit_name]()
    it = _start(problem, state, tau, stats, merit, x0)
    stats.residuals.append(it.norm)
    if problem.pattern is None:                       # every junction prescribed
        return _converged_state(state, tau, it), it.ev, stats
    if merit.name != "energy":
        merit.r0 = max(it.norm, 1e-300)
    tol = tolerance(problem, it, cfg)
    relaxes = _relaxes(problem)
    while it.norm > tol:
        if stats.iterations >= cfg.max_iter:
            raise SolveError(f"Newton did not converge in {cfg.max_iter} iterations "
                             f"(residual {it.norm:.3e} > tol {tol:.3g}; largest at "
                             f"{_worst(problem, it.r)})", status="diverged")
        if (patience and len(stats.residuals) > patience
                and it.norm > 0.5 * stats.residuals[-1 - patience]):
            raise SolveError(f"no progress in {patience} iterations (residual "
                             f"{it.norm:.3e})", status="diverged")
        du, taut = first_direction(problem, it, merit, stats, state.l_p)
        cuts = stats.cuts
        try:
            it = line_search(problem, state, it, du, merit, cfg, stats, taut=taut,
                             relax=relaxes)
            problem.linear.release()        # (the tangent is not held past its search)
            if hasattr(merit, "after_step"):
                merit.after_step(stats.cuts > cuts)
        except Stalled:
            floor = problem.roundoff(it.x, it.ev)
            if it.norm <= 1e3 * floor:
                logger.debug("converged at round-off: residual %.3e (floor %.3e)",
                             it.norm, floor)
                break
            raise SolveError(f"Newton stalled at residual {it.norm:.3e} > tol {tol:.3g} "
                             f"(no step lowers the {merit.name}; largest at "
                             f"{_worst(problem, it.r)})", status="diverged") from None
        if relaxes and it.norm > tol:
            it = _relax(problem, state, it, stats, merit.name != "energy", cfg.max_step)
        if STRAIGHTEN and it.norm > tol:
            it = _straighten(problem, state, it, stats, merit)
        stats.iterations += 1
        stats.residuals.append(it.norm)
        if logger.isEnabledFor(logging.DEBUG):           # (two passes, only for the log)
            logger.debug("iteration %d: residual %.3e, %d fronts moving, %d slack",
                         stats.iterations, it.norm, int(it.ev.moving.sum()),
                         int(it.ev.slack.sum()))
        tol = tolerance(problem, it, cfg)
    return _converged_state(state, tau, it), it.ev, stats


def minimize(problem: Problem, state: State, tau: float, cfg: Settings, x0=None):
    """The consistent formulation: Newton on the reduced potential, the energy
    as merit; if it does not converge, Levenberg-Marquardt steps on the same
    energy (:class:`~skfem_peel.globalization.Damped`) with ``DAMPED_ITER``
    times the iterations, from the same start."""
    try:
        return newton(problem, state, tau, cfg, "energy", x0)
    except SolveError as exc:
        if exc.status != "diverged" or not DAMPED_ITER:
            raise
        first = exc.kept()
    logger.debug("energy Newton failed (%s): Levenberg-Marquardt steps", first)
    try:
        s, ev, st = newton(problem, state, tau,
                           replace(cfg, max_iter=DAMPED_ITER * cfg.max_iter), "damped", x0)
    except SolveError as exc:
        err = SolveError(f"{first}; nor in {DAMPED_ITER * cfg.max_iter} Levenberg-"
                         "Marquardt iterations", status=exc.status)
        err.stats = first.stats.add(exc.stats)
        raise err from None
    st = first.stats.then(st)
    st.restarts += 1
    return s, ev, st


class PaperStart:
    """Where the paper's Newton iteration of the next increment starts
    (``PAPER_FIRST = "auto"``): one per solve, kept on the :class:`Problem`.

    From the predictor, Newton on the paper's criterion costs as little as the
    consistent formulation's when few fronts change; when many start together
    (a cascade of peeling leaves) its residual-based globalization needs two
    or three times the iterations of the energy-globalized consistent solve,
    from whose solution the paper's criterion then converges in one or two.
    A cascade lasts several increments, so the choice is carried over: after
    an increment that costs more than ``SWITCH_ITER`` iterations from the
    predictor (a restart's wasted iterations count too), the next ones start
    from the consistent solution, until one of them costs at most ``QUIET``
    iterations (the cascade is over)."""

    def __init__(self):
        self.consistent = PAPER_FIRST == "consistent"

    def record(self, predictor: bool, iterations: int) -> None:
        """What the increment just solved cost, started from the predictor or
        from the consistent solution."""
        if PAPER_FIRST != "auto":
            return
        if predictor and iterations > SWITCH_ITER:
            self.consistent = True
            logger.debug("paper formulation: %d iterations from the predictor; the next "
                         "increments start from the consistent solution", iterations)
        elif not predictor and iterations <= QUIET:
            self.consistent = False
            logger.debug("paper formulation: %d iterations from the consistent solution; "
                         "the next increment starts from the predictor", iterations)


def solve_paper(problem: Problem, state: State, tau: float, cfg: Settings) -> tuple:
    """The paper's formulation: Newton on its residual from the predictor;
    if that makes no progress, from the consistent solution of the same
    increment; if that fails, by continuation of the criterion from the
    consistent to the paper's in blended steps.  Where to start is decided
    increment by increment (:class:`PaperStart`)."""
    start = problem.paper_start
    if start is None:
        start = problem.paper_start = PaperStart()
    predictor = not start.consistent
    if predictor:
        try:
            out = newton(problem, state, tau, cfg, PAPER_MERIT, patience=PATIENCE)
            start.record(True, out[2].iterations)
            return out
        except SolveError as exc:
            first, stats = exc.kept(), exc.stats
        logger.debug("paper Newton from the predictor failed (%s): restarting from the "
                     "consistent solution", first)
    else:
        first, stats = SolveError("paper Newton"), Stats()
    out = _paper_from_consistent(problem, state, tau, cfg, first, stats)
    start.record(predictor, out[2].iterations)
    return out


def _paper_from_consistent(problem, state, tau, cfg, first, stats):
    """The paper's Newton iteration from the consistent solution of the
    increment; if that fails, continuation of the criterion."""
    consistent = problem.with_criterion(phi_consistent, "consistent")
    s_c, _, st = minimize(consistent, state, tau, cfg)
    stats = stats.then(st)
    stats.restarts += 1
    try:
        s, ev, st = newton(problem, state, tau, cfg, PAPER_MERIT, x0=s_c.x)
        return s, ev, stats.then(st)
    except SolveError as exc:
        stats = stats.add(exc.stats)
        logger.debug("paper Newton from the consistent solution failed (%s): "
                     "continuation of the criterion", exc)
    s_prev, ds, done = s_c, 0.25, 0.0
    while done < 1.0:
        s_next = min(1.0, done + ds)
        stage = problem if s_next == 1.0 else problem.with_criterion(blend(s_next), "paper")
        try:
            s_new, ev, st = newton(stage, state, tau, cfg, PAPER_MERIT, x0=s_prev.x)
        except SolveError as exc:
            stats = stats.add(exc.stats)
            ds *= 0.5
            if ds < 1.0 / 64:
                raise SolveError(f"{first}; neither from the consistent solution nor by "
                                 "continuation of the criterion"
                                 + _beyond_e(problem, state, s_c), status=first.status) \
                    from None
            continue
        stats = stats.then(st)
        s_prev, done = s_new, s_next
    return s_prev, ev, stats


def _beyond_e(problem, state, s_c) -> str:
    """The hint for a paper-formulation failure whose consistent solution
    stretches a member beyond ``lambda_e = e``: there the log-strain force
    ``E A ln(lambda_e) / lambda_e`` falls as the member lengthens, and the
    paper's Newton iteration (no potential to descend) has been seen to stall
    on such states (the fuzzing suite); ``s_c``, the consistent solution of
    the increment, exists."""
    try:
        ev = problem.evaluate(s_c.x.copy(), state.l_p, state.detached)
        lam = np.where(ev.ms.slack, 0.0, ev.ms.lambda_e)
    except Exception:               # (a hint only: never in the way of the error)
        return ""
    el = int(np.argmax(lam))
    if not lam[el] > np.e:
        return ""
    return (f"; {problem.model.describe_elem(el)} is stretched to lambda_e = {lam[el]:.3g}"
            " > e, where the log-strain force softens (formulation='consistent' solved "
            "this increment)")


def solve_increment(problem: Problem, state: State, tau: float, cfg: Settings) -> tuple:
    """Solve the increment ending at ``tau`` from the converged ``state``."""
    if problem.formulation == "consistent":
        return minimize(problem, state, tau, cfg)
    return solve_paper(problem, state, tau, cfg)
