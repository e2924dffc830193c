"""Fixed-pattern sparse assembly of the reduced (free-DOF) tangent.

The sparsity pattern of ``K_ff`` never changes during a solve, so it is built
once and each Newton iteration only refills the values:

* every element matrix is ``[[k, -k], [-k, k]]`` with a symmetric 3x3 block
  ``k`` (plus the peel-front term of eq. 26 on the start-start block of
  peeling members);
* the diagonal blocks of the free nodes are sums of ``k`` over the elements
  at a node: one sparse incidence product for all of them (elements ending on
  a peel front or a prescribed node add to one end only);
* the off-diagonal blocks ``-k`` of elements between two free nodes are
  copied as they are.

Those two arrays are the *sources*; every CSR slot of ``K_ff`` reads one of
them (a gather with a precomputed index, or a sum when two elements join the
same pair of nodes).  The direct solvers get what they need without
conversions: the full CSR matrix (SuperLU, GMRES products) or the lower
triangle of the symmetric part in CSR order, which is the upper triangle in
CSC order that QDLDL factors.  Entries that touch prescribed DOFs or peel
fronts are dropped when the pattern is built (static condensation of the
known DOFs).
"""
import numpy as np
from scipy.sparse import coo_matrix, csc_matrix, csr_matrix, diags

from . import fast
from .truss import tangent_blocks

_KI, _KJ = np.divmod(np.arange(9), 3)
_T9 = (3 * _KJ + _KI)            # entry (i, j) -> (j, i) of a flattened 3x3 block


def _index(a):
    """Smallest integer type for indices below ``a``."""
    return np.int32 if a < 2**31 - 1 else np.int64


class Pattern:
    """CSR pattern of ``K_ff`` for elements ``t`` and free DOFs ``free``.

    ``full``: whether the index arrays of the full CSR matrix are built now
    (SuperLU factors it every iteration) or on first use (QDLDL factors the
    lower triangle and multiplies without it; its SuperLU fallback builds
    them): 40 % of the pattern's memory."""

    def __init__(self, t, dof, free, ndofs, full: bool = True):
        self._args = (t, dof, free, ndofs)
        self._incidence = None
        self._build(t, dof, free, ndofs, full, lower=True)

    def _build(self, t, dof, free, ndofs, full, lower):
        ix = _index(max(ndofs, dof.shape[1]) + 1)
        reduced = np.full(ndofs, -1, dtype=ix)
        reduced[free] = np.arange(free.size)
        self.n = n = free.size
        rd = reduced[dof]                                     # (3, nnodes)
        del reduced
        fnodes = np.nonzero(np.any(rd >= 0, axis=0))[0]       # nodes with a free DOF
        self.fpos = fpos = np.full(dof.shape[1], -1, dtype=ix)
        fpos[fnodes] = np.arange(fnodes.size)
        self.nfn = nfn = fnodes.size
        # elements between two free nodes (off-diagonal blocks)
        self.internal = internal = np.nonzero((fpos[t[0]] >= 0) & (fpos[t[1]] >= 0))[0].astype(ix)
        self.t0, self.t1 = np.ascontiguousarray(t[0]), np.ascontiguousarray(t[1])
        nint = internal.size
        self.nsrc = 9 * (nfn + nint)
        # every entry: (row, col, source); diagonal blocks first (the smallest
        # index type that holds them: the pattern's build is a solve's memory peak)
        it = _index(max(n, self.nsrc) + 1)
        rd = rd.astype(it)
        rdf = np.ascontiguousarray(rd[:, fnodes])             # (3, nfn)
        # reduced DOFs of each free node, -1: prescribed (C-ordered whatever
        # the DOF numbering's layout: the compiled scans take it as one type)
        self.node_dofs = rdf
        rows = [rdf[_KI].T.ravel()]
        cols = [rdf[_KJ].T.ravel()]
        srcs = [np.arange(9 * nfn, dtype=it)]
        rs, re = rd[:, t[0, internal]], rd[:, t[1, internal]]  # (3, nint)
        osrc = 9 * nfn + np.arange(9 * nint, dtype=it)
        for a, b in ((rs, re), (re, rs)):                     # (s, e) and (e, s) blocks
            rows.append(a[_KI].T.ravel())
            cols.append(b[_KJ].T.ravel())
            srcs.append(osrc)
        rows, cols, srcs = (np.concatenate(v) for v in (rows, cols, srcs))
        del rdf, rs, re, osrc
        ok = (rows >= 0) & (cols >= 0)
        rows, cols, srcs = rows[ok], cols[ok], srcs[ok]
        del ok
        order = np.lexsort((cols, rows))
        rows, cols, srcs = rows[order], cols[order], srcs[order]
        del order
        first = np.ones(rows.size, bool)
        first[1:] = (rows[1:] != rows[:-1]) | (cols[1:] != cols[:-1])
        r, c = rows[first], cols[first]
        self.nnz = r.size
        low = r >= c
        self.direct = bool(np.all(first))                     # one source per slot
        gather = None
        if not self.direct:                                   # sum the sources of a slot
            slot = np.cumsum(first) - 1
            gather = csr_matrix((np.ones(srcs.size), (slot, srcs)),
                                shape=(self.nnz, self.nsrc))
        if lower:
            self.lower_indices = c[low].astype(it)
            self.lower_indptr = np.concatenate(
                ([0], np.cumsum(np.bincount(r[low], minlength=n)))).astype(
                    _index(self.nnz + 1))
            self.nnz_lower = int(self.lower_indices.size)
            self._lower_perm = srcs[low] if self.direct else None
            self.lower_gather = None if self.direct else gather[np.nonzero(low)[0]]
            self.lower_slot = self._slots(it) if self.direct else None
            if self.lower_slot is not None and fast.enabled(t.shape[1]) and not full:
                self._lower_perm = None           # rebuilt from lower_slot if needed
        self.has_full = bool(full)
        if full:
            self.indices = c.astype(it)
            self.indptr = np.concatenate(([0], np.cumsum(np.bincount(r, minlength=n)))).astype(
                _index(self.nnz + 1))
            self.perm = srcs if self.direct else None
            self.gather = gather
        # source position of every free DOF's diagonal entry (LM shifts)
        dof_node = np.empty(n, dtype=ix)
        dof_comp = np.empty(n, dtype=ix)
        cc, nn = np.nonzero(rd >= 0)
        dof_node[rd[cc, nn]], dof_comp[rd[cc, nn]] = nn, cc
        del cc, nn
        self.diag_src = (9 * fpos[dof_node].astype(it) + 4 * dof_comp).astype(it)
        # slot of every free DOF in a flattened (nfn, 3) array of the free
        # nodes (the compiled kernels' forces): the residual is one take, or
        # that array itself (None) when every free node has three free DOFs
        fs = _index(3 * nfn + 1)
        slots = fpos[dof_node].astype(fs) * 3 + dof_comp.astype(fs)
        self.free_slots = (None if slots.size == 3 * nfn
                           and np.array_equal(slots, np.arange(slots.size)) else slots)

    def _slots(self, it):
        """Position in the triangle's data of every source (-1: not in the
        triangle), when each source has at most one (else None: the triangle
        is gathered): what lets the compiled kernel write the triangle
        directly (:meth:`assemble_state`)."""
        perm = self._lower_perm
        slot = np.full(self.nsrc, -1, dtype=it)
        slot[perm] = np.arange(perm.size, dtype=it)
        return slot if np.count_nonzero(slot >= 0) == perm.size else None

    @property
    def lower_perm(self):
        """Source of every entry of the triangle's data (direct patterns)."""
        if self._lower_perm is None and self.lower_slot is not None:
            ok = np.nonzero(self.lower_slot >= 0)[0]
            perm = np.empty(self.nnz_lower, dtype=self.lower_slot.dtype)
            perm[self.lower_slot[ok]] = ok
            self._lower_perm = perm
        return self._lower_perm

    def at_free_dofs(self, F: np.ndarray) -> np.ndarray:
        """The free DOFs' entries of nodal values ``F`` (nfn, 3) of the free nodes."""
        flat = F.reshape(-1)
        return flat if self.free_slots is None else np.take(flat, self.free_slots)

    def node_array(self, v: np.ndarray) -> np.ndarray:
        """The free-DOF vector ``v`` as nodal values ``(nfn, 3)`` of the free
        nodes, 0 at prescribed DOFs (the inverse of :meth:`at_free_dofs`): a
        read-only view of ``v`` when every free node has three free DOFs.  A
        compiled scan then reads a node's move with one indirection (``fpos``)
        instead of three (``fpos``, ``node_dofs``, ``v``; docs/solver.md,
        *Large models*)."""
        v = np.ascontiguousarray(v, dtype=float)
        if self.free_slots is None:
            F = v.reshape(self.nfn, 3)
        else:
            F = np.zeros((self.nfn, 3))
            F.reshape(-1)[self.free_slots] = v
        F = F.view()
        F.flags.writeable = False
        return F

    def node_slots(self, rows):
        """Triangle data positions (k, 9) of the diagonal blocks of the free
        nodes ``rows`` (-1: an entry above the diagonal or of a prescribed DOF)."""
        return self.lower_slot[9 * np.asarray(rows)[:, None] + np.arange(9)]

    @property
    def incidence(self):
        """Incidence of the free nodes on the elements (CSR, ``(nfn, nelems)``):
        the diagonal blocks are its product with the element blocks.  Built on
        first use (the compiled kernels assemble without it)."""
        if self._incidence is None:
            t0, t1, fpos = self.t0, self.t1, self.fpos
            nel = t0.size
            ends = np.concatenate((t0, t1))
            elem = np.tile(np.arange(nel), 2)
            keep = fpos[ends] >= 0
            self._incidence = coo_matrix(
                (np.ones(int(keep.sum())), (fpos[ends[keep]], elem[keep])),
                shape=(self.nfn, nel)).tocsr()
        return self._incidence

    def ensure_full(self) -> None:
        """Build the full CSR index arrays if they were left out."""
        if not self.has_full:
            self._build(*self._args, full=True, lower=False)

    def node_values(self, v, rows):
        """The entries ``(3, k)`` of the free-DOF vector ``v`` at the free
        nodes ``rows`` (positions in ``fpos`` order), 0 at prescribed DOFs."""
        nd = self.node_dofs[:, rows]                          # (3, k), -1: prescribed
        return np.where(nd >= 0, v[nd], 0.0)

    def free_dofs(self, nodes: np.ndarray) -> np.ndarray:
        """The free DOFs (indices into a free-DOF vector) of the model
        ``nodes``, those of nodes without one left out."""
        rows = np.take(self.fpos, nodes)
        nd = self.node_dofs[:, rows[rows >= 0]]
        return nd[nd >= 0]

    def end_values(self, v, nodes, keep=None):
        """The entries ``(3, k)`` of the free-DOF vector ``v`` at the model
        nodes ``nodes`` (member ends): 0 at prescribed DOFs, at nodes
        without a free DOF and where ``keep`` (a mask over ``nodes``) is
        False."""
        rows = np.take(self.fpos, nodes)
        at = rows >= 0 if keep is None else keep & (rows >= 0)
        out = np.zeros((3, rows.size))
        out[:, at] = self.node_values(v, rows[at])
        return out

    def node_block_product(self, rows, blocks, v, out=None):
        """``B v`` for 3x3 ``blocks`` (k, 9) on the diagonal blocks of the
        distinct free nodes ``rows`` (positions in ``fpos`` order; entries of
        prescribed DOFs dropped); with ``out``, added to it."""
        nd = self.node_dofs[:, rows]                          # (3, k)
        vn = self.node_values(v, rows)
        y = np.einsum('kij,jk->ik', blocks.reshape(-1, 3, 3), vn)
        if out is None:
            out = np.zeros_like(v)
        ok = nd >= 0
        out[nd[ok]] += y[ok]                                  # (distinct DOFs)
        return out

    def node_block_matrix(self, rows, blocks):
        """The blocks of :meth:`node_block_product` as a sparse matrix."""
        nd = self.node_dofs[:, rows]                          # (3, k)
        r = np.repeat(nd, 3, axis=0)                          # row dof of entry (i, j)
        c = np.tile(nd, (3, 1))
        vals = blocks.T                                       # (9, k): entry 3 i + j
        ok = (r >= 0) & (c >= 0)
        return coo_matrix((vals[ok], (r[ok], c[ok])), shape=(self.n, self.n)).tocsr()

    def assemble(self, k, ss_extra=None, start_nodes=None, symmetric=True):
        """``K_ff`` from symmetric 3x3 blocks ``k`` (3, 3, nelems), as a :class:`Tangent`.

        ``ss_extra`` (3, 3, m) is added to the diagonal block of the nodes
        ``start_nodes`` (m,) (the peel-front correction of eq. 26 at the
        junctions); ``symmetric`` says whether that keeps ``K_ff`` symmetric.
        """
        k9 = k.reshape(9, -1)
        src = np.empty(self.nsrc)
        diag = src[:9 * self.nfn].reshape(self.nfn, 9)
        diag[...] = self.incidence @ k9.T                      # sum of k at each node
        np.negative(k9[:, self.internal].T, out=src[9 * self.nfn:].reshape(-1, 9))
        rows = self._add_node_blocks(src, ss_extra, start_nodes)
        return Tangent(self, src, symmetric, rows)

    def assemble_state(self, ms, N_floor, ss_extra=None, start_nodes=None, symmetric=True):
        """:meth:`assemble` of the blocks :func:`skfem_peel.truss.tangent_blocks`
        makes of the member state ``ms`` (compiled in one pass with the
        ``fast`` extra: the blocks are never stored)."""
        if not fast.enabled(self.t0.size):
            return self.assemble(tangent_blocks(ms, N_floor), ss_extra, start_nodes, symmetric)
        if self.writes_triangle:
            # QDLDL's triangle written directly (no sources, no gather)
            data = np.empty(self.nnz_lower)
            fast.tangent_lower(ms, N_floor, self, data)
            return Tangent.from_upper(self, data, symmetric,
                                      self._node_blocks(ss_extra, start_nodes, symmetric))
        src = np.empty(self.nsrc)
        fast.tangent_sources(ms, N_floor, self, src)
        rows = self._add_node_blocks(src, ss_extra, start_nodes)
        return Tangent(self, src, symmetric, rows)

    @property
    def writes_triangle(self) -> bool:
        """Whether :meth:`assemble_state` writes QDLDL's triangle directly
        (the compiled kernels, a direct pattern without the full matrix's
        indices): its tangent then has no sources, only the triangle."""
        return (self.lower_slot is not None and not self.has_full
                and fast.enabled(self.t0.size))

    def _add_node_blocks(self, src, ss_extra, start_nodes):
        """Add the blocks ``ss_extra`` (3, 3, m) to the diagonal blocks of
        ``start_nodes`` (repeated nodes summed); returns the free-node rows
        of those blocks (the only ones a non-symmetric ``ss_extra`` can make
        non-symmetric), None when there are none."""
        blocks = self._node_blocks(ss_extra, start_nodes, True)
        if blocks is None:
            return None
        rows, b, _ = blocks
        src[:9 * self.nfn].reshape(self.nfn, 9)[rows] += b     # distinct rows
        return rows

    def _node_blocks(self, ss_extra, start_nodes, symmetric):
        """The blocks ``ss_extra`` (3, 3, m) summed per free node of
        ``start_nodes``: ``(rows, symmetric part, antisymmetric part)`` (the
        blocks themselves and None for a ``symmetric`` tangent; None when
        there are none)."""
        if ss_extra is None or start_nodes is None or not len(start_nodes):
            return None
        fp = self.fpos[start_nodes]
        blocks = ss_extra.reshape(9, -1).T                     # (m, 9)
        if fast.enabled(self.t0.size):                          # (by the model's size)
            rows, b = fast.node_sums(fp, blocks, self.nfn)
        else:
            ok = np.nonzero(fp >= 0)[0]
            rows, inv = np.unique(fp[ok], return_inverse=True)
            b = np.zeros((rows.size, 9))
            np.add.at(b, inv, blocks[ok])                      # repeated nodes summed
        if symmetric:
            return rows, b, None
        return rows, 0.5 * (b + b[:, _T9]), 0.5 * (b - b[:, _T9])

    def matrix(self, k, ss_extra=None, start_nodes=None):
        """The full CSR matrix of :meth:`assemble` (``start_nodes``: the nodes
        of the blocks in ``ss_extra``, not element ids)."""
        return self.assemble(k, ss_extra, start_nodes, symmetric=False).full


class Tangent:
    """``K_ff`` on a :class:`Pattern`: built on demand as the full CSR matrix
    (SuperLU, products) or as the upper triangle of its symmetric part in CSC
    form (QDLDL).

    A non-symmetric tangent (the paper's criterion at moving fronts: only
    diagonal blocks are not symmetric) is split when its triangle is built:
    the sources keep the symmetric part and the antisymmetric part of the
    few blocks that have one is kept aside.  :meth:`release_sources` then
    drops the sources: the triangle (and those blocks) are the whole matrix.
    """

    def __init__(self, pattern, src, symmetric, asym_rows=None):
        self.pattern = pattern
        self.src = src
        self.symmetric = symmetric
        # the free-node rows whose diagonal block may be non-symmetric (those
        # of the peel-front blocks; None: any)
        self._rows = asym_rows
        self.shape = (pattern.n, pattern.n)
        self._full = self._upper = None
        self._asym = None            # (free-node rows, (k, 9) antisymmetric blocks)
        self._diag = None            # the diagonal, once a product needs it
        #: The DOFs whose columns changed (:meth:`add_member_blocks`) since
        #: the tangent was last factored (None: not factored): what that
        #: factorization can be updated from in part (:class:`skfem_peel.ldl.LDL`).
        self.pending = None

    def _gather(self, src, lower):
        p = self.pattern
        if p.direct:
            return src[p.lower_perm if lower else p.perm]
        return (p.lower_gather if lower else p.gather) @ src

    def _split(self) -> None:
        """Move the antisymmetric part of the diagonal blocks out of the
        sources (in place: no copy of them)."""
        if self.symmetric or self._asym is not None:
            return
        nfn = self.pattern.nfn
        d = self.src[:9 * nfn].reshape(nfn, 9)
        cand = np.arange(nfn) if self._rows is None else self._rows
        dc = d[cand]
        a = 0.5 * (dc - dc[:, _T9])
        nz = np.nonzero(np.any(a != 0.0, axis=1))[0]
        rows, blocks = cand[nz], a[nz]
        del a, dc
        d[rows] -= blocks                                 # (d + d^T) / 2 there
        self._asym = (rows, blocks)

    @classmethod
    def from_upper(cls, pattern, data, symmetric, node_blocks=None):
        """The tangent whose upper triangle (CSC, the pattern's
        ``lower_slot`` order) holds ``data``, plus the blocks of
        :meth:`Pattern._node_blocks` (their symmetric parts added to
        ``data``, their antisymmetric parts kept aside): it has no sources."""
        new = cls(pattern, None, symmetric)
        new._asym = (np.zeros(0, np.int64), np.zeros((0, 9)))
        if node_blocks is not None:
            rows, sym, asym = node_blocks
            slots = pattern.node_slots(rows)
            ok = slots >= 0
            data[slots[ok]] += sym[ok]                 # distinct nodes: distinct slots
            if asym is not None:
                nz = np.nonzero(np.any(asym != 0.0, axis=1))[0]
                new._asym = (rows[nz], asym[nz])
        new._upper = csc_matrix((data, pattern.lower_indices, pattern.lower_indptr),
                                shape=new.shape)
        return new

    def _derived(self, src):
        new = Tangent(self.pattern, src, self.symmetric, self._rows)
        new._asym = self._asym
        return new

    @property
    def full(self):
        """``K_ff`` as CSR."""
        if self._full is None:
            if self.src is None:                # released: U + U^T - diag(U)
                U = self._upper
                K = U + U.T - diags(self.diagonal())
            else:
                p = self.pattern
                p.ensure_full()
                K = csr_matrix((self._gather(self.src, False), p.indices, p.indptr),
                               shape=self.shape)
            if self._asym is not None and len(self._asym[0]):
                K = K + self.pattern.node_block_matrix(*self._asym)
            self._full = K.tocsr()
        return self._full

    def release_sources(self) -> None:
        """Keep only the upper triangle of the symmetric part (and the
        antisymmetric blocks of a non-symmetric tangent): the sources
        (``9 (nfn + nint)`` numbers) are then not held while QDLDL factors it
        and GMRES iterates; products, shifts and a SuperLU fallback work from
        the triangle."""
        if self.src is not None:
            self.upper
            self.src = None

    @property
    def upper(self):
        """Upper triangle of ``(K + K^T) / 2`` as CSC (the lower one in CSR order)."""
        if self._upper is None:
            p = self.pattern
            self._split()
            self._upper = csc_matrix((self._gather(self.src, True), p.lower_indices,
                                      p.lower_indptr), shape=self.shape)
        return self._upper

    def diagonal(self):
        if self.src is None:
            # in the CSC upper triangle a column's diagonal entry is its last
            return self._upper.data[self._upper.indptr[1:] - 1]
        return self.src[self.pattern.diag_src]

    def shifted(self, shift):
        """``K + diag(shift)`` on the same pattern."""
        if self.src is None:
            new = self._derived(None)
            new._upper = U = self._upper.copy()
            U.data[U.indptr[1:] - 1] += shift
            return new
        src = self.src.copy()
        src[self.pattern.diag_src] += shift            # one source per DOF
        return self._derived(src)

    def with_node_blocks(self, nodes, blocks):
        """``K`` plus the symmetric 3x3 ``blocks`` (3, 3, k) on the diagonal
        blocks of ``nodes`` (k,) (entries of prescribed DOFs are dropped)."""
        if self.src is None:                   # the triangle: add its entries
            assert self.pattern.lower_slot is not None, \
                "node blocks need the sources or the triangle's slots"
            fp = self.pattern.fpos[nodes]
            new = self._derived(None)
            new._upper = U = self._upper.copy()
            slots = self.pattern.node_slots(fp)
            ok = slots >= 0
            np.add.at(U.data, slots[ok], blocks.reshape(9, -1).T[ok])
            return new
        src = self.src.copy()
        d = src[:9 * self.pattern.nfn].reshape(self.pattern.nfn, 9)
        np.add.at(d, self.pattern.fpos[nodes], blocks.reshape(9, -1).T)
        return self._derived(src)

    def add_node_blocks(self, nodes, blocks) -> "Tangent":
        """Add the symmetric 3x3 ``blocks`` (3, 3, k) to the diagonal blocks
        of ``nodes`` (k,) *in place* (entries of prescribed DOFs dropped): a
        change of a few junctions' stiffness (fronts modelled moving, eq. 26)
        without assembling again.  The DOFs it changes are added to
        :attr:`pending` as :meth:`add_member_blocks` does."""
        p = self.pattern
        fp = p.fpos[np.asarray(nodes)]
        dk = np.asarray(blocks, dtype=float).reshape(9, -1).T
        ok = np.nonzero(fp >= 0)[0]
        fp, dk = fp[ok], dk[ok]
        if self.src is None:
            assert p.lower_slot is not None, \
                "node blocks need the sources or the triangle's slots"
            slots = p.node_slots(fp)
            keep = slots >= 0
            np.add.at(self._upper.data, slots[keep], dk[keep])
        else:
            np.add.at(self.src[:9 * p.nfn].reshape(p.nfn, 9), fp, dk)
            self._upper = None
        self._full = self._diag = None
        if self.pending is not None:
            dofs = p.node_dofs[:, fp].ravel()
            self.pending = np.union1d(self.pending, dofs[dofs >= 0])
        return self

    def add_member_blocks(self, members, dk) -> "Tangent":
        """Add the element matrices ``[[dk, -dk], [-dk, dk]]`` of the
        ``members`` (m,) (``dk`` (m, 9), symmetric 3x3 blocks flattened; the
        entries of prescribed DOFs are dropped) *in place*: a change of a few
        members' stiffness without assembling again or copying the matrix
        (the taut remodel of a step).  Returns the tangent.  The DOFs it
        changes are added to :attr:`pending` when that is set (the tangent
        has been factored: its factorization can then be updated in part)."""
        p = self.pattern
        members = np.asarray(members)
        dk = np.asarray(dk, dtype=float).reshape(-1, 9)
        fa, fb = p.fpos[p.t0[members]], p.fpos[p.t1[members]]
        q = np.arange(9)
        pos = np.minimum(np.searchsorted(p.internal, members), max(p.internal.size - 1, 0))
        inner = (np.nonzero(p.internal[pos] == members)[0] if p.internal.size
                 else np.zeros(0, np.int64))
        off = 9 * p.nfn + 9 * pos[inner, None] + q              # (k, 9) off-diagonal sources
        if self.src is None:                   # the triangle: add its entries
            assert p.lower_slot is not None, \
                "member blocks need the sources or the triangle's slots"
            data = self._upper.data
            for f in (fa, fb):
                ok = np.nonzero(f >= 0)[0]
                slots = p.lower_slot[9 * f[ok, None] + q]
                keep = slots >= 0
                np.add.at(data, slots[keep], dk[ok][keep])
            slots = p.lower_slot[off]
            keep = slots >= 0
            np.add.at(data, slots[keep], -dk[inner][keep])
        else:
            for f in (fa, fb):
                ok = np.nonzero(f >= 0)[0]
                np.add.at(self.src, 9 * f[ok, None] + q, dk[ok])
            np.add.at(self.src, off, -dk[inner])
            self._upper = None                 # (gathered again from the sources)
        self._full = self._diag = None
        if self.pending is not None:
            dofs = p.node_dofs[:, np.concatenate((fa[fa >= 0], fb[fb >= 0]))].ravel()
            self.pending = np.union1d(self.pending, dofs[dofs >= 0])
        return self

    def __matmul__(self, v):
        if self._full is None and np.ndim(v) == 1:
            U = self.upper                  # symmetric part: U + U^T - diag(U)
            if fast.enabled(self.pattern.t0.size):
                y = fast.sym_matvec(U, v)
            else:
                if self._diag is None:      # (GMRES multiplies several times)
                    self._diag = self.diagonal()
                y = U @ v
                y += U.T @ v
                y -= self._diag * v
            if self._asym is not None and len(self._asym[0]):
                self.pattern.node_block_product(*self._asym, v, out=y)   # antisymmetric part
            return y
        return self.full @ v

    def antisymmetric_product(self, v):
        """``(K - K^T) v / 2``: the antisymmetric diagonal blocks (moving
        fronts under the paper's criterion) times ``v``; zeros when ``K`` is
        symmetric."""
        if self.symmetric:
            return np.zeros_like(v)
        self.upper                          # (splits off the antisymmetric part)
        if self._asym is None or not len(self._asym[0]):
            return np.zeros_like(v)
        return self.pattern.node_block_product(*self._asym, v)

    def toarray(self):
        return self.full.toarray()
