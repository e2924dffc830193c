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
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from . import limits
from .errors import SceneError, show


def _label(kind, i, names):
    nm = names[i] if names is not None and i < len(names) else ""
    return f"{kind} {i}" + (f" '{nm}'" if nm else "")


#: Largest coordinate or displacement component (squares stay finite).
COORD_MAX = 1e100


def _vector(value, what, allow_none=False):
    """A finite 3-vector (NaN marks a free component), or a clear error."""
    try:
        items = list(value)
    except TypeError:
        raise SceneError(f"{what}: expected 3 numbers, got {show(value)}") from None
    if len(items) != 3:
        raise SceneError(f"{what}: expected 3 components, got {len(items)}")
    out = np.full(3, np.nan)
    for i, v in enumerate(items):
        if v is None and allow_none:
            continue
        try:
            out[i] = float(v)
        except (TypeError, ValueError, OverflowError):
            raise SceneError(f"{what}: component {i} is not a number: {show(v)}") from None
        if not np.isfinite(out[i]):
            raise SceneError(f"{what}: component {i} is {show(v)}; it must be finite")
        if abs(out[i]) > COORD_MAX:
            raise SceneError(f"{what}: component {i} is {out[i]:.3g}; coordinates and "
                             f"displacements must be at most {COORD_MAX:g} in size")
    return out


def _vectors(value, n, what):
    """``(3, n)`` finite array (a single 3-vector is broadcast)."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(f"{what}: not an array of numbers") from None
    if a.shape == (3,):
        a = np.repeat(a[:, None], n, axis=1)
    if a.shape != (3, n):
        raise SceneError(f"{what}: expected shape (3, {n}), got {a.shape}")
    bad = np.nonzero(~np.all(np.isfinite(a), axis=0))[0]
    if bad.size:
        raise SceneError(f"{what}: column {bad[0]} is {a[:, bad[0]].tolist()}; "
                         "it must be finite")
    bad = np.nonzero(np.any(np.abs(a) > COORD_MAX, axis=0))[0]
    if bad.size:
        raise SceneError(f"{what}: column {bad[0]} is {a[:, bad[0]].tolist()}; "
                         f"coordinates must be at most {COORD_MAX:g} in size")
    return a


def _scalars(value, n, what, allow_zero=False, names=None, kind="strip", first=0):
    """``(n,)`` array of positive (or non-negative) finite numbers."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(f"{_label(kind, first, names)}: {what}: not a number: {show(value)}") from None
    a = np.broadcast_to(a, (n,)).copy() if a.ndim == 0 or a.shape == (n,) else None
    if a is None:
        raise SceneError(f"{what}: expected a number or {n} numbers")
    for test, msg in ((~np.isfinite(a), "it must be finite"),
                      ((a < 0) if allow_zero else (a <= 0),
                       "it must be " + ("non-negative" if allow_zero else "positive"))):
        bad = np.nonzero(test)[0]
        if bad.size:
            i = bad[0]
            raise SceneError(f"{_label(kind, first + i, names)}: {what} = {a[i]:g}; {msg}")
    return a


#: Range of the force scales ``E A`` and ``J b`` (their squares stay finite).
FORCE_RANGE = (1e-150, 1e150)
#: Smallest elastic strain at peeling, ``J b / (E A)``, double precision resolves.
MIN_PEEL_STRAIN = 1e-12
#: Largest geometric tolerance of a scene (relative to its size): beyond it
#: "on the substrate" and "zero length" would take in real geometry.
MAX_TOL = 1e-3


def _tolerance(tol):
    """The scene's relative geometric tolerance, in ``(0, MAX_TOL]``."""
    if isinstance(tol, bool):
        raise SceneError(f"Scene tol = {tol!r}: expected a number")
    try:
        t = float(tol)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(f"Scene tol = {show(tol)}: expected a number") from None
    if not (0.0 < t <= MAX_TOL):
        raise SceneError(f"Scene tol = {show(tol)}: expected a relative geometric "
                         f"tolerance > 0 and <= {MAX_TOL:g} (default 1e-9)")
    return t


def _ints(value, n, what):
    a = np.asarray(value)
    if a.ndim == 0:
        a = np.full(n, a)
    if a.shape != (n,) or not (np.issubdtype(a.dtype, np.integer)):
        raise SceneError(f"{what}: expected {n} integers, got {show(value)}")
    return a.astype(np.int64)


def pair_table(value, what, label, pair, min_rows=1):
    """A finite ``(k, 2)`` array of pairs (histories, J profiles) or a clear error."""
    try:
        tab = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(f"{what}: {label} must be a list of {pair} pairs") from None
    if tab.ndim != 2 or tab.shape[1] != 2 or tab.shape[0] < min_rows:
        raise SceneError(f"{what}: {label} must be a list of at least {min_rows} "
                         f"{pair} pairs, got shape {tab.shape}")
    if not np.all(np.isfinite(tab)):
        raise SceneError(f"{what}: {label} contains NaN or inf")
    return tab


def _history(history, what):
    """Piecewise-linear amplitude as ``(2, k)`` array: times, factors."""
    if history is None:                       # straight ramp t in [0, 1]
        return np.array([[0.0, 1.0], [0.0, 1.0]])
    h = pair_table(history, what, "history", "(t, factor)", min_rows=2)
    if h[0, 0] != 0.0 or h[0, 1] != 0.0:
        raise SceneError(f"{what}: history must start at (0, 0), got {tuple(h[0])}")
    if np.any(np.diff(h[:, 0]) <= 0):
        raise SceneError(f"{what}: history times must increase strictly")
    return h.T.copy()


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
    def peeling(self):
        return self.end is None


@dataclass
class Model:
    """Validated, flattened scene: what the solver reads, never writes.

    Arrays follow scikit-fem's layout: points ``(3, nnodes)``, connectivity
    ``(2, nelems)``; peel data are indexed by peeling member (in the order the
    peeling strips were added).
    """
    scene: "Scene"
    mesh: object                 # MeshLine3D: reference geometry
    X: np.ndarray                # (3, nnodes) reference positions
    t: np.ndarray                # (2, nelems) start/end node of each element
    l0: np.ndarray               # (nelems,) reference element lengths
    E: np.ndarray
    A: np.ndarray
    elem_strip: np.ndarray       # (nelems,) strip id
    elem_segment: np.ndarray     # (nelems,) segment index within its strip
    peel_elem: np.ndarray        # (npeel,) element touching the substrate
    peel_strip: np.ndarray       # (npeel,) strip id of each peeling strip
    front_node: np.ndarray       # (npeel,) mesh node of each peel front
    X_e: np.ndarray              # (3, npeel) reference front positions (eq. 1)
    n_p: np.ndarray              # (3, npeel) unit peeling directions
    b: np.ndarray                # (npeel,) strip widths
    J: np.ndarray                # (npeel,) adhesion energy at the start (J = 2 gamma)
    adhesion: object             # adhesion.Adhesion: J b along the peel path
    bonded: np.ndarray           # (npeel,) bonded lengths (inf: never detaches)
    dof: np.ndarray              # (3, nnodes) DOF numbers (scikit-fem's nodal_dofs)
    presc_dofs: np.ndarray       # prescribed DOFs
    presc_u: np.ndarray          # their total displacement amplitude
    presc_hist: list             # per prescribed node: (2, k) amplitude table
    presc_hist_id: np.ndarray    # index into presc_hist for each prescribed DOF
    free_dofs: np.ndarray        # DOFs solved for by Newton
    n_user_nodes: int
    t_end: float
    substrate_point: np.ndarray
    substrate_normal: np.ndarray
    strip_names: list = field(default_factory=list)
    node_names: list = field(default_factory=list)

    @property
    def nnodes(self):
        return self.X.shape[1]

    @property
    def nelems(self):
        return self.t.shape[1]

    @property
    def npeel(self):
        return self.peel_elem.shape[0]

    def prescribed_values(self, tau):
        """Prescribed displacements at path parameter ``tau``."""
        amp = np.array([np.interp(tau, h[0], h[1]) for h in self.presc_hist])
        return self.presc_u * amp[self.presc_hist_id]

    def describe_dof(self, dof):
        comp, node = np.nonzero(self.dof == dof)
        return f"{self.describe_node(node[0])} ({'xyz'[int(comp[0])]})"

    def describe_node(self, node):
        node = int(node)
        if node < self.n_user_nodes:
            return _label("node", node, self.node_names)
        hit = np.nonzero(self.front_node == node)[0]
        if hit.size:
            return f"peel front of {self.describe_strip(self.peel_strip[hit[0]])}"
        el = np.nonzero((self.t[0] == node) | (self.t[1] == node))[0][0]
        return f"interior node of {self.describe_strip(self.elem_strip[el])}"

    def describe_strip(self, s):
        return _label("strip", int(s), self.strip_names)

    def describe_elem(self, el):
        el = int(el)
        return (f"{self.describe_strip(self.elem_strip[el])} segment "
                f"{int(self.elem_segment[el])}")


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
    """

    def __init__(self, substrate_point=(0.0, 0.0, 0.0),
                 substrate_normal=(0.0, 0.0, 1.0), tol=1e-9):
        self._X = []                # blocks of (3, k) node positions
        self.node_names = []
        self._strips = []           # blocks: dict of column arrays
        self.strip_names = []
        self.prescribed = {}        # node -> (u with NaN for free comps, history)
        self.tol = _tolerance(tol)
        self.set_substrate(substrate_point, substrate_normal)
        self._n_nodes = 0
        self._n_strips = 0
        self._profiles = []         # J profiles by id (object column)
        #: Optional unit names, ``{"length": "mm", "force": "N"}`` (labels only:
        #: the solver is unit-free; any consistent set works).
        self.units = {}

    # -- substrate and nodes ------------------------------------------------
    def set_substrate(self, point, normal):
        """Set the substrate plane (point on it, normal pointing to the strips)."""
        p = _vector(point, "substrate point")
        nrm = _vector(normal, "substrate normal")
        length = np.linalg.norm(nrm)
        if length == 0:
            raise SceneError("substrate normal is the zero vector")
        self.substrate_point, self.substrate_normal = p, nrm / length

    def add_node(self, X, name=None):
        """Add a junction point at reference position ``X``; returns its id."""
        name = "" if name is None else str(name)
        what = _label("node", self._n_nodes, [""] * self._n_nodes + [name])
        x = _vector(X, f"{what} position")
        return int(self.add_nodes(x[:, None], [name])[0])

    def add_nodes(self, X, names=None):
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
    def n_nodes(self):
        return self._n_nodes

    @property
    def n_strips(self):
        return self._n_strips

    @property
    def X(self):
        """Reference positions of the user nodes, ``(3, n_nodes)``."""
        if len(self._X) > 1:
            self._X = [np.hstack(self._X)]
        return self._X[0] if self._X else np.zeros((3, 0))

    @property
    def nodes(self):
        """Node positions as rows, ``(n_nodes, 3)`` (``nodes[i]`` is node i)."""
        return self.X.T

    # -- strips -------------------------------------------------------------
    def _check_nodes(self, nodes, what_of):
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
        return lambda i: _label("strip", base + int(i), allnames)

    def _zero_length(self, Xa, Xb, what_of, detail):
        L = np.sqrt(np.sum((Xb - Xa) ** 2, axis=0))
        bad = np.nonzero(L <= self.tol * self._scale())[0]
        if bad.size:
            raise SceneError(f"{what_of(bad[0])}: zero length ({detail(bad[0])})")
        return L

    def add_strip(self, a, b, E, A, segments=1, name=None):
        """Add an ordinary (non-peeling) strip between nodes ``a`` and ``b``."""
        return int(self.add_strips([a], [b], E, A, segments,
                                   None if name is None else [name])[0])

    def add_strips(self, a, b, E, A, segments=1, names=None):
        """Add ordinary strips ``a[i] -> b[i]`` (vectorized); returns their ids."""
        a_arr = np.atleast_1d(np.asarray(a))
        n = a_arr.size
        names = [""] * n if names is None else ["" if s is None else str(s) for s in names]
        what = self._what(names)
        a = self._check_nodes(a_arr, what)
        b = self._check_nodes(np.atleast_1d(np.asarray(b)), what)
        same = np.nonzero(a == b)[0]
        if same.size:
            raise SceneError(f"{what(same[0])}: both ends are node {a[same[0]]}")
        X = self.X
        self._zero_length(X[:, a], X[:, b], what,
                          lambda i: f"nodes {a[i]} and {b[i]} coincide")
        cols = dict(start=a, end=b,
                    E=_scalars(E, n, "E", names=self.strip_names + names, first=self._n_strips),
                    A=_scalars(A, n, "A", names=self.strip_names + names, first=self._n_strips),
                    segments=self._segments(segments, n, what),
                    front=np.full((3, n), np.nan), n_p=np.full((3, n), np.nan),
                    b=np.zeros(n), J=np.zeros(n), bonded=np.full(n, np.inf))
        return self._append_strips(cols, names)

    def add_peeling_strip(self, node, front, n_p, E, A, b, J, segments=1,
                          name=None, bonded_length=None):
        """Add a strip from junction ``node`` to a peel front on the substrate.

        ``front`` is the reference position of the peel front ``X_e``; ``n_p``
        the in-plane direction in which the front moves as the strip peels
        (eq. 1).  A non-unit ``n_p`` is normalized; a zero one is refused.
        ``J`` is the adhesion energy per unit area (``J = 2 gamma``): a number,
        or a patterned substrate given as a list of ``(s, J)`` pairs (or an
        :class:`~skfem_peel.adhesion.Profile`) over the distance ``s`` the
        front has travelled.  ``b`` is the strip width.  ``bonded_length``
        (default: unlimited) is how far the strip is bonded beyond its front:
        when ``l_p`` reaches it the strip detaches and carries nothing.
        """
        what = self._what([name or ""])
        fr = _vector(front, f"{what(0)}: front")
        nd = _vector(n_p, f"{what(0)}: n_p")
        return int(self.add_peeling_strips(
            [node], fr[:, None], nd[:, None], E, A, b, J, segments,
            None if name is None else [name], bonded_length)[0])

    def add_peeling_strips(self, nodes, fronts, n_p, E, A, b, J, segments=1,
                           names=None, bonded_length=None):
        """Add peeling strips (vectorized): ``fronts`` and ``n_p`` are ``(3, n)``."""
        from .adhesion import Profile

        nodes_arr = np.atleast_1d(np.asarray(nodes))
        n = nodes_arr.size
        names = [""] * n if names is None else ["" if s is None else str(s) for s in names]
        what = self._what(names)
        allnames = self.strip_names + names
        nodes = self._check_nodes(nodes_arr, what)
        X_e = _vectors(fronts, n, f"{what(0)}: front")
        npv = _vectors(n_p, n, f"{what(0)}: n_p")
        norm = np.sqrt(np.sum(npv ** 2, axis=0))
        zero = np.nonzero(norm == 0)[0]
        if zero.size:
            raise SceneError(f"{what(zero[0])}: n_p is the zero vector")
        npv = npv / norm
        scale = self._scale(X_e)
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
        self._zero_length(self.X[:, nodes], X_e, what,
                          lambda i: f"node {nodes[i]} sits on its front")
        if isinstance(J, Profile):
            Jcol = np.array([J] * n, dtype=object)
        elif np.ndim(J) == 0 and not isinstance(J, (list, tuple)):
            Jcol = _scalars(J, n, "J", allow_zero=True, names=allnames, first=self._n_strips)
        elif (isinstance(J, (list, tuple)) and len(J) and np.ndim(J[0]) == 1):
            Jcol = np.array([Profile(J, f"{what(0)}: J")] * n, dtype=object)
        else:
            Jcol = _scalars(J, n, "J", allow_zero=True, names=allnames, first=self._n_strips)
        Lb = (np.full(n, np.inf) if bonded_length is None else
              _scalars(bonded_length, n, "bonded_length", names=allnames,
                       first=self._n_strips))
        # J beyond the end of the path: nothing holds a strip whose far
        # adhesion is zero (its energy falls without bound as it peels)
        J_far = np.array([j.J[-1] if isinstance(j, Profile) else j for j in Jcol], float)
        loose = np.nonzero((J_far == 0) & ~np.isfinite(Lb))[0]
        if loose.size:
            raise SceneError(f"{what(loose[0])}: J = 0 (at the end of the peel path) and no "
                             "bonded_length: nothing holds it to the substrate, it would "
                             "peel off without bound; give J > 0 or a finite bonded_length")
        cols = dict(start=nodes, end=np.full(n, -1, np.int64),
                    E=_scalars(E, n, "E", names=allnames, first=self._n_strips),
                    A=_scalars(A, n, "A", names=allnames, first=self._n_strips),
                    segments=self._segments(segments, n, what), front=X_e, n_p=npv,
                    b=_scalars(b, n, "b", names=allnames, first=self._n_strips),
                    J=Jcol, bonded=Lb)
        return self._append_strips(cols, names)

    def _append_strips(self, cols, names):
        n = cols["start"].size
        self._strips.append(cols)
        self.strip_names.extend(names)
        ids = np.arange(self._n_strips, self._n_strips + n)
        self._n_strips += n
        return ids

    def _columns(self):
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
    def strips(self):
        """The strips as read-only :class:`Strip` records (for small scenes)."""
        c = self._columns()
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
    def peeling_strips(self):
        """Ids of the peeling strips, in the order they were added."""
        c = self._columns()
        return [] if c is None else np.nonzero(c["end"] < 0)[0].tolist()

    # -- boundary conditions ------------------------------------------------
    def prescribe(self, node, u, history=None):
        """Prescribe the total displacement ``u`` of ``node`` over the load path.

        Components given as ``None`` stay free.  ``history`` is an optional
        piecewise-linear amplitude ``[(0, 0), (t1, f1), ...]``: the
        displacement at path parameter ``t`` is ``u * f(t)``; the default is a
        straight ramp from 0 at ``t = 0`` to ``u`` at ``t = 1``.
        """
        what = f"prescribe(node {show(node)})"
        if isinstance(node, (bool, np.bool_)) or not isinstance(node, (int, np.integer)):
            raise SceneError(f"{what}: node id must be an integer, got {show(node)}")
        node = int(self._check_nodes(np.array([node]), lambda i: what)[0])
        uu = _vector(u, f"{what}: u", allow_none=True)
        h = _history(history, what)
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

    def fix(self, node):
        """Hold ``node`` in place (all three components)."""
        self.prescribe(node, [0.0, 0.0, 0.0])

    # -- helpers ------------------------------------------------------------
    def _scale(self, extra=None):
        X = self.X
        if extra is not None:
            X = np.hstack((X, extra))
        if X.size == 0:
            return 1.0
        return max(1.0, float(np.max(np.abs(X - self.substrate_point[:, None]))))

    def _check_scales(self, c, peel_strip, J_start):
        """Refuse what double precision cannot compute: forces ``E A`` (and
        ``J b``) beyond ``FORCE_RANGE`` (their squares would overflow), and
        peeling strips so stiff that the elastic strain at which they peel,
        ``J b / (E A)``, is below ``MIN_PEEL_STRAIN``."""
        def what(i):
            return _label("strip", int(i), self.strip_names)
        lo, hi = FORCE_RANGE
        with np.errstate(over="ignore", under="ignore"):
            EA = c["E"] * c["A"]
            Jb = J_start * c["b"][peel_strip]
        bad = np.nonzero(~((EA >= lo) & (EA <= hi)))[0]
        if bad.size:
            i = bad[0]
            raise SceneError(f"{what(i)}: E A = {EA[i]:.3g} is outside the range this "
                             f"solver computes in ({lo:g} .. {hi:g}); rescale the units")
        bad = np.nonzero((Jb > hi) | ((Jb > 0) & (Jb < lo)))[0]
        if bad.size:
            i = bad[0]
            raise SceneError(f"{what(peel_strip[i])}: J b = {Jb[i]:.3g} is outside the "
                             f"range this solver computes in ({lo:g} .. {hi:g}); "
                             "rescale the units")
        with np.errstate(over="ignore", under="ignore", divide="ignore"):
            strain = Jb / EA[peel_strip]
        bad = np.nonzero((Jb > 0) & (strain < MIN_PEEL_STRAIN))[0]
        if bad.size:
            i = bad[0]
            raise SceneError(f"{what(peel_strip[i])}: J b / (E A) = {strain[i]:.3g}: the "
                             "elastic strain at which it peels is below what double "
                             f"precision resolves (>= {MIN_PEEL_STRAIN:g}); the strip is "
                             "inextensible for the solver: use a smaller E A or a "
                             "larger J b")

    # -- compile ------------------------------------------------------------
    def compile(self):
        """Validate and flatten the scene into a :class:`Model` (vectorized)."""
        from skfem import Basis, ElementLineP1, ElementVector

        from .adhesion import Adhesion
        from .mesh import MeshLine3D

        if self._n_nodes == 0:
            raise SceneError("the scene has no nodes")
        if self._n_strips == 0:
            raise SceneError("the scene has no strips")
        if not self.prescribed:
            raise SceneError("no node is prescribed: displacement control needs "
                             "at least one prescribed node (use prescribe or fix)")
        X_user = self.X
        nu = X_user.shape[1]
        height = (X_user - self.substrate_point[:, None]).T @ self.substrate_normal
        below = np.nonzero(height < -self.tol * self._scale())[0]
        if below.size:
            i = below[0]
            raise SceneError(f"{_label('node', i, self.node_names)} is below the "
                             f"substrate (height {height[i]:.3g})")
        c = self._columns()
        ns = self._n_strips
        peel = c["end"] < 0
        npeel = int(peel.sum())
        peel_strip = np.nonzero(peel)[0]
        front_node = nu + np.arange(npeel)
        end = c["end"].copy()
        end[peel_strip] = front_node
        Xa = X_user[:, c["start"]]
        Xb = np.where(peel[None], c["front"], X_user[:, np.maximum(c["end"], 0)])
        k = c["segments"]
        # elements: strip i has k_i segments, its interior nodes numbered in order
        nel = int(k.sum())
        limits.require(limits.compile_estimate(nel, nu + npeel + nel - ns),
                       f"the scene ({nel:,} elements in {ns:,} strips)",
                       "use fewer segments")
        elem_strip = np.repeat(np.arange(ns), k)
        first = np.concatenate(([0], np.cumsum(k)[:-1]))
        elem_segment = np.arange(nel) - first[elem_strip]
        n_int = k - 1
        int_first = nu + npeel + np.concatenate(([0], np.cumsum(n_int)[:-1]))
        # interior node j of strip i (1 <= j <= k_i - 1) gets int_first[i] + j - 1
        seg = elem_segment
        ks = k[elem_strip]
        t0 = np.where(seg == 0, c["start"][elem_strip], int_first[elem_strip] + seg - 1)
        t1 = np.where(seg == ks - 1, end[elem_strip], int_first[elem_strip] + seg)
        int_strip = np.repeat(np.arange(ns), n_int)
        int_j = np.arange(int(n_int.sum())) - (int_first[int_strip] - nu - npeel) + 1
        frac = int_j / k[int_strip]
        X_int = Xa[:, int_strip] + (Xb - Xa)[:, int_strip] * frac
        X = np.ascontiguousarray(np.hstack((X_user, c["front"][:, peel_strip], X_int)))
        t = np.vstack((t0, t1)).astype(np.int64)
        L = np.sqrt(np.sum((Xb - Xa) ** 2, axis=0))
        l0 = (L / k)[elem_strip]
        mesh = MeshLine3D(X, t.astype(np.int32))
        dof = Basis(mesh, ElementVector(ElementLineP1(), dim=3)).nodal_dofs
        nnodes = X.shape[1]

        # prescribed DOFs
        pd, pu, ph_id, hists = [], [], [], []
        for node, (u, h) in self.prescribed.items():
            comps = np.nonzero(~np.isnan(u))[0]
            if comps.size == 0:
                continue
            hists.append(h)
            pd.extend(dof[comps, node])
            pu.extend(u[comps])
            ph_id.extend([len(hists) - 1] * comps.size)
        if not pd:
            raise SceneError("no displacement component is prescribed")
        pd = np.array(pd, dtype=np.int64)
        order = np.argsort(pd)
        fixed = np.zeros(3 * nnodes, bool)
        fixed[pd] = True
        fixed[dof[:, front_node].ravel()] = True
        free = np.nonzero(~fixed)[0]
        t_end = max(h[0, -1] for h in hists)
        Jcol = c["J"][peel_strip]
        J_start = np.array([j.value_and_slope(np.zeros(1))[0][0] if hasattr(j, "J")
                            else j for j in Jcol], dtype=float) if Jcol.dtype == object \
            else Jcol.astype(float)
        self._check_scales(c, peel_strip, J_start)
        last = first + k - 1
        model = Model(
            scene=self, mesh=mesh, X=X, t=t, l0=l0,
            E=c["E"][elem_strip], A=c["A"][elem_strip],
            elem_strip=elem_strip, elem_segment=elem_segment,
            peel_elem=last[peel_strip], peel_strip=peel_strip,
            front_node=front_node, X_e=c["front"][:, peel_strip].copy(),
            n_p=c["n_p"][:, peel_strip].copy(), b=c["b"][peel_strip].copy(),
            J=J_start, adhesion=Adhesion(Jcol, c["b"][peel_strip]),
            bonded=c["bonded"][peel_strip].copy(),
            dof=dof, presc_dofs=pd[order], presc_u=np.array(pu)[order],
            presc_hist=hists, presc_hist_id=np.array(ph_id)[order],
            free_dofs=free, n_user_nodes=nu, t_end=float(t_end),
            substrate_point=self.substrate_point,
            substrate_normal=self.substrate_normal,
            strip_names=list(self.strip_names), node_names=list(self.node_names))
        _check_mechanisms(model)
        return model


def _check_mechanisms(model):
    """Refuse free nodes that nothing can hold: isolated, dangling or floating."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = model.nnodes
    degree = np.bincount(model.t.ravel(), minlength=n)
    is_presc = np.zeros(model.dof.size, bool)
    is_presc[model.presc_dofs] = True
    presc_any = is_presc[model.dof].any(axis=0)
    presc_all = is_presc[model.dof].all(axis=0)
    anchored = presc_any.copy()
    anchored[model.front_node] = True
    user = np.arange(model.n_user_nodes)
    lonely = user[(degree[user] == 0) & ~anchored[user]]
    if lonely.size:
        raise SceneError(f"{model.describe_node(lonely[0])} is connected to no strip "
                         "and not prescribed: it is a mechanism")
    is_front = np.zeros(n, bool)
    is_front[model.front_node] = True
    dangling = np.nonzero((degree == 1) & ~presc_all & ~is_front)[0]
    if dangling.size:
        raise SceneError(f"{model.describe_node(dangling[0])} is held by a single "
                         "strip and not fully prescribed: it is a mechanism "
                         "(a tension-only strip cannot hold it sideways)")
    g = coo_matrix((np.ones(model.nelems), (model.t[0], model.t[1])), shape=(n, n))
    ncomp, labels = connected_components(g, directed=False)
    held = np.zeros(ncomp, bool)
    held[labels[anchored]] = True
    if not held.all():
        bad = np.nonzero(~held[labels] & (degree > 0))[0][0]
        raise SceneError(f"{model.describe_node(bad)} belongs to a group of strips "
                         "that touches no prescribed node and no substrate: "
                         "it is a floating mechanism")
