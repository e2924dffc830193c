"""Fixed-pattern sparse assembly of the reduced (free-DOF) tangent.

The sparsity pattern of ``K_ff`` never changes during a solve, so it is built
once: every entry of every element matrix gets the index of its slot in the
CSR data array, and each Newton iteration only refills ``data`` with one
``np.bincount``.  Entries that touch prescribed DOFs or peel fronts are
dropped at build time (static condensation of the known DOFs).
"""
import numpy as np
from scipy.sparse import csr_matrix

# element matrix [[k, -k], [-k, k]] on (start xyz, end xyz): block of each entry
_I, _J = np.meshgrid(np.arange(6), np.arange(6), indexing="ij")
_I, _J = _I.ravel(), _J.ravel()
_SIGN = np.where((_I // 3) == (_J // 3), 1.0, -1.0)
_KI, _KJ = _I % 3, _J % 3
_SS = (_I < 3) & (_J < 3)          # start-start block entries


class Pattern:
    """CSR pattern of ``K_ff`` for elements ``t`` and free DOFs ``free``."""

    def __init__(self, t, dof, free, ndofs):
        reduced = np.full(ndofs, -1, dtype=np.int64)
        reduced[free] = np.arange(free.size)
        self.n = free.size
        edofs = np.vstack((dof[:, t[0]], dof[:, t[1]]))       # (6, nelems)
        rows = reduced[edofs[_I]]                              # (36, nelems)
        cols = reduced[edofs[_J]]
        keep = (rows >= 0) & (cols >= 0)
        self.keep = np.nonzero(keep.ravel())[0]
        key = rows.ravel()[self.keep] * self.n + cols.ravel()[self.keep]
        uniq, self.slot = np.unique(key, return_inverse=True)
        self.nnz = uniq.size
        r, c = np.divmod(uniq, self.n)
        self.indices = c.astype(np.int32 if self.n < 2**31 else np.int64)
        self.indptr = np.concatenate(([0], np.cumsum(np.bincount(r, minlength=self.n))))
        self.reduced = reduced

    def matrix(self, k, ss_extra=None, elems=None):
        """Assemble ``K_ff`` from 3x3 blocks ``k`` (3, 3, nelems).

        ``ss_extra`` (3, 3, len(elems)) is added to the start-start block of
        the elements ``elems`` (the peel-front correction of eq. 26).
        """
        vals = _SIGN[:, None] * k[_KI, _KJ]                    # (36, nelems)
        if ss_extra is not None and len(elems):
            vals[np.ix_(np.nonzero(_SS)[0], elems)] += ss_extra[_KI[_SS], _KJ[_SS]]
        data = np.bincount(self.slot, weights=vals.ravel()[self.keep],
                           minlength=self.nnz)
        return csr_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))
