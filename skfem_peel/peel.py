"""Peel criterion (eq. 15 and its energy-consistent variant) and return map.

All functions are vectorized over peeling members: arrays are ``(3, m)`` for
vectors and ``(m,)`` for scalars.  A peeling member runs from its junction
``x_s`` to its front ``x_e = X_e + l_p n_p`` (eq. 1, 8); ``n`` points from the
junction TO the front and ``c = n_p . n`` (eq. 15).
"""
import numpy as np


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


def criterion(formulation):
    """The peel function for ``formulation`` ("paper" or "consistent")."""
    try:
        return CRITERIA[formulation]
    except KeyError:
        raise ValueError(f"unknown formulation {formulation!r}; choose one of "
                         f"{sorted(CRITERIA)}") from None


def phi_and_slope(x_s, X_e, n_p, l0, l_p, EA, Jb, dJb, phi_fn):
    """``phi(l_p)`` at fixed junction and ``g = dphi/dl_p`` (eq. 21-22).

    ``Jb`` and ``dJb`` are ``J b`` at the current front and its slope in
    ``l_p`` (zero for a uniform substrate).
    """
    l, n, c, l_star, lam_e = front_kinematics(x_s, X_e, n_p, l0, l_p)
    phi, f_lam, f_c = phi_fn(lam_e, c, EA, Jb)
    # d lambda_e / d l_p = (c - lambda_e) / l*,  d c / d l_p = (1 - c^2) / l
    g = f_lam * (c - lam_e) / l_star + f_c * (1.0 - c ** 2) / l - dJb
    return phi, g


def return_map(x_s, X_e, n_p, l0, l_p_n, EA, adhesion, members, phi_fn,
               rtol=1e-13, maxiter=100):
    """Peel lengths for junctions at ``x_s`` (eqs. 17-22), all members at once.

    ``members`` are the indices (into the adhesion data) of the members in the
    columns of ``x_s`` etc.  Elastic predictor ``l_p = l_p_n``; where the trial
    ``phi > 0`` the consistency condition ``phi(l_p) = 0`` is solved for
    ``l_p > l_p_n`` by a Newton iteration (eq. 22) safeguarded by bisection on
    a bracket, so ``l_p`` never decreases (eq. 16).  Only members with trial
    ``phi > 0`` are iterated.  On a patterned substrate a front that reaches
    a jump to stronger adhesion stays pinned there (``phi`` has no root, it
    changes sign across the jump).

    Returns ``l_p``, ``active`` (trial ``phi > 0``), ``moving`` (active and
    not pinned: ``l_p`` follows the junction smoothly, eq. 26 applies) and the
    trial ``phi``.
    """
    Jb_n, dJb_n = adhesion.Jb(members, l_p_n)
    phi_trial, _ = phi_and_slope(x_s, X_e, n_p, l0, l_p_n, EA, Jb_n, dJb_n, phi_fn)
    l_p = l_p_n.copy()
    active = phi_trial > 0
    moving = active.copy()
    idx = np.nonzero(active)[0]
    if idx.size == 0:
        return l_p, active, moving, phi_trial
    sl = (slice(None), idx)
    xs, Xe, npp = x_s[sl], X_e[sl], n_p[sl]
    L0, ea, mem = l0[idx], EA[idx], members[idx]
    lo = l_p_n[idx].copy()                     # phi(lo) > 0
    hi = np.full(idx.size, np.inf)             # phi(hi) <= 0 once found
    x = lo.copy()
    todo = np.arange(idx.size)
    it = 0
    while todo.size and it < maxiter:
        it += 1
        s = (slice(None), todo)
        Jb, dJb = adhesion.Jb(mem[todo], x[todo])
        phi, g = phi_and_slope(xs[s], Xe[s], npp[s], L0[todo], x[todo],
                               ea[todo], Jb, dJb, phi_fn)
        pos = phi > 0
        lo[todo] = np.where(pos, x[todo], lo[todo])
        hi[todo] = np.where(pos, hi[todo], x[todo])
        with np.errstate(divide='ignore', invalid='ignore'):
            xn = x[todo] - phi / g                   # eq. 22
        l_scale = L0[todo] + x[todo]
        bad = ~np.isfinite(xn) | (xn < lo[todo]) | (xn > hi[todo]) | (g >= 0)
        fallback = np.where(np.isfinite(hi[todo]), 0.5 * (lo[todo] + hi[todo]),
                            lo[todo] + np.maximum(2.0 * (x[todo] - lo[todo]), 0.1 * l_scale))
        xn = np.where(bad, fallback, xn)
        xn = np.where(phi == 0, x[todo], xn)         # exact root: keep it
        step = np.abs(xn - x[todo])
        x[todo] = xn
        # converged: a step at the round-off level of phi (Newton then only
        # jumps between neighbouring floats), phi at round-off, or a closed bracket
        done = (step <= rtol * l_scale) | (np.abs(phi) <= 1e-14 * Jb) | (
            np.isfinite(hi[todo]) & (hi[todo] - lo[todo] <= rtol * l_scale))
        todo = todo[~done]
    if adhesion.any_profile:
        # a bracket that shrank onto a jump of J: pin the front at the jump
        Jb, dJb = adhesion.Jb(mem, x)
        phi, _ = phi_and_slope(xs, Xe, npp, L0, x, ea, Jb, dJb, phi_fn)
        pinned = np.abs(phi) > 1e-9 * np.maximum(adhesion.Jb(mem, x)[0], 1e-300)
        if np.any(pinned):
            snap = adhesion.snap(mem, lo, hi)
            x = np.where(pinned, np.where(np.isfinite(snap), snap, hi), x)
            moving[idx[pinned]] = False
    l_p[idx] = x
    return l_p, active, moving, phi_trial
