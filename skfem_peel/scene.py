"""Scene description: nodes, strips, substrate and prescribed displacements.

A :class:`Scene` is what users build; :meth:`Scene.compile` validates it and
turns it into a :class:`Model`, the flat arrays (shaped ``(dim, n)`` as in
scikit-fem) that the kernels work on.  Node ids returned by
:meth:`Scene.add_node` are the first mesh nodes; peel fronts and the interior
nodes of strips with ``segments > 1`` are appended after them.
"""
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .errors import SceneError


def _vector(value, what, allow_none=False):
    """A finite 3-vector, or a clear error naming ``what``."""
    try:
        items = list(value)
    except TypeError:
        raise SceneError(f"{what}: expected 3 numbers, got {value!r}") from None
    if len(items) != 3:
        raise SceneError(f"{what}: expected 3 components, got {len(items)}")
    out = np.full(3, np.nan)
    for i, v in enumerate(items):
        if v is None and allow_none:
            continue
        try:
            out[i] = float(v)
        except (TypeError, ValueError):
            raise SceneError(f"{what}: component {i} is not a number: {v!r}") from None
        if not np.isfinite(out[i]):
            raise SceneError(f"{what}: component {i} is {v!r}; it must be finite")
    return out


def _scalar(value, what, positive=True, allow_zero=False):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise SceneError(f"{what}: not a number: {value!r}") from None
    if not np.isfinite(v):
        raise SceneError(f"{what} = {value!r}; it must be finite")
    if positive and (v < 0 or (v == 0 and not allow_zero)):
        raise SceneError(f"{what} = {v:g}; it must be "
                         f"{'non-negative' if allow_zero else 'positive'}")
    return v


def _history(history, what):
    """Piecewise-linear amplitude as ``(2, k)`` array of (path parameter, factor)."""
    if history is None:                       # straight ramp t in [0, 1]
        return np.array([[0.0, 1.0], [0.0, 1.0]])
    try:
        h = np.asarray(history, dtype=float)
    except (TypeError, ValueError):
        raise SceneError(f"{what}: history must be a list of (t, factor) pairs") from None
    if h.ndim != 2 or h.shape[1] != 2 or h.shape[0] < 2:
        raise SceneError(f"{what}: history must be a list of at least two "
                         f"(t, factor) pairs, got shape {h.shape}")
    if not np.all(np.isfinite(h)):
        raise SceneError(f"{what}: history contains NaN or inf")
    if h[0, 0] != 0.0 or h[0, 1] != 0.0:
        raise SceneError(f"{what}: history must start at (0, 0), got {tuple(h[0])}")
    if np.any(np.diff(h[:, 0]) <= 0):
        raise SceneError(f"{what}: history times must increase strictly")
    return h.T.copy()


@dataclass
class Strip:
    """One strip as the user described it (an ordinary or a peeling member)."""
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
    presc_hist: list             # per prescribed DOF: (2, k) amplitude table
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
        node = int(np.nonzero(self.dof == dof)[1][0])
        comp = "xyz"[int(np.nonzero(self.dof == dof)[0][0])]
        return f"{self.describe_node(node)} ({comp})"

    def describe_node(self, node):
        node = int(node)
        if node < self.n_user_nodes:
            nm = self.node_names[node]
            return f"node {node}" + (f" '{nm}'" if nm else "")
        hit = np.nonzero(self.front_node == node)[0]
        if hit.size:
            return f"peel front of {self.describe_strip(self.peel_strip[hit[0]])}"
        el = np.nonzero((self.t[0] == node) | (self.t[1] == node))[0][0]
        return f"interior node of {self.describe_strip(self.elem_strip[el])}"

    def describe_strip(self, s):
        s = int(s)
        nm = self.strip_names[s]
        return f"strip {s}" + (f" '{nm}'" if nm else "")

    def describe_elem(self, el):
        el = int(el)
        return (f"{self.describe_strip(self.elem_strip[el])} segment "
                f"{int(self.elem_segment[el])}")


class Scene:
    """A network of thin elastic strips over a rigid substrate plane.

    Parameters
    ----------
    substrate_point, substrate_normal
        The substrate is the plane through ``substrate_point`` with unit normal
        ``substrate_normal`` (default z = 0, normal +z); the strips live on its
        positive side.
    tol
        Geometric tolerance (relative to the scene size) for "on the substrate"
        and "tangent to the substrate".
    """

    def __init__(self, substrate_point=(0.0, 0.0, 0.0),
                 substrate_normal=(0.0, 0.0, 1.0), tol=1e-9):
        self.nodes = []
        self.node_names = []
        self.strips = []
        self.prescribed = {}      # node -> (u with NaN for free comps, history)
        self.tol = _scalar(tol, "tol")
        self.set_substrate(substrate_point, substrate_normal)

    # -- building -----------------------------------------------------------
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
        what = f"node {len(self.nodes)}" + (f" '{name}'" if name else "")
        self.nodes.append(_vector(X, f"{what} position"))
        self.node_names.append(name)
        return len(self.nodes) - 1

    def _check_node(self, node, what):
        if isinstance(node, (bool, np.bool_)) or not isinstance(node, (int, np.integer)):
            raise SceneError(f"{what}: node id must be an integer, got {node!r}")
        if not 0 <= node < len(self.nodes):
            raise SceneError(f"{what}: unknown node id {node} (the scene has "
                             f"{len(self.nodes)} nodes)")
        return int(node)

    def _segments(self, segments, what):
        if isinstance(segments, (bool, np.bool_)) or not isinstance(
                segments, (int, np.integer)) or segments < 1:
            raise SceneError(f"{what}: segments must be a positive integer, "
                             f"got {segments!r}")
        return int(segments)

    def add_strip(self, a, b, E, A, segments=1, name=None):
        """Add an ordinary (non-peeling) strip between nodes ``a`` and ``b``."""
        sid = len(self.strips)
        what = f"strip {sid}" + (f" '{name}'" if name else "")
        a, b = self._check_node(a, what), self._check_node(b, what)
        if a == b:
            raise SceneError(f"{what}: both ends are node {a}")
        if np.linalg.norm(self.nodes[b] - self.nodes[a]) <= self.tol * self._scale():
            raise SceneError(f"{what}: zero length (nodes {a} and {b} coincide)")
        self.strips.append(Strip(a, b, _scalar(E, f"{what}: E"),
                                 _scalar(A, f"{what}: A"),
                                 self._segments(segments, what),
                                 "" if name is None else str(name)))
        return sid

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
        sid = len(self.strips)
        what = f"strip {sid}" + (f" '{name}'" if name else "")
        node = self._check_node(node, what)
        X_e = _vector(front, f"{what}: front")
        n_p = _vector(n_p, f"{what}: n_p")
        norm = np.linalg.norm(n_p)
        if norm == 0:
            raise SceneError(f"{what}: n_p is the zero vector")
        n_p = n_p / norm
        scale = self._scale(X_e)
        if abs(np.dot(X_e - self.substrate_point, self.substrate_normal)) > self.tol * scale:
            raise SceneError(f"{what}: front {X_e.tolist()} is not on the substrate "
                             f"(distance {np.dot(X_e - self.substrate_point, self.substrate_normal):.3g})")
        if abs(np.dot(n_p, self.substrate_normal)) > 1e-9:
            raise SceneError(f"{what}: n_p {n_p.tolist()} is not tangent to the "
                             f"substrate (n_p . normal = {np.dot(n_p, self.substrate_normal):.3g})")
        if np.linalg.norm(X_e - self.nodes[node]) <= self.tol * scale:
            raise SceneError(f"{what}: zero length (node {node} sits on its front)")
        from .adhesion import Profile

        if isinstance(J, Profile):
            Jv = J
        elif np.ndim(J) == 0 or isinstance(J, str):
            Jv = _scalar(J, f"{what}: J", allow_zero=True)
        else:
            Jv = Profile(J, f"{what}: J")
        Lb = np.inf if bonded_length is None else _scalar(bonded_length,
                                                           f"{what}: bonded_length")
        self.strips.append(Strip(node, None, _scalar(E, f"{what}: E"),
                                 _scalar(A, f"{what}: A"),
                                 self._segments(segments, what),
                                 "" if name is None else str(name), X_e, n_p,
                                 _scalar(b, f"{what}: b"), Jv, Lb))
        return sid

    def prescribe(self, node, u, history=None):
        """Prescribe the total displacement ``u`` of ``node`` over the load path.

        Components given as ``None`` stay free.  ``history`` is an optional
        piecewise-linear amplitude ``[(t0=0, 0), (t1, f1), ...]``: the
        displacement at path parameter ``t`` is ``u * f(t)``; the default is a
        straight ramp from 0 at ``t = 0`` to ``u`` at ``t = 1``.
        """
        what = f"prescribe(node {node})"
        node = self._check_node(node, what)
        uu = _vector(u, f"{what}: u", allow_none=True)
        h = _history(history, what)
        if node in self.prescribed:
            u_old, h_old = self.prescribed[node]
            both = ~np.isnan(u_old) & ~np.isnan(uu)
            same_hist = h_old.shape == h.shape and np.allclose(h_old, h)
            if np.any(both) and (not np.allclose(u_old[both], uu[both]) or not same_hist):
                raise SceneError(f"node {node} is prescribed twice with different "
                                 f"values: {u_old.tolist()} and {uu.tolist()}")
            if not same_hist and np.any(~np.isnan(uu)):
                raise SceneError(f"node {node} is prescribed twice with different "
                                 "histories")
            uu = np.where(np.isnan(uu), u_old, uu)
        self.prescribed[node] = (uu, h)

    def fix(self, node):
        """Hold ``node`` in place (all three components)."""
        self.prescribe(node, [0.0, 0.0, 0.0])

    # -- helpers ------------------------------------------------------------
    def _scale(self, *extra):
        pts = list(self.nodes) + list(extra)
        if not pts:
            return 1.0
        P = np.array(pts)
        return max(1.0, float(np.max(np.abs(P - self.substrate_point))))

    @property
    def peeling_strips(self):
        """Ids of the peeling strips, in the order they were added."""
        return [i for i, s in enumerate(self.strips) if s.peeling]

    # -- compile ------------------------------------------------------------
    def compile(self):
        """Validate and flatten the scene into a :class:`Model`."""
        from skfem import Basis, ElementLineP1, ElementVector

        from .adhesion import Adhesion
        from .mesh import MeshLine3D

        if not self.nodes:
            raise SceneError("the scene has no nodes")
        if not self.strips:
            raise SceneError("the scene has no strips")
        if not self.prescribed:
            raise SceneError("no node is prescribed: displacement control needs "
                             "at least one prescribed node (use prescribe or fix)")
        scale = self._scale()
        nu = len(self.nodes)
        X_user = np.array(self.nodes).T
        height = (X_user - self.substrate_point[:, None]).T @ self.substrate_normal
        below = np.nonzero(height < -self.tol * scale)[0]
        if below.size:
            i = below[0]
            raise SceneError(f"{self._node_label(i)} is below the substrate "
                             f"(height {height[i]:.3g})")

        # node numbering: user nodes, then fronts, then strip-interior nodes
        npeel = sum(s.peeling for s in self.strips)
        points = [X_user, np.zeros((3, npeel))]
        next_node = nu + npeel
        starts, ends, l0s, Es, As, est, eseg = [], [], [], [], [], [], []
        peel_elem, peel_strip, front_node = [], [], []
        X_e, n_p, bs, Js, Lbs = [], [], [], [], []
        ip = 0
        for sid, s in enumerate(self.strips):
            Xa = self.nodes[s.start]
            if s.peeling:
                end = nu + ip
                Xb = s.front
                points[1][:, ip] = Xb
            else:
                end, Xb = s.end, self.nodes[s.end]
            k = s.segments
            frac = np.arange(1, k) / k
            interior = Xa[:, None] + (Xb - Xa)[:, None] * frac[None]
            ids = np.arange(next_node, next_node + k - 1)
            next_node += k - 1
            points.append(interior)
            chain = np.concatenate(([s.start], ids, [end]))
            e0 = sum(len(c) for c in starts)   # first element of this strip
            starts.append(chain[:-1])
            ends.append(chain[1:])
            L = np.linalg.norm(Xb - Xa)
            l0s.append(np.full(k, L / k))
            Es.append(np.full(k, s.E))
            As.append(np.full(k, s.A))
            est.append(np.full(k, sid))
            eseg.append(np.arange(k))
            if s.peeling:
                peel_elem.append(e0 + k - 1)
                peel_strip.append(sid)
                front_node.append(end)
                X_e.append(s.front)
                n_p.append(s.n_p)
                bs.append(s.b)
                Js.append(s.J)
                Lbs.append(s.bonded_length)
                ip += 1
        X = np.hstack(points)
        t = np.vstack((np.concatenate(starts), np.concatenate(ends))).astype(np.int64)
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
        front_dofs = dof[:, np.array(front_node, dtype=np.int64)].ravel() if npeel else np.zeros(0, np.int64)
        fixed = np.zeros(3 * nnodes, bool)
        fixed[pd] = True
        fixed[front_dofs] = True
        free = np.nonzero(~fixed)[0]
        t_end = max(h[0, -1] for h in hists)

        model = Model(
            scene=self, mesh=mesh, X=X, t=t, l0=np.concatenate(l0s),
            E=np.concatenate(Es), A=np.concatenate(As),
            elem_strip=np.concatenate(est), elem_segment=np.concatenate(eseg),
            peel_elem=np.array(peel_elem, dtype=np.int64),
            peel_strip=np.array(peel_strip, dtype=np.int64),
            front_node=np.array(front_node, dtype=np.int64),
            X_e=np.array(X_e).T.reshape(3, npeel),
            n_p=np.array(n_p).T.reshape(3, npeel),
            b=np.array(bs, dtype=float),
            J=np.array([j if np.ndim(j) == 0 and not hasattr(j, "J") else j.J[0]
                        for j in Js], dtype=float),
            adhesion=Adhesion(Js, bs), bonded=np.array(Lbs, dtype=float),
            dof=dof, presc_dofs=pd[order], presc_u=np.array(pu)[order],
            presc_hist=hists, presc_hist_id=np.array(ph_id)[order],
            free_dofs=free, n_user_nodes=nu, t_end=float(t_end),
            substrate_point=self.substrate_point,
            substrate_normal=self.substrate_normal,
            strip_names=[s.name for s in self.strips],
            node_names=list(self.node_names))
        _check_mechanisms(model, self)
        return model

    def _node_label(self, i):
        nm = self.node_names[i]
        return f"node {i}" + (f" '{nm}'" if nm else "")


def _check_mechanisms(model, scene):
    """Refuse free nodes that nothing can hold: isolated, dangling or floating."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = model.nnodes
    degree = np.bincount(model.t.ravel(), minlength=n)
    anchored = np.zeros(n, bool)
    anchored[model.front_node] = True
    presc_nodes = np.nonzero(np.isin(model.dof, model.presc_dofs).any(axis=0))[0]
    fully = np.isin(model.dof, model.presc_dofs).all(axis=0)
    anchored[presc_nodes] = True
    user = np.arange(model.n_user_nodes)
    lonely = user[(degree[user] == 0) & ~anchored[user]]
    if lonely.size:
        raise SceneError(f"{model.describe_node(lonely[0])} is connected to no strip "
                         "and not prescribed: it is a mechanism")
    dangling = np.nonzero((degree == 1) & ~fully & ~np.isin(np.arange(n), model.front_node))[0]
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
