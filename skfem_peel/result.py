"""Results of a solve: histories over the stored increments (0 = undeformed)."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Callable, Optional, Union

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from .adhesion import Adhesion
    from .model import Model
    from .problem import Problem

#: Names of the codes in :attr:`Result.element_state`.
STATE_NAMES = ("elastic", "peeling", "slack", "detached")
ELASTIC, PEELING, SLACK, DETACHED = range(4)


class Result:
    """Increment-by-increment history of a solve.

    Row ``k`` of every array is increment ``k``; row 0 is the undeformed
    state.  When a run stops early (``status != "completed"``) the rows hold
    every increment that converged before it stopped.

    Examples
    --------
    >>> import skfem_peel as sp
    >>> scene, info = sp.build.double_peel("III")
    >>> res = sp.solve(scene, increments=10)
    >>> res.ok, res.n_increments, res.peel_length.shape, res.positions.shape
    (True, 10, (11, 2), (11, 3, 3))
    >>> import numpy as np
    >>> bool(np.allclose(res.displacement(info["apex"])[-1], info["displacement"]))
    True
    >>> sorted(res.energy())              # energy bookkeeping per increment
    ['adhesion', 'balance', 'external', 'stored', 'stored_paper']
    """

    def __init__(self, model: "Model", problem: "Problem", store: str = "full") -> None:
        if store not in ("full", "history"):
            raise ValueError("store must be 'full' or 'history'")
        self.model = model
        self.formulation = problem.formulation
        self.tension_only = "slack" if problem.slack else "stop"
        self.store = store
        self.status = "completed"
        self.message = ""
        self.failed_increment = None
        self._presc_nodes = problem.presc_nodes
        # one entry per stored row (see _ROWS)
        self._t: list[float] = []
        self._lp: list[np.ndarray] = []
        self._phi: list[np.ndarray] = []
        self._active: list[np.ndarray] = []
        self._x: list[np.ndarray] = []
        self._R: list[np.ndarray] = []
        self._N: list[np.ndarray] = []
        self._lam: list[np.ndarray] = []
        self._xp: list[np.ndarray] = []
        self._Rp: list[np.ndarray] = []
        self._slack: list[np.ndarray] = []
        self._detached: list[np.ndarray] = []
        self.newton_iterations: list[int] = []
        self.residuals: list[np.ndarray] = []
        self.cutbacks: list[int] = []
        self.factorizations: list[int] = []     # numeric factorizations per increment
        self.mechanisms: list[np.ndarray] = []
        self.contact_nodes: list[np.ndarray] = []   # free nodes resting on the substrate
        self.events: list[dict] = []
        self.first_row = 0                      # row 0 is increment first_row (tail)
        self.rejected_steps = 0                 # adaptive steps redone smaller
        self.rejected_iterations = 0            # their Newton iterations
        self.on_row: Optional[Callable] = None  # solve(..., on_row=) while solving
        self._adhesion: "Adhesion" = model.adhesion

    # -- filled by the solver ------------------------------------------------
    def _append(self, state, ev, stats, cuts, mechanism_nodes):
        self._t.append(state.tau)
        self._detached.append(state.detached.copy())
        if self.store == "full":
            self._slack.append(state.slack.copy())
        self.events.extend(stats.events)
        self.mechanisms.append(mechanism_nodes)
        cn = getattr(ev, "contact_nodes", None)
        self.contact_nodes.append(np.zeros(0, np.int64) if cn is None else cn.copy())
        self._lp.append(state.l_p.copy())
        self._phi.append(ev.phi.copy())
        self._active.append(ev.active.copy())
        self._xp.append(state.x[:, self._presc_nodes].copy())
        self._Rp.append(ev.R[:, self._presc_nodes].copy())
        if self.store == "full":
            self._x.append(state.x.copy())
            self._R.append(ev.R.copy())
            self._N.append(ev.ms.N.copy())
            self._lam.append(ev.ms.lambda_e.copy())
        self.newton_iterations.append(stats.iterations)
        self.factorizations.append(getattr(stats, "factorizations", 0))
        self.residuals.append(np.array(stats.residuals))
        self.cutbacks.append(cuts)               # (last: complete_rows counts it)
        if self.on_row is not None:
            self.on_row(self, len(self._t) - 1)

    def complete_rows(self) -> int:
        """Rows whose booking finished (``cutbacks`` is appended last: an
        interrupt inside :meth:`_append` leaves the row incomplete)."""
        return min(len(self._t), len(self.cutbacks))

    #: Per-row lists (one entry per stored increment).
    _ROWS = ("_t", "_lp", "_phi", "_active", "_x", "_R", "_N", "_lam", "_xp", "_Rp",
             "_slack", "_detached", "mechanisms", "contact_nodes", "newton_iterations",
             "residuals", "cutbacks", "factorizations")

    def tail(self, start: int, stop: Optional[int] = None) -> "Result":
        """Rows ``start`` (to ``stop``) as a Result of their own (no copies of
        the arrays; ``first_row`` = ``start``): what a streamed writer needs
        of the newest increments without the cost of every row."""
        new = object.__new__(Result)
        new.__dict__.update(self.__dict__)
        for name in self._ROWS:
            rows = getattr(self, name)
            setattr(new, name, rows[start:stop] if len(rows) > start else rows[:0])
        new.first_row = self.first_row + start
        return new

    def save(self, path: Union[str, Path]) -> Path:
        """Write this result to ``path`` (``.npz``; see :mod:`skfem_peel.resultfile`)."""
        from .resultfile import save_result

        return save_result(self, path)

    def write_vtk(self, path_prefix: Union[str, Path], increments=None) -> Path:
        """ParaView series (``.vtu`` per increment + ``.pvd``); see
        :func:`skfem_peel.vtk.write_vtk`.  Returns the ``.pvd`` path."""
        from .vtk import write_vtk

        return write_vtk(self, path_prefix, increments=increments)

    @property
    def prescribed_nodes(self) -> np.ndarray:
        """Ids of the nodes with at least one prescribed component."""
        return self._presc_nodes.copy()

    @property
    def external_work(self) -> np.ndarray:
        """Trapezoidal work of the forces at the prescribed nodes, ``(n+1,)``:
        ``sum 1/2 (F_k + F_{k+1}) . (x_{k+1} - x_k)`` (any ``store``)."""
        Rp = self.reactions
        xp = np.array(self._xp).reshape(Rp.shape)
        return np.concatenate(([0.0], np.cumsum(
            0.5 * np.sum((Rp[1:] + Rp[:-1]) * (xp[1:] - xp[:-1]), axis=(1, 2)))))

    @property
    def reactions(self) -> np.ndarray:
        """Forces at the prescribed nodes, ``(n+1, 3, n_prescribed)`` (columns in
        the order of :attr:`prescribed_nodes`)."""
        return np.array(self._Rp).reshape(len(self._t), 3, self._presc_nodes.size)

    def _stop(self, status, message, increment):
        self.status, self.message, self.failed_increment = status, message, increment

    # -- histories -----------------------------------------------------------
    @property
    def ok(self) -> bool:
        return self.status == "completed"

    @property
    def n_increments(self) -> int:
        """Number of converged increments (rows minus one)."""
        return len(self._t) - 1

    @property
    def t(self) -> np.ndarray:
        """Load-path parameter of each stored increment."""
        return np.array(self._t)

    @property
    def peel_length(self) -> np.ndarray:
        """``l_p`` of each peeling strip, ``(n+1, n_peeling_strips)``."""
        return np.array(self._lp).reshape(len(self._t), self.model.npeel)

    @property
    def phi(self) -> np.ndarray:
        """Peel function at the converged state, ``(n+1, n_peeling_strips)``."""
        return np.array(self._phi).reshape(len(self._t), self.model.npeel)

    @property
    def peeling(self) -> np.ndarray:
        """Whether each front advanced in that increment, ``(n+1, npeel)``."""
        return np.array(self._active).reshape(len(self._t), self.model.npeel)

    def _need_full(self):
        if self.store != "full":
            raise ValueError("this result was stored with store='history'; "
                             "solve with store='full' for member fields")

    @property
    def positions(self) -> np.ndarray:
        """Current positions of every mesh node, ``(n+1, 3, nnodes)``."""
        self._need_full()
        return np.array(self._x)

    @property
    def axial_force(self) -> np.ndarray:
        """Axial force ``N = A tau / lambda_e`` of every element, ``(n+1, nelems)``."""
        self._need_full()
        return np.array(self._N)

    def nodal_forces(self, rows: Optional[ArrayLike] = None) -> np.ndarray:
        """Internal force at every mesh node (the force that holds it),
        ``(k, 3, nnodes)`` for the stored ``rows`` (default: all)."""
        self._need_full()
        if rows is None:
            return np.array(self._R)
        return np.array([self._R[r] for r in np.atleast_1d(rows)])

    @property
    def elastic_stretch(self) -> np.ndarray:
        """``lambda_e = l / l*`` of every element, ``(n+1, nelems)``."""
        self._need_full()
        return np.array(self._lam)

    @property
    def element_state(self) -> np.ndarray:
        """State code of every element, ``(n+1, nelems)`` int8, names in
        :data:`STATE_NAMES`: elastic, peeling (its front advanced in that
        increment), slack (shorter than stress-free: carries nothing),
        detached (the strip came off the substrate completely)."""
        m = self.model
        lam = self.elastic_stretch
        st = np.zeros(lam.shape, dtype=np.int8)
        st[self.slack] = SLACK
        lp = self.peel_length
        adv = np.zeros_like(lp, dtype=bool)
        adv[1:] = lp[1:] > lp[:-1]
        rows, cols = np.nonzero(adv)
        st[rows, m.peel_elem[cols]] = PEELING
        det = self.detached
        rows, cols = np.nonzero(det)
        st[rows, m.peel_elem[cols]] = DETACHED
        return st

    @property
    def slack(self) -> np.ndarray:
        """Members that carry nothing because they went slack, ``(n+1, nelems)``."""
        self._need_full()
        return np.array(self._slack).reshape(len(self._t), self.model.nelems)

    @property
    def detached(self) -> np.ndarray:
        """Whether each peeling strip has come off completely, ``(n+1, npeel)``."""
        return np.array(self._detached).reshape(len(self._t), self.model.npeel)

    @property
    def detachments(self) -> list[dict]:
        """Detachment events: dicts with ``strip``, ``t`` (path parameter where
        ``l_p`` reached the bonded length), ``displacement`` (of the first
        prescribed node there) and ``increment``."""
        return [e for e in self.events if e["kind"] == "detached"]

    @property
    def cauchy_stress(self) -> np.ndarray:
        """``sigma = tau / lambda_e = N / A`` of every element."""
        return self.axial_force / self.model.A

    def _node_index(self, node):
        m = self.model
        if not 0 <= int(node) < m.n_user_nodes:
            raise KeyError(f"unknown node id {node}")
        return int(node)

    def position(self, node: int) -> np.ndarray:
        node = self._node_index(node)
        hit = np.nonzero(self._presc_nodes == node)[0]
        if hit.size:
            return np.array(self._xp)[:, :, hit[0]]
        self._need_full()
        return np.array(self._x)[:, :, node]

    def displacement(self, node: int) -> np.ndarray:
        """Displacement of a node, ``(n+1, 3)``."""
        return self.position(node) - self.model.X[:, self._node_index(node)]

    def reaction(self, node: int) -> np.ndarray:
        """Force applied to a node to hold it, ``(n+1, 3)`` (zero on free DOFs
        up to the Newton tolerance)."""
        node = self._node_index(node)
        hit = np.nonzero(self._presc_nodes == node)[0]
        if hit.size:
            return np.array(self._Rp)[:, :, hit[0]]
        self._need_full()
        return np.array(self._R)[:, :, node]

    def strip_force(self, strip: int) -> np.ndarray:
        """Axial force of a strip, ``(n+1,)`` (uniform along the strip)."""
        el = self._strip_elems(strip)
        return self.axial_force[:, el[-1]]

    def _strip_elems(self, strip):
        el = np.nonzero(self.model.elem_strip == strip)[0]
        if el.size == 0:
            raise KeyError(f"unknown strip id {strip}")
        return el

    @property
    def peel_angle(self) -> np.ndarray:
        """Angle between each peeling strip and its peel direction, degrees:
        ``arccos(n_p . n)`` with ``n`` from the front to the junction reversed
        (0 deg: lying on the substrate, pulled along itself; 90 deg:
        perpendicular), ``(n+1, npeel)``."""
        m = self.model
        x = self.positions
        d = x[:, :, m.front_node] - x[:, :, m.t[0, m.peel_elem]]
        n = d / np.linalg.norm(d, axis=1, keepdims=True)
        c = np.einsum('kij,ij->kj', n, m.n_p)
        return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))

    # -- energies -----------------------------------------------------------
    def energy(self) -> dict[str, np.ndarray]:
        """Energy bookkeeping per increment (dict of ``(n+1,)`` arrays).

        ``stored`` = sum 1/2 E eps_e^2 A l* (the consistent form's energy),
        ``stored_paper`` = sum 1/2 E eps_e^2 A l (eq. 14's psi),
        ``adhesion`` = sum b int_0^l_p J ds (``J b l_p`` on a uniform
        substrate), ``external`` = trapezoidal work of the
        prescribed-node forces, ``balance`` = external - stored - adhesion.
        """
        m = self.model
        lam = self.elastic_stretch
        lp = self.peel_length
        lp_elem = np.zeros((lam.shape[0], m.nelems))
        lp_elem[:, m.peel_elem] = lp
        l_star = m.l0 + lp_elem
        dens = 0.5 * m.E * m.A * np.log(lam) ** 2
        dens = np.where(self.slack, 0.0, dens)            # slack: no energy
        stored = np.sum(dens * l_star, axis=1)
        stored_paper = np.sum(dens * l_star * lam, axis=1)
        adhesion = np.sum(self._adhesion.energy(lp), axis=1)
        work = self.external_work
        return dict(stored=stored, stored_paper=stored_paper, adhesion=adhesion,
                    external=work, balance=work - stored - adhesion)

    def __repr__(self) -> str:
        return (f"<Result {self.status}: {self.n_increments} increments, "
                f"{self.model.nelems} elements, {self.model.npeel} peeling strips"
                + (f"; {self.message}" if self.message else "") + ">")
