"""Fixed-pattern sparse assembly of the reduced (free-DOF) tangent.

The sparsity pattern of ``K_ff`` never changes during a solve, so it is built
once and each Newton iteration only refills the CSR ``data`` array:

* every element matrix is ``[[k, -k], [-k, k]]`` with a symmetric 3x3 block
  ``k`` (plus the peel-front term of eq. 26 on the start-start block of
  peeling members);
* the node-diagonal blocks are sums of ``k`` over the elements at a node, one
  sparse incidence product for all nodes;
* the off-diagonal blocks ``-k`` are written straight into their slots (one
  slot per element when no two elements join the same pair of nodes, a
  ``bincount`` otherwise).

Entries that touch prescribed DOFs or peel fronts are dropped when the pattern
is built (static condensation of the known DOFs).
"""
import numpy as np
from scipy.sparse import csr_matrix

_KI, _KJ = np.divmod(np.arange(9), 3)


class Pattern:
    """CSR pattern of ``K_ff`` for elements ``t`` and free DOFs ``free``."""

    def __init__(self, t, dof, free, ndofs):
        nel = t.shape[1]
        nnodes = dof.shape[1]
        reduced = np.full(ndofs, -1, dtype=np.int64)
        reduced[free] = np.arange(free.size)
        self.n = n = free.size
        self.reduced = reduced
        # diagonal blocks: entries (i, j) of node v, kept when both DOFs free
        rd = reduced[dof]                                     # (3, nnodes)
        drow = rd[_KI]                                        # (9, nnodes)
        dcol = rd[_KJ]
        dkeep = np.nonzero(((drow >= 0) & (dcol >= 0)).ravel())[0]
        # off-diagonal blocks of every element: (s, e) and (e, s)
        rs, re = rd[:, t[0]], rd[:, t[1]]                     # (3, nel)
        orow = np.concatenate((rs[_KI], re[_KI]), axis=1)     # (9, 2 nel)
        ocol = np.concatenate((re[_KJ], rs[_KJ]), axis=1)
        okeep = np.nonzero(((orow >= 0) & (ocol >= 0)).ravel())[0]
        rows = np.concatenate((drow.ravel()[dkeep], orow.ravel()[okeep]))
        cols = np.concatenate((dcol.ravel()[dkeep], ocol.ravel()[okeep]))
        key = rows * n + cols
        uniq, slot = np.unique(key, return_inverse=True)
        self.nnz = uniq.size
        r, c = np.divmod(uniq, n)
        self.indices = c.astype(np.int32 if n < 2**31 else np.int64)
        self.indptr = np.concatenate(([0], np.cumsum(np.bincount(r, minlength=n))))
        self.dkeep = dkeep
        # source of each kept off-diagonal entry in k.reshape(9, nel): the
        # (s, e) and (e, s) blocks are both -k (k is symmetric)
        self.osrc = (okeep // (2 * nel)) * nel + (okeep % (2 * nel)) % nel
        self.dslot, self.oslot = slot[:dkeep.size], slot[dkeep.size:]
        self.odirect = np.unique(self.oslot).size == self.oslot.size and not np.any(
            np.isin(self.oslot, self.dslot))
        if self.odirect:       # every slot has one source: data = source[perm]
            self.perm = np.empty(self.nnz, dtype=np.int64)
            self.perm[self.dslot] = dkeep
            self.perm[self.oslot] = 9 * nnodes + self.osrc
        # node-element incidence: diagonal blocks = k summed over both ends
        from scipy.sparse import coo_matrix
        self.incidence = coo_matrix(
            (np.ones(2 * nel), (np.concatenate((t[0], t[1])), np.tile(np.arange(nel), 2))),
            shape=(nnodes, nel)).tocsr()
        self.t0 = t[0]
        self.nnodes = nnodes
        # slot of each diagonal entry, and of the transposed entry of each slot
        rows_of_slot = r
        self.diag_pos = np.nonzero(rows_of_slot == c)[0]
        tkey = c * n + r
        self.transpose_perm = np.searchsorted(uniq, tkey)

    def with_diagonal(self, K, shift):
        """``K + diag(shift)`` on the same pattern (no entries dropped)."""
        data = K.data.copy()
        data[self.diag_pos] += shift
        return csr_matrix((data, self.indices, self.indptr), shape=K.shape)

    def symmetric_part(self, K):
        """``(K + K^T) / 2`` on the same (structurally symmetric) pattern."""
        data = 0.5 * (K.data + K.data[self.transpose_perm])
        return csr_matrix((data, self.indices, self.indptr), shape=K.shape)

    def matrix(self, k, ss_extra=None, elems=None):
        """Assemble ``K_ff`` from symmetric 3x3 blocks ``k`` (3, 3, nelems).

        ``ss_extra`` (3, 3, len(elems)) is added to the start-start block of
        the elements ``elems`` (the peel-front correction of eq. 26).
        """
        k9 = k.reshape(9, -1)
        diag = (self.incidence @ k9.T).T                       # (9, nnodes)
        if ss_extra is not None and len(elems):
            ex = ss_extra.reshape(9, -1)
            nodes = self.t0[elems]
            for i in range(9):                                 # 9 entries, not members
                diag[i] += np.bincount(nodes, ex[i], minlength=self.nnodes)
        if self.odirect:
            data = np.concatenate((diag.ravel(), -k9.ravel()))[self.perm]
        else:
            dvals = diag.ravel()[self.dkeep]
            ovals = -k9.ravel()[self.osrc]
            data = np.bincount(np.concatenate((self.dslot, self.oslot)),
                               weights=np.concatenate((dvals, ovals)), minlength=self.nnz)
        return csr_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))
