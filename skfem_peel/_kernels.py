"""The numba kernels of :mod:`skfem_peel.fast` (imported only when used).

Each does in one pass over the members what the NumPy reference does in
several; ``tests/test_fast.py`` checks them against it.
"""
import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True)


@_jit
def member_state(x, t0, t1, l0, EA, lpe, off, l, n, l_star, lam_e, N, dN_dl,
                  slack):  # pragma: no cover - compiled
    for e in range(t0.size):
        a, b = t0[e], t1[e]
        d0 = x[0, b] - x[0, a]
        d1 = x[1, b] - x[1, a]
        d2 = x[2, b] - x[2, a]
        le = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        l[e] = le
        n[0, e] = d0 / le
        n[1, e] = d1 / le
        n[2, e] = d2 / le
        s = l0[e] + lpe[e]                              # eq. 11
        l_star[e] = s
        lm = le / s                                     # eq. 10
        if off[e]:
            lam_e[e] = 1.0
            N[e] = 0.0
            dN_dl[e] = 0.0
            slack[e] = False
        elif lm < 1.0:                                  # tension only
            lam_e[e] = lm
            N[e] = 0.0
            dN_dl[e] = 0.0
            slack[e] = True
        else:
            eps = np.log(lm)                            # eq. 12
            lam_e[e] = lm
            N[e] = EA[e] * eps / lm                     # eqs. 2, 13
            dN_dl[e] = EA[e] * (1.0 - eps) / (lm * lm * s)
            slack[e] = False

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
def tangent_sources(N, dN_dl, l, n, N_floor, t0, t1, fpos, internal, nfn,
                     src):  # pragma: no cover - compiled
    # diagonal blocks: sum of k over the elements at each free node;
    # then -k of the elements between two free nodes
    src[:9 * nfn] = 0.0
    k = np.empty(9)
    for e in range(t0.size):
        fa, fb = fpos[t0[e]], fpos[t1[e]]
        if fa < 0 and fb < 0:
            continue
        floor = N_floor / l[e]
        geo = max(N[e] / l[e], floor)
        ax = max(dN_dl[e], floor)
        for i in range(3):
            for j in range(3):
                k[3 * i + j] = (ax - geo) * n[i, e] * n[j, e]
        k[0] += geo
        k[4] += geo
        k[8] += geo
        if fa >= 0:
            for q in range(9):
                src[9 * fa + q] += k[q]
        if fb >= 0:
            for q in range(9):
                src[9 * fb + q] += k[q]
    off = 9 * nfn
    for p in range(internal.size):
        e = internal[p]
        floor = N_floor / l[e]
        geo = max(N[e] / l[e], floor)
        ax = max(dN_dl[e], floor)
        for i in range(3):
            for j in range(3):
                v = (ax - geo) * n[i, e] * n[j, e]
                if i == j:
                    v += geo
                src[off + 9 * p + 3 * i + j] = -v


@_jit
def _phi(x_s, X_e, n_p, l0, EA, Jb, i, lp, paper):  # pragma: no cover - compiled
    """phi (eq. 15 or the consistent form), its slope g in l_p (eq. 21) and
    lambda_e of member i at peel length lp."""
    d0 = X_e[0, i] + lp * n_p[0, i] - x_s[0, i]                 # eq. 8
    d1 = X_e[1, i] + lp * n_p[1, i] - x_s[1, i]
    d2 = X_e[2, i] + lp * n_p[2, i] - x_s[2, i]
    ln = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    c = (n_p[0, i] * d0 + n_p[1, i] * d1 + n_p[2, i] * d2) / ln
    ls = l0[i] + lp                                             # eq. 11
    lam = ln / ls
    eps = np.log(lam)
    ea = EA[i]
    if paper:
        phi = ea * (eps * (lam - c) - 0.5 * eps * eps * c) - Jb[i]
        f_lam = ea * (1.0 + eps) * (1.0 - c / lam)
        f_c = -ea * (eps + 0.5 * eps * eps)
    else:
        phi = ea * (eps * (1.0 - c / lam) - 0.5 * eps * eps) - Jb[i]
        f_lam = ea / lam * (1.0 - eps) * (1.0 - c / lam)
        f_c = -ea * eps / lam
    g = f_lam * (c - lam) / ls + f_c * (1.0 - c * c) / ln      # eq. 21 (uniform J)
    return phi, g, lam


@_jit
def return_map(x_s, X_e, n_p, l0, l_p_n, EA, Jb, paper, tension_only, l_p0, warm, rtol,
               maxiter, l_p, active, moving, phi_trial):  # pragma: no cover - compiled
    """The return map of :func:`skfem_peel.peel.return_map` for a uniform
    substrate, member by member: the same bracketed Newton iteration (eq. 22),
    the same safeguards and stopping tests."""
    for i in range(l_p_n.size):
        lo = l_p_n[i]
        phi, g, lam = _phi(x_s, X_e, n_p, l0, EA, Jb, i, lo, paper)
        phi_trial[i] = phi
        act = phi > 0
        if tension_only:
            act = act and lam > 1.0
        active[i] = act
        moving[i] = act
        l_p[i] = lo
        if not act:
            continue
        hi = np.inf
        x = max(l_p0[i], lo) if warm else lo
        for it in range(maxiter):
            phi, g, lam = _phi(x_s, X_e, n_p, l0, EA, Jb, i, x, paper)
            if phi > 0:
                lo = x
            else:
                hi = x
            xn = x - phi / g if g != 0.0 else np.nan
            l_scale = l0[i] + x
            bad = not np.isfinite(xn) or xn < lo or xn > hi or g >= 0
            if bad:
                xn = 0.5 * (lo + hi) if np.isfinite(hi) else lo + max(2.0 * (x - lo),
                                                                      0.1 * l_scale)
            if phi == 0:
                xn = x
            step = abs(xn - x)
            x = xn
            if ((not bad and step <= 1e-8 * l_scale) or step <= rtol * l_scale
                    or abs(phi) <= 1e-14 * Jb[i]
                    or (np.isfinite(hi) and hi - lo <= rtol * l_scale)):
                break
        l_p[i] = x


@_jit
def evaluate(x, t0, t1, l0, EA, peel_of, start_p, front_node, X_e, n_p, l0_p, EA_p, Jb,
             l_p_n, detached, paper, l_p0, warm, rtol, maxiter, l_p, active, moving,
             l, n, l_star, lam_e, N, dN_dl, slack, R):  # pragma: no cover - compiled
    """One configuration in two passes: the return map of every attached
    front at its junction (eqs. 17-22) moving the front to X_e + l_p n_p
    (eq. 1), then the member state (eqs. 9-13) and the internal forces."""
    npeel = l_p_n.size
    xs = np.empty((3, 1))
    Xe = np.empty((3, 1))
    npp = np.empty((3, 1))
    one_l0 = np.empty(1)
    one_ea = np.empty(1)
    one_jb = np.empty(1)
    for i in range(npeel):
        l_p[i] = l_p_n[i]
        active[i] = False
        moving[i] = False
        if not detached[i]:
            s = start_p[i]
            for c in range(3):
                xs[c, 0] = x[c, s]
                Xe[c, 0] = X_e[c, i]
                npp[c, 0] = n_p[c, i]
            one_l0[0] = l0_p[i]
            one_ea[0] = EA_p[i]
            one_jb[0] = Jb[i]
            lo = l_p_n[i]
            phi, g, lam = _phi(xs, Xe, npp, one_l0, one_ea, one_jb, 0, lo, paper)
            act = phi > 0 and lam > 1.0                       # tension only
            if act:
                hi = np.inf
                xx = max(l_p0[i], lo) if warm else lo
                for it in range(maxiter):
                    phi, g, lam = _phi(xs, Xe, npp, one_l0, one_ea, one_jb, 0, xx, paper)
                    if phi > 0:
                        lo = xx
                    else:
                        hi = xx
                    xn = xx - phi / g if g != 0.0 else np.nan
                    l_scale = l0_p[i] + xx
                    bad = not np.isfinite(xn) or xn < lo or xn > hi or g >= 0
                    if bad:
                        xn = 0.5 * (lo + hi) if np.isfinite(hi) else lo + max(
                            2.0 * (xx - lo), 0.1 * l_scale)
                    if phi == 0:
                        xn = xx
                    step = abs(xn - xx)
                    xx = xn
                    if ((not bad and step <= 1e-8 * l_scale) or step <= rtol * l_scale
                            or abs(phi) <= 1e-14 * Jb[i]
                            or (np.isfinite(hi) and hi - lo <= rtol * l_scale)):
                        break
                l_p[i] = xx
                active[i] = True
                moving[i] = True
        f = front_node[i]
        for c in range(3):
            x[c, f] = X_e[c, i] + l_p[i] * n_p[c, i]              # eq. 1
    R[:] = 0.0
    for e in range(t0.size):
        a, b = t0[e], t1[e]
        d0 = x[0, b] - x[0, a]
        d1 = x[1, b] - x[1, a]
        d2 = x[2, b] - x[2, a]
        le = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        l[e] = le
        n[0, e] = d0 / le
        n[1, e] = d1 / le
        n[2, e] = d2 / le
        p = peel_of[e]
        s = l0[e] + (l_p[p] if p >= 0 else 0.0)                # eq. 11
        l_star[e] = s
        lm = le / s                                            # eq. 10
        if p >= 0 and detached[p]:
            lam_e[e] = 1.0
            N[e] = 0.0
            dN_dl[e] = 0.0
            slack[e] = False
            continue
        if lm < 1.0:
            lam_e[e] = lm
            N[e] = 0.0
            dN_dl[e] = 0.0
            slack[e] = True
            continue
        eps = np.log(lm)                                       # eq. 12
        lam_e[e] = lm
        Ne = EA[e] * eps / lm                                  # eqs. 2, 13
        N[e] = Ne
        dN_dl[e] = EA[e] * (1.0 - eps) / (lm * lm * s)
        slack[e] = False
        for c in range(3):
            fc = Ne * n[c, e]
            R[c, b] += fc
            R[c, a] -= fc
