"""The numba kernels of :mod:`skfem_peel.fast` (imported only when used).

Each does in one pass over the members what the NumPy reference does in
several; ``tests/test_fast.py`` checks them against it.
"""
import numba
import numpy as np

# error_model="numpy": a division by zero gives inf/NaN as in the NumPy
# reference (the solver then stops cleanly), not a ZeroDivisionError
_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
#: per-member helpers, inlined into the loops that call them
_inline = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")


@_inline
def _law(d0, d1, d2, l_star, EA_e, off_e):  # pragma: no cover - compiled
    """Length, its inverse, lambda_e, N, dN/dl, slack and the log strain
    (0 where it carries nothing) of a member spanning (d0, d1, d2) with
    stress-free length l_star (eqs. 9-13, tension only); two divisions
    (1 / l, 1 / lambda_e = l* / l), the rest products."""
    le = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    inv_le = 1.0 / le
    if off_e:
        return le, inv_le, 1.0, 0.0, 0.0, False, 0.0    # detached: unstressed
    lm = le / l_star                                    # eq. 10
    if lm < 1.0:
        return le, inv_le, lm, 0.0, 0.0, True, 0.0      # tension only: slack
    return _law_of(le, inv_le, lm, np.log(lm), l_star, EA_e)     # eq. 12


@_inline
def _law_of(le, inv_le, lm, eps, l_star, EA_e):  # pragma: no cover - compiled
    """:func:`_law` of a member whose length, its inverse, stretch ``lm`` and
    log strain ``eps = ln lm`` are known (a peeling member at the peel
    length of its return map's last evaluation: no second logarithm)."""
    if lm < 1.0:
        return le, inv_le, lm, 0.0, 0.0, True, 0.0      # tension only: slack
    r = l_star * inv_le                                 # 1 / lambda_e
    # N = EA eps / lambda_e, dN/dl = EA (1 - eps) / (lambda_e^2 l*) = EA (1 - eps) r / l
    return le, inv_le, lm, EA_e * eps * r, EA_e * (1.0 - eps) * r * inv_le, False, eps


@_inline
def _store(e, d0, d1, d2, ls, law, l, n, l_star, lam_e, N, dN_dl,
           slack):  # pragma: no cover - compiled
    le, inv_le, lm, Ne, dNe, sl, _ = law
    l[e] = le
    n[0, e] = d0 * inv_le
    n[1, e] = d1 * inv_le
    n[2, e] = d2 * inv_le
    l_star[e] = ls                                      # eq. 11
    lam_e[e] = lm
    N[e] = Ne                                           # eqs. 2, 13
    dN_dl[e] = dNe
    slack[e] = sl
    return Ne


@_jit
def member_state(x, t0, t1, l0, EA, lpe, off, l, n, l_star, lam_e, N, dN_dl,
                 slack):  # pragma: no cover - compiled
    for e in range(t0.size):
        a, b = t0[e], t1[e]
        d0, d1, d2 = x[0, b] - x[0, a], x[1, b] - x[1, a], x[2, b] - x[2, a]
        ls = l0[e] + lpe[e]
        _store(e, d0, d1, d2, ls, _law(d0, d1, d2, ls, EA[e], off[e]), l, n, l_star,
               lam_e, N, dN_dl, slack)


@_jit
def internal_forces(N, n, t0, t1, R):  # pragma: no cover - compiled
    R[:] = 0.0
    for e in range(t0.size):
        a, b = t0[e], t1[e]
        for c in range(3):
            f = N[e] * n[c, e]
            R[c, b] += f
            R[c, a] -= f

@_jit
def internal_forces_x(N, l, x, t0, t1, R):  # pragma: no cover - compiled
    """:func:`internal_forces` with ``n = (x_b - x_a) / l`` (as the fused
    evaluation computes it)."""
    R[:] = 0.0
    for e in range(t0.size):
        a, b = t0[e], t1[e]
        for c in range(3):
            f = N[e] * ((x[c, b] - x[c, a]) / l[e])
            R[c, b] += f
            R[c, a] -= f


@_inline
def _unit(nv, e, a, b, inv_l, n, x, lean):  # pragma: no cover - compiled
    """The unit vector of member ``e`` into ``nv``: stored (``n``) or, for a
    lean member state, from the positions ``x`` of its ends ``a``, ``b``
    (``inv_l``: one over its length)."""
    for i in range(3):
        nv[i] = (x[i, b] - x[i, a]) * inv_l if lean else n[i, e]


@_inline
def _block(k, nv, e, N, dN_dl, l, n, x, a, b, lean, N_floor):  # pragma: no cover - compiled
    """The 3x3 block ``k`` (flattened) of member ``e`` (eqs. 23-25: axial
    stiffness along ``n``, geometric stiffness across it, both floored at
    ``N_floor / l``)."""
    inv_l = 1.0 / l[e]
    _unit(nv, e, a, b, inv_l, n, x, lean)
    floor = N_floor * inv_l
    geo = max(N[e] * inv_l, floor)
    ax = max(dN_dl[e], floor)
    for i in range(3):
        for j in range(3):
            k[3 * i + j] = (ax - geo) * nv[i] * nv[j]
    k[0] += geo
    k[4] += geo
    k[8] += geo


@_inline
def _at(slot, direct, q):  # pragma: no cover - compiled
    """Where source ``q`` goes: ``q`` itself (``direct``) or ``slot[q]``."""
    return q if direct else slot[q]


@_jit
def tangent_into(N, dN_dl, l, n, x, lean, N_floor, t0, t1, fpos, nfn, slot, direct,
                 out):  # pragma: no cover - compiled
    """The tangent from the member state in one pass over the members.

    Its *sources* are the diagonal blocks (the sum of ``k`` over the elements
    at each free node) and then ``-k`` of the elements between two free
    nodes; source ``q`` goes to ``out[q]`` (``direct``) or to
    ``out[slot[q]]``, the upper triangle QDLDL factors in CSC order (``slot``
    -1: not in the triangle), which is then written directly: the sources
    are never stored.  ``lean``: the unit vectors from the positions ``x``."""
    for q in range(9 * nfn):             # the diagonal blocks are sums
        s = _at(slot, direct, q)
        if s >= 0:
            out[s] = 0.0
    k = np.empty(9)
    nv = np.empty(3)
    off = 9 * nfn
    p = 0                                # internal elements come in element order
    for e in range(t0.size):
        a, b = t0[e], t1[e]
        fa, fb = fpos[a], fpos[b]
        if fa < 0 and fb < 0:
            continue
        _block(k, nv, e, N, dN_dl, l, n, x, a, b, lean, N_floor)
        for f in (fa, fb):
            if f >= 0:
                for q in range(9):
                    s = _at(slot, direct, 9 * f + q)
                    if s >= 0:
                        out[s] += k[q]
        if fa >= 0 and fb >= 0:
            for q in range(9):
                s = _at(slot, direct, off + 9 * p + q)
                if s >= 0:
                    out[s] = -k[q]
            p += 1


@_inline
def _criterion(lam, inv_lam, c, ea, jb, paper, eps):  # pragma: no cover - compiled
    """phi (eq. 15 or the consistent form) and its partials in lambda_e and c
    (``inv_lam = 1 / lambda_e``: no division; ``eps = ln lambda_e``, eq. 12)."""
    if paper:
        phi = ea * (eps * (lam - c) - 0.5 * eps * eps * c) - jb
        f_lam = ea * (1.0 + eps) * (1.0 - c * inv_lam)
        f_c = -ea * (eps + 0.5 * eps * eps)
    else:
        phi = ea * (eps * (1.0 - c * inv_lam) - 0.5 * eps * eps) - jb
        f_lam = ea * inv_lam * (1.0 - eps) * (1.0 - c * inv_lam)
        f_c = -ea * eps * inv_lam
    return phi, f_lam, f_c


@_inline
def _phi(xs0, xs1, xs2, Xe0, Xe1, Xe2, np0, np1, np2, l0, ea, jb, lp,
         paper):  # pragma: no cover - compiled
    """phi (eq. 15 or the consistent form), its slope g in l_p (eq. 21) and
    lambda_e of a peeling member at peel length lp (junction at xs); then
    the member's length, its inverse and ``ln lambda_e`` (what the member
    state needs of the same configuration, :func:`_law_of`)."""
    d0 = Xe0 + lp * np0 - xs0                                   # eq. 8
    d1 = Xe1 + lp * np1 - xs1
    d2 = Xe2 + lp * np2 - xs2
    ln = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    inv_ln = 1.0 / ln
    c = (np0 * d0 + np1 * d1 + np2 * d2) * inv_ln
    ls = l0 + lp                                                # eq. 11
    inv_ls = 1.0 / ls
    lam = ln / ls                    # eq. 10 (as in _law: the same bits, the same slack test)
    eps = np.log(lam)                                           # eq. 12
    phi, f_lam, f_c = _criterion(lam, ls * inv_ln, c, ea, jb, paper, eps)
    g = f_lam * (c - lam) * inv_ls + f_c * (1.0 - c * c) * inv_ln   # eq. 21 (uniform J)
    return phi, g, lam, ln, inv_ln, eps


@_inline
def _front_at(xs0, xs1, xs2, Xe0, Xe1, Xe2, np0, np1, np2, l0, lp, ea, jb, djb, paper,
              d, q, dlp, b):  # pragma: no cover - compiled
    """A peeling member (``X_e``, ``n_p``, ``l0``, ``EA``, ``J b`` and its
    slope ``djb``) at peel length ``lp`` with its junction at ``xs``:
    ``b[3 i + j] = (dr/dl_p)_i (dl_p/dx_s)_j`` (eqs. 23-26) and ``dlp =
    dl_p/dx_s`` (``d``, ``q``: work arrays of 3).  One logarithm and three
    divisions (``1 / l``, ``1 / l*``, ``1 / g``), the rest products."""
    d0 = Xe0 + lp * np0 - xs0                               # eq. 8
    d1 = Xe1 + lp * np1 - xs1
    d2 = Xe2 + lp * np2 - xs2
    ln = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    inv_ln = 1.0 / ln
    n0, n1, n2 = d0 * inv_ln, d1 * inv_ln, d2 * inv_ln       # n
    c = np0 * n0 + np1 * n1 + np2 * n2
    inv_ls = 1.0 / (l0 + lp)                                # eq. 11
    lam = ln * inv_ls
    inv_lam = (l0 + lp) * inv_ln
    eps = np.log(lam)
    N = ea * eps * inv_lam
    dN_dlam = ea * (1.0 - eps) * inv_lam * inv_lam
    if paper:                                               # _criterion's partials
        f_lam = ea * (1.0 + eps) * (1.0 - c * inv_lam)
        f_c = -ea * (eps + 0.5 * eps * eps)
    else:
        f_lam = ea * inv_lam * (1.0 - eps) * (1.0 - c * inv_lam)
        f_c = -ea * eps * inv_lam
    a_lam = f_lam * inv_ls
    a_c = f_c * inv_ln
    inv_g = 1.0 / (a_lam * (c - lam) + a_c * (1.0 - c * c) - djb)
    q0, q1, q2 = np0 - c * n0, np1 - c * n1, np2 - c * n2    # (I - n n^T) n_p
    dlp[0] = (a_lam * n0 + a_c * q0) * inv_g                # eq. 26
    dlp[1] = (a_lam * n1 + a_c * q1) * inv_g
    dlp[2] = (a_lam * n2 + a_c * q2) * inv_g
    r_n = -dN_dlam * (c - lam) * inv_ls
    r_q = -N * inv_ln
    d[0], d[1], d[2] = n0, n1, n2
    q[0], q[1], q[2] = q0, q1, q2
    for i in range(3):
        dr = r_n * d[i] + r_q * q[i]
        for j in range(3):
            b[3 * i + j] = dr * dlp[j]


@_inline
def _front_block(x, s, X_e, n_p, k, l0, l_p, EA, Jb, dJb, paper, d, q, dlp,
                 b):  # pragma: no cover - compiled
    """:func:`_front_at` of peeling member ``k`` at the junction ``x[:, s]``."""
    _front_at(x[0, s], x[1, s], x[2, s], X_e[0, k], X_e[1, k], X_e[2, k], n_p[0, k],
              n_p[1, k], n_p[2, k], l0[k], l_p[k], EA[k], Jb[k], dJb[k], paper, d, q, dlp, b)


@_jit
def peel_correction(x, s_col, X_e, n_p, p_col, l0, l_p, EA, Jb, dJb, paper,
                    out, rate):  # pragma: no cover - compiled
    """:func:`skfem_peel.truss.peel_tangent_correction` member by member:
    row ``r`` is peeling member ``k = p_col[r]`` (its ``X_e``, ``n_p``,
    ``l0``, ``l_p``, ``EA``, ``Jb``, ``dJb``) at the junction ``x[:, s_col[r]]``,
    ``out[r, 3 i + j] = (dr/dl_p)_i (dl_p/dx_s)_j`` (eqs. 23-26); ``rate``
    (``(len(p_col), 3)``, or empty) gets ``dl_p/dx_s``."""
    d = np.empty(3)
    q = np.empty(3)
    dlp = np.empty(3)
    want_rate = rate.shape[0] > 0
    for r in range(p_col.size):
        _front_block(x, s_col[r], X_e, n_p, p_col[r], l0, l_p, EA, Jb, dJb, paper,
                     d, q, dlp, out[r])
        if want_rate:
            for j in range(3):
                rate[r, j] = dlp[j]


@_jit
def peel_into(x, starts, X_e, n_p, p_col, l0, l_p, EA, Jb, dJb, fpos, slot, rate,
              data):  # pragma: no cover - compiled
    """The blocks of :func:`peel_correction` (consistent criterion:
    symmetric) of the peeling members ``p_col`` added straight into the
    triangle ``data`` at the diagonal block of each one's junction
    ``starts[k]`` (``slot``: the pattern's ``lower_slot``,
    -1 above the diagonal or at a prescribed DOF): no blocks stored, none
    summed per junction first.  ``rate`` gets ``dl_p/dx_s``."""
    d = np.empty(3)
    q = np.empty(3)
    dlp = np.empty(3)
    b = np.empty(9)
    for r in range(p_col.size):
        k = p_col[r]
        s = starts[k]
        _front_block(x, s, X_e, n_p, k, l0, l_p, EA, Jb, dJb, False, d, q, dlp, b)
        for j in range(3):
            rate[r, j] = dlp[j]
        f = fpos[s]
        if f < 0:
            continue
        for m in range(9):
            t = slot[9 * f + m]
            if t >= 0:
                data[t] += b[m]


@_jit
def node_sums(fp, blocks, nfn, rows, sums):  # pragma: no cover - compiled
    """Sum the rows of ``blocks`` (m, 9) per free node ``fp`` (-1: skipped):
    the distinct nodes into ``rows`` (first-seen order), their sums into
    ``sums``; returns how many."""
    row_of = np.full(nfn, -1, dtype=np.int64)
    k = 0
    for i in range(fp.size):
        f = fp[i]
        if f < 0:
            continue
        r = row_of[f]
        if r < 0:
            r = k
            row_of[f] = k
            rows[k] = f
            for q in range(9):
                sums[k, q] = 0.0
            k += 1
        for q in range(9):
            sums[r, q] += blocks[i, q]
    return k


@_inline
def _return_one(xs0, xs1, xs2, Xe0, Xe1, Xe2, np0, np1, np2, l0, ea, jb, lo, paper,
                tension_only, x0, warm, rtol, maxiter,
                need_trial=True):  # pragma: no cover - compiled
    """The return map of one member (eqs. 17-22): the same bracketed Newton
    iteration, safeguards and stopping tests as the NumPy reference.
    Returns (l_p, active, trial phi, at_trial, l, 1 / l, lambda_e,
    ln lambda_e): ``at_trial`` where the front stays at ``lo`` after its
    trial, and then the member's length, its inverse, stretch and log strain
    there (:func:`_law_of` builds its state from them).

    Without ``need_trial`` (the caller discards the trial phi), the
    consistent criterion and a warm start ``x0 > lo``: phi at ``x0``, the
    Newton iteration's first, is computed first, and where it is positive the
    trial at ``lo`` is not: the potential is convex in ``l_p`` while
    ``lambda_e <= e`` (docs/formulation.md), so phi does not increase in
    ``l_p`` and ``phi(lo) >= phi(x0) > 0`` (the front is active, and taut at
    ``lo``).  ``lambda_e <= e`` is checked on the whole of ``[lo, x0]``: the
    length is convex in ``l_p``, so at most the larger of its end values.
    The iterates are the same as with the trial."""
    hi = np.inf
    x = max(x0, lo) if warm else lo
    known = False                  # phi, g, lam at x known (not computed again)
    skip = False                   # the trial skipped
    phi_trial = np.nan
    if not need_trial and not paper and warm and x0 > lo:
        phi, g, lam, _, _, _ = _phi(xs0, xs1, xs2, Xe0, Xe1, Xe2, np0, np1, np2, l0, ea,
                                    jb, x, paper)
        known = True
        if phi > 0 and lam > 1.0:
            d0, d1, d2 = Xe0 + lo * np0 - xs0, Xe1 + lo * np1 - xs1, Xe2 + lo * np2 - xs2
            l_lo = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            skip = max(l_lo, lam * (l0 + x)) <= np.e * (l0 + lo)
    if not skip:
        p_lo, g_lo, lam_lo, ln, inv_ln, eps = _phi(xs0, xs1, xs2, Xe0, Xe1, Xe2, np0, np1,
                                                   np2, l0, ea, jb, lo, paper)
        phi_trial = p_lo
        act = p_lo > 0
        if tension_only:
            act = act and lam_lo > 1.0
        if not act:
            if paper or not lam_lo > np.e:
                return lo, False, phi_trial, True, ln, inv_ln, lam_lo, eps
            # the criterion falls beyond lambda_e = e: where it is positive at
            # e the front starts on the way there (peel.return_map)
            l1 = _stretch_e(xs0, xs1, xs2, Xe0, Xe1, Xe2, np0, np1, np2, l0)
            p1, g1, lam1, _, _, _ = _phi(xs0, xs1, xs2, Xe0, Xe1, Xe2, np0, np1, np2, l0,
                                         ea, jb, l1, paper)
            if not (p1 > 0 and l1 > lo):
                return lo, False, phi_trial, True, ln, inv_ln, lam_lo, eps
            lo = l1
            x = l1
            phi, g, lam, known = p1, g1, lam1, True
        elif x == lo:              # the trial is the first iterate
            phi, g, lam, known = p_lo, g_lo, lam_lo, True
    for it in range(maxiter):
        if known:
            known = False
        else:
            phi, g, lam, _, _, _ = _phi(xs0, xs1, xs2, Xe0, Xe1, Xe2, np0, np1, np2, l0,
                                        ea, jb, x, paper)
        if tension_only and lam < 1.0:
            phi, g = -jb, 0.0              # slack: no elastic energy released
        if phi > 0:
            lo = x
        else:
            hi = x
        xn = x - phi / g if g != 0.0 else np.nan                # eq. 22
        l_scale = l0 + x
        bad = not np.isfinite(xn) or xn < lo or xn > hi or g >= 0
        if bad:
            xn = 0.5 * (lo + hi) if np.isfinite(hi) else lo + max(2.0 * (x - lo),
                                                                  0.1 * l_scale)
        if phi == 0:
            xn = x
        step = abs(xn - x)
        x = xn
        if ((not bad and step <= 1e-8 * l_scale) or step <= rtol * l_scale
                or abs(phi) <= 1e-14 * jb
                or (np.isfinite(hi) and hi - lo <= rtol * l_scale)):
            break
    return x, True, phi_trial, False, 1.0, 1.0, 1.0, 0.0


@_inline
def _stretch_e(xs0, xs1, xs2, Xe0, Xe1, Xe2, np0, np1, np2, l0):  # pragma: no cover - compiled
    """The peel length at which a member stretched beyond ``lambda_e = e``
    at its bound comes back to ``e`` (the larger root of ``|X_e + l_p n_p -
    x_s|^2 = e^2 (l0 + l_p)^2``, a quadratic; its stretch falls with
    ``l_p``): :func:`skfem_peel.peel.stretch_e`."""
    d0, d1, d2 = Xe0 - xs0, Xe1 - xs1, Xe2 - xs2
    e2 = np.e * np.e
    B = 2.0 * (d0 * np0 + d1 * np1 + d2 * np2 - e2 * l0)
    C = d0 * d0 + d1 * d1 + d2 * d2 - e2 * l0 * l0
    return (B + np.sqrt(max(B * B + 4.0 * (e2 - 1.0) * C, 0.0))) / (2.0 * (e2 - 1.0))


@_jit
def return_map(x_s, X_e, n_p, l0, l_p_n, EA, Jb, paper, tension_only, l_p0, warm, rtol,
               maxiter, l_p, active, moving, phi_trial):  # pragma: no cover - compiled
    """:func:`skfem_peel.peel.return_map` on a uniform substrate, member by member."""
    for i in range(l_p_n.size):
        l_p[i], active[i], phi_trial[i], _, _, _, _, _ = _return_one(
            x_s[0, i], x_s[1, i], x_s[2, i], X_e[0, i], X_e[1, i], X_e[2, i],
            n_p[0, i], n_p[1, i], n_p[2, i], l0[i], EA[i], Jb[i], l_p_n[i], paper,
            tension_only, l_p0[i], warm, rtol, maxiter)
        moving[i] = active[i]


@_jit
def evaluate(x, t0, t1, l0, EA, inner, peel_elem, start_p, front_node, X_e, n_p, l0_p, EA_p,
             Jb, l_p_n, detached, paper, l_p0, warm, rtol, maxiter, fpos, want_energy, l_p,
             active, moving, l, N, dN_dl, slack, R, sums, W, A):  # pragma: no cover - compiled
    """One configuration in two passes: member by member the state and
    forces of the ``inner`` members (those that end at no front: they do not
    depend on the peel lengths); then front by front, the return map at its
    junction (eqs. 17-22), the front moved to X_e + l_p n_p (eq. 1) and the
    peeling member's state and forces (where the peeling members come last,
    as in a scene's compiled model, the forces are summed in member order).  The member state
    is the lean one of eqs. 9-13 (``n``, ``l*`` and ``lambda_e`` are not
    stored); the internal forces go to the free nodes (``R[fpos[node]]``;
    ``fpos`` is -1 at the others).  A front that stays at its bound after
    its trial (most of them, every iteration) gives its member the length
    and logarithm of that trial: one square root and one logarithm per
    peeling member.  ``sums``: what the iteration's tests read of the state
    (:class:`skfem_peel.problem.Sums`: sum of N, of l, of l_p, max |N|, sum
    of N^2, max |x|, and with ``want_energy`` the sum of ``|W|`` and
    ``|A|``), in the same passes.  With ``want_energy``: the stored energy
    ``1/2 EA l* (ln lambda_e)^2`` of every member in ``W`` and the adhesion
    energy ``J b l_p`` of every front in ``A``
    (:meth:`skfem_peel.problem.Problem.energy`), from the same
    logarithms."""
    R[:] = 0.0
    s_lp = s_E = s_N = s_l = s_N2 = m_N = 0.0
    for j in range(inner.size):
        e = inner[j]
        a, b = t0[e], t1[e]
        d0, d1, d2 = x[0, b] - x[0, a], x[1, b] - x[1, a], x[2, b] - x[2, a]
        ls = l0[e]
        le, inv_le, _, Ne, dNe, sl, eps = _law(d0, d1, d2, ls, EA[e], False)
        l[e], N[e], dN_dl[e], slack[e] = le, Ne, dNe, sl
        if want_energy:
            W[e] = 0.5 * EA[e] * ls * eps * eps                # 0 when slack
            s_E += abs(W[e])
        s_N += Ne
        s_l += le
        s_N2 += Ne * Ne
        m_N = max(m_N, abs(Ne))
        Nl = Ne * inv_le
        f0, f1, f2 = Nl * d0, Nl * d1, Nl * d2                # N n
        fb, fa = fpos[b], fpos[a]
        if fb >= 0:
            R[fb, 0] += f0
            R[fb, 1] += f1
            R[fb, 2] += f2
        if fa >= 0:
            R[fa, 0] -= f0
            R[fa, 1] -= f1
            R[fa, 2] -= f2
    for i in range(l_p_n.size):
        s = start_p[i]
        e = peel_elem[i]
        xs0, xs1, xs2 = x[0, s], x[1, s], x[2, s]
        lp, act, off = l_p_n[i], False, detached[i]
        at_trial = False
        ln = inv_ln = lam = eps = 1.0
        if not off:
            lp, act, _, at_trial, ln, inv_ln, lam, eps = _return_one(
                xs0, xs1, xs2, X_e[0, i], X_e[1, i], X_e[2, i],
                n_p[0, i], n_p[1, i], n_p[2, i], l0_p[i], EA_p[i], Jb[i], l_p_n[i], paper,
                True, l_p0[i], warm, rtol, maxiter, False)
        l_p[i], active[i], moving[i] = lp, act, act
        s_lp += lp
        if want_energy:
            A[i] = Jb[i] * lp                                  # b int_0^l_p J ds, J uniform
            s_E += abs(A[i])
        f = front_node[i]
        xf0 = X_e[0, i] + lp * n_p[0, i]                       # eq. 1
        xf1 = X_e[1, i] + lp * n_p[1, i]
        xf2 = X_e[2, i] + lp * n_p[2, i]
        x[0, f], x[1, f], x[2, f] = xf0, xf1, xf2
        d0, d1, d2 = xf0 - xs0, xf1 - xs1, xf2 - xs2           # (the member runs s -> f)
        ls = l0[e] + lp                                        # eq. 11
        # (below: the inner pass's stores, sums and forces written out again; a
        # shared inlined helper for them measured 1.2-1.3x slower per evaluation)
        if at_trial:                                           # (the trial's configuration)
            le, inv_le, _, Ne, dNe, sl, eps = _law_of(ln, inv_ln, lam, eps, ls, EA[e])
        else:
            le, inv_le, _, Ne, dNe, sl, eps = _law(d0, d1, d2, ls, EA[e], off)
        l[e], N[e], dN_dl[e], slack[e] = le, Ne, dNe, sl
        if want_energy:
            W[e] = 0.5 * EA[e] * ls * eps * eps                # 0 when slack or off
            s_E += abs(W[e])
        s_N += Ne
        s_l += le
        s_N2 += Ne * Ne
        m_N = max(m_N, abs(Ne))
        Nl = Ne * inv_le
        f0, f1, f2 = Nl * d0, Nl * d1, Nl * d2                 # N n
        ff, fs = fpos[f], fpos[s]
        if ff >= 0:
            R[ff, 0] += f0
            R[ff, 1] += f1
            R[ff, 2] += f2
        if fs >= 0:
            R[fs, 0] -= f0
            R[fs, 1] -= f1
            R[fs, 2] -= f2
    m_x = 0.0
    for c in range(3):
        for k in range(x.shape[1]):
            m_x = max(m_x, abs(x[c, k]))
    sums[0], sums[1], sums[2], sums[3], sums[4], sums[5] = s_N, s_l, s_lp, m_N, s_N2, m_x
    sums[6] = s_E


@_jit
def front_phi(x, start_p, front_node, peel_elem, l, l0, l_p, n_p, EA_p, Jb, detached, slack,
              paper, out):  # pragma: no cover - compiled
    """phi of every front at its returned ``l_p`` (eq. 15 or the consistent
    form; 0 where the strip is detached or slack) from the member lengths
    ``l`` and the positions: :attr:`skfem_peel.problem.Evaluation.phi`."""
    for i in range(l_p.size):
        e = peel_elem[i]
        if detached[i] or slack[e]:
            out[i] = 0.0
            continue
        s, f = start_p[i], front_node[i]
        le = l[e]
        c = (n_p[0, i] * (x[0, f] - x[0, s]) + n_p[1, i] * (x[1, f] - x[1, s])
             + n_p[2, i] * (x[2, f] - x[2, s])) / le
        lam = le / (l0[e] + l_p[i])                             # eqs. 10-11
        out[i] = _criterion(lam, 1.0 / lam, c, EA_p[i], Jb[i], paper, np.log(lam))[0]


@_jit
def starting_fronts(x, start_p, X_e, n_p, l0, l_p, EA, Jb, dJb, quiet, fpos, F,
                    go, off):  # pragma: no cover - compiled
    """:func:`skfem_peel.globalization.starting_fronts` (consistent
    criterion), front by front: ``go[i]`` where the step (``F``: its move of
    every free node, ``(nfn, 3)``, :meth:`~skfem_peel.assembly.Pattern.node_array`)
    raises phi of the ``quiet`` front ``i`` above zero at first order, and
    then its offset in ``-r``, ``(dr/dl_p) phi / g``, in ``off[:, i]``.  Returns the
    number of them."""
    count = 0
    for i in range(quiet.size):
        go[i] = False
        if not quiet[i]:
            continue
        s = start_p[i]
        f = fpos[s]
        ds0 = ds1 = ds2 = 0.0
        if f >= 0:
            ds0, ds1, ds2 = F[f, 0], F[f, 1], F[f, 2]
        lp = l_p[i]
        d0 = X_e[0, i] + lp * n_p[0, i] - x[0, s]                   # eq. 8
        d1 = X_e[1, i] + lp * n_p[1, i] - x[1, s]
        d2 = X_e[2, i] + lp * n_p[2, i] - x[2, s]
        ln = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        inv_ln = 1.0 / ln
        n0, n1, n2 = d0 * inv_ln, d1 * inv_ln, d2 * inv_ln
        c = n_p[0, i] * n0 + n_p[1, i] * n1 + n_p[2, i] * n2
        inv_ls = 1.0 / (l0[i] + lp)                                  # eq. 11
        lam = ln * inv_ls
        inv_lam = (l0[i] + lp) * inv_ln
        ea = EA[i]
        phi, f_lam, f_c = _criterion(lam, inv_lam, c, ea, Jb[i], False, np.log(lam))
        q0, q1, q2 = n_p[0, i] - c * n0, n_p[1, i] - c * n1, n_p[2, i] - c * n2
        a_n = -f_lam * inv_ls
        a_q = -f_c * inv_ln
        lin = phi + (a_n * n0 + a_q * q0) * ds0 + (a_n * n1 + a_q * q1) * ds1 \
            + (a_n * n2 + a_q * q2) * ds2
        if lin <= 0.0:
            continue
        go[i] = True
        count += 1
        eps = np.log(lam)
        N = ea * eps * inv_lam
        dN_dlam = ea * (1.0 - eps) * inv_lam * inv_lam
        g = f_lam * (c - lam) * inv_ls + f_c * (1.0 - c * c) * inv_ln - dJb[i]   # eq. 21
        r_n = -dN_dlam * (c - lam) * inv_ls * phi / g
        r_q = -N * inv_ln * phi / g
        off[0, i] = r_n * n0 + r_q * q0
        off[1, i] = r_n * n1 + r_q * q1
        off[2, i] = r_n * n2 + r_q * q2
    return count


@_inline
def _end_move(F, fa, fb):  # pragma: no cover - compiled
    """How much farther a member's end ``b`` moves than its start ``a``
    (``F``: the move of every free node, ``(nfn, 3)``; ``fa``, ``fb``: their
    rows, -1 at a node that does not move)."""
    s0 = s1 = s2 = 0.0
    if fb >= 0:
        s0, s1, s2 = F[fb, 0], F[fb, 1], F[fb, 2]
    if fa >= 0:
        s0 -= F[fa, 0]
        s1 -= F[fa, 1]
        s2 -= F[fa, 2]
    return s0, s1, s2


@_jit
def ordinary_excess(x, t0, t1, inner, fpos, F, l0, EA, N, l, W):  # pragma: no cover - compiled
    """Over the ordinary members ``inner`` (they end at no front): the sum
    of ``W_e(x + step) - W_e(x) - (N n)_e . (step_b - step_a)`` (each
    member's stored energy ``1/2 EA l0 (ln lambda_e)^2``, eq. 12, beyond
    its linearization: ``F``, the move of every free node, ``(nfn, 3)``;
    ``N``, ``l``, ``W`` the iterate's forces, lengths and energies), and the
    sum of the magnitudes of its terms (its round-off scale)."""
    s = 0.0
    mag = 0.0
    for j in range(inner.size):
        e = inner[j]
        a, b = t0[e], t1[e]
        d0 = x[0, b] - x[0, a]
        d1 = x[1, b] - x[1, a]
        d2 = x[2, b] - x[2, a]
        s0, s1, s2 = _end_move(F, fpos[a], fpos[b])
        if s0 == 0.0 and s1 == 0.0 and s2 == 0.0:
            continue
        ls = l0[e]
        q0, q1, q2 = d0 + s0, d1 + s1, d2 + s2
        lam = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2) / ls          # eq. 10 at x + step
        w1 = 0.0
        if lam > 1.0:
            eps = np.log(lam)                                     # eq. 12
            w1 = 0.5 * EA[e] * ls * eps * eps
        lin = N[e] * (d0 * s0 + d1 * s1 + d2 * s2) / l[e]
        s += w1 - W[e] - lin
        mag += w1 + abs(W[e]) + abs(lin)
    return s, mag


@_jit
def member_excess(x, t0, t1, fpos, F, N, l, W0, W1, peel_of, A0, A1,
                  out):  # pragma: no cover - compiled
    """Every member's change of its reduced potential along a step beyond
    its first-order part, into ``out``: ``W1 - W0 - (N n) . (s_b - s_a)``
    (``F``: the move of every free node, ``(nfn, 3)``; ``x``, ``N``, ``l``,
    ``W0`` the iterate's positions, forces, lengths and energies, ``W1`` the
    trial's), and for a peeling member its strip's adhesion energy change
    ``A1 - A0`` too; returns the sum."""
    total = 0.0
    for e in range(t0.size):
        a, b = t0[e], t1[e]
        s0, s1, s2 = _end_move(F, fpos[a], fpos[b])
        v = W1[e] - W0[e]
        if s0 != 0.0 or s1 != 0.0 or s2 != 0.0:
            v -= N[e] * ((x[0, b] - x[0, a]) * s0 + (x[1, b] - x[1, a]) * s1
                         + (x[2, b] - x[2, a]) * s2) / l[e]
        k = peel_of[e]
        if k >= 0:
            v += A1[k] - A0[k]
        out[e] = v
        total += v
    return total


@_jit
def stretched_slack(x, t0, t1, fpos, F, l0, peel_of, l_p, slack, skip, idx,
                    lam):  # pragma: no cover - compiled
    """The slack members ``e`` (not ``skip[e]``) longer than ``l* = l0 +
    l_p`` (eq. 11) at ``x`` moved by the step (``F``: the move of every free
    node, ``(nfn, 3)``): their indices in ``idx[:count]`` and ``lambda_e``
    there in ``lam[:count]``; returns ``count``."""
    count = 0
    for e in range(t0.size):
        if not slack[e] or skip[e]:
            continue
        a, b = t0[e], t1[e]
        d0 = x[0, b] - x[0, a]
        d1 = x[1, b] - x[1, a]
        d2 = x[2, b] - x[2, a]
        fb, fa = fpos[b], fpos[a]
        if fb >= 0:
            d0 += F[fb, 0]
            d1 += F[fb, 1]
            d2 += F[fb, 2]
        if fa >= 0:
            d0 -= F[fa, 0]
            d1 -= F[fa, 1]
            d2 -= F[fa, 2]
        p = peel_of[e]
        ls = l0[e] + (l_p[p] if p >= 0 else 0.0)
        l2 = d0 * d0 + d1 * d1 + d2 * d2
        if l2 > ls * ls:
            idx[count] = e
            lam[count] = np.sqrt(l2) / ls                          # eq. 10
            count += 1
    return count


@_jit
def add_at(flat, idx, du):  # pragma: no cover - compiled
    """``flat[idx] += du`` (distinct ``idx``) in one pass."""
    for k in range(idx.size):
        flat[idx[k]] += du[k]


@_jit
def sym_matvec(indptr, indices, data, v, y):  # pragma: no cover - compiled
    """``y = (U + U^T - diag(U)) v`` for the upper triangle ``U`` in CSC
    form: the symmetric matrix's product in one pass over the triangle."""
    y[:] = 0.0
    for j in range(v.size):
        vj = v[j]
        acc = 0.0
        for k in range(indptr[j], indptr[j + 1]):
            i = indices[k]
            a = data[k]
            if i == j:
                acc += a * vj
            else:
                y[i] += a * vj
                acc += a * v[i]
        y[j] += acc


@_jit
def second_order_forces(F_step, k, l, n, x, lean, t0, t1, fpos, R):  # pragma: no cover - compiled
    """The forces ``k |du_perp|^2 / (2 l)`` along every member that the
    step adds at second order (``F_step``: its move of every free node,
    ``(nfn, 3)``; ``du_perp`` the relative move across the member),
    assembled at the free nodes (``R[fpos[node]]``)."""
    R[:] = 0.0
    nv = np.empty(3)
    for e in range(t0.size):
        if k[e] == 0.0:
            continue
        a, b = t0[e], t1[e]
        fa, fb = fpos[a], fpos[b]
        if fa < 0 and fb < 0:
            continue
        inv_l = 1.0 / l[e]
        _unit(nv, e, a, b, inv_l, n, x, lean)
        r0, r1, r2 = _end_move(F_step, fa, fb)
        along = r0 * nv[0] + r1 * nv[1] + r2 * nv[2]
        F = k[e] * 0.5 * (r0 * r0 + r1 * r1 + r2 * r2 - along * along) * inv_l
        for c in range(3):
            if fb >= 0:
                R[fb, c] += F * nv[c]
            if fa >= 0:
                R[fa, c] -= F * nv[c]


@_jit
def linearized_lp(l_p, idx, start_p, fpos, rate, F,
                  out):  # pragma: no cover - compiled
    """``out = l_p`` with ``out[k] += rate[r] . F[fpos[start_p[k]]]`` for the
    fronts ``k = idx[r]`` (eq. 26's rate times the junction's move, ``F`` the
    step's move of every free node, 0 at prescribed DOFs: the return map's
    linearized start)."""
    out[:] = l_p
    for r in range(idx.size):
        k = idx[r]
        f = fpos[start_p[k]]
        if f < 0:
            continue
        acc = rate[r, 0] * F[f, 0] + rate[r, 1] * F[f, 1] + rate[r, 2] * F[f, 2]
        if np.isfinite(acc):            # (a rate of a front at its slope's zero: no start)
            out[k] += acc


#: (unsigned index arithmetic: numba then indexes without the wraparound
#: test of negative indices, a third of a triangular solve's time)
_ONE = np.uint64(1)
_TWO = np.uint64(2)


@_inline
def _ldl_reach(k, mark, Ap, Ai, Asrc, data, parent, y, flag, stack,
               work):  # pragma: no cover - compiled
    """Column ``k`` of the permuted upper triangle scattered into ``y``, and
    the reach of row ``k`` in the elimination tree into ``stack[top:]``,
    descendants first (``flag`` marked ``mark``); returns ``(top, A_kk)``."""
    flag[k] = mark
    top = stack.size
    dk = 0.0
    for p in range(Ap[k], Ap[k + 1]):
        i = Ai[p]
        v = data[Asrc[p]]
        if i == k:
            dk += v
            continue
        y[i] += v
        ln = 0
        while flag[i] != mark:              # the path up to the reach found so far
            work[ln] = i
            ln += 1
            flag[i] = mark
            i = parent[i]
        while ln > 0:
            top -= 1
            ln -= 1
            stack[top] = work[ln]
    return top, dk


@_inline
def _ldl_entry(j, pos, Lp, Li, Lx, Dinv, y):  # pragma: no cover - compiled
    """``L[k, j]`` into ``Lx[pos]`` from ``y[j]`` (consumed), after the
    entries of column ``j`` above ``pos`` (rows below ``k``) update ``y``;
    returns what it takes from ``D_k``."""
    yj = y[j]
    y[j] = 0.0
    for p in range(Lp[j], pos):
        y[Li[p]] -= Lx[p] * yj
    lkj = yj * Dinv[j]
    Lx[pos] = lkj
    return yj * lkj


@_inline
def _ldl_pivot(k, dk, D, Dinv):  # pragma: no cover - compiled
    """``D_k = dk`` and its inverse; False for a zero or non-finite pivot."""
    D[k] = dk
    if dk == 0.0 or not np.isfinite(dk):
        return False
    Dinv[k] = 1.0 / dk
    return True


@_jit
def ldl_factor(mark0, Ap, Ai, Asrc, data, Lp, Li, parent, Lx, D, Dinv, y, flag, stack,
               work, nxt):  # pragma: no cover - compiled
    """The up-looking LDL^T factorization of the permuted upper triangle
    (column ``k``: rows ``Ai[Ap[k]:Ap[k+1]]``, values ``data[Asrc[...]]``)
    into the fixed pattern ``Lp``, ``Li`` (strictly lower CSC, rows
    ascending in each column; ``parent`` its elimination tree), ``D`` and
    ``Dinv = 1 / D``: row ``k`` is the sparse triangular solve ``L[:k, :k] D
    l_k = A[:k, k]`` over its reach, its entries appended to their columns.
    ``flag`` marks a row's reach with ``mark0 + k`` (unique across calls: no
    reset).  Returns -1, or the first row with a zero or non-finite pivot."""
    for k in range(D.size):
        nxt[k] = Lp[k]
        top, dk = _ldl_reach(k, mark0 + k, Ap, Ai, Asrc, data, parent, y, flag, stack, work)
        for t in range(top, stack.size):
            j = stack[t]
            pos = nxt[j]
            nxt[j] = pos + _ONE
            dk -= _ldl_entry(j, pos, Lp, Li, Lx, Dinv, y)
        if not _ldl_pivot(k, dk, D, Dinv):     # (y is clean: its entries were consumed)
            return k
    return -1


@_jit
def ldl_refactor(rows, mark0, Ap, Ai, Asrc, data, Lp, Li, parent, Lx, D, Dinv, y, flag,
                 stack, work):  # pragma: no cover - compiled
    """:func:`ldl_factor` of the rows ``rows`` only (ascending, closed under
    ``parent``: the changed columns and their ancestors, which are the only
    rows a change of those columns alters).  The position of ``(k, j)`` in
    column ``j`` is found by bisection; the entries before it are those of
    the rows below ``k``, recomputed already or unchanged."""
    for r in range(rows.size):
        k = rows[r]
        top, dk = _ldl_reach(k, mark0 + r, Ap, Ai, Asrc, data, parent, y, flag, stack, work)
        for t in range(top, stack.size):
            j = stack[t]
            lo, hi = Lp[j], Lp[j + 1]       # (k is in column j)
            while lo < hi:
                mid = (lo + hi) // _TWO
                if Li[mid] < k:
                    lo = mid + _ONE
                else:
                    hi = mid
            dk -= _ldl_entry(j, lo, Lp, Li, Lx, Dinv, y)
        if not _ldl_pivot(k, dk, D, Dinv):
            return k
    return -1


@_jit
def etree_closure(cols, parent, flag, mark, out):  # pragma: no cover - compiled
    """The columns ``cols`` and all their ancestors in the elimination tree
    ``parent`` into ``out`` (each once, ``flag`` marked ``mark``); returns
    how many."""
    c = 0
    for i0 in cols:
        i = i0
        while i != -1 and flag[i] != mark:
            flag[i] = mark
            out[c] = i
            c += 1
            i = parent[i]
    return c


@_jit
def ldl_solve(P, Lp, Li, Lx, Dinv, b, x, out):  # pragma: no cover - compiled
    """``A out = b`` from ``L D L^T = A[P][:, P]`` (``Dinv = 1 / D``; ``x``:
    work, n)."""
    n = Dinv.size
    for k in range(n):
        x[k] = b[P[k]]
    for j in range(n):                      # L (unit diagonal)
        xj = x[j]
        for p in range(Lp[j], Lp[j + 1]):
            x[Li[p]] -= Lx[p] * xj
    for j in range(n - 1, -1, -1):          # D, then L^T
        s = x[j] * Dinv[j]
        for p in range(Lp[j], Lp[j + 1]):
            s -= Lx[p] * x[Li[p]]
        x[j] = s
        out[P[j]] = s


@_jit
def unheld_members(slack, moving, detached, peel_of, t0, t1, fpos, held,
                   out):  # pragma: no cover - compiled
    """:func:`skfem_peel.globalization.unheld_slack`'s scan in two passes:
    ``held`` (zeros on entry) gets the number of stiff members at each node
    (taut, and for a peeling member also not moving nor detached), ``out``
    the ordinary slack members with a free end that no stiff member holds;
    returns how many."""
    for e in range(t0.size):
        k = peel_of[e]
        if not slack[e] and (k < 0 or not (moving[k] or detached[k])):
            held[t0[e]] += 1
            held[t1[e]] += 1
    c = 0
    for e in range(t0.size):
        if slack[e] and peel_of[e] < 0:
            a, b = t0[e], t1[e]
            if (held[a] == 0 and fpos[a] >= 0) or (held[b] == 0 and fpos[b] >= 0):
                out[c] = e
                c += 1
    return c


# -- the local relaxation (skfem_peel.relax) -------------------------------------------

@_inline
def _local(s, x, ptr, members, t0, t1, l0, EA, peel_of, X_e, n_p, l0_p, EA_p, Jb, l_p_n,
           detached, paper, l_p0, warm, rtol, maxiter, N_floor, want, g, H, d, q, dlp,
           b):  # pragma: no cover - compiled
    """:meth:`skfem_peel.relax.Relaxation.local_state` of one node ``s`` at
    its position in ``x``: returns its local energy (its members' stored
    energies and their fronts' adhesion); ``want`` 1 or 2 also fills the
    gradient ``g`` (3), 2 also the Hessian ``H`` (9) (eqs. 23-26, the fronts'
    correction where they move)."""
    W = 0.0
    for c in range(3):
        g[c] = 0.0
    for c in range(9):
        H[c] = 0.0
    for j in range(ptr[s], ptr[s + 1]):
        e = members[j]
        a, bn = t0[e], t1[e]
        p = peel_of[e]
        lp = 0.0
        mov = False
        off = p >= 0 and detached[p]
        xa0, xa1, xa2 = x[0, a], x[1, a], x[2, a]
        if p >= 0 and not off:            # the return map at the junction (eqs. 17-22)
            lp, mov = _return_one(xa0, xa1, xa2, X_e[0, p], X_e[1, p], X_e[2, p],
                                  n_p[0, p], n_p[1, p], n_p[2, p], l0_p[p], EA_p[p], Jb[p],
                                  l_p_n[p], paper, True, l_p0[p], warm, rtol, maxiter,
                                  False)[:2]
            xb0 = X_e[0, p] + lp * n_p[0, p]                      # eq. 1
            xb1 = X_e[1, p] + lp * n_p[1, p]
            xb2 = X_e[2, p] + lp * n_p[2, p]
            W += Jb[p] * lp                                       # adhesion, J uniform
        else:
            xb0, xb1, xb2 = x[0, bn], x[1, bn], x[2, bn]
        d0, d1, d2 = xb0 - xa0, xb1 - xa1, xb2 - xa2
        ls = l0[e] + lp                                           # eq. 11
        le, inv_le, _, Ne, dNe, _, eps = _law(d0, d1, d2, ls, EA[e], off)
        W += 0.5 * EA[e] * ls * eps * eps
        if want == 0:
            continue
        sg = Ne * inv_le if bn == s else -Ne * inv_le
        g[0] += sg * d0
        g[1] += sg * d1
        g[2] += sg * d2
        if want == 1:
            continue
        n0, n1, n2 = d0 * inv_le, d1 * inv_le, d2 * inv_le
        floor = N_floor * inv_le
        geo = max(Ne * inv_le, floor)
        ax = max(dNe, floor) - geo
        H[0] += ax * n0 * n0 + geo
        H[1] += ax * n0 * n1
        H[2] += ax * n0 * n2
        H[3] += ax * n1 * n0
        H[4] += ax * n1 * n1 + geo
        H[5] += ax * n1 * n2
        H[6] += ax * n2 * n0
        H[7] += ax * n2 * n1
        H[8] += ax * n2 * n2 + geo
        if mov:                           # eq. 26: the front follows the junction
            _front_at(xa0, xa1, xa2, X_e[0, p], X_e[1, p], X_e[2, p], n_p[0, p],
                      n_p[1, p], n_p[2, p], l0_p[p], lp, EA_p[p], Jb[p], 0.0, paper,
                      d, q, dlp, b)
            for c in range(9):
                H[c] += b[c]
    return W


@_inline
def _solve3(H, g, free, s, dv):  # pragma: no cover - compiled
    """``dv = -H^-1 g`` with the fixed components of node ``s`` (``free``)
    held (identity rows and columns), by Gaussian elimination with partial
    pivoting; False where a pivot is zero."""
    A = np.empty((3, 4))
    for i in range(3):
        for j in range(3):
            A[i, j] = H[3 * i + j] if (free[i, s] and free[j, s]) else (
                1.0 if i == j else 0.0)
        A[i, 3] = -g[i]
    for c in range(3):
        r = c
        for i in range(c + 1, 3):
            if abs(A[i, c]) > abs(A[r, c]):
                r = i
        if A[r, c] == 0.0 or not np.isfinite(A[r, c]):
            return False
        if r != c:
            for j in range(4):
                A[c, j], A[r, j] = A[r, j], A[c, j]
        for i in range(c + 1, 3):
            f = A[i, c] / A[c, c]
            for j in range(c, 4):
                A[i, j] -= f * A[c, j]
    for i in range(2, -1, -1):
        v = A[i, 3]
        for j in range(i + 1, 3):
            v -= A[i, j] * dv[j]
        dv[i] = v / A[i, i]
    return True


@_jit
def relax_nodes(order, x, free, ptr, members, t0, t1, l0, EA, peel_of, X_e, n_p, l0_p, EA_p,
                Jb, l_p_n, detached, paper, l_p0, warm, rtol, maxiter, N_floor, iterations,
                tol, residual, sigma):  # pragma: no cover - compiled
    """:meth:`skfem_peel.relax.Relaxation.relax` node by node in ``order``
    (its colour classes one after the other: no two nodes of a class share a
    member, so this is the NumPy reference's class-by-class iteration), in
    place in ``x``: up to ``iterations`` Newton steps on each node's local
    energy (or, with ``residual``, the norm of its local residual) with a
    backtracking search of 8 halvings and the sufficient decrease ``sigma``.
    Returns the number of member evaluations."""
    g = np.empty(3)
    H = np.empty(9)
    gt = np.empty(3)
    Ht = np.empty(9)
    dv = np.empty(3)
    d = np.empty(3)
    q = np.empty(3)
    dlp = np.empty(3)
    b = np.empty(9)
    cost = 0
    for i in range(order.size):
        s = order[i]
        deg = ptr[s + 1] - ptr[s]
        have = False                      # the local state at x known (a full step's)
        W0 = 0.0
        for k in range(iterations):
            if not have:
                W0 = _local(s, x, ptr, members, t0, t1, l0, EA, peel_of, X_e, n_p, l0_p,
                            EA_p, Jb, l_p_n, detached, paper, l_p0, warm, rtol, maxiter,
                            N_floor, 2, g, H, d, q, dlp, b)
                cost += deg
            have = False
            for c in range(3):
                if not free[c, s]:
                    g[c] = 0.0
            gn = np.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
            if residual:
                W0 = gn
            if not gn > tol:
                break
            if not _solve3(H, g, free, s, dv):
                break
            slope = -gn if residual else g[0] * dv[0] + g[1] * dv[1] + g[2] * dv[2]
            if not slope < 0.0:
                break
            y0, y1, y2 = x[0, s], x[1, s], x[2, s]
            full = k + 1 < iterations     # a full trial is the next iteration's state
            want = 2 if full else (1 if residual else 0)
            alpha = 1.0
            ok = False
            Wt = 0.0
            for _ls in range(8):
                x[0, s] = y0 + alpha * dv[0]
                x[1, s] = y1 + alpha * dv[1]
                x[2, s] = y2 + alpha * dv[2]
                Wt = _local(s, x, ptr, members, t0, t1, l0, EA, peel_of, X_e, n_p, l0_p,
                            EA_p, Jb, l_p_n, detached, paper, l_p0, warm, rtol, maxiter,
                            N_floor, want, gt, Ht, d, q, dlp, b)
                cost += deg
                W1 = Wt
                if residual:
                    r2 = 0.0
                    for c in range(3):
                        if free[c, s]:
                            r2 += gt[c] * gt[c]
                    W1 = np.sqrt(r2)
                if W1 - W0 <= sigma * alpha * slope:
                    ok = True
                    break
                alpha *= 0.5
            if not ok:
                x[0, s], x[1, s], x[2, s] = y0, y1, y2
                break
            if full:
                have = True
                W0 = Wt
                for c in range(3):
                    g[c] = gt[c]
                for c in range(9):
                    H[c] = Ht[c]
    return cost


# -- sums of the energy merit (skfem_peel.iterate) ------------------------------------

@_jit
def sum_diff(a, b):  # pragma: no cover - compiled
    """``sum(b - a)`` and ``sum(|a|)`` in one pass, no temporary; the first
    compensated (Neumaier): its error is a few ulps of ``sum |b - a|``, below
    NumPy's pairwise sum of the differences."""
    s = 0.0
    comp = 0.0
    t = 0.0
    for i in range(a.size):
        v = b[i] - a[i]
        u = s + v
        if abs(s) >= abs(v):
            comp += (s - u) + v
        else:
            comp += (v - u) + s
        s = u
        t += abs(a[i])
    return s + comp, t
