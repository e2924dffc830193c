"""Line meshes embedded in 3-D for scikit-fem.

scikit-fem 12's :class:`skfem.MeshLine1` assumes its points live on the real
line: with 3-D points its affine mapping is built from the first coordinate
only and every basis on it silently integrates garbage.  ``MeshLine3D`` keeps
the reference element ``[0, 1]`` and maps it onto a straight segment in R^3,

    x(X) = x_0 + (x_1 - x_0) X,        DF = x_1 - x_0 (a 3 x 1 matrix),

with the length ``|DF|`` as the measure and the Moore-Penrose inverse
``DF^T / |DF|^2`` as ``invDF``, so gradients come out as tangential
derivatives ``d/ds`` along the strip.  Everything else (DOF numbering,
``refined()``, ``Mesh.save``, assembly, ``condense``/``solve``) is scikit-fem's.
``MeshLine3D.load`` reads one back; so does ``skfem.Mesh.load`` once this module
is imported (scikit-fem 12 alone would return a MeshLine1 of the
x-coordinates: silently another mesh).
"""
from dataclasses import dataclass

import numpy as np
from skfem.mapping import Mapping
from skfem.mesh import MeshLine1


class MappingLine3D(Mapping):
    """Affine map of the reference line onto straight segments in R^3."""

    def __init__(self, mesh, tind=None):
        self.mesh = mesh
        self.tind = tind
        self.dim = 1  # reference dimension
        t = mesh.t if tind is None else mesh.t[:, tind]
        self.b = mesh.p[:, t[0]]                    # (3, nt)
        self.A = (mesh.p[:, t[1]] - self.b)[:, None]  # (3, 1, nt)
        self.length = np.sqrt(np.sum(self.A[:, 0] ** 2, axis=0))  # (nt,)

    def _sel(self, arr, tind):
        if tind is None or self.tind is not None:
            return arr
        return arr[..., tind]

    def F(self, X, tind=None):
        A, b = self._sel(self.A, tind), self._sel(self.b, tind)
        if X.ndim == 2:                       # (1, nqp)
            return b[:, :, None] + A[:, 0, :, None] * X[0][None, None, :]
        return b[:, :, None] + A[:, 0, :, None] * X[0][None]  # (1, nt, nqp)

    def invF(self, x, tind=None):
        A, b = self._sel(self.A, tind), self._sel(self.b, tind)
        L2 = np.sum(A[:, 0] ** 2, axis=0)
        y = x - b[:, :, None]
        return (np.einsum('ik,ikl->kl', A[:, 0], y) / L2[:, None])[None]

    def detDF(self, X, tind=None):
        L = self._sel(self.length, tind)
        return np.tile(L, (X.shape[-1], 1)).T

    def DF(self, X, tind=None):
        A = self._sel(self.A, tind)
        return np.repeat(A[..., None], X.shape[-1], axis=-1)

    def invDF(self, X, tind=None):
        A = self._sel(self.A, tind)
        L2 = np.sum(A[:, 0] ** 2, axis=0)
        inv = np.transpose(A, (1, 0, 2)) / L2          # (1, 3, nt)
        return np.repeat(inv[..., None], X.shape[-1], axis=-1)

    def G(self, X, find=None):
        facets = self.mesh.facets if find is None else self.mesh.facets[:, find]
        pts = self.mesh.p[:, facets[0]]                  # (3, nf)
        return np.repeat(pts[:, :, None], X.shape[-1], axis=-1)

    def detDG(self, X, find=None):
        nf = self.mesh.facets.shape[1] if find is None else len(find)
        return np.ones((nf, X.shape[-1]))

    def normals(self, X, tind, find, t2f):
        """Outward unit tangents at the end points of the elements ``tind``."""
        t = self.mesh.t[:, tind]
        tangent = self.mesh.p[:, t[1]] - self.mesh.p[:, t[0]]
        tangent = tangent / np.sqrt(np.sum(tangent ** 2, axis=0))
        sign = np.where(t2f[1, tind] == find, 1.0, -1.0)
        return np.repeat((tangent * sign)[:, :, None], X.shape[-1], axis=-1)


@dataclass(repr=False)
class MeshLine3D(MeshLine1):
    """A mesh of straight two-node line elements with points in R^3.

    ``doflocs`` is ``(3, nnodes)``, ``t`` is ``(2, nelems)``; element node
    order is kept (``t[0]`` is the start node, ``t[1]`` the end node).

    Examples
    --------
    Two segments in 3-D; scikit-fem integrates along them:

    >>> import numpy as np
    >>> from skfem import Basis, ElementLineP1, Functional, asm
    >>> m = MeshLine3D(np.array([[0.0, 3.0, 3.0], [0.0, 4.0, 4.0], [0.0, 0.0, 2.0]]),
    ...                np.array([[0, 1], [1, 2]]))
    >>> m.lengths().tolist()
    [5.0, 2.0]
    >>> float(asm(Functional(lambda w: 1.0 + 0.0 * w.x[0]), Basis(m, ElementLineP1())))
    7.0
    """

    sort_t: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.doflocs.shape[0] != 3:
            raise ValueError("MeshLine3D needs points shaped (3, nnodes), got "
                             f"{self.doflocs.shape}")

    def _mapping(self):
        if not hasattr(self, '_cached_mapping'):
            self._cached_mapping = MappingLine3D(self)
        return self._cached_mapping

    def param(self) -> float:
        """Length of the longest element."""
        return float(np.max(self.lengths()))

    def lengths(self) -> np.ndarray:
        """Element lengths, shape ``(nelems,)``."""
        d = self.p[:, self.t[1]] - self.p[:, self.t[0]]
        return np.sqrt(np.sum(d ** 2, axis=0))

    def element_finder(self, mapping=None):
        raise NotImplementedError("point location is not defined on a line "
                                  "mesh embedded in 3-D")

    @staticmethod
    def strip_extra_coordinates(p):
        return p

    def __mul__(self, other):
        raise NotImplementedError("tensor products of embedded line meshes "
                                  "are not defined")

    @classmethod
    def load(cls, filename, **kwargs) -> "MeshLine3D":
        """Read the points and 'line' cells of any file meshio can read."""
        from .vtk import read_mesh

        return cls.from_meshio(read_mesh(filename, **kwargs), str(filename))

    @classmethod
    def from_meshio(cls, m, what: str = "mesh") -> "MeshLine3D":
        """The points (padded to 3-D) and 'line' cells of a ``meshio.Mesh``."""
        lines = [c.data for c in m.cells if c.type == "line"]
        if not lines:
            raise ValueError(f"{what}: no 'line' cells to build a MeshLine3D")
        pts = np.zeros((3, m.points.shape[0]))
        pts[:m.points.shape[1]] = m.points.T
        return cls(pts, np.vstack(lines).T)


def _register_with_skfem_io():
    """Let ``Mesh.save`` (skfem.io.meshio) write MeshLine3D as meshio 'line',
    and ``skfem.Mesh.load`` read a line mesh whose points leave the x-axis
    back as a MeshLine3D (scikit-fem 12 would keep only their x-coordinates
    in a MeshLine1: silently another mesh)."""
    from skfem.io import meshio as skfem_meshio

    skfem_meshio.TYPE_MESH_MAPPING.setdefault(MeshLine3D, "line")
    original = skfem_meshio.from_meshio
    if getattr(original, "_keeps_3d_lines", False):
        return

    def from_meshio(m, out=None, *args, **kwargs):
        cells = m.cells_dict
        if (kwargs.get("force_meshio_type") in (None, "line") and "line" in cells
                and set(cells) <= {"line", "vertex"} and m.points.ndim == 2
                and m.points.shape[1] > 1 and np.any(m.points[:, 1:] != 0)):
            mesh = MeshLine3D.from_meshio(m)
            if out is not None:
                for i, field in enumerate(out):
                    out[i] = getattr(m, field)
            return mesh
        return original(m, out, *args, **kwargs)

    from_meshio._keeps_3d_lines = True
    from_meshio.__doc__ = original.__doc__
    skfem_meshio.from_meshio = from_meshio


_register_with_skfem_io()
