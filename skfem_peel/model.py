"""The compiled model: a validated scene as flat arrays the solver reads.

:func:`compile_scene` checks a :class:`~skfem_peel.scene.Scene` (heights,
scales, memory, mechanisms) and lays it out as a :class:`Model`: points
``(3, nnodes)``, connectivity ``(2, nelems)`` and DOF numbering from
scikit-fem (``Basis(MeshLine3D, ElementVector(ElementLineP1(), dim=3))``),
peel data indexed by peeling member.  The solver reads a model, never
writes it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from . import limits
from .errors import SceneError
from .validate import FORCE_RANGE, MIN_PEEL_STRAIN, label

if TYPE_CHECKING:
    from .adhesion import Adhesion
    from .scene import Scene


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
    adhesion: Adhesion           # adhesion.Adhesion: J b along the peel path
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

    def prescribed_nodes(self) -> np.ndarray:
        """Mesh nodes with at least one prescribed component, ascending."""
        return np.nonzero(np.isin(self.dof, self.presc_dofs).any(axis=0))[0]

    def load_node(self) -> int:
        """The load point: the first node with a non-zero prescribed
        displacement (the first prescribed node if every prescribed
        displacement is zero)."""
        node_of = np.empty(self.dof.size, dtype=np.int64)
        node_of[self.dof] = np.broadcast_to(np.arange(self.nnodes), self.dof.shape)
        moving = node_of[self.presc_dofs[self.presc_u != 0]]
        if moving.size:
            return int(moving.min())
        return int(self.prescribed_nodes()[0])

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
            return label("node", node, self.node_names)
        hit = np.nonzero(self.front_node == node)[0]
        if hit.size:
            return f"peel front of {self.describe_strip(self.peel_strip[hit[0]])}"
        el = np.nonzero((self.t[0] == node) | (self.t[1] == node))[0][0]
        return f"interior node of {self.describe_strip(self.elem_strip[el])}"

    def describe_strip(self, s):
        return label("strip", int(s), self.strip_names)

    def describe_elem(self, el):
        el = int(el)
        return (f"{self.describe_strip(self.elem_strip[el])} segment "
                f"{int(self.elem_segment[el])}")


def compile_scene(scene: Scene) -> Model:
    """Validate and flatten ``scene`` into a :class:`Model` (vectorized)."""
    from skfem import ElementLineP1, ElementVector
    from skfem.assembly import Dofs

    from .adhesion import Adhesion
    from .mesh import MeshLine3D

    if scene.n_nodes == 0:
        raise SceneError("the scene has no nodes")
    if scene.n_strips == 0:
        raise SceneError("the scene has no strips")
    if not scene.prescribed:
        raise SceneError("no node is prescribed: displacement control needs "
                         "at least one prescribed node (use prescribe or fix)")
    X_user = scene.X
    nu = X_user.shape[1]
    height = (X_user - scene.substrate_point[:, None]).T @ scene.substrate_normal
    below = np.nonzero(height < -scene.tol * scene.scale())[0]
    if below.size:
        i = below[0]
        raise SceneError(f"{label('node', i, scene.node_names)} is below the "
                         f"substrate (height {height[i]:.3g})")
    c = scene.columns()
    assert c is not None                      # the scene has strips
    ns = scene.n_strips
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
    # one connectivity array, the mesh's (int32 up to 2^31 nodes)
    t = np.vstack((t0, t1)).astype(np.int32 if X.shape[1] < 2**31 - 1 else np.int64)
    del t0, t1
    L = np.sqrt(np.sum((Xb - Xa) ** 2, axis=0))
    l0 = (L / k)[elem_strip]
    mesh = MeshLine3D(X, t)
    t = mesh.t
    # scikit-fem's DOF numbering (what Basis(mesh, element).nodal_dofs holds),
    # without the basis-function values a Basis would evaluate at every element
    dof = Dofs(mesh, ElementVector(ElementLineP1(), dim=3)).nodal_dofs
    nnodes = X.shape[1]

    # prescribed DOFs
    pd_list: list[int] = []
    pu: list[float] = []
    ph_id: list[int] = []
    hists = []
    for node, (u, h) in scene.prescribed.items():
        comps = np.nonzero(~np.isnan(u))[0]
        if comps.size == 0:
            continue
        hists.append(h)
        pd_list.extend(dof[comps, node])
        pu.extend(u[comps])
        ph_id.extend([len(hists) - 1] * comps.size)
    if not pd_list:
        raise SceneError("no displacement component is prescribed")
    pd = np.array(pd_list, dtype=np.int64)
    order = np.argsort(pd)
    fixed = np.zeros(3 * nnodes, bool)
    fixed[pd] = True
    fixed[dof[:, front_node].ravel()] = True
    free = np.nonzero(~fixed)[0]
    t_end = max(h[0, -1] for h in hists)
    peel_cols = index_run(peel_strip)
    Jcol = c["J"][peel_cols]
    J_start = np.array([j.value_and_slope(np.zeros(1))[0][0] if hasattr(j, "J")
                        else j for j in Jcol], dtype=float) if Jcol.dtype == object \
        else Jcol.astype(float)
    _check_scales(scene, c, peel_strip, J_start)
    last = first + k - 1
    b_p = c["b"][peel_cols]
    adhesion = Adhesion(Jcol, b_p)
    if not adhesion.any_profile:
        J_start = adhesion.J_const            # the same numbers: one array
    # one element per strip: the strips' own E and A (shared, never written)
    one = nel == ns
    it = np.int32 if nel < 2**31 - 1 else np.int64
    model = Model(
        scene=scene, mesh=mesh, X=X, t=t, l0=l0,
        E=c["E"] if one else c["E"][elem_strip], A=c["A"] if one else c["A"][elem_strip],
        elem_strip=elem_strip.astype(it), elem_segment=elem_segment.astype(it),
        peel_elem=last[peel_strip].astype(it), peel_strip=peel_strip.astype(it),
        front_node=front_node.astype(it), X_e=_columns(c["front"], peel_cols),
        n_p=_columns(c["n_p"], peel_cols), b=adhesion.b,
        J=J_start, adhesion=adhesion,
        bonded=c["bonded"][peel_cols],
        dof=dof, presc_dofs=pd[order], presc_u=np.array(pu)[order],
        presc_hist=hists, presc_hist_id=np.array(ph_id)[order],
        free_dofs=free.astype(np.int32 if free.size < 2**31 - 1 else np.int64),
        n_user_nodes=nu, t_end=float(t_end),
        substrate_point=scene.substrate_point,
        substrate_normal=scene.substrate_normal,
        strip_names=scene.strip_names, node_names=scene.node_names)
    _check_mechanisms(model)
    return model



def _columns(a: np.ndarray, cols) -> np.ndarray:
    """The columns ``cols`` (a slice or indices, :func:`index_run`) of the
    ``(3, n)`` array ``a``: a view for a slice, else a C-ordered copy (NumPy
    gives column gathers in Fortran order; the compiled kernels then see one
    layout of a copy)."""
    return a[:, cols] if isinstance(cols, slice) else np.ascontiguousarray(a[:, cols])


def index_run(idx: np.ndarray):
    """Strictly increasing indices ``idx`` as a slice when they are one run (then what
    they take is a view, not a copy: the peeling strips of a builder, added in
    one call, share the scene's columns), else ``idx`` itself."""
    if idx.size and idx[-1] - idx[0] + 1 == idx.size:
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


def _check_scales(scene, c, peel_strip, J_start):
    """Refuse what double precision cannot compute: forces ``E A`` (and
    ``J b``) beyond ``FORCE_RANGE`` (their squares would overflow), and
    peeling strips so stiff that the elastic strain at which they peel,
    ``J b / (E A)``, is below ``MIN_PEEL_STRAIN``."""
    def what(i):
        return label("strip", int(i), scene.strip_names)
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
