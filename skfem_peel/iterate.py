"""What the Newton iteration of an increment works on: its settings, what it
costs (:class:`Stats`), the iterate (:class:`Iterate`: a configuration with
its residual and energies, :class:`Summary`: what a merit compares of one
that is not kept) and the convergence test (:func:`tolerance`)."""
import weakref
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from . import fast
from .problem import EPS, Evaluation, Problem, State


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
    factor_work: float = 0.0     # their work in whole ones (partial ones: their share of rows)
    evaluations: int = 0         # return map + forces
    cuts: int = 0                # line-search step reductions
    shifts: int = 0              # tangent shifted (not positive definite / singular)
    corrections: int = 0         # full steps recomputed with members taut again
    anticipated: int = 0         # first directions with slack members modelled taut
    foreseen: int = 0            # trials not evaluated (their rejection certain)
    watchdog: int = 0            # rejected full steps given a Newton step of grace
    second_order: int = 0        # second-order corrections tried
    predicted: int = 0           # directions recomputed with fronts predicted to start
    stopped: int = 0             # directions recomputed with fronts predicted to stop
    local: int = 0               # member evaluations of local relaxations
    relaxed: int = 0             # rejected full steps kept, their worst junctions relaxed
    restarts: int = 0            # paper: restarted from the consistent solution
    cutbacks: int = 0            # increment halvings
    residuals: list = field(default_factory=list)
    events: list = field(default_factory=list)

    _COUNTS = ("iterations", "factorizations", "factor_work", "evaluations", "cuts", "shifts",
               "corrections", "anticipated", "foreseen", "watchdog", "second_order",
               "predicted", "stopped", "local", "relaxed", "restarts", "cutbacks")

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
    on: np.ndarray           # nodes resting on the substrate (into Problem.c_nodes)
    _energies: Optional[tuple] = field(default=None, repr=False)
    _noise: Optional[float] = field(default=None, repr=False)
    #: fronts not moving in ``ev`` that its Newton model has moving (predicted to start)
    fronts: Optional[np.ndarray] = field(default=None, repr=False)
    #: fronts moving in ``ev`` that its Newton model holds at ``l_p_n`` (predicted to stop)
    stopped: Optional[np.ndarray] = field(default=None, repr=False)
    #: the offset of both in the model's right-hand side ``-r``
    model_rhs: Optional[np.ndarray] = field(default=None, repr=False)
    #: the last :meth:`energy_change` made: (weak reference to the other, value)
    _change: Optional[tuple] = field(default=None, repr=False)

    def _energy(self) -> tuple:
        if self._energies is None:
            self._energies = self.ev.problem.energy(self.ev)
        return self._energies

    @property
    def W(self) -> np.ndarray:
        """Stored energy of every member (computed on first use: only the
        energy merit and the relaxation of the consistent formulation ask)."""
        return self._energy()[0]

    @property
    def A(self) -> np.ndarray:
        """Adhesion energy of every peeling strip (on first use, as ``W``)."""
        return self._energy()[1]

    def energy_change(self, other: "Iterate") -> float:
        """``Phi(other) - Phi(self)``, summed member by member (the
        differences are small where the totals are not); compiled for large
        models (one compensated pass, no temporary).  The last one is kept:
        a line search asks it of the same trial twice (its test, then the
        next step length)."""
        last = getattr(self, "_change", None)
        if last is not None and last[0]() is other:
            return last[1]
        if fast.enabled(self.W.size):
            d = fast.sum_diff(self.W, other.W)[0] + fast.sum_diff(self.A, other.A)[0]
        else:
            d = float(np.sum(other.W - self.W) + np.sum(other.A - self.A))
        if isinstance(self, Iterate) and isinstance(other, Iterate):
            self._change = (weakref.ref(other), d)
        return d

    def noise(self) -> float:
        """Round-off level of an energy difference (computed once)."""
        if self._noise is None:
            ev = self.ev
            if ev is not None and ev.sums is not None and ev.energies is not None:
                # (summed by the compiled evaluation in its passes)
                self._noise = 64 * EPS * ev.sums.E_abs
                return self._noise
            W, A = self.W, self.A
            if fast.enabled(W.size):      # (sum_diff's second value: sum |a|, one pass)
                t = fast.sum_diff(W, W)[1] + fast.sum_diff(A, A)[1]
            else:
                t = float(np.sum(np.abs(W)) + np.sum(np.abs(A)))
            self._noise = 64 * EPS * t
        return self._noise

    def finite(self) -> bool:
        """No NaN or infinity in the residual, the member state or the peel
        lengths (a sum is finite only when every term is; ``l* = l0 + l_p``
        and ``lambda_e = l / l*`` are finite when ``l`` and ``l_p`` are)."""
        ms, sums = self.ev.ms, self.ev.sums
        if sums is not None:                   # (summed by the compiled evaluation)
            return bool(np.isfinite(self.norm) and np.isfinite(sums.N + sums.l + sums.l_p))
        return bool(np.isfinite(self.norm) and np.isfinite(np.sum(ms.N))
                    and np.isfinite(np.sum(ms.l)) and np.isfinite(np.sum(self.ev.l_p)))


@dataclass
class Summary:
    """What a merit function compares of an iterate that is not kept: its
    residual norm, whether it is finite and (for the energy merit) its
    energies member by member."""
    norm: float
    ok: bool
    W: Optional[np.ndarray] = None
    A: Optional[np.ndarray] = None

    @classmethod
    def of(cls, it: Iterate, energies: bool) -> "Summary":
        ok = it.finite()
        return cls(it.norm, ok, *(it._energy() if energies and ok else (None, None)))

    def finite(self) -> bool:
        return self.ok

    energy_change = Iterate.energy_change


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
    return Iterate(x, ev, g, r, float(np.linalg.norm(r)), on)


def tolerance(problem: Problem, it: Iterate, cfg: Settings) -> float:
    """Convergence threshold of ``||R_free||`` at this iterate."""
    target = min(cfg.tol, cfg.force_rtol * problem.force_scale(it.ev))
    if problem.roundoff_bound(it.x, it.ev) <= target:     # (the usual case: no gathers)
        return target
    return max(target, problem.roundoff(it.x, it.ev))
