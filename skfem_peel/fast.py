"""Compiled kernels (the ``fast`` extra: numba) for the hot loops of an iteration.

The NumPy kernels of :mod:`skfem_peel.truss` and :mod:`skfem_peel.assembly`
are the reference; these do the same arithmetic in one pass over the members
(no temporaries) and are tested against them (``tests/test_fast.py``).  They
are used when numba is installed, the model has at least :data:`MIN_MEMBERS`
members and ``SKFEM_PEEL_KERNEL`` is not ``numpy``.  Below that size one
short solve in a process of its own is faster with NumPy: a process loads
each compiled kernel from numba's cache on its first call (double-peel
Case III, 100 increments: 0.36 s against 0.83 s).  Many solves of small
scenes in one process (a sweep) are faster compiled: 50 staple pins, trees
and stalks of the robustness suite, 6.0 s against 15.9 s of solves
(benchmarks/CHANGELOG.md, session 18), so set ``SKFEM_PEEL_KERNEL=numba``
there:

* ``SKFEM_PEEL_KERNEL=numpy`` — always the NumPy kernels;
* ``SKFEM_PEEL_KERNEL=numba`` — the compiled ones at any size (an error if
  numba is missing);
* unset or ``auto`` — compiled ones for large models when numba is there.

The first call compiles (about a second per kernel; numba caches the machine
code on disk, so later processes start at once).
"""
from __future__ import annotations

import os

import numpy as np

#: Smallest model (members) the compiled kernels are used for under "auto".
MIN_MEMBERS = 20000

_KERNELS: dict = {}                      # compiled on first use (numba imports late)


def available() -> bool:
    """Whether numba is installed (it is imported only when a kernel runs)."""
    if "available" not in _KERNELS:
        import importlib.util
        _KERNELS["available"] = importlib.util.find_spec("numba") is not None
    return _KERNELS["available"]


def mode() -> str:
    """"numpy", "numba" or "auto" (``SKFEM_PEEL_KERNEL``)."""
    m = os.environ.get("SKFEM_PEEL_KERNEL", "auto").strip().lower() or "auto"
    if m not in ("numpy", "numba", "auto"):
        raise ValueError(f"SKFEM_PEEL_KERNEL = {m!r}: expected numpy, numba or auto")
    return m


def enabled(n_members: int) -> bool:
    """Whether the compiled kernels serve a model of ``n_members``.

    >>> import os
    >>> os.environ["SKFEM_PEEL_KERNEL"] = "numpy"; enabled(10**6)
    False
    >>> del os.environ["SKFEM_PEEL_KERNEL"]; enabled(10)       # small: NumPy
    False
    """
    m = mode()
    if m == "numpy" or (m == "auto" and n_members < MIN_MEMBERS):
        return False
    if not available():
        if m == "numba":
            raise ImportError("SKFEM_PEEL_KERNEL=numba needs numba: "
                              "pip install 'skfem-peel[fast]'")
        return False
    return True


def _kernels():
    """The compiled kernels (numba imported, and the kernels compiled or read
    from numba's cache, on first use)."""
    if "module" not in _KERNELS:
        from . import _kernels as k
        _KERNELS["module"] = k
    return _KERNELS["module"]


def _read_only(a, dtype=np.float64, layout=False):
    """``a`` as a read-only, C-ordered array of ``dtype`` (a view where it
    already is one): an input of a compiled kernel then has one numba type
    whoever made it (numba compiles a specialization per combination of
    writeable flags, integer widths and layouts, about half a second each).
    With ``layout`` the layout is kept instead: the model's front arrays are
    strided views of the scene's columns, and a contiguous copy of them would
    cost 48 bytes per front at every call.

    >>> v = _read_only(np.arange(3)); v.dtype, v.flags.writeable
    (dtype('float64'), False)
    """
    v = (np.asarray(a, dtype=dtype) if layout else np.ascontiguousarray(a, dtype=dtype)).view()
    v.flags.writeable = False
    return v


def _unsigned(a):
    """The non-negative indices ``a`` viewed as unsigned (no copy): numba then
    skips its test for a negative index at every access.

    >>> _unsigned(np.arange(3, dtype=np.int32)).dtype
    dtype('uint32')
    """
    return a.view(np.uint32 if a.dtype.itemsize == 4 else np.uint64)


def sum_diff(a, b):
    """``(sum(b - a), sum(|a|))`` of two arrays of the same size, compiled, in
    one pass (the first compensated).

    >>> sum_diff(np.array([1.0, 2.0]), np.array([1.5, 2.0]))
    (0.5, 3.0)
    """
    s, t = _kernels().sum_diff(_read_only(a), _read_only(b))
    return float(s), float(t)


def member_state_arrays(x, t, l0, EA, l_p_elem, off):
    """The arrays of :func:`skfem_peel.truss.member_state`, compiled."""
    ne = t.shape[1]
    out = (np.empty(ne), np.empty((3, ne)), np.empty(ne), np.empty(ne), np.empty(ne),
           np.empty(ne), np.empty(ne, dtype=bool))
    _kernels().member_state(np.ascontiguousarray(x, dtype=float), t[0], t[1], l0, EA, l_p_elem,
                            np.zeros(ne, bool) if off is None else off, *out)
    return out


def internal_forces(N, n, t, nnodes):
    """:func:`skfem_peel.truss.internal_forces`, compiled."""
    R = np.empty((3, nnodes))
    _kernels().internal_forces(N, np.ascontiguousarray(n), t[0], t[1], R)
    return R


def internal_forces_x(N, l, x, t0, t1, nnodes):
    """:func:`skfem_peel.truss.internal_forces` with the unit vectors computed
    from the positions (a lean member state), compiled."""
    R = np.empty((3, nnodes))
    _kernels().internal_forces_x(N, l, x, t0, t1, R)
    return R


def _tangent_args(ms, N_floor, pattern):
    none = np.empty((3, 0))
    if ms.lean:                          # unit vectors from the positions
        n, x = none, ms.geometry.x
    else:
        n, x = np.ascontiguousarray(ms.n), none
    return (ms.N, ms.dN_dl, ms.l, n, x, ms.lean, float(N_floor), _unsigned(pattern.t0),
            _unsigned(pattern.t1), pattern.fpos, pattern.nfn)


def tangent_sources(ms, N_floor, pattern, src):
    """Fill the sources of :meth:`skfem_peel.assembly.Pattern.assemble`
    (diagonal blocks, then the off-diagonal ones) from the member state, in
    one pass: the blocks ``k`` of :func:`skfem_peel.truss.tangent_blocks` are
    never stored."""
    _kernels().tangent_into(*_tangent_args(ms, N_floor, pattern), np.empty(0, np.int32), True,
                            src)


def tangent_lower(ms, N_floor, pattern, data):
    """Fill ``data``, the values of the upper triangle QDLDL factors (CSC
    order, :attr:`skfem_peel.assembly.Pattern.lower_slot`), from the member
    state in one pass: neither the blocks nor the sources are stored."""
    _kernels().tangent_into(*_tangent_args(ms, N_floor, pattern), pattern.lower_slot, False,
                            data)


def peel_correction(x, s_col, X_e, n_p, p_col, l0, l_p, EA, Jb, dJb, paper, rate=None):
    """:func:`skfem_peel.truss.peel_tangent_correction` of the peeling
    members ``p_col`` at the junctions ``x[:, s_col]``, compiled, every
    array read in place: ``(3, 3, len(p_col))`` (a view of an ``(m, 9)``
    array).  ``rate`` (``(len(p_col), 3)``, optional) gets ``dl_p/dx_s``
    (eq. 26)."""
    m = p_col.size
    out = np.empty((m, 9))
    c, i = _read_only, np.int64
    _kernels().peel_correction(c(x), c(s_col, i), c(X_e, layout=True), c(n_p, layout=True),
                               c(p_col, i), c(l0), c(l_p), c(EA), c(Jb), c(dJb), bool(paper), out,
                               np.empty((0, 3)) if rate is None else rate)
    return out.T.reshape(3, 3, m)


def peel_into(x, starts, X_e, n_p, p_col, l0, l_p, EA, Jb, dJb, pattern, rate, data):
    """The consistent criterion's eq. 26 blocks of the peeling members
    ``p_col`` (junctions ``x[:, starts[p_col]]``) added into ``data``, the
    triangle QDLDL factors (:attr:`skfem_peel.assembly.Pattern.lower_slot`
    order), compiled, every array read in place; ``rate`` (``(len(p_col),
    3)``) gets ``dl_p/dx_s``."""
    c, i = _read_only, np.int64
    u = _unsigned
    _kernels().peel_into(c(x), u(c(starts, starts.dtype)), c(X_e, layout=True),
                         c(n_p, layout=True), u(c(p_col, i)), c(l0), c(l_p), c(EA), c(Jb), c(dJb),
                         c(pattern.fpos, pattern.fpos.dtype),
                         c(pattern.lower_slot, pattern.lower_slot.dtype), rate, data)


def unheld_members(slack, moving, detached, peel_of, t0, t1, fpos, nnodes):
    """The scan of :func:`skfem_peel.globalization.unheld_slack`, compiled:
    ``(members, held)``, the ordinary slack members with a free end that no
    stiff member holds and the number of stiff members at every node."""
    held = np.zeros(nnodes, dtype=np.int32)
    out = np.empty(t0.size, dtype=np.int64)
    c = _kernels().unheld_members(slack, moving, detached, peel_of, t0, t1, fpos, held, out)
    return out[:c].copy(), held


def starting_fronts(problem, x, l_p, quiet, du):
    """The scan of :func:`skfem_peel.globalization.starting_fronts`,
    compiled: ``(fronts, offsets)``, the ``quiet`` fronts the step ``du``
    starts at first order and their residual offsets ``(3, k)``."""
    m, p = problem.model, problem.pattern
    Jb, dJb = m.adhesion.Jb_all(l_p)
    go = np.empty(quiet.size, dtype=np.bool_)
    off = np.empty((3, quiet.size))
    _kernels().starting_fronts(
        _read_only(x), _unsigned(problem.start_p), _read_only(m.X_e, layout=True),
        _read_only(m.n_p, layout=True), _read_only(problem.l0_p), _read_only(l_p),
        _read_only(problem.EA_p), _read_only(Jb), _read_only(dJb), _read_only(quiet, np.bool_),
        p.fpos, p.node_array(du), go, off)
    idx = np.nonzero(go)[0]
    return idx, off[:, idx]


def stretched_slack(problem, x, l_p, slack, step, skip=None):
    """The scan of ``skfem_peel.globalization._stretched_slack`` (the
    predicted taut members, the certain rejections), compiled: the slack
    members (not ``skip``, a mask) longer than stress-free at ``x + step``
    (``step`` at the free DOFs) and their ``lambda_e`` there."""
    p = problem.pattern
    n = slack.size
    idx, lam = np.empty(n, dtype=np.int64), np.empty(n)
    c = _kernels().stretched_slack(
        _read_only(x), _unsigned(problem.t0), _unsigned(problem.t1), p.fpos,
        p.node_array(step), _read_only(problem.model.l0), problem.peel_of, _read_only(l_p),
        _read_only(slack, np.bool_), _read_only(np.zeros(n, bool) if skip is None else skip,
                                                np.bool_), idx, lam)
    return idx[:c].copy(), lam[:c].copy()


def ordinary_excess(problem, x, ev, W, step):
    """:func:`skfem_peel.globalization.ordinary_excess`, compiled: one pass
    over the ordinary members."""
    p = problem.pattern
    return _kernels().ordinary_excess(
        _read_only(x), _unsigned(problem.t0), _unsigned(problem.t1), _unsigned(problem.inner),
        p.fpos, p.node_array(step), _read_only(problem.model.l0), _read_only(problem.EA),
        _read_only(ev.ms.N), _read_only(ev.ms.l), _read_only(W))


def member_excess(problem, x, ev, energies, trial_energies, step):
    """:func:`skfem_peel.globalization.member_excess`, compiled: one pass
    over the members (the shares and their sum)."""
    p = problem.pattern
    out = np.empty(problem.model.nelems)
    (W0, A0), (W1, A1) = energies, trial_energies
    total = _kernels().member_excess(
        _read_only(x), _unsigned(problem.t0), _unsigned(problem.t1), p.fpos,
        p.node_array(step), _read_only(ev.ms.N), _read_only(ev.ms.l), _read_only(W0),
        _read_only(W1), problem.peel_of, _read_only(A0), _read_only(A1), out)
    return out, total


def node_sums(fp, blocks, nfn):
    """The rows of ``blocks`` (m, 9) summed per free node ``fp`` (-1:
    skipped), compiled: ``(nodes, sums)``, nodes in first-seen order."""
    rows = np.empty(fp.size, dtype=np.int64)
    sums = np.empty((fp.size, 9))
    k = _kernels().node_sums(fp, blocks, nfn, rows, sums)
    return rows[:k], sums[:k]


def add_at(x, flat, du):
    """``du`` added to the C-ordered ``x`` (3, n) at the flat positions
    ``flat`` (distinct), in place: one compiled pass over ``du`` (NumPy's
    fancy-indexed ``+=`` gathers, adds and scatters)."""
    _kernels().add_at(x.reshape(-1), flat, np.ascontiguousarray(du, dtype=float))


def sym_matvec(U, v):
    """``(U + U^T - diag(U)) v`` for the CSC upper triangle ``U`` of a
    symmetric matrix, compiled (one pass; scipy makes two and a diagonal)."""
    y = np.empty(v.size)
    _kernels().sym_matvec(U.indptr, U.indices, U.data, np.ascontiguousarray(v, dtype=float), y)
    return y


def second_order_forces(ms, du, k, pattern):
    """:meth:`skfem_peel.problem.Problem.second_order_forces` of the step
    ``du`` (free DOFs) in one pass, compiled: the forces at the free nodes,
    ``(nfn, 3)``."""
    none = np.empty((3, 0))
    n, x = (none, ms.geometry.x) if ms.lean else (np.ascontiguousarray(ms.n), none)
    R = np.empty((pattern.nfn, 3))
    _kernels().second_order_forces(pattern.node_array(du), k, ms.l, n, x, ms.lean,
                                   pattern.t0, pattern.t1, pattern.fpos, R)
    return R


def return_map(x_s, X_e, n_p, l0, l_p_n, EA, Jb, paper, tension_only, l_p0, rtol, maxiter):
    """:func:`skfem_peel.peel.return_map` on a uniform substrate, compiled:
    ``(l_p, active, moving, phi_trial)``."""
    m = l_p_n.size
    out = (np.empty(m), np.empty(m, bool), np.empty(m, bool), np.empty(m))
    c = _read_only                       # (one specialization whoever made the inputs)
    _kernels().return_map(c(x_s), c(X_e), c(n_p), c(l0), c(l_p_n), c(EA), c(Jb),
                          bool(paper), bool(tension_only),
                          c(np.zeros(m) if l_p0 is None else l_p0),
                          l_p0 is not None, float(rtol), int(maxiter), *out)
    return out


def evaluate(problem, x, l_p_n, detached, l_p0, rtol=1e-13, maxiter=100, energies=False):
    """:meth:`skfem_peel.problem.Problem.evaluate`'s return map, fronts,
    member state and internal forces in one compiled call (uniform
    substrates, the paper's or the consistent criterion); moves the fronts in
    ``x``.  Returns ``(l_p, active, moving, (l, N, dN_dl, slack), g, sums)``:
    the arrays of a lean member state, the residual at the free DOFs (needs
    a pattern: at least one free DOF), the seven numbers of
    :class:`skfem_peel.problem.Sums` and, with ``energies``, the member and
    adhesion energies ``(W, A)`` of :meth:`skfem_peel.problem.Problem.energy`
    (else None)."""
    m = problem.model
    ne, npl = m.nelems, m.npeel
    l_p, active, moving = np.empty(npl), np.empty(npl, bool), np.empty(npl, bool)
    ms = (np.empty(ne), np.empty(ne), np.empty(ne), np.empty(ne, dtype=bool))
    # internal forces at the free nodes only (fpos: -1 elsewhere), node by
    # node: what the residual needs, without a (3, nnodes) array
    pattern = problem.pattern
    fpos = pattern.fpos
    R = np.empty((pattern.nfn, 3))
    sums = np.empty(7)
    W, A = (np.empty(ne), np.empty(npl)) if energies else (np.empty(0), np.empty(0))
    Jb, _ = m.adhesion.Jb_all(l_p_n)
    u = _unsigned
    _kernels().evaluate(x, u(problem.t0), u(problem.t1), m.l0, problem.EA,
                        u(problem.inner), u(m.peel_elem), u(problem.start_p),
                        u(m.front_node), m.X_e, m.n_p, problem.l0_p,
                        problem.EA_p, np.ascontiguousarray(Jb, dtype=float),
                        np.ascontiguousarray(l_p_n, dtype=float), detached,
                        problem.formulation == "paper",
                        np.zeros(npl) if l_p0 is None else np.ascontiguousarray(l_p0, float),
                        l_p0 is not None, float(rtol), int(maxiter),
                        fpos, bool(energies), l_p, active, moving, *ms, R, sums, W, A)
    g = pattern.at_free_dofs(R)                                # eq. 3 at the free DOFs
    return l_p, active, moving, ms, g, sums, ((W, A) if energies else None)


def front_phi(problem, ev):
    """:attr:`skfem_peel.problem.Evaluation.phi` of a compiled evaluation
    (uniform substrate, a lean member state with its positions), compiled:
    one pass over the fronts."""
    m = problem.model
    g = ev.ms.require_geometry()
    Jb, _ = m.adhesion.Jb_all(ev.l_p)
    out = np.empty(m.npeel)
    u = _unsigned
    _kernels().front_phi(g.x, u(problem.start_p), u(m.front_node), u(m.peel_elem),
                         ev.ms.l, m.l0, np.ascontiguousarray(ev.l_p, dtype=float), m.n_p,
                         problem.EA_p, np.ascontiguousarray(Jb, dtype=float),
                         ev.detached, ev.ms.slack, problem.formulation == "paper", out)
    return out


def linearized_lp(l_p, idx, start_p, pattern, rate, step):
    """``l_p`` with the fronts ``idx`` moved by ``rate . step`` at their
    junctions ``start_p[idx]`` (:meth:`skfem_peel.problem.Problem.warm_start`),
    compiled: one pass over those fronts, no gathered copies."""
    out = np.empty(l_p.size)
    _kernels().linearized_lp(np.asarray(l_p, dtype=float), idx, start_p, pattern.fpos,
                             rate, pattern.node_array(step), out)
    return out
