"""The discrete problem of one solve: evaluation, energy, residual and tangent.

A :class:`Problem` holds what a solve precomputes once for a compiled
:class:`~skfem_peel.model.Model` (axial stiffnesses, the sparsity pattern of
the reduced tangent, the free DOFs, the scales of the convergence test) and
evaluates a configuration: the return map at frozen junctions (eqs. 17-22),
the fronts moved along ``n_p`` (eq. 1), the member state and the internal
forces (eqs. 2, 9-13).  Everything the increment solvers need and nothing
they decide.

Tension only is in the law: a member whose elastic stretch is below one is
slack and carries nothing (``N = max(0, EA ln(lambda_e) / lambda_e)``), so
the stored energy ``1/2 EA l* psi_+(lambda_e)`` with
``psi_+ = (ln lambda)^2`` for ``lambda >= 1`` and 0 below is a C1 function of
the positions.  With the consistent criterion an increment minimizes the
incremental potential (notes, "consistent form")

    Pi(x, l_p) = sum_e 1/2 EA l* psi_+(lambda_e) + sum_p b int J ds,
    l_p >= l_p_n,

whose minimum over ``l_p`` at fixed junctions is the return map: the reduced
potential ``Phi(x) = min_lp Pi`` has the residual as its gradient and the
consistent tangent (eqs. 23-26) as its Hessian.
"""
import sys
import weakref
from dataclasses import InitVar, dataclass, field
from typing import Any, NamedTuple, Optional

import numpy as np

from .assembly import Pattern, Tangent
from . import fast
from .truss import (Geometry, MemberState, frozen, internal_forces, member_blocks,
                    member_state, peel_tangent_correction)
from .linsolve import LinearSolver
from .model import index_run
from .peel import criterion, phi_consistent, return_map

#: Position arrays a :class:`Problem` keeps for reuse (:meth:`Problem.copy_positions`).
POSITION_POOL = 4


def _free_count() -> int:
    """The reference count of an array that only a list refers to, as
    :meth:`Problem.copy_positions` reads it (0 where there is none to read)."""
    if not hasattr(sys, "getrefcount"):
        return 0
    probe = [np.empty(1)]
    return sys.getrefcount(probe[0])


_FREE_COUNT = _free_count()

EPS = float(np.finfo(float).eps)
#: Whether a trial's return map starts from the peel lengths linearized by
#: the last tangent's rates (:meth:`Problem.warm_start`), not the iterate's.
LINEARIZED_WARM_START = True
#: Whether a remodel of the same iterate with more members taut changes only
#: their blocks of the last tangent (:meth:`Problem.tangent`), not assembles.
TAUT_UPDATE = True


@dataclass
class State:
    """A converged configuration and the history it carries: the one place
    state lives between increments."""
    tau: float               # load-path parameter (the scene file's t)
    x: np.ndarray            # (3, nnodes) current positions (fronts included)
    l_p: np.ndarray          # (npeel,) peel lengths
    detached: np.ndarray     # (npeel,) strips that have come off completely
    slack: np.ndarray        # (nelems,) members shorter than stress-free
    velocity: Optional[np.ndarray] = None  # (nfree,) dx/dt of the free DOFs (predictor)

    def copy(self, **kw) -> "State":
        new = State(self.tau, self.x.copy(), self.l_p.copy(), self.detached.copy(),
                    self.slack.copy(), self.velocity)
        for k, v in kw.items():
            setattr(new, k, v)
        return new


class Sums(NamedTuple):
    """Sums and maxima of one evaluation that the iteration's tests read
    (finite state, force scale, round-off bound), made by the compiled
    evaluation in its own passes: no pass over the arrays again."""
    N: float            # sum of the member forces
    l: float            # sum of the member lengths
    l_p: float          # sum of the peel lengths
    N_max: float        # max |N|
    N_sq: float         # sum of N^2
    x_max: float        # max |x| over the positions (fronts moved)
    E_abs: float        # sum of |W| and |A| (where the energies were made, else 0)


@dataclass
class Evaluation:
    """Derived quantities of one configuration (forces, stretches, criterion).

    ``R`` is the internal force at every node: the energy gradient, equal to
    the force a prescribed node needs and to the residual at a free one.  An
    evaluation keeps only its free part ``g`` (the residual, eq. 3); ``R`` is
    assembled again from the member forces when it is asked for (booking an
    increment, reactions), and then kept: a Newton iterate does not hold a
    ``(3, nnodes)`` array it does not read.
    """
    l_p: np.ndarray          # (npeel,) peel lengths after the return map
    active: np.ndarray       # (npeel,) trial phi > 0 in this step
    moving: np.ndarray       # (npeel,) active and not pinned: eq. 26 applies
    ms: MemberState          # state of every element (read-only)
    forces: InitVar[Optional[np.ndarray]]   # (3, nnodes) internal forces (None: g set)
    problem: "Problem"
    detached: np.ndarray     # (npeel,) strips off the substrate
    contact_nodes: Optional[np.ndarray] = None   # free nodes resting on the substrate (contact)
    #: what the compiled evaluation summed in its passes (else None)
    sums: Optional[Sums] = field(default=None, init=False, repr=False)
    #: member and adhesion energies (Problem.energy), where the compiled
    #: evaluation made them in its passes (else None: computed when asked)
    energies: Optional[tuple] = field(default=None, init=False, repr=False)

    def __post_init__(self, forces):
        pb = self.problem
        # residual at the free DOFs (forces: the (3, nnodes) array, or None
        # when the compiled evaluation has set g itself)
        self.g = None if forces is None else np.take(forces, pb.free_flat)
        self._R = None

    @property
    def R(self) -> np.ndarray:
        """Internal forces ``(3, nnodes)`` (assembled on first use)."""
        if self._R is None:
            m = self.problem.model
            ms = self.ms
            if ms.lean:                     # from the positions: no (3, nelems) n
                g = ms.require_geometry()
                self._R = fast.internal_forces_x(ms.N, ms.l, g.x, g.t0, g.t1, m.nnodes)
            else:
                self._R = internal_forces(ms.N, ms.n, m.t, m.nnodes)
        return self._R

    @property
    def slack(self) -> np.ndarray:
        """Members shorter than stress-free (they carry nothing)."""
        return self.ms.slack

    @property
    def phi(self) -> np.ndarray:
        """phi at the returned ``l_p`` (eq. 15; 0 for detached and slack
        strips), computed on first use: Newton never needs it."""
        if getattr(self, "_phi", None) is None:
            pb, m = self.problem, self.problem.model
            if self.ms.lean and pb._fused:             # (the compiled evaluation's state)
                self._phi = fast.front_phi(pb, self)
                return self._phi
            pe = pb.peel_run                     # (m.peel_elem, as a slice if one run)
            frozen = self.detached | self.ms.slack[pe]
            c = np.einsum('ij,ij->j', m.n_p, self.ms.unit(pe))
            Jb, _ = m.adhesion.Jb_all(self.l_p)
            with np.errstate(all="ignore"):
                phi = pb.phi_fn(self.ms.stretch(pe), c, pb.EA_p, Jb)[0]
            self._phi = np.where(frozen, 0.0, phi)
        return self._phi


class Problem:
    """Precomputed data for solving one model (pattern, EA, adhesion, scales).

    ``formulation`` names the peel criterion ("paper", eq. 15, or
    "consistent"); ``regularization`` floors the tangent's stiffness terms at
    that fraction of ``min(EA) / l`` (unloaded members at a flat start), which
    changes no residual and so no converged state.
    """

    def __init__(self, model, formulation: str = "paper", tension_only: str = "stop",
                 regularization: float = 1e-8, linear_solver: str = "auto",
                 substrate: str = "stop"):
        if tension_only not in ("stop", "slack"):
            raise ValueError("tension_only must be 'stop' or 'slack'")
        if substrate not in ("stop", "contact"):
            raise ValueError("substrate must be 'stop' or 'contact'")
        self.model = m = model
        self.formulation = formulation
        self.phi_fn = criterion(formulation)
        # the last tangent's eq. 26 rates of its moving fronts: (weak reference to
        # its evaluation, fronts, rates)
        self._rate: Optional[tuple] = None
        # the last tangent, for a remodel of the same iterate (:meth:`tangent`):
        # (weak references to its evaluation and positions, its taut members, it,
        # its fronts modelled moving, its fronts modelled stopped)
        self._last: Optional[tuple] = None
        self.slack = tension_only == "slack"
        self.EA = m.E * m.A
        # the peeling members' entries: views when they are one run of
        # elements (one element per peeling strip, added together), else copies
        run = index_run(m.peel_elem)
        self.peel_run = run          # m.peel_elem, or the same as a slice
        self.EA_p = self.EA[run]
        self.l0_p = m.l0[run]
        self.start_p = m.t[0, run]
        self.t0, self.t1 = np.ascontiguousarray(m.t[0]), np.ascontiguousarray(m.t[1])
        self.peel_of = np.full(m.nelems, -1, dtype=np.int32 if m.npeel < 2**31 - 1
                               else np.int64)                 # element -> peeling member
        self.peel_of[m.peel_elem] = np.arange(m.npeel)
        # the members that end at no front (the compiled evaluation's second pass)
        self.inner = np.flatnonzero(self.peel_of < 0).astype(self.peel_of.dtype)
        self.regularization = regularization
        # a force far below any physical one, the same for every member
        self.N_floor = regularization * float(np.min(self.EA))
        self.free = m.free_dofs
        self.free_comp, self.free_node = _dof_comp_node(m.dof, self.free)
        # the free DOFs as flat indices into a (3, nnodes) array: one take or
        # one scatter (2-3x faster than indexing with (comp, node) pairs)
        self.free_flat = (self.free_comp.astype(np.int64) * m.nnodes + self.free_node).astype(
            np.int32 if 3 * m.nnodes < 2**31 - 1 else np.int64)
        self.free_nodes = np.unique(self.free_node)           # (the int32 of free_node)
        self.presc_comp, self.presc_node = _dof_comp_node(m.dof, m.presc_dofs)
        self.presc_nodes = np.unique(self.presc_node)         # nodes with a prescribed DOF
        self.linear = LinearSolver(linear_solver, m.nelems)
        # (QDLDL needs only the lower triangle's indices; SuperLU the full CSR's)
        self.pattern = (Pattern(m.t, m.dof, self.free, m.dof.size,
                                full=self.linear.backend == "superlu")
                        if self.free.size else None)
        self.finite_bond = bool(np.any(np.isfinite(m.bonded)))
        self._D: Optional[np.ndarray] = None
        self._EA_l0: Optional[float] = None         # ||EA / l0||, on first use
        self._positions: list = []                   # recycled position arrays
        # "below the substrate" beyond the scene's geometric tolerance
        size = max(1.0, float(np.max(np.abs(m.X - m.substrate_point[:, None]))))
        self.geom_tol = getattr(m.scene, "tol", 1e-9) * size
        self.contact = substrate == "contact"
        self._setup_contact()
        nfree = np.bincount(self.free_node, minlength=m.nnodes)
        self._fully_free = nfree == 3
        # where the paper's Newton iteration starts (newton.PaperStart): one
        # decision carried from increment to increment of a solve
        self.paper_start: Any = None

    def _setup_contact(self):
        """Free nodes that can meet the substrate: those free to move along
        its normal (a node with a prescribed component along it is held)."""
        m = self.model
        nrm = m.substrate_normal
        rd = np.full(m.dof.shape, -1, dtype=np.int64)        # reduced DOF of (comp, node)
        rd[self.free_comp, self.free_node] = np.arange(self.free.size)
        nodes = self.free_nodes
        fixed_part = np.abs(nrm[:, None] * (rd[:, nodes] < 0)).sum(axis=0)
        self.c_nodes = nodes[fixed_part < 1e-12]
        self.c_dofs = rd[:, self.c_nodes].astype(np.int32 if self.free.size < 2**31 - 1
                                                 else np.int64)   # (3, nc), -1: prescribed
        self.c_kappa = 1e6 * self._axial_stiffness()[self.c_nodes]

    def _axial_stiffness(self) -> np.ndarray:
        """``sum_e EA / l0`` of the members at every node."""
        m = self.model
        k_ax = self.EA / m.l0
        return (np.bincount(m.t[0], k_ax, minlength=m.nnodes)
                + np.bincount(m.t[1], k_ax, minlength=m.nnodes))

    @property
    def D(self) -> np.ndarray:
        """Axial stiffness ``sum_e EA / l0`` at each free DOF: the scale of
        the shifts of a tangent that is not positive definite (made on
        first use)."""
        D = self._D
        if D is None:
            D = self._D = self._axial_stiffness()[self.free_node]
        return D

    def with_criterion(self, phi_fn, formulation: str) -> "Problem":
        """The same problem (shared pattern and linear solver) with another
        peel criterion (continuation between the formulations)."""
        new = object.__new__(Problem)
        new.__dict__.update(self.__dict__)
        new.phi_fn, new.formulation = phi_fn, formulation
        rel = self.__dict__.get("_relaxation")
        if rel is not None:           # (its arrays shared; its criterion the new one's)
            new.__dict__["_relaxation"] = rel.of_problem(new)
        return new

    @property
    def _fused(self) -> bool:
        """Whether :meth:`evaluate` runs as one compiled call (the ``fast``
        extra, a large model, a uniform substrate, a plain criterion)."""
        return (self.phi_fn is criterion(self.formulation) and not self.model.adhesion.any_profile
                and self.pattern is not None and fast.enabled(self.model.nelems))

    # -- one configuration --------------------------------------------------
    def evaluate(self, x: np.ndarray, l_p_n: np.ndarray, detached: np.ndarray,
                 l_p0: Optional[np.ndarray] = None) -> Evaluation:
        """Return map at fixed junctions, then forces; moves the fronts in ``x``.

        ``l_p_n`` are the converged peel lengths of the last increment (the
        bound ``l_p >= l_p_n``, eq. 16), ``detached`` the strips that are off.
        ``l_p0`` (optional) starts the return map's local Newton iterations
        (the peel lengths of a nearby iterate).  A member whose stretch is
        below one is slack (the tension-only law: it carries nothing) and a
        slack strip does not peel.
        """
        m = self.model
        if self._fused:                                   # the same, compiled
            # (the member energies in the same pass where the merit is the energy)
            l_p, active, moving, arrays, g, sums, energies = fast.evaluate(
                self, x, l_p_n, detached, l_p0, energies=self.formulation == "consistent")
            l, N, dN_dl, slack = map(frozen, arrays)
            off = None
            if detached.any():
                off = np.zeros(m.nelems, bool)
                off[m.peel_elem[detached]] = True
            # the lean state reads the positions: they are not changed again
            geometry = Geometry(frozen(x), self.t0, self.t1, m.l0, self.peel_run,
                                frozen(l_p), off)
            ms = MemberState(l, None, None, None, N, dN_dl, slack, geometry)
            ev = Evaluation(l_p, active, moving, ms, None, self, detached)
            ev.g = g
            ev.sums = Sums(*map(float, sums))
            if energies is not None:
                ev.energies = tuple(map(frozen, energies))
            return ev
        npeel = m.npeel
        l_p = l_p_n.copy()
        active = np.zeros(npeel, bool)
        moving = np.zeros(npeel, bool)
        att = np.arange(npeel) if not detached.any() else np.nonzero(~detached)[0]
        if att.size:
            full = att.size == npeel
            sel = (lambda a: a) if full else (lambda a: a[..., att])
            lp_a, act_a, mov_a, _ = return_map(
                np.take(x, sel(self.start_p), axis=1), sel(m.X_e), sel(m.n_p),
                sel(self.l0_p), sel(l_p_n), sel(self.EA_p), m.adhesion, att, self.phi_fn,
                tension_only=True, l_p0=None if l_p0 is None else sel(l_p0))
            l_p[att], active[att], moving[att] = lp_a, act_a, mov_a
        x[:, m.front_node] = m.X_e + l_p * m.n_p           # eq. 1
        lp_elem = np.zeros(m.nelems)
        lp_elem[m.peel_elem] = l_p
        off = None
        if detached.any():
            off = np.zeros(m.nelems, bool)
            off[m.peel_elem[detached]] = True
        ms = member_state(x, m.t, m.l0, self.EA, lp_elem, off)   # tension only, in the law
        R = internal_forces(ms.N, ms.n, m.t, m.nnodes)
        return Evaluation(l_p, active, moving, ms, R, self, detached)

    def energy(self, ev: Evaluation):
        """Stored energy ``1/2 EA l* (ln lambda_e)^2`` of every member (0 when
        slack or detached) and adhesion energy ``b int_0^l_p J ds`` of every
        peeling strip: the incremental potential is their sum (up to a
        constant).  Detached members have ``lambda_e = 1``: no energy."""
        if ev.energies is not None:                   # (made by the compiled evaluation)
            return ev.energies
        with np.errstate(divide="ignore", invalid="ignore"):
            W = ev.ms.energy(self.EA)
        return W, self.model.adhesion.energy(ev.l_p)

    def residual(self, ev: Evaluation) -> np.ndarray:
        """Out-of-balance force at the free DOFs (eq. 3)."""
        return ev.g

    # -- unilateral contact with the substrate (substrate="contact") ----------
    def project(self, x: np.ndarray) -> None:
        """Move the nodes below the substrate onto it, along its normal (in place)."""
        if not self.contact or self.c_nodes.size == 0:
            return
        m = self.model
        h = (x[:, self.c_nodes] - m.substrate_point[:, None]).T @ m.substrate_normal
        low = h < 0
        if low.any():
            x[:, self.c_nodes[low]] -= h[low] * m.substrate_normal[:, None]

    def contact_set(self, x: np.ndarray, r: np.ndarray):
        """Nodes resting on the substrate and pushed into it: indices into
        ``c_nodes`` and their contact forces ``R . n > 0``."""
        if not self.contact or self.c_nodes.size == 0:
            return np.zeros(0, np.int64), np.zeros(0)
        m = self.model
        h = (x[:, self.c_nodes] - m.substrate_point[:, None]).T @ m.substrate_normal
        g = np.where(self.c_dofs >= 0, r[np.maximum(self.c_dofs, 0)], 0.0)
        gn = m.substrate_normal @ g
        on = np.nonzero((h <= self.geom_tol) & (gn > 0))[0]
        return on, gn[on]

    def remove_contact_forces(self, r: np.ndarray, on, gn) -> np.ndarray:
        """The residual without the substrate's reactions at the nodes ``on``
        (their normal components): what equilibrium leaves to be balanced."""
        if len(on) == 0:
            return r
        r = r.copy()
        dofs = self.c_dofs[:, on]
        ok = dofs >= 0
        r[dofs[ok]] -= (self.model.substrate_normal[:, None] * gn[None, :])[ok]
        return r

    def hold_on_substrate(self, K: Tangent, on) -> Tangent:
        """``K`` with a stiff spring ``kappa n n^T`` at each node of ``on``:
        the Newton correction keeps those nodes on the substrate."""
        if len(on) == 0:
            return K
        nrm = self.model.substrate_normal
        blocks = self.c_kappa[on][None, None, :] * (nrm[:, None] * nrm[None, :])[:, :, None]
        return K.with_node_blocks(self.c_nodes[on], blocks)

    def tangent(self, x: np.ndarray, ev: Evaluation, taut=None, fronts=None,
                stopped=None) -> Tangent:
        """Reduced tangent ``K_ff`` (eqs. 23-26; symmetric but for moving
        fronts under the paper's criterion).  ``taut`` (member indices) are
        slack members modelled as taut: their axial stiffness ``EA / l*`` and
        the geometric stiffness of the force they are to carry
        (:meth:`anticipated_force`).  ``fronts`` (peeling strip indices) are
        fronts that do not move in ``ev`` modelled as moving (eq. 26 at their
        junctions: the step is expected to start them); ``stopped`` are
        fronts that move in ``ev`` modelled as held at their bound (no eq. 26
        term: the step is expected to stop them).  Called again for the same
        evaluation and positions with more members taut, more fronts moving
        or more stopped (the remodels of a step), it changes the last tangent
        *in place* at those members: what held the last one holds this one (a
        factorization of it can be updated in part, :attr:`Tangent.pending`)."""
        none = np.zeros(0, np.int64)
        taut = none if taut is None else np.asarray(taut)
        fronts = none if fronts is None else np.asarray(fronts)
        stopped = none if stopped is None else np.asarray(stopped)
        last = self._last
        if TAUT_UPDATE and last is not None and last[0]() is ev and last[1]() is x \
                and _subset(last[2], taut) and _subset(last[4], fronts) \
                and _subset(last[5], stopped):
            # the same iterate with more members taut or fronts moving or
            # stopped: only their blocks change (eq. 26's rates of the others
            # stay), in the last tangent itself
            K = self._with_taut(ev, last[3], _added(taut, last[2]))
            K = self._with_fronts(x, ev, K, _added(fronts, last[4]))
            K = self._with_fronts(x, ev, K, _added(stopped, last[5]), sign=-1.0)
            self._last = (last[0], last[1], taut, K, fronts, stopped)
            return K
        K = self._assemble(x, ev, taut, fronts, stopped)
        self._last = (weakref.ref(ev), weakref.ref(x), taut, K, fronts, stopped)
        return K

    def forget_tangent(self) -> None:
        """Drop the last tangent (held for a remodel of its iterate by
        :meth:`tangent`: the line search is over)."""
        self._last = None

    def l_star(self, ev: Evaluation, members: np.ndarray) -> np.ndarray:
        """``l* = l0 + l_p`` (eq. 11) of ``members`` only (a lean state's
        ``ms.l_star`` computes every member's)."""
        members = np.asarray(members)
        l_star = self.model.l0[members].astype(float)
        k = self.peel_of[members]
        l_star[k >= 0] += ev.l_p[k[k >= 0]]
        return l_star

    def _with_taut(self, ev: Evaluation, K: Tangent, members: np.ndarray) -> Tangent:
        """``K`` (in place) with the slack ``members`` modelled as taut, as
        :meth:`_assemble` would make it: their blocks (eqs. 23-25) with axial
        stiffness ``EA / l*`` and the force they are to carry
        (:meth:`anticipated_force`) in place of their slack ones."""
        if members.size == 0:
            return K
        ms = ev.ms
        n, l = ms.unit(members), ms.l[members]
        l_star = self.l_star(ev, members)
        old = member_blocks(n, l, ms.N[members], ms.dN_dl[members], self.N_floor)
        new = member_blocks(n, l, self.anticipated_force(ev, members),
                            self.EA[members] / l_star, self.N_floor)
        return K.add_member_blocks(members, (new - old).reshape(9, -1).T)

    def _with_fronts(self, x: np.ndarray, ev: Evaluation, K: Tangent,
                     fronts: np.ndarray, sign: float = 1.0) -> Tangent:
        """``K`` (in place) with the ``fronts`` (not moving in ``ev``) modelled
        as moving: their eq. 26 blocks at their junctions (consistent
        criterion: symmetric) added; with ``sign = -1``, the ``fronts``
        (moving in ``ev``) modelled as stopped: those blocks taken away."""
        if fronts.size == 0:
            return K
        m = self.model
        Jb, dJb = m.adhesion.Jb_all(ev.l_p)
        blocks = peel_tangent_correction(x, m.X_e, m.n_p, self.l0_p, ev.l_p, self.EA_p, Jb,
                                         dJb, self.phi_fn, fronts,
                                         compiled=fast.enabled(m.nelems), starts=self.start_p)
        return K.add_node_blocks(self.start_p[fronts], blocks if sign > 0 else -blocks)

    def _assemble(self, x: np.ndarray, ev: Evaluation, taut: np.ndarray,
                  fronts: Optional[np.ndarray] = None,
                  stopped: Optional[np.ndarray] = None) -> Tangent:
        m = self.model
        ms = ev.ms
        if len(taut):
            ms = ms.taut(taut, self.EA[taut] / self.l_star(ev, taut),
                         self.anticipated_force(ev, taut))
        corr, nodes = None, None
        self._rate = None                 # (a tangent without moving fronts has none)
        idx = np.nonzero(ev.moving)[0]
        if fronts is not None and fronts.size:
            idx = np.union1d(idx, fronts)
        if stopped is not None and stopped.size:
            idx = np.setdiff1d(idx, stopped)
        assert self.pattern is not None, "no free DOF: nothing to assemble"
        if idx.size:
            # (whole arrays: the compiled kernel reads the moving fronts' entries in place)
            Jb, dJb = m.adhesion.Jb_all(ev.l_p)
            rate = np.empty((idx.size, 3))
            # (the weak reference: the rates must not keep the evaluation alive)
            self._rate = (weakref.ref(ev), idx, rate)
            if self.phi_fn is phi_consistent and self.pattern.writes_triangle:
                # symmetric blocks: added straight into the triangle (one pass)
                K = self.pattern.assemble_state(ms, self.N_floor)
                fast.peel_into(x, self.start_p, m.X_e, m.n_p, idx, self.l0_p, ev.l_p,
                               self.EA_p, Jb, dJb, self.pattern, rate, K.upper.data)
                return K
            nodes = self.start_p[idx]
            corr = peel_tangent_correction(x, m.X_e, m.n_p, self.l0_p, ev.l_p, self.EA_p, Jb,
                                           dJb, self.phi_fn, idx,
                                           compiled=fast.enabled(m.nelems),
                                           starts=self.start_p, rate=rate)
        symmetric = corr is None or self.formulation == "consistent"
        return self.pattern.assemble_state(ms, self.N_floor, corr, nodes, symmetric)

    def warm_start(self, ev: Evaluation, step: np.ndarray) -> np.ndarray:
        """Peel lengths to start the return map of ``x + step`` from (the
        local Newton iterations of eq. 22), ``x`` the positions of ``ev``:
        ``ev``'s own, and where the tangent at ``ev`` has been formed, those
        of its moving fronts linearized, ``l_p + (dl_p/dx_s) . dx_s`` (eq.
        26's rate, ``dx_s`` the step at the junction).  Only a start: the
        return map's answer is the same to its tolerance."""
        r = self._rate
        if not LINEARIZED_WARM_START or r is None or r[0]() is not ev or self.pattern is None:
            return ev.l_p
        _, idx, rate = r
        if self._fused:
            return fast.linearized_lp(ev.l_p, idx, self.start_p, self.pattern, rate, step)
        ds = self.pattern.end_values(step, np.take(self.start_p, idx))     # (3, m)
        move = np.einsum("ij,ji->i", rate, ds)
        l_p0 = ev.l_p.copy()
        l_p0[idx] += np.where(np.isfinite(move), move, 0.0)
        return l_p0

    def convex(self, ev: Evaluation) -> bool:
        """Whether the tangent at ``ev`` is positive definite by construction:
        the consistent formulation's incremental potential is convex in
        ``(x, l_p)`` while every member's ``dN/dl >= 0`` (``lambda_e <= e``)
        and ``J`` does not fall along the peel path (uniform substrates), so
        its reduced Hessian is positive semidefinite, and the floors
        (``regularization > 0``), substrate springs and shifts add positive
        terms.  (The QDLDL path then need not copy its factor out to read
        the pivots.)"""
        if (self.formulation != "consistent" or self.regularization <= 0.0
                or self.model.adhesion.any_profile):
            return False
        return bool(np.min(ev.ms.dN_dl, initial=0.0) >= 0.0)

    def second_order_forces(self, ev: Evaluation, du: np.ndarray, taut=None) -> np.ndarray:
        """Residual at the free DOFs that the step ``du`` adds at second order
        by lengthening members it turns: ``dN/dl |du_perp|^2 / (2 l)`` along
        each member (``du_perp`` the relative move across it; moving fronts,
        whose stiffness the return map takes, excluded; ``taut``: slack
        members modelled as taut, with ``dN/dl = EA / l*``)."""
        m = self.model
        ms = ev.ms
        k = ms.dN_dl.copy()
        if taut is not None and len(taut):
            k[taut] = self.EA[taut] / self.l_star(ev, taut)
        k[m.peel_elem[ev.moving]] = 0.0       # (the return map takes their stiffness)
        if fast.enabled(m.nelems) and self.pattern is not None:   # one compiled pass
            return self.pattern.at_free_dofs(fast.second_order_forces(ms, du, k, self.pattern))
        D = np.zeros((3, m.nnodes))
        D.reshape(-1)[self.free_flat] = du
        rel = np.take(D, m.t[1], axis=1) - np.take(D, m.t[0], axis=1)
        along = np.einsum('ij,ij->j', rel, ms.n)
        dl2 = 0.5 * (np.einsum('ij,ij->j', rel, rel) - along ** 2) / ms.l
        F = k * dl2
        return internal_forces(F, ms.n, m.t, m.nnodes)[self.free_comp,
                                                                  self.free_node]

    def anticipated_force(self, ev: Evaluation, members) -> np.ndarray:
        """The tension slack ``members`` would carry once taut: what balances
        the out-of-balance force at their free ends along them (a slack
        member's own force is zero, so ``R`` there is the rest's)."""
        m, p = self.model, self.pattern
        members = np.asarray(members)
        if p is None:                       # (no free DOF: no free end)
            return np.zeros(members.size)
        n = ev.ms.unit(members)
        full = self._fully_free
        a, b = m.t[0, members], m.t[1, members]
        # R at a fully free end is the residual there: no (3, nnodes) forces
        Ns = np.einsum('ij,ij->j', p.end_values(ev.g, a, full[a]), n)
        Ne = -np.einsum('ij,ij->j', p.end_values(ev.g, b, full[b]), n)
        return np.maximum(0.0, np.maximum(Ns, Ne))

    def gap_forces(self, ev: Evaluation, members) -> np.ndarray:
        """Residual at the free DOFs of the forces ``EA / l* (l - l*)`` of
        ``members`` (slack: ``l < l*``): the offset of a slack member modelled
        as a taut spring that must first close its gap."""
        ms = ev.ms
        members = np.asarray(members)
        l_star = self.l_star(ev, members)
        F = self.EA[members] / l_star * (ms.l[members] - l_star)
        return self.member_forces(members, F * ms.unit(members))

    def member_forces(self, members: np.ndarray, f: np.ndarray,
                      out: Optional[np.ndarray] = None) -> np.ndarray:
        """Residual at the free DOFs of the axial force vectors ``f`` (3, k),
        ``N n``, of a few ``members`` (``-f`` at their starts, ``+f`` at their
        ends): no pass over the other members.  With ``out`` (a free-DOF
        vector) they are added to it."""
        t = self.model.t
        p = self.pattern
        assert p is not None, "no free DOF: no forces at free DOFs"
        if out is None:
            out = np.zeros(self.free.size)
        for end, sign in ((t[0, members], -1.0), (t[1, members], 1.0)):
            fp = p.fpos[end]
            ok = fp >= 0
            dofs = p.node_dofs[:, fp[ok]]                     # (3, k'), -1: prescribed
            held = dofs >= 0
            np.add.at(out, dofs[held], sign * f[:, ok][held])
        return out

    def straightened(self, x: np.ndarray, l_p_n: np.ndarray,
                     l_p: np.ndarray) -> Optional[np.ndarray]:
        """A copy of ``x`` with every strip of several segments straight
        between its two ends and uniformly stretched: the configuration of a
        taut strip, which carries no load between its ends.  A peeling strip
        is taken as one member from its first node to its front (``l0`` the
        sum of its segments'), whose return map (eqs. 17-22, from the bound
        ``l_p_n``, warm-started at ``l_p``) places the front; its interior
        nodes are then spaced as its stress-free segments (the last one holds
        ``l_p``: ``l* = l0 + l_p``, eq. 11), so that its last segment, which
        peels, meets the criterion as the whole strip does.  None where no
        strip has several segments.  A start of an increment and a step of
        the iteration (:mod:`skfem_peel.newton`): a strip of many segments
        turned by the step of its end is otherwise left bent there, and
        Newton straightens it through the small sideways stiffness of its
        segments, a segment at a time."""
        data = self._interior()
        if data is None:
            return None
        nodes, si, j, a, b, k, l0s, p = data
        out = self.copy_positions(x)
        m = self.model
        lp = np.zeros(a.size)
        peel = np.nonzero(p >= 0)[0]
        if peel.size:
            from .peel import return_map
            ip = p[peel]
            lp_new = return_map(
                np.take(out, a[peel], axis=1), np.ascontiguousarray(m.X_e[:, ip]),
                np.ascontiguousarray(m.n_p[:, ip]), k[peel] * l0s[peel], l_p_n[ip],
                self.EA_p[ip], m.adhesion, ip, self.phi_fn, tension_only=True,
                l_p0=l_p[ip], compiled=False)[0]
            lp[peel] = lp_new
            out[:, m.front_node[ip]] = m.X_e[:, ip] + lp_new * m.n_p[:, ip]      # eq. 1
        frac = j * l0s[si] / (k[si] * l0s[si] + lp[si])
        xa, xb = out[:, a[si]], out[:, b[si]]
        out[:, nodes] = xa + frac * (xb - xa)
        return out

    def _interior(self):
        """The strips of several segments: per interior node the node, its
        strip (an index into the rest) and its place ``j`` along it; per
        strip its two end nodes, its segments ``k``, their stress-free
        length and its peel index (-1: none).  None without such strips
        (computed once)."""
        if getattr(self, "_interior_data", False) is not False:
            return self._interior_data
        m = self.model
        seg = np.asarray(m.elem_segment)
        data = None
        if seg.size and int(seg.max()) > 0:
            strip = np.asarray(m.elem_strip)
            first = np.flatnonzero(seg == 0)                 # (elements run strip by strip)
            k = np.bincount(strip, minlength=first.size)
            multi = np.nonzero(k > 1)[0]
            where = np.full(first.size, -1, dtype=np.int64)
            where[multi] = np.arange(multi.size)
            inner = np.flatnonzero(seg > 0)
            peel = np.full(first.size, -1, dtype=np.int64)
            peel[np.asarray(m.peel_strip)] = np.arange(m.npeel)
            f, kk = first[multi], k[multi]
            data = (m.t[0, inner], where[strip[inner]], seg[inner].astype(float),
                    m.t[0, f], m.t[1, f + kk - 1], kk.astype(float), np.asarray(m.l0)[f],
                    peel[multi])
        self._interior_data = data
        return data

    def place_prescribed(self, x: np.ndarray, tau: float) -> None:
        """Move the prescribed DOFs to their values at path parameter ``tau``."""
        m = self.model
        x[self.presc_comp, self.presc_node] = (m.X[self.presc_comp, self.presc_node]
                                               + m.prescribed_values(tau))

    def add_free(self, x: np.ndarray, du: np.ndarray) -> np.ndarray:
        """``x`` with the free-DOF correction ``du`` added (a new array, or
        a recycled one, :meth:`copy_positions`)."""
        xt = self.copy_positions(x)                 # (C-ordered: reshape is a view)
        if fast.enabled(self.model.nelems):
            fast.add_at(xt, self.free_flat, du)
        else:
            xt.reshape(-1)[self.free_flat] += du
        return xt

    def copy_positions(self, x: np.ndarray) -> np.ndarray:
        """A C-ordered copy of the positions ``x`` (3, nnodes), made in an
        array of an earlier copy that nothing refers to any more where there
        is one (up to :data:`POSITION_POOL` are kept): a trial's positions
        then reuse memory already mapped, not new pages to be faulted in and
        zeroed (arrays above glibc's largest mmap threshold, 32 MB, 1.4 M
        nodes, are mapped afresh each time).  An array is free when only the
        pool refers to it: no iterate, evaluation or view of it is alive
        (CPython's reference count; elsewhere no array is recycled)."""
        pool = self._positions
        for i in range(len(pool)):
            if sys.getrefcount(pool[i]) <= _FREE_COUNT:
                b = pool[i]
                b.flags.writeable = True            # (an evaluation froze it; no one reads it now)
                np.copyto(b, x)
                return b
        b = np.array(x, dtype=float, order="C")
        if _FREE_COUNT and len(pool) < POSITION_POOL and b.shape == (3, self.model.nnodes):
            pool.append(b)
        return b

    # -- scales of the convergence test ---------------------------------------
    def force_scale(self, ev: Evaluation) -> float:
        """The largest member force: the scale of a relative tolerance."""
        if ev.sums is not None:
            return ev.sums.N_max
        return float(np.max(np.abs(ev.ms.N), initial=0.0))

    def roundoff_bound(self, x: np.ndarray, ev: Evaluation) -> float:
        """An upper bound of :meth:`roundoff` from two short passes (the
        forces, the coordinates): ``|| |N| + EA |x| / l* || <= ||N|| +
        ||EA / l0|| max |x|``, since ``l* = l0 + l_p >= l0`` (``l_p`` starts at
        0 and never decreases, eq. 16)."""
        if self._EA_l0 is None:
            self._EA_l0 = float(np.linalg.norm(self.EA / self.model.l0))
        geo = ev.ms.geometry
        if ev.sums is not None and geo is not None and x is geo.x:   # (the positions it summed)
            return EPS * np.sqrt(2.0) * (np.sqrt(ev.sums.N_sq) + self._EA_l0 * ev.sums.x_max)
        return EPS * np.sqrt(2.0) * (float(np.linalg.norm(ev.ms.N))
                                     + self._EA_l0 * float(np.max(np.abs(x))))

    def roundoff(self, x: np.ndarray, ev: Evaluation) -> float:
        """Round-off level of ``||R_free||``.

        A member's force is known to ``eps (|N| + EA |x| / l*)`` (its length
        is a difference of coordinates of size ``|x|``); a DOF's residual sums
        the members that meet there, and the errors of different members are
        independent: ``eps sqrt(sum_e 2 (|N_e| + EA_e |x_e| / l*_e)^2)``."""
        m = self.model
        xa = np.max(np.abs(x), axis=0)
        xs = np.maximum(xa[m.t[0]], xa[m.t[1]])
        f = np.abs(ev.ms.N) + self.EA / ev.ms.l_star * xs
        return EPS * float(np.sqrt(2.0 * np.dot(f, f)))

    # -- checks of a converged state ------------------------------------------
    def overshoot(self, l_p: np.ndarray, detached: np.ndarray) -> np.ndarray:
        """How far past its bonded length each attached strip has peeled (< 0: not)."""
        return np.where(detached, -np.inf, l_p - self.model.bonded)

    def mechanism_nodes(self, ev: Evaluation) -> np.ndarray:
        """Free nodes that no loaded member holds (only slack/detached/unloaded)."""
        m = self.model
        taut = (ev.ms.N > self.N_floor).astype(float)
        held = (np.bincount(m.t[0], taut, minlength=m.nnodes)
                + np.bincount(m.t[1], taut, minlength=m.nnodes))
        return self.free_nodes[held[self.free_nodes] == 0]

    def below_substrate(self, x: np.ndarray, prescribed: bool = False):
        """Free nodes (or, with ``prescribed``, nodes with a prescribed
        component) below the substrate plane beyond the scene's tolerance,
        and their heights."""
        m = self.model
        nodes = self.presc_nodes if prescribed else self.free_nodes
        h = (x[:, nodes] - m.substrate_point[:, None]).T @ m.substrate_normal
        low = h < -self.geom_tol
        return nodes[low], h[low]

    def compressed(self, ev: Evaluation, tol: float):
        """The slack member that would carry the largest compression, or None.

        Slack members carry nothing; this is the force the full law would
        give them, ``EA ln(lambda_e) / lambda_e``.  A would-be compression
        below ``1e-3`` of the largest member force (or below the equilibrium
        tolerance) is an unloaded member at its rest length, not compression
        (a node held by nothing else in that direction sits anywhere in a
        band of that width)."""
        lam = ev.ms.lambda_e
        with np.errstate(divide="ignore", invalid="ignore"):
            N = np.where(ev.ms.slack, self.EA * np.log(lam) / lam, 0.0)
        el = int(np.argmin(N)) if N.size else 0
        if N.size and N[el] < -max(tol, 1e-3 * self.force_scale(ev)):
            return el
        return None


def _increasing(a: np.ndarray) -> bool:
    """Whether ``a`` is strictly increasing (so sorted and without repeats)."""
    return bool(a.size < 2 or np.all(a[1:] > a[:-1]))


def _subset(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether every index of ``a`` is in ``b``; without sorting where both
    are strictly increasing (the remodels' index sets, made by ``union1d``
    and by scans in index order: NumPy's set routines sort them again)."""
    if a.size == 0:
        return True
    return bool(np.all(np.isin(a, b, assume_unique=_increasing(a) and _increasing(b))))


def _added(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The indices of ``b`` not in ``a``, sorted (``np.setdiff1d``), without
    sorting where both are strictly increasing."""
    if a.size == 0 and _increasing(b):
        return b
    return np.setdiff1d(b, a, assume_unique=_increasing(a) and _increasing(b))


def _dof_comp_node(dof, dofs):
    """Component and node of each DOF in ``dofs`` (inverse of ``dof``)."""
    it = np.int32 if dof.shape[1] < 2**31 - 1 else np.int64
    comp = np.empty(dof.size, dtype=np.int8)
    node = np.empty(dof.size, dtype=it)
    comp[dof] = np.arange(3, dtype=np.int8)[:, None]
    node[dof] = np.arange(dof.shape[1], dtype=it)[None, :]
    return comp[dofs], node[dofs]
