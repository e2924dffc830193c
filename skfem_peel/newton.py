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

One search serves both (:func:`line_search`): the full step, then two
remedies for the two ways the quadratic model of a tension-only network fails
before the step is cut —

* slack members that the step makes taut again (the model had them carrying
  nothing; the energy meets their stiffness): the step is recomputed with
  them modelled as taut springs that first close their gap;
* a stiff member turned by the step is lengthened at second order and the
  merit rises although the step is right (the Maratos effect of constrained
  optimization): the step is given one Newton step of grace (the watchdog
  technique) and kept if the two together lower the merit.

Convergence: ``||R_free||_2 <= max(min(tol, force_rtol F), floor)`` with ``F``
the largest member force and ``floor`` the round-off level of the residual
(:meth:`Problem.roundoff`): the paper's absolute ``1e-8`` where forces are of
order one, relative to the forces on soft scenes, never below what floating
point resolves on stiff ones.

Every decision is logged on the ``skfem_peel.newton`` logger (DEBUG).
"""
import logging
from dataclasses import dataclass, field

import numpy as np

from .errors import SolveError
from .peel import blend, phi_consistent
from .problem import EPS, Evaluation, Problem, State

logger = logging.getLogger(__name__)

SIGMA = 1e-4          # Armijo constant
ALPHA_MIN = 1e-12     # smallest step before the iteration has stalled
#: Times a rejected full step is recomputed for members it makes taut again.
MAX_CORRECTIONS = 1
#: Whether a rejected full step gets a Newton step of grace (:func:`_watchdog`).
WATCHDOG = False
#: Whether a rejected full step is tried with its second-order correction.
SOC = True
#: Iterations without the residual halving after which the paper's Newton
#: iteration from the predictor gives up and restarts from the consistent
#: solution of the increment.
PATIENCE = 8
#: Where the paper's Newton iteration starts: "predictor" (then the
#: consistent solution if it makes no progress) or "consistent" (always).
PAPER_FIRST = "predictor"
#: Merit of the paper's Newton iteration: "natural" (Deuflhard's natural
#: monotonicity test) or "residual" (the residual norm).
PAPER_MERIT = "natural"


@dataclass
class Settings:
    """Newton settings of a solve (see :func:`skfem_peel.solve`)."""
    tol: float = 1e-8
    force_rtol: float = 1e-6
    max_iter: int = 100
    max_step: float = np.inf


@dataclass
class Stats:
    """What one increment's solve cost."""
    iterations: int = 0          # Newton corrections taken
    factorizations: int = 0      # numeric factorizations (shifted ones included)
    evaluations: int = 0         # return map + forces
    cuts: int = 0                # line-search step reductions
    shifts: int = 0              # tangent shifted (not positive definite / singular)
    corrections: int = 0         # full steps recomputed with members taut again
    watchdog: int = 0            # rejected full steps given a Newton step of grace
    second_order: int = 0        # second-order corrections tried
    local: int = 0               # member evaluations of local relaxations
    restarts: int = 0            # paper: restarted from the consistent solution
    cutbacks: int = 0            # increment halvings
    residuals: list = field(default_factory=list)
    events: list = field(default_factory=list)

    _COUNTS = ("iterations", "factorizations", "evaluations", "cuts", "shifts",
               "corrections", "watchdog", "second_order", "local", "restarts", "cutbacks")

    def add(self, other: "Stats") -> "Stats":
        """This and ``other`` together (a new object)."""
        out = Stats(**{k: getattr(self, k) + getattr(other, k) for k in self._COUNTS})
        out.residuals = self.residuals + other.residuals
        out.events = self.events + other.events
        return out

    def then(self, other: "Stats") -> "Stats":
        """An attempt (``self``) followed by the solve that replaced it: the
        costs add up, the residual history is the final solve's."""
        out = self.add(other)
        out.residuals = list(other.residuals)
        return out


@dataclass
class Iterate:
    """One configuration of the Newton iteration and what it is measured by."""
    x: np.ndarray            # (3, nnodes) positions, fronts and prescribed DOFs placed
    ev: Evaluation
    g: np.ndarray            # energy gradient at the free DOFs (= internal force)
    r: np.ndarray            # residual: g without the substrate's contact forces
    norm: float              # ||r||_2
    W: np.ndarray            # stored energy of every member
    A: np.ndarray            # adhesion energy of every peeling strip
    on: np.ndarray           # nodes resting on the substrate (into Problem.c_nodes)

    def energy_change(self, other: "Iterate") -> float:
        """``Phi(other) - Phi(self)``, summed member by member (the
        differences are small where the totals are not)."""
        return float(np.sum(other.W - self.W) + np.sum(other.A - self.A))

    def noise(self) -> float:
        """Round-off level of an energy difference."""
        return 64 * EPS * float(np.sum(np.abs(self.W)) + np.sum(np.abs(self.A)))

    def finite(self) -> bool:
        return bool(np.isfinite(self.norm) and np.all(np.isfinite(self.W))
                    and np.all(np.isfinite(self.ev.l_p)))


def iterate(problem: Problem, state: State, x: np.ndarray, stats: Stats,
            l_p0=None) -> Iterate:
    """Evaluate ``x`` as an :class:`Iterate` (in place: nodes below the
    substrate are put onto it with ``substrate="contact"``, fronts moved)."""
    problem.project(x)
    ev = problem.evaluate(x, state.l_p, state.detached, l_p0)
    stats.evaluations += 1
    g = problem.residual(ev)
    on, gn = problem.contact_set(x, g)
    r = problem.remove_contact_forces(g, on, gn)
    W, A = problem.energy(ev)
    return Iterate(x, ev, g, r, float(np.linalg.norm(r)), W, A, on)


def tolerance(problem: Problem, it: Iterate, cfg: Settings) -> float:
    """Convergence threshold of ``||R_free||`` at this iterate."""
    target = min(cfg.tol, cfg.force_rtol * problem.force_scale(it.ev))
    return max(target, problem.roundoff(it.x, it.ev))


# -- merit functions ---------------------------------------------------------------

class Energy:
    """The reduced potential as merit: descent directions from a positive
    definite (shifted if need be) tangent, Armijo decrease of ``Phi``."""
    name = "energy"

    def better(self, it: Iterate, other: Iterate) -> bool:
        return it.energy_change(other) < 0

    def direction(self, problem: Problem, it: Iterate, stats: Stats, taut=None):
        """``K du = -r`` (``taut``: slack members modelled as taut springs with
        a gap), ``K`` shifted by ``mu D`` (``D`` the axial stiffness at each
        DOF) until positive definite, so ``du`` lowers the energy."""
        K, rhs = _model(problem, it, taut)
        mu = 0.0
        while True:
            T = K if mu == 0.0 else K.shifted(mu * problem.D)
            try:
                du, pd = problem.linear.solve_spd(T, rhs)
            except SolveError:
                du, pd = None, False                 # singular (SuperLU)
            stats.factorizations += 1
            if du is not None and np.all(np.isfinite(du)):
                if pd or (pd is None and rhs @ du > 0 and du @ (T @ du) > 0):
                    return du
            mu = _next_shift(mu, stats)

    def decrease(self, it: Iterate, trial: Iterate, step: np.ndarray) -> float:
        """First-order change of the merit along the actual step (< 0: descent)."""
        return float(it.g @ step)

    def accepts(self, it, trial, step, dec, alpha) -> bool:
        if dec >= 0:
            return False
        if it.energy_change(trial) <= SIGMA * dec:
            return True
        # below its round-off the energy change says nothing: the gradients do
        # (trapezoidal estimate of the change)
        return abs(dec) < 1e3 * it.noise() and 0.5 * (dec + float(trial.g @ step)) <= SIGMA * dec

    def next_alpha(self, it, trial, dec, alpha) -> float:
        """Minimizer of the quadratic through Phi(0), Phi'(0), Phi(alpha)."""
        slope = dec / alpha
        q = -slope * alpha ** 2 / (2.0 * (it.energy_change(trial) - slope * alpha))
        return q

    def lower(self, it: Iterate, look: Iterate, dec: float) -> bool:
        return it.energy_change(look) <= SIGMA * dec

    def near_miss(self, it: Iterate, trial: Iterate, dec: float) -> bool:
        """The rejected full step raised the energy by less than it was to
        lower it at first order: a second-order miss, worth a step of grace."""
        return it.energy_change(trial) < -dec


class Residual:
    """``1/2 ||R||^2`` as merit: Newton directions of the (possibly
    non-symmetric) tangent, whose slope along them is ``-||R||^2``."""
    name = "residual"

    def __init__(self, r0: float = 1.0):
        self.r0 = r0

    def better(self, it: Iterate, other: Iterate) -> bool:
        return other.norm < it.norm

    def direction(self, problem: Problem, it: Iterate, stats: Stats, taut=None):
        """``K du = -r``; a singular tangent is shifted by ``mu D``.  An
        iterative solve (GMRES) is asked for a relative accuracy of the order
        of the residual reduction so far (inexact Newton: the quadratic rate
        is kept)."""
        eta = min(1e-4, max(1e-13, 1e-2 * it.norm / self.r0))
        K, rhs = _model(problem, it, taut)
        mu = 0.0
        while True:
            T = K if mu == 0.0 else K.shifted(mu * problem.D)
            f0 = problem.linear.factorizations
            try:
                du = problem.linear.solve(T, rhs, rtol=eta)
            except SolveError:
                du = None
            stats.factorizations += max(1, problem.linear.factorizations - f0)
            if du is not None and np.all(np.isfinite(du)):
                return du
            mu = _next_shift(mu, stats)

    def decrease(self, it, trial, step) -> float:
        return -it.norm ** 2                      # along the Newton direction

    def accepts(self, it, trial, step, dec, alpha) -> bool:
        return trial.norm <= (1.0 - SIGMA * alpha) * it.norm

    def next_alpha(self, it, trial, dec, alpha) -> float:
        f0, f = 0.5 * it.norm ** 2, 0.5 * trial.norm ** 2
        return f0 * alpha ** 2 / (f - f0 + 2.0 * f0 * alpha)

    def lower(self, it: Iterate, look: Iterate, dec: float) -> bool:
        return look.norm <= (1.0 - SIGMA) * it.norm

    def near_miss(self, it: Iterate, trial: Iterate, dec: float) -> bool:
        """The rejected full step less than doubled the residual."""
        return trial.norm < 2.0 * it.norm


class Natural(Residual):
    """Deuflhard's natural monotonicity test (affine covariant Newton,
    NLEQ-ERR): a step is accepted when the simplified Newton correction at
    its end, ``dx_bar = -K^-1 R(x + alpha du)`` with the same factorization,
    is shorter than ``(1 - alpha / 4)`` times the Newton correction ``du``.
    The error is measured in displacements, not forces, so a stiff member
    whose length a step gets slightly wrong (a huge force, a tiny length) does
    not make a good step look bad, as the residual norm would."""
    name = "natural"

    def start_search(self, problem, du: np.ndarray) -> None:
        self.problem = problem
        self.du = du
        self.du_norm = max(float(np.linalg.norm(du)), 1e-300)
        self.bar = None

    def accepts(self, it, trial, step, dec, alpha) -> bool:
        if trial.norm <= (1.0 - SIGMA * alpha) * it.norm:
            return True                       # the residual falls: no doubt
        bar = self.problem.linear.resolve(-trial.r)
        if bar is None:
            self.bar = None
            return False
        self.bar = bar
        return float(np.linalg.norm(bar)) <= (1.0 - 0.25 * alpha) * self.du_norm

    def next_alpha(self, it, trial, dec, alpha) -> float:
        """Deuflhard's estimate ``1 / h`` of the step from the Kantorovich
        quantity ``h = 2 ||dx_bar - (1 - alpha) du|| / (alpha^2 ||du||)``."""
        if self.bar is None:
            return super().next_alpha(it, trial, dec, alpha)
        h = 2.0 * float(np.linalg.norm(self.bar - (1.0 - alpha) * self.du)) / (
            alpha ** 2 * self.du_norm)
        return 1.0 / max(h, 1e-300)

    def near_miss(self, it, trial, dec) -> bool:
        return False                          # the test itself sees through it


def _model(problem: Problem, it: Iterate, taut):
    """Tangent and right-hand side of the Newton system at ``it``: nodes on
    the substrate held there; ``taut`` slack members modelled as taut springs
    with their gap, ``1/2 k (t + a.du)^2`` with ``t = l - l* < 0``."""
    K = problem.hold_on_substrate(problem.tangent(it.x, it.ev, taut), it.on)
    rhs = -it.r
    if taut is not None and len(taut):
        rhs = rhs - problem.gap_forces(it.ev, taut)
    return K, rhs


def _next_shift(mu: float, stats: Stats) -> float:
    mu = 1e-8 if mu == 0.0 else 10.0 * mu
    stats.shifts += 1
    logger.debug("tangent shifted by %.1e D (not positive definite or singular)", mu)
    if mu > 1e8:
        raise SolveError(f"no usable Newton direction (tangent shifted by {mu:.0e} D)",
                         status="singular")
    return mu


# -- the search --------------------------------------------------------------------

class _Stalled(Exception):
    """The line search found no step that lowers the merit function."""


def _capped(du: np.ndarray, cfg: Settings) -> np.ndarray:
    big = float(np.max(np.abs(du)))
    return du * (cfg.max_step / big) if big > cfg.max_step else du


def line_search(problem: Problem, state: State, it: Iterate, du: np.ndarray,
                merit, cfg: Settings, stats: Stats, watchdog: bool = True) -> Iterate:
    """The next iterate along the Newton direction ``du`` (see the module
    docstring): the full step, recomputed up to :data:`MAX_CORRECTIONS` times
    for slack members it makes taut again, given one Newton step of grace
    (``watchdog``), then cut back (step lengths from a quadratic model of the
    merit, kept in ``[alpha / 10, alpha / 2]``) until the merit decreases
    sufficiently (Armijo)."""
    du = _capped(du, cfg)
    free = (problem.free_comp, problem.free_node)
    alpha = 1.0
    taut = np.zeros(0, np.int64)
    corrections = MAX_CORRECTIONS
    if hasattr(merit, "start_search"):
        merit.start_search(problem, du)
    while True:
        trial = iterate(problem, state, problem.add_free(it.x, alpha * du), stats,
                        l_p0=it.ev.l_p)
        if trial.finite():
            step = trial.x[free] - it.x[free]          # alpha du, unless projected
            dec = merit.decrease(it, trial, step)
            if merit.accepts(it, trial, step, dec, alpha):
                return trial
            if alpha == 1.0:
                new_taut = np.nonzero(it.ev.slack & ~trial.ev.slack)[0]
                if new_taut.size and corrections > 0:
                    corrections -= 1
                    taut = np.union1d(taut, new_taut)
                    du1 = _capped(merit.direction(problem, it, stats, taut), cfg)
                    if merit.name != "energy" or float(it.g @ du1) < 0:
                        stats.corrections += 1
                        logger.debug("full step rejected: %d slack members become "
                                     "taut; recomputed with them taut", new_taut.size)
                        du = du1
                        if hasattr(merit, "start_search"):
                            merit.start_search(problem, du)
                        continue
                if SOC and dec < 0:
                    soc = _second_order_correction(problem, state, it, trial, alpha * du,
                                                   taut, stats)
                    if soc is not None:
                        step2 = soc.x[free] - it.x[free]
                        dec2 = merit.decrease(it, soc, step2)
                        if merit.accepts(it, soc, step2, dec2, 1.0):
                            logger.debug("full step rejected; accepted with its second-"
                                         "order correction")
                            return soc
                if watchdog and WATCHDOG and dec < 0 and merit.near_miss(it, trial, dec):
                    look = _watchdog(problem, state, it, trial, dec, merit, cfg, stats)
                    if look is not None:
                        return look
            new = (min(max(merit.next_alpha(it, trial, dec, alpha), 0.1 * alpha),
                       0.5 * alpha) if dec < 0 else 0.5 * alpha)
        else:
            new = 0.1 * alpha
        stats.cuts += 1
        logger.debug("%s search: step %.3g rejected (next %.3g)", merit.name, alpha, new)
        alpha = new
        if alpha < ALPHA_MIN:
            raise _Stalled()


def _second_order_correction(problem, state, it, trial, du, taut, stats):
    """The full step plus its second-order correction ``-K^-1 f2`` (one more
    solve with the same factorization): ``f2`` are the forces of the members
    the step lengthens at second order by turning them
    (:meth:`Problem.second_order_forces`), the Maratos effect of a linear step
    through a curved constraint (Fletcher's second-order correction)."""
    f2 = problem.second_order_forces(it.ev, du, taut)
    dc = problem.linear.resolve(-f2)
    if dc is None:
        return None
    stats.second_order += 1
    soc = iterate(problem, state, problem.add_free(trial.x, dc), stats,
                  l_p0=trial.ev.l_p)
    return soc if soc.finite() else None


def _watchdog(problem, state, it, trial, dec, merit, cfg, stats):
    """One Newton step of grace from a rejected full step.

    A full Newton step can raise the merit although it is the right step: a
    stiff member turned by it is lengthened at second order, and the next
    Newton step, with the tangent of the turned member, removes that.  The
    rejected ``trial`` is kept if one line-searched Newton step from it ends
    with a sufficient decrease relative to ``it`` (a nonmonotone acceptance
    over two steps; Chamberlain, Powell, Lemarechal and Pedersen 1982).
    Returns that iterate or None (the caller cuts the step)."""
    stats.watchdog += 1
    try:
        du2 = merit.direction(problem, trial, stats)
        look = line_search(problem, state, trial, du2, merit, cfg, stats, watchdog=False)
    except (SolveError, _Stalled):
        return None
    if not merit.lower(it, look, dec):
        return None
    stats.iterations += 1                     # the step of grace is an iteration too
    stats.residuals.append(trial.norm)
    logger.debug("watchdog: the rejected full step is kept, the next step lowers the "
                 "%s", merit.name)
    return look


# -- local relaxation ----------------------------------------------------------------

#: Whether the iteration relaxes its worst junctions locally after every step
#: (:mod:`skfem_peel.relax`), and which: those whose residual is above
#: ``RELAX_HOT`` times the largest, on scenes with at least
#: ``RELAX_MIN_NODES`` free nodes (below that a global iteration costs less
#: than the relaxation's fixed costs).
RELAX = True
RELAX_HOT = 0.1
RELAX_MIN_NODES = 1000


def _relax(problem, state, it, stats, residual):
    """Relax the junctions with the largest residuals locally
    (:mod:`skfem_peel.relax`); the relaxed iterate replaces ``it`` if it is
    better by the merit (energy, or residual norm for the paper's criterion)."""
    if getattr(problem, "_relaxation", None) is None:
        from .relax import Relaxation
        problem._relaxation = Relaxation(problem)
    m = problem.model
    R = np.zeros((3, m.nnodes))
    R[problem.free_comp, problem.free_node] = it.r
    rn = np.linalg.norm(R, axis=0)
    hot = np.nonzero(rn > RELAX_HOT * rn.max())[0]
    x = it.x.copy()
    stats.local += problem._relaxation.relax(x, state.l_p, state.detached, it.ev.l_p, hot,
                                             residual=residual)
    new = iterate(problem, state, x, stats, l_p0=it.ev.l_p)
    if new.finite() and (new.norm < it.norm if residual else it.energy_change(new) <= 0):
        return new
    return it


# -- the iteration -----------------------------------------------------------------

def _start(problem, state, tau, stats, merit, x0=None):
    """First iterate of an increment: the last converged positions (Table 1)
    or the secant predictor ``x_n + v (t - t_n)``, whichever is better by the
    merit function."""
    x = (state.x if x0 is None else x0).copy()
    problem.place_prescribed(x, tau)
    it = iterate(problem, state, x, stats)
    if x0 is None and state.velocity is not None:
        xp = state.x + state.velocity * (tau - state.t)
        problem.place_prescribed(xp, tau)
        itp = iterate(problem, state, xp, stats)
        if itp.finite() and (not it.finite() or merit.better(it, itp)):
            it = itp
    if not it.finite():
        raise SolveError("non-finite state at the start of the increment", status="nan")
    return it


def _worst(problem: Problem, r: np.ndarray) -> str:
    return problem.model.describe_dof(problem.free[int(np.argmax(np.abs(r)))])


def _converged_state(state, tau, it):
    it.ev.contact_nodes = it.ev.problem.c_nodes[it.on]
    return state.copy(t=tau, x=it.x, l_p=it.ev.l_p, slack=it.ev.slack.copy())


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


def _newton(problem, state, tau, cfg, merit_name, x0, patience, stats):
    merit = {"energy": Energy, "residual": Residual, "natural": Natural}[merit_name]()
    it = _start(problem, state, tau, stats, merit, x0)
    stats.residuals.append(it.norm)
    if problem.pattern is None:                       # every junction prescribed
        return _converged_state(state, tau, it), it.ev, stats
    if merit_name != "energy":
        merit.r0 = max(it.norm, 1e-300)
    tol = tolerance(problem, it, cfg)
    while it.norm > tol:
        if stats.iterations >= cfg.max_iter:
            raise SolveError(f"Newton did not converge in {cfg.max_iter} iterations "
                             f"(residual {it.norm:.3e} > tol {tol:.3g}; largest at "
                             f"{_worst(problem, it.r)})", status="diverged")
        if (patience and len(stats.residuals) > patience
                and it.norm > 0.5 * stats.residuals[-1 - patience]):
            raise SolveError(f"no progress in {patience} iterations (residual "
                             f"{it.norm:.3e})", status="diverged")
        du = merit.direction(problem, it, stats)
        try:
            it = line_search(problem, state, it, du, merit, cfg, stats)
        except _Stalled:
            floor = problem.roundoff(it.x, it.ev)
            if it.norm <= 1e3 * floor:
                logger.debug("converged at round-off: residual %.3e (floor %.3e)",
                             it.norm, floor)
                break
            raise SolveError(f"Newton stalled at residual {it.norm:.3e} > tol {tol:.3g} "
                             f"(no step lowers the {merit.name}; largest at "
                             f"{_worst(problem, it.r)})", status="diverged") from None
        if RELAX and it.norm > tol and problem.free_nodes.size >= RELAX_MIN_NODES:
            it = _relax(problem, state, it, stats, merit.name != "energy")
        stats.iterations += 1
        stats.residuals.append(it.norm)
        logger.debug("iteration %d: residual %.3e, %d fronts moving, %d slack",
                     stats.iterations, it.norm, int(it.ev.moving.sum()),
                     int(it.ev.slack.sum()))
        tol = tolerance(problem, it, cfg)
    return _converged_state(state, tau, it), it.ev, stats


def minimize(problem: Problem, state: State, tau: float, cfg: Settings, x0=None):
    """The consistent formulation: Newton on the reduced potential, the energy
    as merit."""
    return newton(problem, state, tau, cfg, "energy", x0)


def solve_paper(problem: Problem, state: State, tau: float, cfg: Settings) -> tuple:
    """The paper's formulation: Newton on its residual from the predictor;
    if that makes no progress, from the consistent solution of the same
    increment; if that fails, by continuation of the criterion from the
    consistent to the paper's in blended steps."""
    if PAPER_FIRST == "predictor":
        try:
            return newton(problem, state, tau, cfg, PAPER_MERIT, patience=PATIENCE)
        except SolveError as exc:
            first, stats = exc, exc.stats
        logger.debug("paper Newton from the predictor failed (%s): restarting from the "
                     "consistent solution", first)
    else:
        first, stats = SolveError("paper Newton"), Stats()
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
                                 "continuation of the criterion", status=first.status) \
                    from None
            continue
        stats = stats.then(st)
        s_prev, done = s_new, s_next
    return s_prev, ev, stats


def solve_increment(problem: Problem, state: State, tau: float, cfg: Settings) -> tuple:
    """Solve the increment ending at ``tau`` from the converged ``state``."""
    if problem.formulation == "consistent":
        return minimize(problem, state, tau, cfg)
    return solve_paper(problem, state, tau, cfg)
