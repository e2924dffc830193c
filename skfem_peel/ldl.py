"""LDL^T of the reduced tangent, refactorized in part where a few members change.

A taut remodel (:func:`skfem_peel.globalization.line_search`) solves again
with the tangent of the same iterate changed at the few members it models
taut (:meth:`skfem_peel.assembly.Tangent.add_member_blocks`).  In the
up-looking LDL^T factorization row ``k`` of ``L`` (and ``D_k``) depends only
on column ``k`` of the matrix and on the rows of its descendants in the
elimination tree, so such a change alters exactly the rows of the changed
columns and of their ancestors.  On a tree of strips ordered by minimum
degree the elimination tree is the tree of junctions (no fill), and a
change at a few hundred members of a million recomputes a few per cent of
the rows.

:class:`LDL` takes the fill-reducing ordering, the symbolic factorization
and a first numeric factorization from QDLDL (the ``qdldl`` package's
``Solver``, AMD ordering), then factors, refactors in part and solves with
the compiled kernels of :mod:`skfem_peel._kernels` (the ``fast`` extra).  A
numeric factorization of all rows is the same algorithm as QDLDL's; indexed
with unsigned integers it is as fast or a little faster (benchmarks/CHANGELOG.md),
and the pivots ``D`` are at hand (QDLDL's ``factors()`` copies all of ``L``
to give them).
"""
from typing import Optional

import numpy as np
from scipy.sparse import coo_matrix

from . import fast

#: Refactor in part only where at most this fraction of the rows changes
#: (else all rows: the bisections of a partial pass cost more per row).
PARTIAL_MAX = 0.3


def _uindex(n: int):
    """The unsigned type of indices below ``n``."""
    return np.uint32 if n < 2**32 - 1 else np.uint64


class LDL:
    """``L D L^T = A[P][:, P]`` for a symmetric ``A`` given by its upper
    triangle ``U`` (CSC, a fixed pattern): :meth:`update` with new values
    (all rows, or with ``changed`` only the rows those columns reach),
    :meth:`solve`, :meth:`pivots`.  A zero pivot raises ``ValueError``, as
    QDLDL does."""

    def __init__(self, U):
        import qdldl

        first = qdldl.Solver(U, upper=True)        # AMD, symbolic, numeric
        L, D, P = first.factors()
        del first
        n = U.shape[0]
        self.n = n
        # (unsigned indices: the compiled kernels index without wraparound tests)
        self.P = np.ascontiguousarray(P, dtype=np.uint64)
        self.Lp = np.ascontiguousarray(L.indptr, dtype=np.uint64)
        self.Li = np.ascontiguousarray(L.indices, dtype=_uindex(n))
        self.Lx = np.ascontiguousarray(L.data, dtype=float)
        self.D = np.ascontiguousarray(D, dtype=float)
        self.Dinv = 1.0 / self.D
        del L
        counts = np.diff(self.Lp)
        self.parent = np.full(n, -1, dtype=np.int64)   # first row below the diagonal
        has = counts > 0
        self.parent[has] = self.Li[self.Lp[:-1][has].astype(np.int64)]
        # the permuted upper triangle, each entry's position in U.data
        self.pinv = pinv = np.empty(n, dtype=np.int64)    # permuted index of each column
        pinv[self.P] = np.arange(n)
        col = np.repeat(np.arange(n), np.diff(U.indptr))
        a, b = pinv[U.indices], pinv[col]
        r, c = np.minimum(a, b), np.maximum(a, b)
        del a, b, col
        # (SciPy's conversion sorts the entries by column in one counting pass;
        # each entry's value is its position in U.data, exact in float64)
        A = coo_matrix((np.arange(U.nnz, dtype=float), (r, c)), shape=(n, n)).tocsc()
        del r, c
        A.sort_indices()
        self.Ai = np.ascontiguousarray(A.indices, dtype=self.Li.dtype)
        self.Asrc = A.data.astype(np.uint64)
        self.Ap = A.indptr.astype(np.uint64)
        del A
        self._y = np.zeros(n)
        self._x = np.empty(n)              # (the solves' work vector)
        self._flag = np.full(n, -1, dtype=np.int64)
        self._mark = 0
        self._stack = np.empty(n, dtype=np.uint64)
        self._work = np.empty(n, dtype=np.uint64)
        self._nxt = np.empty(n, dtype=np.uint64)
        self.rows_last = n                 # rows the last factorization computed

    def update(self, U, changed: Optional[np.ndarray] = None) -> None:
        """Factorize ``U``'s values (the pattern of construction).  With
        ``changed`` (the columns of ``A`` whose values differ from those of
        the last factorization; no other may), only the rows they reach."""
        data = np.asarray(U.data, dtype=float)
        rows = None
        if changed is not None:
            cols = self.pinv[np.asarray(changed, dtype=np.int64)]
            out = self._nxt.view(np.int64)          # (free in a partial refactorization)
            c = fast._kernels().etree_closure(cols, self.parent, self._flag,
                                              self._next_mark(1), out)
            if c <= PARTIAL_MAX * self.n:
                rows = np.sort(out[:c])
        if rows is None:
            bad = self._factor_all(data)
            self.rows_last = self.n
        else:
            bad = self._refactor(rows, data)
            self.rows_last = int(rows.size)
        if bad >= 0:
            raise ValueError(f"zero or non-finite pivot in row {bad} of the LDL^T factorization")

    def _factor_all(self, data: np.ndarray) -> int:
        """Every row (:func:`skfem_peel._kernels.ldl_factor`)."""
        return fast._kernels().ldl_factor(
            self._next_mark(self.n), self.Ap, self.Ai, self.Asrc, data, self.Lp, self.Li,
            self.parent, self.Lx, self.D, self.Dinv, self._y, self._flag, self._stack,
            self._work, self._nxt)

    def _refactor(self, rows: np.ndarray, data: np.ndarray) -> int:
        """The rows ``rows`` (:func:`skfem_peel._kernels.ldl_refactor`)."""
        return fast._kernels().ldl_refactor(
            rows, self._next_mark(rows.size), self.Ap, self.Ai, self.Asrc, data, self.Lp,
            self.Li, self.parent, self.Lx, self.D, self.Dinv, self._y, self._flag,
            self._stack, self._work)

    def _next_mark(self, count: int) -> int:
        m = self._mark
        self._mark += count
        return m

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``A x = b`` with the last factorization."""
        out = np.empty(self.n)
        fast._kernels().ldl_solve(self.P, self.Lp, self.Li, self.Lx, self.Dinv,
                                  np.ascontiguousarray(b, dtype=float), self._x, out)
        return out

    def pivots(self) -> np.ndarray:
        """``D`` of the last factorization (a view)."""
        return self.D
