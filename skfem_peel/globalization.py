"""Globalization of the Newton iteration: merit functions and the line search.

* :class:`Energy` — the reduced potential (consistent formulation): descent
  directions of a positive definite (shifted if need be) tangent, Armijo
  decrease of the energy, with the gradients taking over where an energy
  change is below its round-off.
* :class:`Residual` — ``1/2 ||R||^2``.
* :class:`Natural` — Deuflhard's natural monotonicity test (the paper's
  criterion, which has no potential): the simplified Newton correction at the
  end of a step must be shorter than the step.

:func:`line_search` takes the full Newton step, then two remedies for the two
ways the quadratic model of a tension-only network fails, before it cuts the
step:

* slack members that the step makes taut again (the model had them carrying
  nothing; the energy meets their stiffness): the step is recomputed with
  them modelled as taut springs that first close their gap;
* a stiff member turned by the step is lengthened at second order and the
  merit rises although the step is right (the Maratos effect of constrained
  optimization): the step is tried with its second-order correction, the
  forces of those elongations solved with the same factorization.

The first of them is often foreseeable without a trial: a junction held by no
stiff member (its taut members are all moving fronts, the rest slack) is a
mechanism of the model, and the slack members that its out-of-balance force
pulls taut are modelled taut from the first direction on
(:func:`unheld_slack`), which saves the doomed trial and its refactorization.

More of both is foreseeable from the first direction itself
(:data:`PREDICT_FRONTS`): the fronts it starts at first order
(:func:`starting_fronts`) are modelled moving, with the offset that makes
them start only where the step raises their criterion to zero, and the slack
members it stretches (:func:`tautening`) are modelled taut with their gap;
the direction is recomputed with them (the tangent changed in place, its
factorization redone in part) and tested again, up to
:data:`PREDICT_ROUNDS` times.  This takes a wave of front releases into the
step that causes it instead of the next one.  Then the converse: the moving
fronts whose peel length the direction takes below the return map's bound
(:func:`stopping_fronts`) are modelled held there, up to
:data:`STOP_ROUNDS` times.

Often a trial needs no evaluation to be rejected: the energy is convex and
a slack member has none, so the energy of the members a step makes taut is a
lower bound of what the step adds to the first-order change, and when it
exceeds the decrease the Armijo test cannot pass (:func:`certain_rejection`).
Such a full step is remodelled, or its second-order correction tried,
without its trial; it is evaluated only if the cut that follows needs its
value, or where its worst junctions are relaxed (below), so the iteration
is the same, with fewer evaluations.

Where a rejected full step's energy rise sits in a few members — junctions
held almost only by slack or barely taut members, thrown into the walls of
their members by a step that is right everywhere else — the step is kept
once those junctions are relaxed locally (:func:`relaxed_full_step`, in the
scenes whose iteration relaxes junctions; each member's share of the rise
from :func:`member_excess`), before its second-order correction is tried
and before it is cut everywhere for them.

A watchdog (one Newton step of grace for a rejected step) is available as
:data:`WATCHDOG`, off by default.  Every decision is logged (DEBUG).
"""
import logging
from typing import NamedTuple, Optional

import numpy as np

from . import fast

from .errors import SolveError
from .iterate import Iterate, Settings, Stats, iterate
from .peel import phi_consistent
from .problem import EPS, Problem, State
from .truss import front_rates

logger = logging.getLogger(__name__)

SIGMA = 1e-4          # Armijo constant
ALPHA_MIN = 1e-12     # smallest step before the iteration has stalled
#: Times a rejected full step is recomputed for members it makes taut again.
MAX_CORRECTIONS = 1
#: Whether a rejected full step gets a Newton step of grace (:func:`_watchdog`).
WATCHDOG = False
#: Whether a rejected full step is tried with its second-order correction.
SOC = True
#: Whether the first direction of a step models as taut the slack members
#: that catch a junction the model leaves unheld (:func:`unheld_slack`).
ANTICIPATE = True
#: Whether a trial whose rejection the energy of the slack members it makes
#: taut proves (:func:`certain_rejection`) is skipped, not evaluated.
FORESEE = True
#: Whether that proof also counts every ordinary member's energy change
#: beyond its linearization (:func:`ordinary_excess`) where the slack
#: members' energy alone does not prove it, and a trial so proven whose
#: cut would be the smallest whatever its energy is not evaluated.
FORESEE_EXCESS = True
#: Whether a trial so proven is not evaluated to size the cut either: the
#: cut is sized from the bound instead (the quadratic model through the
#: bound, which is below the trial's value: a longer next step than the
#: value would give, still held to Armijo's test).
SIZE_FROM_BOUND = True
#: Whether the first direction models as moving the fronts it starts
#: (:func:`starting_fronts`) and as taut the slack members it stretches
#: (:func:`tautening`), recomputed up to ``PREDICT_ROUNDS`` times while any
#: are predicted.
PREDICT_FRONTS = True
PREDICT_ROUNDS = 1
#: Then, up to ``STOP_ROUNDS`` times, the moving fronts the direction stops
#: (:func:`stopping_fronts`) are modelled held at their bound and the
#: direction recomputed (energy merit).
STOP_ROUNDS = 2
#: Whether a rejected full step whose energy rise sits in a few members is
#: kept once the junctions at those members are relaxed locally
#: (:func:`relaxed_full_step`; in the scenes whose iteration relaxes
#: junctions, ``newton.RELAX_MIN_NODES``), before it is cut.
RELAX_REJECTED = True
#: The members with the largest rise are taken until what is left of it is
#: at most ``(1 - RELAX_MARGIN) |g . du|`` (the quadratic model's own rise
#: is ``|g . du| / 2``) ...
RELAX_MARGIN = 0.5
#: ... if that takes at most this share of the members (else the rise is
#: spread, not a few junctions thrown): their junctions are relaxed, up to
#: ``RELAX_ROUNDS`` times (after the first, with their neighbours).
RELAX_SHARE = 0.01
RELAX_ROUNDS = 3
#: Relative accuracy of the chord solves with the last factorization (the
#: natural monotonicity test's simplified correction, the second-order
#: correction) when that solve was iterative (GMRES): they steer the step,
#: they are not the step, so three digits do.
CHORD_RTOL = 1e-3


class Energy:
    """The reduced potential as merit: descent directions from a positive
    definite (shifted if need be) tangent, Armijo decrease of ``Phi``."""
    name = "energy"
    #: Shift ``mu`` (of ``mu D``) the tangent starts from (Damped: adaptive).
    mu = 0.0

    def better(self, it: Iterate, other: Iterate) -> bool:
        return it.energy_change(other) < 0

    def direction(self, problem: Problem, it: Iterate, stats: Stats, taut=None):
        """``K du = -r`` (``taut``: slack members modelled as taut springs with
        a gap), ``K`` shifted by ``mu D`` (``D`` the axial stiffness at each
        DOF) until positive definite, so ``du`` lowers the energy."""
        K, rhs = _model(problem, it, taut)
        convex = problem.convex(it.ev)          # positive definite by construction
        mu = self.mu
        while True:
            T = K if mu == 0.0 else K.shifted(mu * problem.D)
            w0 = problem.linear.work
            try:
                du, pd = problem.linear.solve_spd(T, rhs, convex=convex)
            except SolveError:
                du, pd = None, False                 # singular (SuperLU)
            stats.factorizations += 1
            stats.factor_work += problem.linear.work - w0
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


class Damped(Energy):
    """The energy as merit with Levenberg-Marquardt steps: ``(K + mu D) du =
    -r``, ``mu`` raised eightfold after a step the line search had to cut and
    lowered fourfold after a full one.  Slower than Newton near a regular
    minimum, but it does not throw junctions held only by geometric stiffness
    (a nearly flat, quartic energy) into the walls of their members: the
    fallback of :func:`skfem_peel.newton.minimize`."""
    name = "energy"

    def __init__(self, mu: float = 1e-4):
        self.mu = mu

    def after_step(self, cut: bool) -> None:
        self.mu = min(self.mu * 8.0, 1e6) if cut else max(self.mu / 4.0, 1e-12)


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
            f0, w0 = problem.linear.factorizations, problem.linear.work
            try:
                du = problem.linear.solve(T, rhs, rtol=eta)
            except SolveError:
                du = None
            stats.factorizations += max(1, problem.linear.factorizations - f0)
            stats.factor_work += problem.linear.work - w0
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
        bar = self.problem.linear.resolve(-trial.r, rtol=CHORD_RTOL)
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
    K = problem.hold_on_substrate(problem.tangent(it.x, it.ev, taut, it.fronts,
                                                        it.stopped), it.on)
    rhs = -it.r
    if it.model_rhs is not None:
        rhs += it.model_rhs                   # (in place: rhs is a new array)
    if taut is not None and len(taut):
        rhs -= problem.gap_forces(it.ev, taut)
    return K, rhs


def _next_shift(mu: float, stats: Stats) -> float:
    mu = 1e-8 if mu == 0.0 else 10.0 * mu
    stats.shifts += 1
    logger.debug("tangent shifted by %.1e D (not positive definite or singular)", mu)
    if mu > 1e8:
        raise SolveError(f"no usable Newton direction (tangent shifted by {mu:.0e} D)",
                         status="singular")
    return mu


def unheld_slack(problem: Problem, it: Iterate) -> np.ndarray:
    """Slack members that the Newton step from ``it`` will make taut,
    foreseen from ``it`` alone (no trial, no solve).

    A free junction whose members are all slack or peeling fronts that move
    (a moving front keeps its force, so eq. 26 takes its axial stiffness
    away) is held in the quadratic model only by the geometric stiffness of
    those fronts' small forces and the tangent's floor: the Newton step
    throws it along its out-of-balance force ``-r`` until, far beyond its
    rest length, one of its slack members catches it.  Returned: the
    ordinary slack members at such junctions whose length that motion
    increases (indices, possibly empty), to be modelled as taut springs with
    their gap (:meth:`Problem.tangent`, :meth:`Problem.gap_forces`) as the
    line search's remodel would after the doomed trial.
    """
    m = problem.model
    ev = it.ev
    none = np.zeros(0, np.int64)
    p = problem.pattern
    if not problem.slack or p is None or not ev.slack.any():
        return none
    t0, t1 = problem.t0, problem.t1
    if fast.enabled(m.nelems):                 # the same scan, one compiled pass
        e, held = fast.unheld_members(ev.slack, ev.moving, ev.detached, problem.peel_of,
                                      t0, t1, p.fpos, m.nnodes)
        if e.size == 0:
            return none
        ends = np.concatenate((t0[e], t1[e]))
        unheld = np.zeros(m.nnodes, bool)
        unheld[ends] = (held[ends] == 0) & (p.fpos[ends] >= 0)
    else:
        stiff = ~ev.slack
        stiff[problem.peel_run] &= ~(ev.moving | ev.detached)     # (detached: carry nothing)
        nn = m.nnodes
        held = np.bincount(t0, stiff, minlength=nn) + np.bincount(t1, stiff, minlength=nn)
        unheld = (held == 0) & (p.fpos >= 0)
        if not unheld.any():
            return none
        e = np.nonzero(ev.slack & (problem.peel_of < 0) & (unheld[t0] | unheld[t1]))[0]
        if e.size == 0:
            return none
    # each unheld end moves along -r: does the member lengthen?
    a, b = t0[e], t1[e]
    d = np.take(it.x, b, axis=1) - np.take(it.x, a, axis=1)
    s = np.einsum('ij,ij->j', d, -p.end_values(it.r, b, unheld[b]))
    s -= np.einsum('ij,ij->j', d, -p.end_values(it.r, a, unheld[a]))
    return e[s > 0]


class Stalled(Exception):
    """The line search found no step that lowers the merit function."""


def _capped(du: np.ndarray, cfg: Settings) -> np.ndarray:
    big = float(np.max(np.abs(du)))
    return du * (cfg.max_step / big) if big > cfg.max_step else du


def line_search(problem: Problem, state: State, it: Iterate, du: np.ndarray,
                merit, cfg: Settings, stats: Stats, watchdog: bool = True,
                taut=None, relax: bool = False) -> Iterate:
    """The next iterate along the Newton direction ``du`` (see the module
    docstring): the full step, recomputed up to :data:`MAX_CORRECTIONS` times
    for slack members it makes taut again, given one Newton step of grace
    (``watchdog``), then cut back (step lengths from a quadratic model of the
    merit, kept in ``[alpha / 10, alpha / 2]``) until the merit decreases
    sufficiently (Armijo).  ``taut``: slack members ``du`` already models as
    taut (:func:`first_direction`).  A trial whose rejection is certain
    (:func:`certain_rejection`) is not evaluated: the search goes on from
    what proves it.  ``relax``: the scene's junctions are relaxed locally
    (:mod:`skfem_peel.relax`), and so may be a rejected full step's worst
    (:func:`relaxed_full_step`) before it is cut."""
    try:
        return _search(problem, state, it, du, merit, cfg, stats, watchdog, taut, relax)
    finally:
        problem.forget_tangent()        # (held for a remodel of this iterate)


def _search(problem, state, it, du, merit, cfg, stats, watchdog, taut, relax):
    du = _capped(du, cfg)
    free = problem.free_flat
    alpha = 1.0
    taut = np.zeros(0, np.int64) if taut is None else taut
    corrections = MAX_CORRECTIONS
    if hasattr(merit, "start_search"):
        merit.start_search(problem, du)
    while True:
        trial = None                # a rejected trial is not held while the next is made
        step = alpha * du
        proof = certain_rejection(problem, it, step, merit)
        if proof is not None and alpha < 1.0:
            if _sized_by(proof):
                stats.foreseen += 1
                alpha = _cut(stats, merit, alpha, _bound_cut(proof, alpha))
                continue
            proof = None                     # (its value sizes the cut: evaluated)
        if proof is None:
            trial = _trial(problem, state, it, step, stats)
            if not trial.finite():
                alpha = _cut(stats, merit, alpha, 0.1 * alpha)
                continue
            if problem.contact:      # (the contact projected nodes onto the substrate)
                step = np.take(trial.x, free) - np.take(it.x, free)
            dec = merit.decrease(it, trial, step)
            if merit.accepts(it, trial, step, dec, alpha):
                return trial
            if alpha == 1.0:
                new_taut = np.nonzero(it.ev.slack & ~trial.ev.slack)[0]
        else:
            stats.foreseen += 1
            new_taut, dec = proof.members, proof.dec
        if alpha == 1.0:
            if new_taut.size and corrections > 0:
                corrections -= 1
                taut = np.union1d(taut, new_taut)
                du1 = _capped(merit.direction(problem, it, stats, taut), cfg)
                if merit.name != "energy" or float(it.g @ du1) < 0:
                    stats.corrections += 1
                    logger.debug("full step rejected%s: %d slack members become taut; "
                                 "recomputed with them taut",
                                 "" if trial is not None else " (certain, untried)",
                                 new_taut.size)
                    du = du1
                    if hasattr(merit, "start_search"):
                        merit.start_search(problem, du)
                    continue
            evaluated = None     # (the full step's trial, if the relaxation evaluated it)
            if relax and RELAX_REJECTED and dec < 0:
                kept, evaluated = relaxed_full_step(problem, state, it, du, trial, merit,
                                                    stats, cfg.max_step)
                if evaluated is not None:
                    stats.foreseen -= 1                      # (evaluated after all)
                if kept is not None:
                    return kept
            if SOC and dec < 0:
                soc = _second_order_correction(problem, state, it, trial, du, taut, merit,
                                               stats)
                if soc is not None:
                    step2 = np.take(soc.x, free) - np.take(it.x, free)
                    dec2 = merit.decrease(it, soc, step2)
                    if merit.accepts(it, soc, step2, dec2, 1.0):
                        logger.debug("full step rejected; accepted with its second-"
                                     "order correction")
                        return soc
            if trial is None and not (watchdog and WATCHDOG) and _sized_by(proof):
                alpha = _cut(stats, merit, alpha, _bound_cut(proof, alpha))
                continue
            if trial is None:        # the cut is sized by the full step's value after all
                if evaluated is None:
                    stats.foreseen -= 1
                    evaluated = _trial(problem, state, it, du, stats)
                trial = evaluated
                if not trial.finite():
                    alpha = _cut(stats, merit, alpha, 0.1 * alpha)
                    continue
            if watchdog and WATCHDOG and dec < 0 and merit.near_miss(it, trial, dec):
                look = _watchdog(problem, state, it, trial, dec, merit, cfg, stats)
                if look is not None:
                    return look
        new = (min(max(merit.next_alpha(it, trial, dec, alpha), 0.1 * alpha), 0.5 * alpha)
               if dec < 0 else 0.5 * alpha)
        alpha = _cut(stats, merit, alpha, new)


def _trial(problem: Problem, state: State, it: Iterate, step: np.ndarray,
           stats: Stats) -> Iterate:
    """The trial ``it.x + step`` evaluated, its return map warm-started from
    ``it``'s peel lengths linearized along the step."""
    return iterate(problem, state, problem.add_free(it.x, step), stats,
                   l_p0=problem.warm_start(it.ev, step))


def _smallest_cut(proof: "Proof") -> bool:
    """Whether the energy change that ``proof`` bounds below makes the cut
    after its trial the smallest one, ``alpha / 10``, whatever its value:
    the quadratic model's minimizer ``-dec alpha / (2 (dPhi - dec))`` is at
    most that where ``dPhi >= -4 dec``."""
    return proof.lower >= -4.0 * proof.dec


def _sized_by(proof: "Proof") -> bool:
    """Whether the cut after a trial that ``proof`` rejects is sized without
    the trial's value (:func:`_bound_cut`, :data:`SIZE_FROM_BOUND`)."""
    return SIZE_FROM_BOUND or _smallest_cut(proof)


def _bound_cut(proof: "Proof", alpha: float) -> float:
    """The next step length from the quadratic model through the proof's
    lower bound (``alpha / 10`` where that is the smallest cut anyway)."""
    if _smallest_cut(proof):
        return 0.1 * alpha
    q = -proof.dec * alpha / (2.0 * (proof.lower - proof.dec))
    return min(max(q, 0.1 * alpha), 0.5 * alpha)


def _cut(stats: Stats, merit, alpha: float, new: float) -> float:
    """The next step length ``new`` after a rejected ``alpha`` (logged and
    counted); the search has stalled below :data:`ALPHA_MIN`."""
    stats.cuts += 1
    logger.debug("%s search: step %.3g rejected (next %.3g)", merit.name, alpha, new)
    if new < ALPHA_MIN:
        raise Stalled()
    return new


class Proof(NamedTuple):
    """Why a trial step is certain to be rejected (:func:`certain_rejection`)."""
    members: np.ndarray      # the slack members it makes taut
    dec: float               # g . step
    lower: float             # a lower bound of the energy's change along it


def certain_rejection(problem: Problem, it: Iterate, step: np.ndarray,
                      merit) -> Optional[Proof]:
    """Proof that the energy merit rejects the trial ``it.x + step``
    without evaluating it; else None.

    The reduced potential is convex while every ``lambda_e <= e``
    (:meth:`Problem.convex`), and a slack member's energy and force are zero,
    so the rest of the energy changes by at least ``g . step`` along the
    step: ``Phi(x + step) - Phi(x) >= g . step + W_taut``, with ``W_taut``
    the stored energy ``1/2 EA l* (ln lambda_e)^2`` of the ordinary members
    the step makes taut (their lengths at ``x + step``: one pass over the
    slack members, no return map).  When ``W_taut > (1 - SIGMA) |g . step|``
    the Armijo test cannot pass.  Where that does not prove it, every
    ordinary member is counted exactly, its change beyond its first-order
    part (:func:`ordinary_excess`, :data:`FORESEE_EXCESS`; one pass over the
    ordinary members): ``Phi(x + step) - Phi(x) >= g . step + excess``, less
    that sum's round-off.  Returned then: the members the step makes taut
    (peeling ones too, as the trial would show), ``g . step`` and the
    bound.  Not with :data:`FORESEE` off, for the merits without a potential,
    with contact (trial positions are projected), nor where the energy change
    is below its round-off (the gradients decide there)."""
    ev = it.ev
    p = problem.pattern
    if (not FORESEE or merit.name != "energy" or problem.contact or p is None
            or not problem.convex(ev)):
        return None
    dec = float(it.g @ step)
    if dec >= 0 or -dec < 1e3 * it.noise():
        return None
    m = problem.model
    e, lam = (_stretched_slack(problem, it, step) if ev.slack.any()      # eq. 10 at x + step
              else (np.zeros(0, np.int64), np.zeros(0)))
    if e.size:
        ordinary = np.take(problem.peel_of, e) < 0
        eo = e[ordinary]
        W = float(np.sum(0.5 * np.take(problem.EA, eo) * np.take(m.l0, eo)
                         * np.log(lam[ordinary]) ** 2))
        if W > (1.0 - SIGMA) * -dec:
            return Proof(e, dec, dec + W)
    if not FORESEE_EXCESS or it.W is None:
        return None
    # every ordinary member counted exactly: the change beyond g . step
    excess, mag = ordinary_excess(problem, it, step)
    lower = dec + excess - 64 * EPS * mag
    if lower <= SIGMA * dec:
        return None
    return Proof(e, dec, lower)


def ordinary_excess(problem: Problem, it: Iterate, step: np.ndarray) -> tuple:
    """The energy change of the ordinary members (those that end at no
    front) along ``step`` beyond its first-order part, ``sum_e W_e(x +
    step) - W_e(x) - (N n)_e . (step_b - step_a)`` (``W_e = 1/2 EA l0 (ln
    lambda_e)^2``, eqs. 10-12, 0 when slack), and the sum of the magnitudes
    of its terms (their round-off scale).

    The terms are exact, whatever their sign; the peeling members' reduced
    potentials are convex while ``lambda_e <= e`` (docs/formulation.md),
    so their change is at least their first-order part.  With ``g . step``
    holding every first-order part, ``Phi(x + step) - Phi(x) >= g . step +
    excess``: a bound of :func:`certain_rejection` that counts the taut
    members a step turns or stretches as well as the slack ones it makes
    taut.  One pass over the ordinary members, no return map (compiled for
    large models)."""
    ev = it.ev
    if fast.enabled(problem.model.nelems):
        return fast.ordinary_excess(problem, it.x, ev, it.W, step)
    m, p = problem.model, problem.pattern
    assert p is not None and it.W is not None, "a step needs free DOFs and energies"
    e = problem.inner
    t0, t1 = m.t[0, e], m.t[1, e]
    d = np.take(it.x, t1, axis=1) - np.take(it.x, t0, axis=1)
    s = p.end_values(step, t1) - p.end_values(step, t0)
    l0 = m.l0[e]
    lam = np.sqrt(np.einsum('ij,ij->j', d + s, d + s)) / l0        # eq. 10 at x + step
    eps = np.log(np.maximum(lam, 1.0))                                # eq. 12
    w1 = 0.5 * problem.EA[e] * l0 * eps * eps
    lin = ev.ms.N[e] * np.einsum('ij,ij->j', d, s) / ev.ms.l[e]
    w0 = it.W[e]
    return (float(np.sum(w1 - w0 - lin)),
            float(np.sum(w1 + np.abs(w0) + np.abs(lin))))


def member_excess(problem: Problem, it: Iterate, trial: Iterate, step: np.ndarray) -> tuple:
    """Every member's share of ``Phi(trial) - Phi(it) - g . step``, and their sum
    (``trial``: ``it`` moved by ``step``, free DOFs): its stored energy's
    change beyond its first-order part, ``W_e(trial) - W_e(it) - (N n)_e .
    (step_b - step_a)``, and for a peeling member its strip's adhesion
    energy change too (the front is no free DOF: its move is the return
    map's).  The shares add up to the energy change beyond ``g . step``
    exactly: where a step fails, they say which members it fails at.  One
    pass over the members (compiled for large models)."""
    if fast.enabled(problem.model.nelems):
        return fast.member_excess(problem, it.x, it.ev, it._energy(), trial._energy(), step)
    m, p = problem.model, problem.pattern
    assert p is not None, "a step needs free DOFs"
    t0, t1 = m.t
    d = np.take(it.x, t1, axis=1) - np.take(it.x, t0, axis=1)
    s = p.end_values(step, t1) - p.end_values(step, t0)
    ex = trial.W - it.W - it.ev.ms.N * np.einsum('ij,ij->j', d, s) / it.ev.ms.l
    ex[m.peel_elem] += trial.A - it.A
    return ex, float(np.sum(ex))


def _largest(ex: np.ndarray, need: float, cap: int) -> Optional[np.ndarray]:
    """The fewest entries of ``ex`` whose sum is at least ``need > 0`` (the
    largest first), if at most ``cap`` do; else None."""
    def reaching(idx):               # the first of idx, largest first, that reach it
        idx = idx[np.argsort(-ex[idx], kind="stable")]
        c = np.cumsum(ex[idx])
        return idx[:int(np.searchsorted(c, need)) + 1] if c.size and c[-1] >= need else None

    if cap > 0:
        # (first among the entries above need / (4 cap) alone: one pass, few
        # entries; the same answer whenever they reach the need)
        big = np.flatnonzero(ex > need / (4.0 * cap))
        if big.size <= cap:
            got = reaching(big)
            if got is not None:
                return got
    pos = np.flatnonzero(ex > 0)
    if pos.size > cap:                           # (the cap largest, unsorted: O(n))
        pos = pos[np.argpartition(-ex[pos], cap - 1)[:cap]] if cap > 0 else pos[:0]
    return reaching(pos)


def relaxed_full_step(problem: Problem, state: State, it: Iterate, du: np.ndarray,
                      trial: Optional[Iterate], merit, stats: Stats,
                      max_step: float = np.inf) -> tuple:
    """The full step, rejected, kept after the junctions it throws are
    relaxed locally (or None), and its trial if it was evaluated here (else
    None).

    Where a tension-only network's full step fails, its energy rise most
    often sits in a few members: junctions held almost only by slack or
    barely taut members, which the step throws into the walls of their
    members while it is right everywhere else.  A cut shortens the step
    everywhere for them.  Instead, the members with the largest share of
    the rise beyond ``g . du`` (:func:`member_excess`) are taken until what
    is left of it is at most ``(1 - RELAX_MARGIN) |g . du|``, if at most
    ``RELAX_SHARE`` of the members do; the free junctions at their ends are
    relaxed (each brought to its own equilibrium with its neighbours held,
    :mod:`skfem_peel.relax`; every local step lowers the energy), and the
    result is kept if it passes Armijo's test along the step it makes.
    Otherwise this is repeated from it, up to ``RELAX_ROUNDS`` times in all,
    the junctions' neighbours relaxed with them.  ``trial``: the full step's
    evaluated trial (None: its rejection was proven without it; it is
    evaluated here).  A relaxation that moves a junction farther than
    ``max_step`` (the largest nodal move of a correction) from where the
    step put it is not kept.  Energy merit only, no contact."""
    dec = float(it.g @ du)
    if merit.name != "energy" or problem.contact or dec >= 0:
        return None, None
    tried = None
    if trial is None:
        trial = tried = _trial(problem, state, it, du, stats)
        if not trial.finite():
            return None, tried
    from . import relax
    rel = relax.of(problem)
    m = problem.model
    free = problem.free_flat
    cap = int(RELAX_SHARE * m.nelems)
    cur, step = trial, du
    moved = np.zeros(0, np.int64)            # every junction relaxed so far
    # each round patches the arrays of the iterate it starts from (the trial's
    # first) in place; where no step is kept they are put back, last first, and
    # the search goes on from the trial as it was
    undo: list = []
    kept = None
    try:
        for r in range(RELAX_ROUNDS):
            ex, total = member_excess(problem, it, cur, step)
            need = total - (1.0 - RELAX_MARGIN) * -dec
            worst = _largest(ex, need, cap) if need > 0 else None
            if worst is None:
                break
            nodes = np.unique(m.t[:, worst])
            if r:
                nodes = rel.ring(nodes)
            nodes = nodes[np.isin(nodes, problem.free_nodes, assume_unique=True)].astype(
                np.int64)
            if nodes.size == 0:
                break
            cur = rel.relaxed(state, cur, nodes, stats, consume=True)
            undo.append(cur.restore)
            if not cur.finite():
                break
            moved = np.union1d(moved, nodes)
            if relax.largest_move(trial.x, cur.x, moved) > max_step:
                break                      # (the relaxation's own move, from the trial)
            step = np.take(cur.x, free) - np.take(it.x, free)
            if merit.accepts(it, cur, step, float(it.g @ step), 1.0):
                stats.relaxed += 1
                logger.debug("full step rejected; kept with %d junctions at %d members "
                             "relaxed (round %d)", nodes.size, worst.size, r + 1)
                kept = cur
                break
    finally:
        if kept is None:
            for restore in reversed(undo):
                restore()
    return kept, tried


def first_direction(problem: Problem, it: Iterate, merit, stats: Stats,
                    l_p_n: Optional[np.ndarray] = None) -> tuple:
    """The Newton direction of a step and the slack members it models as
    taut: those of :func:`unheld_slack` (with :data:`ANTICIPATE`), unless
    modelling them so gives no descent direction of the energy.  With
    :data:`PREDICT_FRONTS` (energy merit), the fronts the direction starts
    (:func:`starting_fronts`) are modelled moving and the slack members it
    stretches (:func:`tautening`) taut, and the direction is recomputed, up
    to :data:`PREDICT_ROUNDS` times (only adding: it cannot cycle), as long
    as it is a descent direction; then (``l_p_n`` given, the bound of the
    return map) the moving fronts it takes below their bound
    (:func:`stopping_fronts`) are modelled stopped, up to
    :data:`STOP_ROUNDS` times on the same terms.  The fronts are kept on the
    iterate (``it.fronts``, ``it.stopped``, ``it.model_rhs``) for the
    remodels of its line search."""
    unheld = unheld_slack(problem, it) if ANTICIPATE else np.zeros(0, np.int64)
    taut: Optional[np.ndarray] = None
    du = None
    if unheld.size:
        du = merit.direction(problem, it, stats, unheld)
        if merit.name != "energy" or float(it.g @ du) < 0:
            stats.anticipated += 1
            logger.debug("%d slack members of junctions held by no stiff member modelled "
                         "taut in the first direction", unheld.size)
            taut = unheld
        else:
            du = None
    if du is None:
        du = merit.direction(problem, it, stats)
    if not (PREDICT_FRONTS and merit.name == "energy"):
        return du, taut
    du, taut = _predicted(
        problem, it, merit, stats, du, taut, PREDICT_ROUNDS, "fronts", "predicted",
        lambda du, taut: (*starting_fronts(problem, it, du), tautening(problem, it, du, taut)),
        "starts modelled moving")
    if l_p_n is None:
        return du, taut
    none = np.zeros(0, np.int64)
    return _predicted(
        problem, it, merit, stats, du, taut, STOP_ROUNDS, "stopped", "stopped",
        lambda du, taut: (*stopping_fronts(problem, it, du, l_p_n), none),
        "stops modelled held at l_p_n")


def _predicted(problem, it, merit, stats, du, taut, rounds, name, counter, predict, what):
    """Up to ``rounds`` times: the fronts ``predict(du, taut)`` names are
    added to the iterate's model (``it.<name>``, their offset to
    ``it.model_rhs``) and the slack members it names modelled taut, the
    direction is recomputed, and kept (counted in ``stats.<counter>``) if it
    still descends; else the model is restored and the last is kept."""
    for _ in range(rounds):
        new, off, grip = predict(du, taut)
        if new.size == 0 and grip.size == 0:
            break
        old = getattr(it, name), it.model_rhs
        if new.size:
            setattr(it, name, new if old[0] is None else np.union1d(old[0], new))
            it.model_rhs = off if old[1] is None else old[1] + off
        taut1 = grip if taut is None else np.union1d(taut, grip)
        du1 = merit.direction(problem, it, stats, taut1)
        if float(it.g @ du1) >= 0:
            setattr(it, name, old[0])
            it.model_rhs = old[1]
            break
        setattr(stats, counter, getattr(stats, counter) + 1)
        logger.debug("%d fronts the step %s, %d slack members it makes taut modelled "
                     "taut; direction recomputed", new.size, what, grip.size)
        du, taut = du1, taut1
    return du, taut


def tautening(problem: Problem, it: Iterate, du: np.ndarray, taut) -> np.ndarray:
    """Slack members (not in ``taut``) longer than stress-free at ``x + du``."""
    return _stretched_slack(problem, it, du, taut)[0]


def _stretched_slack(problem: Problem, it: Iterate, step: np.ndarray, skip=None) -> tuple:
    """The slack members of ``it`` (not in ``skip``, member indices) longer
    than stress-free at ``x + step`` and their ``lambda_e`` there (eq. 10):
    one pass over the slack members, no return map (compiled for large
    models)."""
    ev = it.ev
    if fast.enabled(problem.model.nelems):
        mask = None
        if skip is not None and len(skip):
            mask = np.zeros(ev.slack.size, bool)
            mask[skip] = True
        return fast.stretched_slack(problem, it.x, ev.l_p, ev.slack, step, mask)
    e = np.nonzero(ev.slack)[0]
    if skip is not None and len(skip):
        e = e[~np.isin(e, skip)]
    m, p = problem.model, problem.pattern
    assert p is not None, "a step needs free DOFs"
    t0, t1 = m.t[0, e], m.t[1, e]
    d = np.take(it.x, t1, axis=1) - np.take(it.x, t0, axis=1)
    d += p.end_values(step, t1)
    d -= p.end_values(step, t0)
    l2 = np.einsum('ij,ij->j', d, d)
    l_star = problem.l_star(ev, e)
    keep = l2 > l_star ** 2
    return e[keep], np.sqrt(l2[keep]) / l_star[keep]


def starting_fronts(problem: Problem, it: Iterate, du: np.ndarray) -> tuple:
    """Attached, taut fronts that do not move in ``it`` (nor in its model)
    whose criterion the step ``du`` raises above zero at first order,
    ``phi + (dphi/dx_s) . du_s > 0`` at the bound ``l_p = l_p_n``; and the
    residual offset of modelling them moving (a free-DOF vector).

    Minimizing the quadratic model of the potential over such a front's
    ``l_p`` (unbounded) gives eq. 26's block in the tangent and, since
    ``phi < 0`` at the start, the offset ``-(dr/dl_p) phi / g`` in the
    gradient (``g = dphi/dl_p``, eq. 21): the front starts only once the step
    has raised ``phi`` to zero, as a slack member modelled taut must first
    close its gap."""
    m, ev = problem.model, it.ev
    quiet = ~(ev.moving | ev.detached)
    if it.fronts is not None:
        quiet[it.fronts] = False
    quiet &= ~np.take(ev.slack, m.peel_elem)
    if fast.enabled(m.nelems) and problem.phi_fn is phi_consistent:   # the same, compiled
        k, f = fast.starting_fronts(problem, it.x, ev.l_p, quiet, du)
        return k, (_node_forces(problem, problem.start_p[k], f) if k.size else None)
    cand = np.nonzero(quiet)[0]
    if cand.size == 0:
        return cand, None
    s = np.take(problem.start_p, cand)
    Jb, dJb = m.adhesion.Jb_all(ev.l_p)
    phi, dphi_dx, dr_dlp, g = front_rates(
        np.take(it.x, s, axis=1), m.X_e[:, cand], m.n_p[:, cand], np.take(problem.l0_p, cand),
        np.take(ev.l_p, cand), np.take(problem.EA_p, cand), np.take(Jb, cand),
        np.take(dJb, cand), problem.phi_fn)
    assert problem.pattern is not None, "a step needs free DOFs"
    ds = problem.pattern.end_values(du, s)
    go = np.nonzero(phi + np.einsum('ij,ij->j', dphi_dx, ds) > 0)[0]
    if go.size == 0:
        return cand[go], None
    # the gradient gains -(dr/dl_p) phi / g: the model's -r this
    return cand[go], _node_forces(problem, s[go], dr_dlp[:, go] * (phi[go] / g[go]))


def stopping_fronts(problem: Problem, it: Iterate, du: np.ndarray,
                    l_p_n: np.ndarray) -> tuple:
    """Fronts that move in ``it`` (and are not yet modelled stopped) whose
    peel length the step ``du`` takes below the return map's bound
    ``l_p_n`` at first order (eq. 26's rate ``dl_p/dx_s`` of the tangent
    just formed, :meth:`Problem.warm_start`); and the residual offset of
    modelling them held at the bound (a free-DOF vector).

    The converse of :func:`starting_fronts`: in the potential a front's
    ``l_p`` is bounded below by ``l_p_n``, and a moving front's model
    (eq. 26) lets it heal through that bound, where the energy's curvature
    jumps back to the stuck strip's.  Modelled stopped, its junction keeps
    the strip's axial stiffness (no eq. 26 term) and the gradient gains
    ``(dr/dl_p) (l_p_n - l_p)``: the force of the strip with its front moved
    back to the bound."""
    ev = it.ev
    mov = ev.moving & ~ev.detached
    if it.stopped is not None:
        mov[it.stopped] = False
    if not mov.any():
        return np.zeros(0, np.int64), None
    lp = problem.warm_start(ev, du)
    k = np.nonzero(mov & (lp < l_p_n))[0]
    if k.size == 0:
        return k, None
    m = problem.model
    s = np.take(problem.start_p, k)
    Jb, dJb = m.adhesion.Jb_all(ev.l_p)
    _, _, dr_dlp, _ = front_rates(
        np.take(it.x, s, axis=1), m.X_e[:, k], m.n_p[:, k], np.take(problem.l0_p, k),
        np.take(ev.l_p, k), np.take(problem.EA_p, k), np.take(Jb, k), np.take(dJb, k),
        problem.phi_fn)
    # the model's -r gains -(dr/dl_p) (l_p_n - l_p)
    return k, _node_forces(problem, s, dr_dlp * (np.take(ev.l_p, k) - np.take(l_p_n, k)))


def _node_forces(problem: Problem, nodes: np.ndarray, f: np.ndarray) -> np.ndarray:
    """The free-DOF vector of the forces ``f`` (3, k) at ``nodes`` (summed)."""
    p = problem.pattern
    assert p is not None, "forces at free DOFs need free DOFs"
    out = np.zeros(problem.free.size)
    fp = p.fpos[nodes]
    ok = fp >= 0
    dofs = p.node_dofs[:, fp[ok]]
    held = dofs >= 0
    np.add.at(out, dofs[held], f[:, ok][held])
    return out


def _second_order_correction(problem, state, it, trial, du, taut, merit, stats):
    """The full step plus its second-order correction ``-K^-1 f2`` (one more
    solve with the same factorization): ``f2`` are the forces of the members
    the step lengthens at second order by turning them
    (:meth:`Problem.second_order_forces`), the Maratos effect of a linear step
    through a curved constraint (Fletcher's second-order correction).
    ``trial``: the full step's evaluated trial (None: it was not evaluated);
    None is returned also when that step's rejection is certain."""
    f2 = problem.second_order_forces(it.ev, du, taut)
    dc = problem.linear.resolve(-f2, rtol=CHORD_RTOL)
    if dc is None:
        return None
    stats.second_order += 1
    if certain_rejection(problem, it, du + dc, merit) is not None:
        stats.foreseen += 1
        return None
    if trial is None:                   # (the free positions x + du + dc either way)
        x, l_p0 = problem.add_free(problem.add_free(it.x, du), dc), problem.warm_start(
            it.ev, du + dc)
    else:
        x, l_p0 = problem.add_free(trial.x, dc), trial.ev.l_p
    soc = iterate(problem, state, x, stats, l_p0=l_p0)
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
    except (SolveError, Stalled):
        return None
    if not merit.lower(it, look, dec):
        return None
    stats.iterations += 1                     # the step of grace is an iteration too
    stats.residuals.append(trial.norm)
    logger.debug("watchdog: the rejected full step is kept, the next step lowers the "
                 "%s", merit.name)
    return look
