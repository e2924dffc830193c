"""Scene description: nodes, strips, substrate and prescribed displacements.

A :class:`Scene` is what users build, one item at a time (``add_node``,
``add_strip``, ``add_peeling_strip``) or in bulk (``add_nodes``,
``add_strips``, ``add_peeling_strips``, vectorized for networks of millions of
strips).  :meth:`Scene.compile` validates it and turns it into a
:class:`Model`, the flat arrays (shaped ``(dim, n)`` as in scikit-fem) that the
kernels work on.  Node ids returned by ``add_node`` are the first mesh nodes;
peel fronts and the interior nodes of strips with ``segments > 1`` are
appended after them.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Optional, Sequence, Union

import numpy as np
from numpy.typing import ArrayLike

from .errors import SceneError, show
from .validate import COORD_MAX, amplitude, label, scalars, tolerance, vector, vectors

if TYPE_CHECKING:
    from .adhesion import Profile
    from .model import Model


@dataclass
class Strip:
    """One strip as the user described it (a read-only record)."""
    start: int
    end: Optional[int]           # None for a peeling strip (ends at its front)
    E: float
    A: float
    segments: int
    name: str
    front: Optional[np.ndarray] = None
    n_p: Optional[np.ndarray] = None
    b: float = 0.0
    J: object = 0.0              # float, or adhesion.Profile
    bonded_length: float = np.inf

    @property
    def peeling(self) -> bool:
        return self.end is None


_STRIP_FIELDS = ("start", "end", "E", "A", "segments", "front", "n_p", "b", "J", "bonded")


class Scene:
    """A network of thin elastic strips over a rigid substrate plane.

    Parameters
    ----------
    substrate_point, substrate_normal
        The substrate is the plane through ``substrate_point`` with unit normal
        ``substrate_normal`` (default z = 0, normal +z); the strips live on its
        positive side.
    tol
        Geometric tolerance (relative to the scene size) for "on the substrate",
        "zero length" and "below the substrate".

    Examples
    --------
    The paper's double peel, Case I (Sect. 4.1): a V of two arms peeled by
    pulling its apex straight up.

    >>> import skfem_peel as sp
    >>> scene = sp.Scene()                            # substrate z = 0, normal +z
    >>> apex = scene.add_node([0.0, 0.0, 10.0])
    >>> arms = [scene.add_peeling_strip(apex, front=[0.0, 0.0, 0.0], n_p=[s, 0.0, 0.0],
    ...                                 E=3.0, A=1.0, b=1.0, J=0.01) for s in (-1.0, 1.0)]
    >>> scene.prescribe(apex, [0.0, 0.0, 50.0])
    >>> model = scene.compile()                       # validated, flat arrays
    >>> model.nnodes, model.nelems, model.npeel      # apex + 2 fronts, 2 members
    (3, 2, 2)
    """

    def __init__(self, substrate_point: ArrayLike = (0.0, 0.0, 0.0),
                 substrate_normal: ArrayLike = (0.0, 0.0, 1.0), tol: float = 1e-9) -> None:
        self._X: list = []          # blocks of (3, k) node positions
        self.node_names: list[str] = []
        self._strips: list = []     # blocks: dict of column arrays
        self.strip_names: list[str] = []
        self.prescribed: dict = {}  # node -> (u with NaN for free comps, history)
        self.tol = tolerance(tol)
        self.set_substrate(substrate_point, substrate_normal)
        self._n_nodes = 0
        self._n_strips = 0
        self._profiles: list = []   # J profiles by id (object column)
        #: Optional unit names, ``{"length": "mm", "force": "N"}`` (labels only:
        #: the solver is unit-free; any consistent set works).
        self.units: dict[str, str] = {}

    # -- substrate and nodes ------------------------------------------------
    def set_substrate(self, point: ArrayLike, normal: ArrayLike) -> None:
        """Set the substrate plane (point on it, normal pointing to the strips)."""
        p = vector(point, "substrate point")
        nrm = vector(normal, "substrate normal")
        big = float(np.max(np.abs(nrm)))
        if big == 0:
            raise SceneError("substrate normal is the zero vector")
        nrm = nrm / big                            # (scaled first: 1e-300 does not underflow)
        self.substrate_point, self.substrate_normal = p, nrm / np.linalg.norm(nrm)

    def add_node(self, X: ArrayLike, name: Optional[str] = None) -> int:
        """Add a junction point at reference position ``X``; returns its id.

        >>> Scene().add_node([0.0, 0.0, 1.0], name="apex")
        0
        """
        name = "" if name is None else str(name)
        what = label("node", self._n_nodes, [""] * self._n_nodes + [name])
        x = vector(X, f"{what} position")
        return int(self.add_nodes(x[:, None], [name])[0])

    def add_nodes(self, X: ArrayLike, names: Optional[Sequence[str]] = None) -> np.ndarray:
        """Add many nodes at once: ``X`` is ``(3, n)``; returns their ids."""
        try:
            X = np.asarray(X, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise SceneError(f"add_nodes: positions must be a (3, n) array of numbers, "
                             f"got {show(X)}") from None
        if X.ndim != 2 or X.shape[0] != 3:
            raise SceneError(f"add_nodes: positions must be shaped (3, n), got {X.shape}")
        n = X.shape[1]
        bad = np.nonzero(~np.all(np.isfinite(X), axis=0))[0]
        if bad.size:
            i = self._n_nodes + bad[0]
            raise SceneError(f"node {i} position: {X[:, bad[0]].tolist()} must be finite")
        bad = np.nonzero(np.any(np.abs(X) > COORD_MAX, axis=0))[0]
        if bad.size:
            i = self._n_nodes + bad[0]
            raise SceneError(f"node {i} position: {X[:, bad[0]].tolist()}: coordinates "
                             f"must be at most {COORD_MAX:g} in size")
        self._X.append(X.copy())
        self.node_names.extend([""] * n if names is None else [str(s) for s in names])
        ids = np.arange(self._n_nodes, self._n_nodes + n)
        self._n_nodes += n
        return ids

    @property
    def n_nodes(self) -> int:
        return self._n_nodes

    @property
    def n_strips(self) -> int:
        return self._n_strips

    @property
    def X(self) -> np.ndarray:
        """Reference positions of the user nodes, ``(3, n_nodes)``."""
        if len(self._X) > 1:
            self._X = [np.hstack(self._X)]
        return self._X[0] if self._X else np.zeros((3, 0))

    @property
    def nodes(self) -> np.ndarray:
        """Node positions as rows, ``(n_nodes, 3)`` (``nodes[i]`` is node i)."""
        return self.X.T

    # -- strips -------------------------------------------------------------
    def _check_nodes(self, nodes, what_of) -> np.ndarray:
        nodes = np.asarray(nodes)
        if nodes.dtype == bool or not np.issubdtype(nodes.dtype, np.integer):
            raise SceneError(f"{what_of(0)}: node id must be an integer, got "
                             f"{show(nodes)}")
        bad = np.nonzero((nodes < 0) | (nodes >= self._n_nodes))[0]
        if bad.size:
            raise SceneError(f"{what_of(bad[0])}: unknown node id {nodes[bad[0]]} "
                             f"(the scene has {self._n_nodes} nodes)")
        return nodes.astype(np.int64)

    def _segments(self, segments, n, what_of):
        seg = np.asarray(segments)
        if seg.dtype == bool or not np.issubdtype(seg.dtype, np.integer) or np.any(seg < 1):
            raise SceneError(f"{what_of(0)}: segments must be a positive integer, "
                             f"got {show(segments)}")
        return np.broadcast_to(seg, (n,)).astype(np.int64)

    def _what(self, names):
        base = self._n_strips
        allnames = self.strip_names + list(names)
        return lambda i: label("strip", base + int(i), allnames)

    def _zero_length(self, Xa, Xb, what_of, detail):
        L = np.sqrt(np.sum((Xb - Xa) ** 2, axis=0))
        bad = np.nonzero(L <= self.tol * self.scale())[0]
        if bad.size:
            raise SceneError(f"{what_of(bad[0])}: zero length ({detail(bad[0])})")
        return L

    def add_strip(self, a: int, b: int, E: float, A: float, segments: int = 1,
                  name: Optional[str] = None) -> int:
        """Add an ordinary (non-peeling) strip between nodes ``a`` and ``b``."""
        return int(self.add_strips([a], [b], E, A, segments,
                                   None if name is None else [name])[0])

    def add_strips(self, a: ArrayLike, b: ArrayLike, E: ArrayLike, A: ArrayLike,
                   segments: ArrayLike = 1,
                   names: Optional[Sequence[Optional[str]]] = None) -> np.ndarray:
        """Add ordinary strips ``a[i] -> b[i]`` (vectorized); returns their ids."""
        a_arr = np.atleast_1d(np.asarray(a))
        n = a_arr.size
        names = [""] * n if names is None else ["" if s is None else str(s) for s in names]
        what = self._what(names)
        ia = self._check_nodes(a_arr, what)
        ib = self._check_nodes(np.atleast_1d(np.asarray(b)), what)
        same = np.nonzero(ia == ib)[0]
        if same.size:
            raise SceneError(f"{what(same[0])}: both ends are node {ia[same[0]]}")
        X = self.X
        self._zero_length(X[:, ia], X[:, ib], what,
                          lambda i: f"nodes {ia[i]} and {ib[i]} coincide")
        cols = dict(start=ia, end=ib,
                    E=scalars(E, n, "E", names=self.strip_names + names, first=self._n_strips),
                    A=scalars(A, n, "A", names=self.strip_names + names, first=self._n_strips),
                    segments=self._segments(segments, n, what),
                    front=np.full((3, n), np.nan), n_p=np.full((3, n), np.nan),
                    b=np.zeros(n), J=np.zeros(n), bonded=np.full(n, np.inf))
        return self._append_strips(cols, names)

    def add_peeling_strip(self, node: int, front: ArrayLike, n_p: ArrayLike, E: float,
                          A: float, b: float, J: Union[float, ArrayLike, "Profile"],
                          segments: int = 1, name: Optional[str] = None,
                          bonded_length: Optional[float] = None) -> int:
        """Add a strip from junction ``node`` to a peel front on the substrate.

        Parameters
        ----------
        node
            Junction id (from :meth:`add_node`).
        front, n_p
            Reference position of the peel front ``X_e`` (on the substrate) and
            the in-plane direction it moves in as the strip peels (eq. 1).
        E, A, b
            Young's modulus, cross-section area and width.
        J
            Adhesion energy per unit area (``J = 2 gamma``): a number or a
            profile of ``(s, J)`` pairs.
        segments
            Elements the strip is meshed with.
        name, bonded_length
            An optional name; how far the strip is bonded beyond its front.

        Returns
        -------
        int
            The strip id.

        Notes
        -----
        ``front`` is the reference position of the peel front ``X_e``; ``n_p``
        the in-plane direction in which the front moves as the strip peels
        (eq. 1).  A non-unit ``n_p`` is normalized; a zero one is refused.
        ``J`` is the adhesion energy per unit area (``J = 2 gamma``): a number,
        or a patterned substrate given as a list of ``(s, J)`` pairs, a
        ``(k, 2)`` array of them or an :class:`~skfem_peel.adhesion.Profile`,
        over the distance ``s`` the front has travelled.  ``b`` is the strip
        width.  ``bonded_length`` (default: unlimited) is how far the strip is
        bonded beyond its front: when ``l_p`` reaches it the strip detaches and
        carries nothing.
        """
        what = self._what([name or ""])
        fr = vector(front, f"{what(0)}: front")
        nd = vector(n_p, f"{what(0)}: n_p")
        return int(self.add_peeling_strips(
            [node], fr[:, None], nd[:, None], E, A, b, J, segments,
            None if name is None else [name], bonded_length)[0])

    def add_peeling_strips(self, nodes: ArrayLike, fronts: ArrayLike, n_p: ArrayLike,
                           E: ArrayLike, A: ArrayLike, b: ArrayLike, J: Any,
                           segments: ArrayLike = 1,
                           names: Optional[Sequence[Optional[str]]] = None,
                           bonded_length: Optional[ArrayLike] = None) -> np.ndarray:
        """Add peeling strips (vectorized): ``fronts`` and ``n_p`` are ``(3, n)``."""
        from .adhesion import Profile

        nodes_arr = np.atleast_1d(np.asarray(nodes))
        n = nodes_arr.size
        names = [""] * n if names is None else ["" if s is None else str(s) for s in names]
        what = self._what(names)
        allnames = self.strip_names + names
        inodes = self._check_nodes(nodes_arr, what)
        X_e = vectors(fronts, n, f"{what(0)}: front")
        npv = vectors(n_p, n, f"{what(0)}: n_p")
        big = np.max(np.abs(npv), axis=0)
        zero = np.nonzero(big == 0)[0]
        if zero.size:
            raise SceneError(f"{what(zero[0])}: n_p is the zero vector")
        npv = npv / big                            # (scaled first: 1e-300 does not underflow)
        npv = npv / np.sqrt(np.sum(npv ** 2, axis=0))
        scale = self.scale(X_e)
        dist = (X_e - self.substrate_point[:, None]).T @ self.substrate_normal
        off = np.nonzero(np.abs(dist) > self.tol * scale)[0]
        if off.size:
            i = off[0]
            raise SceneError(f"{what(i)}: front {X_e[:, i].tolist()} is not on the "
                             f"substrate (distance {dist[i]:.3g})")
        tilt = npv.T @ self.substrate_normal
        off = np.nonzero(np.abs(tilt) > 1e-9)[0]
        if off.size:
            i = off[0]
            raise SceneError(f"{what(i)}: n_p {npv[:, i].tolist()} is not tangent to "
                             f"the substrate (n_p . normal = {tilt[i]:.3g})")
        self._zero_length(self.X[:, inodes], X_e, what,
                          lambda i: f"node {inodes[i]} sits on its front")
        if isinstance(J, Profile):
            Jcol = np.array([J] * n, dtype=object)
        elif np.ndim(J) == 0 and not isinstance(J, (list, tuple)):
            Jcol = scalars(J, n, "J", allow_zero=True, names=allnames, first=self._n_strips)
        elif ((isinstance(J, np.ndarray) and J.ndim == 2)
              or (isinstance(J, (list, tuple)) and len(J) and np.ndim(J[0]) == 1)):
            # a table of (s, J) pairs: a list of pairs or a (k, 2) array
            Jcol = np.array([Profile(J, f"{what(0)}: J")] * n, dtype=object)
        else:
            Jcol = scalars(J, n, "J", allow_zero=True, names=allnames, first=self._n_strips)
        Lb = (np.full(n, np.inf) if bonded_length is None else
              scalars(bonded_length, n, "bonded_length", names=allnames,
                       first=self._n_strips))
        # J beyond the end of the path: nothing holds a strip whose far
        # adhesion is zero (its energy falls without bound as it peels)
        J_far = np.array([j.J[-1] if isinstance(j, Profile) else j for j in Jcol], float)
        loose = np.nonzero((J_far == 0) & ~np.isfinite(Lb))[0]
        if loose.size:
            raise SceneError(f"{what(loose[0])}: J = 0 (at the end of the peel path) and no "
                             "bonded_length: nothing holds it to the substrate, it would "
                             "peel off without bound; give J > 0 or a finite bonded_length")
        cols = dict(start=inodes, end=np.full(n, -1, np.int64),
                    E=scalars(E, n, "E", names=allnames, first=self._n_strips),
                    A=scalars(A, n, "A", names=allnames, first=self._n_strips),
                    segments=self._segments(segments, n, what), front=X_e, n_p=npv,
                    b=scalars(b, n, "b", names=allnames, first=self._n_strips),
                    J=Jcol, bonded=Lb)
        return self._append_strips(cols, names)

    def _append_strips(self, cols, names):
        n = cols["start"].size
        self._strips.append(cols)
        self.strip_names.extend(names)
        ids = np.arange(self._n_strips, self._n_strips + n)
        self._n_strips += n
        return ids

    def columns(self) -> Optional[dict]:
        """All strips as one dict of column arrays."""
        if len(self._strips) > 1:
            merged = {}
            for k in _STRIP_FIELDS:
                parts = [c[k] for c in self._strips]
                if k in ("front", "n_p"):
                    merged[k] = np.hstack(parts)
                elif any(p.dtype == object for p in parts):
                    merged[k] = np.concatenate([p.astype(object) for p in parts])
                else:
                    merged[k] = np.concatenate(parts)
            self._strips = [merged]
        return self._strips[0] if self._strips else None

    @property
    def strips(self) -> list[Strip]:
        """The strips as read-only :class:`Strip` records (for small scenes)."""
        c = self.columns()
        if c is None:
            return []
        out = []
        for i in range(self._n_strips):
            peel = c["end"][i] < 0
            out.append(Strip(int(c["start"][i]), None if peel else int(c["end"][i]),
                             float(c["E"][i]), float(c["A"][i]), int(c["segments"][i]),
                             self.strip_names[i],
                             c["front"][:, i].copy() if peel else None,
                             c["n_p"][:, i].copy() if peel else None,
                             float(c["b"][i]), c["J"][i], float(c["bonded"][i])))
        return out

    @property
    def peeling_strips(self) -> list[int]:
        """Ids of the peeling strips, in the order they were added."""
        c = self.columns()
        return [] if c is None else np.nonzero(c["end"] < 0)[0].tolist()

    # -- boundary conditions ------------------------------------------------
    def prescribe(self, node: int, u: Sequence[Optional[float]],
                  history: Optional[ArrayLike] = None) -> None:
        """Prescribe the total displacement ``u`` of ``node`` over the load path.

        Components given as ``None`` stay free.  ``history`` is an optional
        piecewise-linear amplitude ``[(0, 0), (t1, f1), ...]``: the
        displacement at path parameter ``t`` is ``u * f(t)``; the default is a
        straight ramp from 0 at ``t = 0`` to ``u`` at ``t = 1``.

        >>> s = Scene()
        >>> n = s.add_node([0.0, 0.0, 1.0])
        >>> s.prescribe(n, [None, None, 2.0], history=[(0, 0), (1, 1), (2, 0)])
        >>> s.prescribed[n][0].tolist()                  # x and y stay free
        [nan, nan, 2.0]
        """
        what = f"prescribe(node {show(node)})"
        if isinstance(node, (bool, np.bool_)) or not isinstance(node, (int, np.integer)):
            raise SceneError(f"{what}: node id must be an integer, got {show(node)}")
        node = int(self._check_nodes(np.array([node]), lambda i: what)[0])
        uu = vector(u, f"{what}: u", allow_none=True)
        h = amplitude(history, what)
        if node in self.prescribed:
            u_old, h_old = self.prescribed[node]
            both = ~np.isnan(u_old) & ~np.isnan(uu)
            same_hist = h_old.shape == h.shape and np.allclose(h_old, h)
            if np.any(both) and not np.allclose(u_old[both], uu[both]):
                raise SceneError(f"node {node} is prescribed twice with different "
                                 f"values: {u_old.tolist()} and {uu.tolist()}")
            if not same_hist:
                raise SceneError(f"node {node} is prescribed twice with different "
                                 "histories")
            uu = np.where(np.isnan(uu), u_old, uu)
        self.prescribed[node] = (uu, h)

    def fix(self, node: int) -> None:
        """Hold ``node`` in place (all three components)."""
        self.prescribe(node, [0.0, 0.0, 0.0])

    # -- helpers ------------------------------------------------------------
    def scale(self, extra: Optional[np.ndarray] = None) -> float:
        """Size of the scene about the substrate point (at least 1): what the
        relative geometric tolerance ``tol`` multiplies."""
        X = self.X
        if extra is not None:
            X = np.hstack((X, extra))
        if X.size == 0:
            return 1.0
        return max(1.0, float(np.max(np.abs(X - self.substrate_point[:, None]))))

    # -- compile ------------------------------------------------------------
    def compile(self) -> "Model":
        """Validate and flatten the scene into a :class:`~skfem_peel.model.Model`
        (vectorized; :func:`skfem_peel.model.compile_scene`)."""
        from .model import compile_scene

        return compile_scene(self)
