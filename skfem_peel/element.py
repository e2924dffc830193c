"""Truss element with logarithmic strain and the multiplicative peel split.

Vectorized over all elements: for element ``i`` from node ``t[0, i]`` to node
``t[1, i]`` with reference length ``l0`` and peel length ``l_p`` (zero except
on the segment touching the substrate),

    l* = l0 + l_p                      (eq. 11)
    lambda_e = l / l*                  (eq. 10)
    eps_e = ln lambda_e,  tau = E eps_e  (eq. 12-13)
    N = A tau / lambda_e               (eq. 2, axial force)

Internal nodal forces are ``-N n`` at the start and ``+N n`` at the end
(``n`` the unit vector from start to end).  Tension only: members marked
``off`` (slack or detached) carry nothing.
"""
import numpy as np

from .peel import front_kinematics

EYE = np.eye(3)[:, :, None]


def member_state(x, t, l0, EA, l_p_elem, off=None):
    """Length, direction, stretches and axial force of every element.

    ``off`` (bool mask or None) marks elements that carry nothing (slack or
    detached strips): their force and stiffness are zero.  Returns a dict with
    ``l, n, l_star, lam_e, N, dN_dl`` (arrays over elements, ``n`` shaped
    ``(3, nelems)``).
    """
    # np.take keeps the (3, nelems) result C-contiguous (x[:, idx] would be
    # laid out transposed and make every later (3, 3, nelems) array strided)
    d = np.take(x, t[1], axis=1) - np.take(x, t[0], axis=1)
    l = np.sqrt(np.einsum('ij,ij->j', d, d))
    n = d / l
    l_star = l0 + l_p_elem
    lam_e = l / l_star
    eps = np.log(lam_e)
    N = EA * eps / lam_e                                   # A tau / lambda_e
    dN_dl = EA * (1.0 - eps) / (lam_e ** 2 * l_star)       # dN/dl at fixed l*
    if off is not None:
        N = np.where(off, 0.0, N)
        dN_dl = np.where(off, 0.0, dN_dl)
    return dict(l=l, n=n, l_star=l_star, lam_e=lam_e, N=N, dN_dl=dN_dl)


def internal_forces(ms, t, nnodes):
    """Assembled internal force ``(3, nnodes)`` = energy gradient = reaction."""
    fn = ms["N"] * ms["n"]
    R = np.empty((3, nnodes))
    for c in range(3):  # three components, not a loop over members
        R[c] = (np.bincount(t[1], fn[c], minlength=nnodes)
                - np.bincount(t[0], fn[c], minlength=nnodes))
    return R


def tangent_blocks(ms, N_floor):
    """3x3 element stiffness ``k`` (the element matrix is [[k, -k], [-k, k]]).

    ``k = dN/dl n n^T + N/l (I - n n^T)``.  Both terms are floored at
    ``N_floor / l``: a tangent-only regularization that keeps unloaded
    (zero-force) and slack members from making the system singular; it does
    not change the residual, so converged states are exact.
    """
    n = ms["n"]
    floor = N_floor / ms["l"]
    geo = np.maximum(ms["N"] / ms["l"], floor)
    ax = np.maximum(ms["dN_dl"], floor)
    k = (ax - geo) * n[:, None, :] * n[None, :, :]          # (ax - geo) n n^T
    k[0, 0] += geo
    k[1, 1] += geo
    k[2, 2] += geo
    return k


def peel_tangent_correction(x_s, X_e, n_p, l0, l_p, EA, Jb, dJb, phi_fn, active):
    """Consistent-tangent term for peeling members (eqs. 23-26), ``(3, 3, m)``.

    With the front moving, ``l_p`` depends on the junction position through
    ``phi(x_s, l_p) = 0``:  ``dl_p/dx_s = -(dphi/dx_s) / g`` (eq. 26), and the
    junction stiffness gains ``(dr/dl_p) (dl_p/dx_s)^T`` with ``r = -N n``.
    Only for the members ``active`` (indices or a mask) that peel in this
    iterate: returns their blocks ``(3, 3, len(idx))``.  ``Jb``, ``dJb``:
    ``J b`` at the front and its slope in ``l_p`` (patterned substrates).
    """
    idx = np.nonzero(active)[0] if active.dtype == bool else np.asarray(active)
    if idx.size == 0:
        return np.zeros((3, 3, 0))
    sl = (slice(None), idx)
    l, n, c, l_star, lam_e = front_kinematics(x_s[sl], X_e[sl], n_p[sl],
                                              l0[idx], l_p[idx])
    ea = EA[idx]
    eps = np.log(lam_e)
    N = ea * eps / lam_e
    dN_dlam = ea * (1.0 - eps) / lam_e ** 2
    _, f_lam, f_c = phi_fn(lam_e, c, ea, Jb[idx])
    dJ = dJb[idx]
    q = n_p[sl] - c * n                            # (I - n n^T) n_p
    dr_dlp = -dN_dlam * (c - lam_e) / l_star * n - N / l * q
    dphi_dx = -f_lam / l_star * n - f_c / l * q
    g = f_lam * (c - lam_e) / l_star + f_c * (1.0 - c ** 2) / l - dJ
    dlp_dx = -dphi_dx / g                          # eq. 26
    return dr_dlp[:, None, :] * dlp_dx[None, :, :]
