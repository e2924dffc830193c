"""Peel criterion (eq. 15 and its energy-consistent variant) and return map.

All functions are vectorized over peeling members: arrays are ``(3, m)`` for
vectors and ``(m,)`` for scalars.  A peeling member runs from its junction
``x_s`` to its front ``x_e = X_e + l_p n_p`` (eq. 1, 8); ``n`` points from the
junction TO the front and ``c = n_p . n`` (eq. 15).
"""
import numpy as np

from . import fast


def front_kinematics(x_s, X_e, n_p, l0, l_p):
    """Current length, direction, ``c`` and elastic stretch of peeling members."""
    d = X_e + l_p * n_p - x_s                      # eq. 8
    l = np.sqrt(np.einsum('ij,ij->j', d, d))
    n = d / l
    c = np.einsum('ij,ij->j', n_p, n)              # eq. 15
    l_star = l0 + l_p                              # eq. 11
    return l, n, c, l_star, l / l_star             # lambda_e = l / l*


def phi_paper(lam_e, c, EA, Jb):
    """Eq. 15: ``phi = tau A (lambda_e - c) - 1/2 tau eps_e A c - J b``.

    Returns ``phi`` and its partial derivatives in ``lambda_e`` and ``c``.
    """
    eps = np.log(lam_e)
    phi = EA * (eps * (lam_e - c) - 0.5 * eps ** 2 * c) - Jb
    dphi_dlam = EA * (1.0 + eps) * (1.0 - c / lam_e)
    dphi_dc = -EA * (eps + 0.5 * eps ** 2)
    return phi, dphi_dlam, dphi_dc


def phi_consistent(lam_e, c, EA, Jb):
    """Energy-consistent criterion ``phi = N (lambda_e - c) - 1/2 A tau eps_e - J b``.

    ``-dPsi/dl_p - J b`` for ``Psi = 1/2 E eps_e^2 A l*`` (notes, "consistent
    form"); its force ``N = A tau / lambda_e`` is ``dPsi/dl``.
    """
    eps = np.log(lam_e)
    phi = EA * (eps * (1.0 - c / lam_e) - 0.5 * eps ** 2) - Jb
    dphi_dlam = EA / lam_e * (1.0 - eps) * (1.0 - c / lam_e)
    dphi_dc = -EA * eps / lam_e
    return phi, dphi_dlam, dphi_dc


CRITERIA = {"paper": phi_paper, "consistent": phi_consistent}


def blend(s):
    """``(1 - s) phi_consistent + s phi_paper`` (and its partials): the
    criterion of a continuation from the consistent form (``s = 0``) to the
    paper's (``s = 1``)."""
    if s == 0.0:
        return phi_consistent
    if s == 1.0:
        return phi_paper

    def phi_blend(lam_e, c, EA, Jb):
        a, b = phi_consistent(lam_e, c, EA, Jb), phi_paper(lam_e, c, EA, Jb)
        return tuple((1.0 - s) * u + s * v for u, v in zip(a, b))
    return phi_blend


def criterion(formulation):
    """The peel function for ``formulation`` ("paper" or "consistent")."""
    try:
        return CRITERIA[formulation]
    except KeyError:
        raise ValueError(f"unknown formulation {formulation!r}; choose one of "
                         f"{sorted(CRITERIA)}") from None


def _beyond_e(x_s, X_e, n_p, l0, l_p_n, EA, adhesion, members, rtol, maxiter, tension_only,
              lam_e, l_p, active, moving):
    """Fronts stretched beyond ``lambda_e = e`` at their bound, consistent
    criterion.  At fixed ``c`` it has ``dphi/deps = EA (1 - eps) (1 -
    c / lambda_e)``: it rises up to ``lambda_e = e`` and falls beyond (the
    log-strain force softens; past ``e^2`` peeling would even raise the
    stored energy).  A trial stretched beyond ``e`` with ``phi <= 0`` is
    then not a strip that holds: a step of the junction that large passed
    the stretches at which it starts to peel, on the way.  Where ``phi > 0``
    at the peel length that brings it back to ``e`` (:func:`stretch_e`;
    at fixed ``c`` the largest ``phi`` over the stretch), the front moves,
    to the root beyond that (found from there; the potential is convex in
    ``l_p`` on that side): the state the loading reaches however it is
    divided into increments.  (The potential at the bound can be the lower
    of the two minima when the pull is enormous, ``ln(lambda_e)^2`` growing
    so slowly: the increment's minimization alone would depend on the size
    of the increment.)  Where ``phi(e) <= 0`` the adhesion holds at any
    stretch and the front stays.  In place in ``l_p``, ``active``,
    ``moving``."""
    cand = np.nonzero(~active & (lam_e > np.e))[0]
    if cand.size == 0:
        return
    sl = (slice(None), cand)
    l1 = stretch_e(x_s[sl], X_e[sl], n_p[sl], l0[cand])
    keep = l1 > l_p_n[cand]
    cand, l1 = cand[keep], l1[keep]
    if cand.size == 0:
        return
    sl = (slice(None), cand)
    Jb1, _ = adhesion.Jb(members[cand], l1)
    _, _, c1, _, lam1 = front_kinematics(x_s[sl], X_e[sl], n_p[sl], l0[cand], l1)
    up = phi_consistent(lam1, c1, EA[cand], Jb1)[0] > 0
    cand, l1 = cand[up], l1[up]
    if cand.size == 0:
        return
    sl = (slice(None), cand)
    lp, act, mov, _ = return_map(x_s[sl], X_e[sl], n_p[sl], l0[cand], l1, EA[cand], adhesion,
                                 members[cand], phi_consistent, rtol, maxiter, tension_only,
                                 compiled=False)
    l_p[cand], active[cand], moving[cand] = lp, act, mov


def phi_and_slope(x_s, X_e, n_p, l0, l_p, EA, Jb, dJb, phi_fn, tension_only=False):
    """``phi(l_p)`` at fixed junction and ``g = dphi/dl_p`` (eq. 21-22).

    ``Jb`` and ``dJb`` are ``J b`` at the current front and its slope in
    ``l_p`` (zero for a uniform substrate).  With ``tension_only`` a slack
    member (``lambda_e < 1``) releases no elastic energy as it peels:
    ``phi = -J b`` there (continuous at ``lambda_e = 1``), not the value of
    the log-strain formula, which has spurious roots in compression (where
    the front has run past its junction, ``c > lambda_e``).
    """
    l, n, c, l_star, lam_e = front_kinematics(x_s, X_e, n_p, l0, l_p)
    phi, f_lam, f_c = phi_fn(lam_e, c, EA, Jb)
    # d lambda_e / d l_p = (c - lambda_e) / l*,  d c / d l_p = (1 - c^2) / l
    g = f_lam * (c - lam_e) / l_star + f_c * (1.0 - c ** 2) / l - dJb
    if tension_only:
        slack = lam_e < 1.0
        if slack.any():
            phi = np.where(slack, -Jb, phi)
            g = np.where(slack, -dJb, g)
    return phi, g


def stretch_e(x_s, X_e, n_p, l0):
    """The peel length at which members stretched beyond ``lambda_e = e`` at
    their peel length come back to ``e``: the larger root of ``|X_e + l_p
    n_p - x_s|^2 = e^2 (l0 + l_p)^2`` (a quadratic in ``l_p``; the stretch
    falls as ``l_p`` grows while ``c < lambda_e``).

    >>> float(stretch_e(np.array([[0.0], [0.0], [30.0]]), np.zeros((3, 1)),
    ...                 np.array([[1.0], [0.0], [0.0]]), np.array([1.0]))[0]) > 0
    True
    """
    d0 = X_e - x_s
    e2 = np.e ** 2
    B = 2.0 * (np.einsum('ij,ij->j', d0, n_p) - e2 * l0)
    C = np.einsum('ij,ij->j', d0, d0) - e2 * l0 ** 2
    return (B + np.sqrt(np.maximum(B * B + 4.0 * (e2 - 1.0) * C, 0.0))) / (2.0 * (e2 - 1.0))


def return_map(x_s, X_e, n_p, l0, l_p_n, EA, adhesion, members, phi_fn,
               rtol=1e-13, maxiter=100, tension_only=False, l_p0=None, compiled=None):
    """Peel lengths for junctions at ``x_s`` (eqs. 17-22), all members at once.

    ``members`` are the indices (into the adhesion data) of the members in the
    columns of ``x_s`` etc.  Elastic predictor ``l_p = l_p_n``; where the trial
    ``phi > 0`` the consistency condition ``phi(l_p) = 0`` is solved for
    ``l_p > l_p_n`` by a Newton iteration (eq. 22) safeguarded by bisection on
    a bracket, so ``l_p`` never decreases (eq. 16).  Only members with trial
    ``phi > 0`` are iterated, starting from ``l_p0`` when given (the peel
    lengths of a nearby junction position, e.g. the previous Newton iterate:
    two or three local iterations instead of eight).  With ``tension_only``
    a member whose trial stretch is below one is slack and does not peel.  On a
    patterned substrate a front that reaches a jump to stronger adhesion stays
    pinned there (``phi`` has no root, it changes sign across the jump).

    ``compiled``: whether the compiled kernel may serve (uniform substrates;
    None: by the size of ``l_p_n``, :func:`skfem_peel.fast.enabled`; a caller
    that maps small subsets of a large model says so, since a compiled call
    costs far less than the NumPy path's per-call overhead).

    Returns ``l_p``, ``active`` (trial ``phi > 0``), ``moving`` (active and
    not pinned: ``l_p`` follows the junction smoothly, eq. 26 applies) and the
    trial ``phi``.
    """
    Jb_n, _ = adhesion.Jb(members, l_p_n)
    if compiled is None:
        compiled = fast.enabled(l_p_n.size)
    if (not adhesion.any_profile and phi_fn in (phi_paper, phi_consistent)
            and compiled):                                     # the same, compiled
        return fast.return_map(x_s, X_e, n_p, l0, l_p_n, EA, Jb_n, phi_fn is phi_paper,
                               tension_only, l_p0, rtol, maxiter)
    l, _, c, l_star, lam_e = front_kinematics(x_s, X_e, n_p, l0, l_p_n)
    phi_trial = phi_fn(lam_e, c, EA, Jb_n)[0]                  # eq. 15, trial
    l_p = l_p_n.copy()
    active = phi_trial > 0
    if tension_only:
        active &= lam_e > 1.0
    moving = active.copy()
    if phi_fn is phi_consistent:
        _beyond_e(x_s, X_e, n_p, l0, l_p_n, EA, adhesion, members, rtol, maxiter,
                  tension_only, lam_e, l_p, active, moving)
    idx = np.nonzero(active & (l_p == l_p_n))[0]
    if idx.size == 0:
        return l_p, active, moving, phi_trial
    # working arrays of the members still iterating (compacted as they finish)
    sl = (slice(None), idx)
    xs, Xe, npp = x_s[sl], X_e[sl], n_p[sl]
    L0, ea, mem = l0[idx], EA[idx], members[idx]
    lo = l_p_n[idx]                            # phi(lo) > 0
    hi = np.full(idx.size, np.inf)             # phi(hi) <= 0 once found
    x = lo.copy() if l_p0 is None else np.maximum(l_p0[idx], lo)
    if l_p0 is not None and adhesion.any_profile:
        # patterned substrates: a warm start could jump over a stronger stripe
        # (phi < 0 between); those fronts start from l_p_n
        x = np.where(adhesion.profiled[mem], lo, x)
    pos_of = np.arange(idx.size)               # where each working entry goes
    out = np.empty(idx.size)
    bounds = np.empty((2, idx.size))           # final brackets (pinning)
    it = 0
    while pos_of.size and it < maxiter:
        it += 1
        Jb, dJb = adhesion.Jb(mem, x)
        phi, g = phi_and_slope(xs, Xe, npp, L0, x, ea, Jb, dJb, phi_fn, tension_only)
        pos = phi > 0
        lo = np.where(pos, x, lo)
        hi = np.where(pos, hi, x)
        with np.errstate(divide='ignore', invalid='ignore'):
            xn = x - phi / g                                     # eq. 22
        l_scale = L0 + x
        bad = ~np.isfinite(xn) | (xn < lo) | (xn > hi) | (g >= 0)
        newton_ok = ~bad
        if bad.any():
            fallback = np.where(np.isfinite(hi), 0.5 * (lo + hi),
                                lo + np.maximum(2.0 * (x - lo), 0.1 * l_scale))
            xn = np.where(bad, fallback, xn)
        xn = np.where(phi == 0, x, xn)                           # exact root: keep it
        step = np.abs(xn - x)
        x = xn
        # converged: a Newton step so small that the next one (its square,
        # relative to the length) is at round-off, a step at the round-off
        # level of phi, phi at round-off, or a closed bracket
        done = ((newton_ok & (step <= 1e-8 * l_scale)) | (step <= rtol * l_scale)
                | (np.abs(phi) <= 1e-14 * Jb) | (np.isfinite(hi) & (hi - lo <= rtol * l_scale)))
        if done.any():
            out[pos_of[done]] = x[done]
            bounds[0, pos_of[done]], bounds[1, pos_of[done]] = lo[done], hi[done]
            keep = ~done
            pos_of, x, lo, hi = pos_of[keep], x[keep], lo[keep], hi[keep]
            xs, Xe, npp = xs[:, keep], Xe[:, keep], npp[:, keep]
            L0, ea, mem = L0[keep], ea[keep], mem[keep]
    if pos_of.size:                             # maxiter: keep the last iterates
        out[pos_of] = x
        bounds[0, pos_of], bounds[1, pos_of] = lo, hi
    x = out
    if adhesion.any_profile:
        # a bracket that shrank onto a jump of J: pin the front at the jump
        sl = (slice(None), idx)
        mem = members[idx]
        Jb, dJb = adhesion.Jb(mem, x)
        phi, _ = phi_and_slope(x_s[sl], X_e[sl], n_p[sl], l0[idx], x, EA[idx], Jb, dJb,
                               phi_fn, tension_only)
        pinned = np.abs(phi) > 1e-9 * np.maximum(Jb, 1e-300)
        if np.any(pinned):
            snap = adhesion.snap(mem, bounds[0], bounds[1])
            x = np.where(pinned, np.where(np.isfinite(snap), snap, bounds[1]), x)
            moving[idx[pinned]] = False
    l_p[idx] = x
    return l_p, active, moving, phi_trial
