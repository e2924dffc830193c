"""One increment's nonlinear solve (Table 1), globalized.

Both formulations iterate the same way as the paper's Table 1: the junctions
are frozen while the return map (eqs. 17-22) finds the peel lengths from the
last converged ``l_p_n``, then the fronts are frozen while the consistent
tangent (eqs. 23-26) gives the Newton correction.  What decides whether a
correction is taken, and how much of it, is the *globalization*:

* ``formulation="consistent"``: the increment minimizes the incremental
  potential (see :mod:`skfem_peel.problem`); the return map is its exact
  minimization over ``l_p``, so the iteration is Newton's method on the
  reduced potential ``Phi(x)``, a C1 function (tension only) that is convex
  while every ``lambda_e < e``.  The energy is the merit function: a Newton
  direction of a positive definite tangent is a descent direction, a
  backtracking (Armijo) search on ``Phi`` takes a step that lowers it, and a
  tangent that is not positive definite (beyond ``lambda_e = e`` or at a
  limit point) is shifted until it is.  This converges from any start to an
  equilibrium, quadratically near it (:func:`minimize`).
* ``formulation="paper"``: eq. 15 with the force ``A tau / lambda_e`` has no
  potential, so the merit is the residual norm (:func:`newton_residual`).  When
  that iteration does not make progress from the predictor, it is started again
  from the consistent solution of the same increment (the two criteria agree to
  first order in strain) and, if that fails too, the criterion is blended from
  the consistent to the paper's one in continuation steps
  (:func:`solve_paper`).

Convergence: ``||R_free||_2 <= max(min(tol, force_rtol F), floor)`` with ``F``
the largest member force and ``floor`` the round-off level of the residual
(:meth:`Problem.roundoff`): the paper's absolute ``1e-8`` where forces are of
order one, relative to the forces on soft scenes, never below what floating
point can resolve on stiff ones.

Every decision (a shifted tangent, a cut step, a restart) is logged on the
``skfem_peel.newton`` logger at DEBUG level.
"""
import logging
from dataclasses import dataclass, field

import numpy as np

from .errors import SolveError
from .peel import blend, phi_consistent
from .problem import EPS, Evaluation, Problem, State

logger = logging.getLogger(__name__)

SIGMA = 1e-4          # Armijo constant
ALPHA_MIN = 1e-12     # smallest line-search step before the iteration has stalled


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
    shifts: int = 0              # tangent shifted (not positive definite)
    restarts: int = 0            # paper: restarted from the consistent solution
    residuals: list = field(default_factory=list)
    events: list = field(default_factory=list)
    cutbacks: int = 0

    def add(self, other: "Stats") -> "Stats":
        """This and ``other`` together (a new object)."""
        out = Stats()
        for k in ("iterations", "factorizations", "evaluations", "cuts", "shifts",
                  "restarts", "cutbacks"):
            setattr(out, k, getattr(self, k) + getattr(other, k))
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
    norm = float(np.linalg.norm(r))
    return Iterate(x, ev, g, r, norm, W, A, on)


def _finite(it: Iterate) -> bool:
    return bool(np.isfinite(it.norm) and np.all(np.isfinite(it.W))
                and np.all(np.isfinite(it.ev.l_p)))


def tolerance(problem: Problem, it: Iterate, cfg: Settings) -> float:
    """Convergence threshold of ``||R_free||`` at this iterate."""
    target = min(cfg.tol, cfg.force_rtol * problem.force_scale(it.ev))
    return max(target, problem.roundoff(it.x, it.ev))


def _start(problem, state, tau, stats, x0=None, merit="energy"):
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
        if _finite(itp):
            better = (it.energy_change(itp) < 0 if merit == "energy"
                      else itp.norm < it.norm) or not _finite(it)
            if better:
                it = itp
    if not _finite(it):
        raise SolveError("non-finite state at the start of the increment", status="nan")
    return it


def _worst(problem: Problem, r: np.ndarray) -> str:
    return problem.model.describe_dof(problem.free[int(np.argmax(np.abs(r)))])


def _converged_state(state, tau, it):
    it.ev.contact_nodes = it.ev.problem.c_nodes[it.on]
    return state.copy(t=tau, x=it.x, l_p=it.ev.l_p, slack=it.ev.slack.copy())


# -- the consistent formulation: minimize the reduced potential ---------------

def descent_direction(problem: Problem, it: Iterate, stats: Stats) -> np.ndarray:
    """Newton direction of the reduced potential: ``K du = -r`` with the
    consistent tangent, shifted by ``mu D`` (``D`` the axial stiffness at each
    DOF) until it is positive definite, so ``du`` lowers the energy."""
    K = problem.hold_on_substrate(problem.tangent(it.x, it.ev), it.on)
    mu = 0.0
    while True:
        T = K if mu == 0.0 else K.shifted(mu * problem.D)
        try:
            du, pd = problem.linear.solve_spd(T, -it.r)
        except SolveError:
            du, pd = None, False                     # singular (SuperLU)
        stats.factorizations += 1
        if du is not None and np.all(np.isfinite(du)):
            if pd or (pd is None and it.r @ du < 0 and du @ (T @ du) > 0):
                return du
        mu = 1e-8 if mu == 0.0 else 10.0 * mu
        stats.shifts += 1
        logger.debug("tangent not positive definite: shifted by %.1e D", mu)
        if mu > 1e8:
            raise SolveError(f"no descent direction (tangent shifted by {mu:.0e} D is "
                             "still not positive definite)", status="singular")


def energy_search(problem: Problem, state: State, it: Iterate, du: np.ndarray,
                  cfg: Settings, stats: Stats) -> Iterate:
    """Backtracking (Armijo) search on the energy along ``du``.

    Step lengths follow the minimizer of the quadratic through ``Phi(0)``,
    ``Phi'(0)`` and ``Phi(alpha)``, kept in ``[alpha / 100, alpha / 2]``.  Near
    convergence the energy change drops below its round-off; there the
    trapezoidal estimate ``alpha (Phi'(0) + Phi'(alpha)) / 2`` (from the
    gradients, which stay accurate) takes its place.
    """
    big = float(np.max(np.abs(du)))
    if big > cfg.max_step:
        du = du * (cfg.max_step / big)
    noise = it.noise()
    free = (problem.free_comp, problem.free_node)
    alpha = 1.0
    while True:
        trial = iterate(problem, state, problem.add_free(it.x, alpha * du), stats,
                        l_p0=it.ev.l_p)
        if _finite(trial):
            step = trial.x[free] - it.x[free]              # alpha du, unless projected
            dec = float(it.g @ step)                       # first-order energy change
            dphi = it.energy_change(trial)
            if dec < 0:
                if dphi <= SIGMA * dec:
                    return trial
                if abs(dec) < 1e3 * noise:                 # below round-off: gradients
                    if 0.5 * (dec + float(trial.g @ step)) <= SIGMA * dec:
                        return trial
                slope = dec / alpha
                q = -slope * alpha ** 2 / (2.0 * (dphi - slope * alpha))
                new = min(max(q, 0.1 * alpha), 0.5 * alpha)
            else:
                new = 0.5 * alpha
        else:
            new = 0.1 * alpha
        stats.cuts += 1
        logger.debug("energy search: step %.3g rejected (next %.3g)", alpha, new)
        alpha = new
        if alpha < ALPHA_MIN:
            raise _Stalled()


class _Stalled(Exception):
    """The line search found no step that lowers the merit function."""


def minimize(problem: Problem, state: State, tau: float, cfg: Settings,
             x0=None) -> tuple:
    """Solve the increment ending at ``tau`` by minimizing the reduced
    potential (consistent formulation).

    Returns the converged state, its evaluation and the :class:`Stats`, or
    raises :class:`SolveError` (status "diverged", "singular" or "nan").
    """
    stats = Stats()
    it = _start(problem, state, tau, stats, x0, merit="energy")
    stats.residuals.append(it.norm)
    if problem.pattern is None:                       # every junction prescribed
        return _converged_state(state, tau, it), it.ev, stats
    tol = tolerance(problem, it, cfg)
    while it.norm > tol:
        if stats.iterations >= cfg.max_iter:
            raise SolveError(f"Newton did not converge in {cfg.max_iter} iterations "
                             f"(residual {it.norm:.3e} > tol {tol:.3g}; largest at "
                             f"{_worst(problem, it.r)})", status="diverged")
        du = descent_direction(problem, it, stats)
        try:
            it = energy_search(problem, state, it, du, cfg, stats)
        except _Stalled:
            floor = problem.roundoff(it.x, it.ev)
            if it.norm <= 1e3 * floor:
                logger.debug("converged at round-off: residual %.3e (floor %.3e)",
                             it.norm, floor)
                break
            raise SolveError(f"Newton stalled at residual {it.norm:.3e} > tol {tol:.3g} "
                             f"(no step lowers the energy; largest at "
                             f"{_worst(problem, it.r)})", status="diverged") from None
        stats.iterations += 1
        stats.residuals.append(it.norm)
        logger.debug("iteration %d: residual %.3e, %d fronts moving, %d slack",
                     stats.iterations, it.norm, int(it.ev.moving.sum()),
                     int(it.ev.slack.sum()))
        tol = tolerance(problem, it, cfg)
    return _converged_state(state, tau, it), it.ev, stats


# -- the paper's formulation: Newton on the residual ---------------------------

def residual_search(problem, state, it, du, cfg, stats) -> Iterate:
    """Backtracking search on ``1/2 ||R||^2`` along the Newton direction
    ``du`` (whose slope is ``-||R||^2`` for the exact Jacobian)."""
    big = float(np.max(np.abs(du)))
    if big > cfg.max_step:
        du = du * (cfg.max_step / big)
    f0 = 0.5 * it.norm ** 2
    alpha = 1.0
    while True:
        trial = iterate(problem, state, problem.add_free(it.x, alpha * du), stats,
                        l_p0=it.ev.l_p)
        if _finite(trial):
            f = 0.5 * trial.norm ** 2
            if trial.norm <= (1.0 - SIGMA * alpha) * it.norm:
                return trial
            q = f0 * alpha ** 2 / (f - f0 + 2.0 * f0 * alpha)
            new = min(max(q, 0.1 * alpha), 0.5 * alpha)
        else:
            new = 0.1 * alpha
        stats.cuts += 1
        logger.debug("residual search: step %.3g rejected (next %.3g)", alpha, new)
        alpha = new
        if alpha < ALPHA_MIN:
            raise _Stalled()


def _newton_direction(problem, it, stats, eta):
    """``K du = -r`` with the (possibly non-symmetric) tangent; a singular
    tangent is shifted by ``mu D`` until it is not."""
    K = problem.hold_on_substrate(problem.tangent(it.x, it.ev), it.on)
    mu = 0.0
    while True:
        T = K if mu == 0.0 else K.shifted(mu * problem.D)
        f0 = problem.linear.factorizations
        try:
            du = problem.linear.solve(T, -it.r, rtol=eta)
        except SolveError:
            du = None
        stats.factorizations += max(1, problem.linear.factorizations - f0)
        if du is not None and np.all(np.isfinite(du)):
            return du
        mu = 1e-8 if mu == 0.0 else 10.0 * mu
        stats.shifts += 1
        logger.debug("singular tangent: shifted by %.1e D", mu)
        if mu > 1e8:
            raise SolveError("singular tangent", status="singular")


def newton_residual(problem: Problem, state: State, tau: float, cfg: Settings,
                    x0=None, patience: int = 0) -> tuple:
    """Newton's method on the residual (see :func:`_newton_residual`); a
    failure carries what it cost in ``exc.stats``."""
    stats = Stats()
    try:
        return _newton_residual(problem, state, tau, cfg, stats, x0, patience)
    except SolveError as exc:
        exc.stats = stats
        raise


def _newton_residual(problem, state, tau, cfg, stats, x0, patience):
    """Newton's method on the residual with a backtracking search on its norm.

    ``patience`` > 0 gives up (raises :class:`SolveError`) when the residual
    has not halved over that many iterations: the caller has a more robust
    start to try.
    """
    it = _start(problem, state, tau, stats, x0, merit="residual")
    stats.residuals.append(it.norm)
    if problem.pattern is None:
        return _converged_state(state, tau, it), it.ev, stats
    tol = tolerance(problem, it, cfg)
    r0 = it.norm
    while it.norm > tol:
        if stats.iterations >= cfg.max_iter:
            raise SolveError(f"Newton did not converge in {cfg.max_iter} iterations "
                             f"(residual {it.norm:.3e} > tol {tol:.3g}; largest at "
                             f"{_worst(problem, it.r)})", status="diverged")
        if (patience and stats.iterations >= patience
                and it.norm > 0.5 * stats.residuals[-1 - patience]):
            raise SolveError(f"no progress in {patience} iterations (residual "
                             f"{it.norm:.3e})", status="diverged")
        # inexact Newton: an iterative solve needs a relative accuracy of the
        # order of the residual reduction so far (keeps the quadratic rate)
        eta = min(1e-4, max(1e-13, 1e-2 * it.norm / r0))
        du = _newton_direction(problem, it, stats, eta)
        try:
            it = residual_search(problem, state, it, du, cfg, stats)
        except _Stalled:
            floor = problem.roundoff(it.x, it.ev)
            if it.norm <= 1e3 * floor:
                break
            raise SolveError(f"Newton stalled at residual {it.norm:.3e} > tol {tol:.3g} "
                             f"(largest at {_worst(problem, it.r)})",
                             status="diverged") from None
        stats.iterations += 1
        stats.residuals.append(it.norm)
        logger.debug("iteration %d: residual %.3e", stats.iterations, it.norm)
        tol = tolerance(problem, it, cfg)
    return _converged_state(state, tau, it), it.ev, stats


#: Iterations without the residual halving after which the paper's Newton
#: iteration from the predictor gives up and restarts from the consistent
#: solution of the increment.
PATIENCE = 8


def solve_paper(problem: Problem, state: State, tau: float, cfg: Settings) -> tuple:
    """The paper's formulation: Newton on its residual from the predictor;
    if that makes no progress, from the consistent solution of the same
    increment; if that fails, by continuation of the criterion from the
    consistent to the paper's in blended steps."""
    try:
        return newton_residual(problem, state, tau, cfg, patience=PATIENCE)
    except SolveError as exc:
        first, first_stats = exc, exc.stats
    logger.debug("paper Newton from the predictor failed (%s): restarting from the "
                 "consistent solution", first)
    consistent = problem.with_criterion(phi_consistent, "consistent")
    s_c, _, stats = minimize(consistent, state, tau, cfg)
    stats = first_stats.then(stats)
    stats.restarts += 1
    try:
        s, ev, st = newton_residual(problem, state, tau, cfg, x0=s_c.x)
        return s, ev, stats.then(st)
    except SolveError as exc:
        logger.debug("paper Newton from the consistent solution failed (%s): "
                     "continuation of the criterion", exc)
    s_prev, ds, done = s_c, 0.25, 0.0
    while done < 1.0:
        s_next = min(1.0, done + ds)
        stage = problem if s_next == 1.0 else problem.with_criterion(blend(s_next),
                                                                     "paper")
        try:
            s_new, ev, st = newton_residual(stage, state, tau, cfg, x0=s_prev.x)
        except SolveError:
            ds *= 0.5
            if ds < 1.0 / 64:
                raise SolveError(f"{first}; from the consistent solution and by "
                                 "continuation of the criterion neither",
                                 status=first.status) from None
            continue
        stats = stats.then(st)
        s_prev, done = s_new, s_next
    return s_prev, ev, stats


def solve_increment(problem: Problem, state: State, tau: float, cfg: Settings) -> tuple:
    """Solve the increment ending at ``tau`` from the converged ``state``."""
    if problem.formulation == "consistent":
        return minimize(problem, state, tau, cfg)
    return solve_paper(problem, state, tau, cfg)
