"""Truss kernel: logarithmic strain and the multiplicative peel split.

Vectorized over all elements: for element ``i`` from node ``t[0, i]`` to node
``t[1, i]`` with reference length ``l0`` and peel length ``l_p`` (zero except
on the segment touching the substrate),

    l* = l0 + l_p                      (eq. 11)
    lambda_e = l / l*                  (eq. 10)
    eps_e = ln lambda_e,  tau = E eps_e  (eq. 12-13)
    N = A tau / lambda_e               (eq. 2, axial force)

Internal nodal forces are ``-N n`` at the start and ``+N n`` at the end
(``n`` the unit vector from start to end).  Tension only: slack members
(``lambda_e < 1``) and detached ones carry nothing.  This is the fast
vectorized path the solver uses; :mod:`skfem_peel.forms` states the same
element as scikit-fem forms.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Optional, Union

import numpy as np

from . import fast
from .peel import front_kinematics, phi_consistent, phi_paper

EYE = np.eye(3)[:, :, None]


@dataclass(frozen=True, eq=False)
class Geometry:
    """What a lean :class:`MemberState` computes its unstored fields from:
    the positions ``x`` (read-only once evaluated), the element ends ``t0``,
    ``t1``, the reference lengths ``l0``, the peel lengths ``l_p`` of the
    peeling members' elements ``peel_elem`` and the detached elements
    ``off`` (or None)."""

    x: np.ndarray
    t0: np.ndarray
    t1: np.ndarray
    l0: np.ndarray
    peel_elem: Union[np.ndarray, slice]   # the peeling members' elements (a slice: one run)
    l_p: np.ndarray
    off: Optional[np.ndarray] = None

    def n(self, l: np.ndarray, members=None) -> np.ndarray:
        """Unit vectors of all members (or of ``members``; ``l`` their lengths)."""
        t0, t1 = (self.t0, self.t1) if members is None else (self.t0[members],
                                                             self.t1[members])
        d = np.take(self.x, t1, axis=1)
        d -= np.take(self.x, t0, axis=1)
        d /= l
        return d

    def l_star(self) -> np.ndarray:
        ls = self.l0.copy()
        ls[self.peel_elem] += self.l_p                     # eq. 11
        return ls

    def stretches(self, l: np.ndarray, peeling: bool = False):
        """``(l*, lambda_e)`` of all members, or with ``peeling`` of the
        peeling members only (``l`` their lengths)."""
        if peeling:
            ls = self.l0[self.peel_elem] + self.l_p        # eq. 11
            off = None if self.off is None else self.off[self.peel_elem]
        else:
            ls, off = self.l_star(), self.off
        lam = l / ls                                       # eq. 10
        if off is not None:
            lam[off] = 1.0                                 # detached: unstressed
        return ls, lam


@dataclass(frozen=True, eq=False)
class MemberState:
    """State of every member at one configuration (arrays over members).

    Read-only: consumers derive new states (:meth:`taut`), they never write
    into one.  ``slack`` members (``lambda_e < 1``) and ``off`` members
    (detached strips) carry nothing: ``N = dN_dl = 0``; an off member is
    unstressed (``lambda_e = 1``).

    A *lean* state (``geometry`` given; the compiled evaluation makes them)
    stores only ``l``, ``N``, ``dN_dl`` and ``slack`` and computes ``n``,
    ``l_star`` and ``lambda_e`` from the positions whenever they are read
    (not kept: 40 bytes per member less in every iterate held).
    """

    l: np.ndarray                       # current length
    _n: Optional[np.ndarray]            # (3, nelems) unit vector start -> end
    _l_star: Optional[np.ndarray]       # l* = l0 + l_p (eq. 11)
    _lambda_e: Optional[np.ndarray]     # elastic stretch l / l* (eq. 10)
    N: np.ndarray                       # axial force A tau / lambda_e (eq. 2, 12-13)
    dN_dl: np.ndarray                   # dN/dl at fixed l*
    slack: np.ndarray                   # bool: shorter than stress-free, carries nothing
    geometry: Optional[Geometry] = None

    def require_geometry(self) -> Geometry:
        """The geometry of a lean state (what its unstored fields follow from)."""
        assert self.geometry is not None, "a member state without its fields or geometry"
        return self.geometry

    @property
    def n(self) -> np.ndarray:
        """(3, nelems) unit vectors from start to end."""
        return self._n if self._n is not None else frozen(self.require_geometry().n(self.l))

    @property
    def l_star(self) -> np.ndarray:
        """Stress-free lengths ``l* = l0 + l_p`` (eq. 11)."""
        return self._l_star if self._l_star is not None else frozen(self.require_geometry().l_star())

    @property
    def lambda_e(self) -> np.ndarray:
        """Elastic stretches ``l / l*`` (eq. 10; 1 for detached members)."""
        return (self._lambda_e if self._lambda_e is not None
                else frozen(self.require_geometry().stretches(self.l)[1]))

    def unit(self, members) -> np.ndarray:
        """``n[:, members]`` (of a lean state without computing every member's)."""
        if self._n is not None:
            return self._n[:, members]
        return self.require_geometry().n(self.l[members], members)

    def stretch(self, members) -> np.ndarray:
        """``lambda_e[members]`` (of a lean state at the peeling members
        without computing every member's)."""
        g = self.geometry
        if self._lambda_e is not None or g is None or members is not g.peel_elem:
            return self.lambda_e[members]
        return g.stretches(self.l[members], peeling=True)[1]

    @property
    def lean(self) -> bool:
        """Whether ``n``, ``l_star``, ``lambda_e`` are computed when read."""
        return self._n is None

    def energy(self, EA: np.ndarray) -> np.ndarray:
        """Stored energy ``1/2 EA l* (ln lambda_e)^2`` of every member (0 when
        slack or off): the C1 tension-only energy whose gradient is ``N``."""
        if self.lean:                       # l* once
            l_star, lam = self.require_geometry().stretches(self.l)
        else:
            l_star, lam = self.l_star, self.lambda_e
        W = 0.5 * EA * l_star * np.log(lam) ** 2
        W[self.slack] = 0.0
        return W

    def taut(self, members, k: np.ndarray, N: np.ndarray) -> "MemberState":
        """This state with the slack ``members`` modelled as taut: axial
        stiffness ``k`` (``EA / l*``) and the force ``N`` they are to carry."""
        dN_dl, NN = self.dN_dl.copy(), self.N.copy()
        dN_dl[members] = k
        NN[members] = N
        return replace(self, dN_dl=frozen(dN_dl), N=frozen(NN))


def frozen(a: np.ndarray) -> np.ndarray:
    """``a`` made read-only (in place); returns it."""
    a.flags.writeable = False
    return a


def member_state(x: np.ndarray, t: np.ndarray, l0: np.ndarray, EA: np.ndarray,
                 l_p_elem: np.ndarray, off: np.ndarray | None = None) -> MemberState:
    """Length, direction, stretches and axial force of every element.

    Tension only, in the law: members with ``lambda_e < 1`` are ``slack`` and
    carry nothing.  ``off`` (bool mask or None) marks elements that carry
    nothing whatever their length (detached strips).

    >>> import numpy as np
    >>> x = np.array([[0.0, 2.0], [0.0, 0.0], [0.0, 0.0]])
    >>> ms = member_state(x, np.array([[0], [1]]), np.array([1.0]),
    ...                   np.array([3.0]), np.array([0.0]))
    >>> float(ms.lambda_e[0]), round(float(ms.N[0]), 6)   # N = EA ln(2) / 2
    (2.0, 1.039721)
    """
    if fast.enabled(t.shape[1]):                           # the same, compiled
        a = [frozen(v) for v in fast.member_state_arrays(x, t, l0, EA, l_p_elem, off)]
        return MemberState(a[0], a[1], a[2], a[3], a[4], a[5], a[6])
    # np.take keeps the (3, nelems) result C-contiguous (x[:, idx] would be
    # laid out transposed and make every later (3, 3, nelems) array strided)
    d = np.take(x, t[1], axis=1) - np.take(x, t[0], axis=1)
    l = np.sqrt(np.einsum('ij,ij->j', d, d))
    n = d / l
    l_star = l0 + l_p_elem                                 # eq. 11
    lam_e = l / l_star                                     # eq. 10
    eps = np.log(lam_e)                                    # eq. 12
    N = EA * eps / lam_e                                   # A tau / lambda_e (eq. 2, 13)
    dN_dl = EA * (1.0 - eps) / (lam_e ** 2 * l_star)       # dN/dl at fixed l*
    slack = lam_e < 1.0
    if off is not None:
        slack &= ~off
        lam_e[off] = 1.0                                   # unstressed, hanging free
        slack_or_off = slack | off
    else:
        slack_or_off = slack
    N[slack_or_off] = 0.0
    dN_dl[slack_or_off] = 0.0
    a = [frozen(v) for v in (l, n, l_star, lam_e, N, dN_dl, slack)]
    return MemberState(a[0], a[1], a[2], a[3], a[4], a[5], a[6])


def internal_forces(N: np.ndarray, n: np.ndarray, t: np.ndarray, nnodes: int) -> np.ndarray:
    """Assembled internal force ``(3, nnodes)`` of axial forces ``N`` along
    ``n``: ``-N n`` at element starts, ``+N n`` at ends (the energy gradient,
    equal to the reaction at a prescribed node)."""
    if fast.enabled(t.shape[1]):
        return fast.internal_forces(N, n, t, nnodes)
    fn = N * n
    R = np.empty((3, nnodes))
    for c in range(3):  # three components, not a loop over members
        R[c] = (np.bincount(t[1], fn[c], minlength=nnodes)
                - np.bincount(t[0], fn[c], minlength=nnodes))
    return R


def tangent_blocks(ms: MemberState, N_floor: float) -> np.ndarray:
    """3x3 element stiffness ``k`` (the element matrix is [[k, -k], [-k, k]]).

    ``k = dN/dl n n^T + N/l (I - n n^T)``.  Both terms are floored at
    ``N_floor / l``: a tangent-only regularization that keeps unloaded
    (zero-force) and slack members from making the system singular; it does
    not change the residual, so converged states are exact.
    """
    return member_blocks(ms.n, ms.l, ms.N, ms.dN_dl, N_floor)


def member_blocks(n: np.ndarray, l: np.ndarray, N: np.ndarray, dN_dl: np.ndarray,
                  N_floor: float) -> np.ndarray:
    """The blocks of :func:`tangent_blocks` ``(3, 3, m)`` of members with unit
    vectors ``n`` (3, m), lengths ``l``, forces ``N`` and axial stiffnesses
    ``dN/dl`` (eqs. 23-25; the floors as there)."""
    floor = N_floor / l
    geo = np.maximum(N / l, floor)
    ax = np.maximum(dN_dl, floor)
    k = (ax - geo) * n[:, None, :] * n[None, :, :]          # (ax - geo) n n^T
    k[0, 0] += geo
    k[1, 1] += geo
    k[2, 2] += geo
    return k


def peel_tangent_correction(x_s, X_e, n_p, l0, l_p, EA, Jb, dJb, phi_fn, active,
                            compiled=None, starts=None, rate=None):
    """Consistent-tangent term for peeling members (eqs. 23-26), ``(3, 3, m)``.

    With the front moving, ``l_p`` depends on the junction position through
    ``phi(x_s, l_p) = 0``:  ``dl_p/dx_s = -(dphi/dx_s) / g`` (eq. 26), and the
    junction stiffness gains ``(dr/dl_p) (dl_p/dx_s)^T`` with ``r = -N n``.
    Only for the members ``active`` (indices or a mask) that peel in this
    iterate: returns their blocks ``(3, 3, len(idx))``.  ``Jb``, ``dJb``:
    ``J b`` at the front and its slope in ``l_p`` (patterned substrates).
    ``compiled``: whether the compiled kernel may serve (None: by the
    number of members, :func:`skfem_peel.fast.enabled`).  ``starts``: the
    junction node of every member, ``x_s`` then being the positions of all
    nodes (``(3, nnodes)``: nothing gathered for the compiled kernel, which
    reads every array in place).  ``rate`` (optional, ``(len(idx), 3)``):
    filled with ``dl_p/dx_s`` of those members (eq. 26).
    """
    idx = np.nonzero(active)[0] if active.dtype == bool else np.asarray(active)
    if idx.size == 0:
        return np.zeros((3, 3, 0))
    sl = (slice(None), idx)
    if compiled is None:
        compiled = fast.enabled(idx.size)
    if phi_fn in (phi_paper, phi_consistent) and compiled:
        # the same, compiled
        return fast.peel_correction(x_s, idx if starts is None else starts[idx], X_e, n_p,
                                    idx, l0, l_p, EA, Jb, dJb, phi_fn is phi_paper, rate)
    x_s = x_s[sl] if starts is None else np.take(x_s, starts[idx], axis=1)
    _, dphi_dx, dr_dlp, g = front_rates(x_s, X_e[sl], n_p[sl], l0[idx], l_p[idx], EA[idx],
                                        Jb[idx], dJb[idx], phi_fn)
    dlp_dx = -dphi_dx / g                          # eq. 26
    if rate is not None:
        rate[:] = dlp_dx.T
    return dr_dlp[:, None, :] * dlp_dx[None, :, :]


def front_rates(x_s, X_e, n_p, l0, l_p, EA, Jb, dJb, phi_fn):
    """``phi`` and its rates of peeling members (all arrays theirs, ``x_s``
    their junctions ``(3, m)``): ``(phi, dphi/dx_s, dr/dl_p, g)`` with ``r =
    -N n`` the force at the junction and ``g = dphi/dl_p`` (eqs. 21,
    23-26)."""
    l, n, c, l_star, lam_e = front_kinematics(x_s, X_e, n_p, l0, l_p)
    eps = np.log(lam_e)
    N = EA * eps / lam_e
    dN_dlam = EA * (1.0 - eps) / lam_e ** 2
    phi, f_lam, f_c = phi_fn(lam_e, c, EA, Jb)
    q = n_p - c * n                                # (I - n n^T) n_p
    dr_dlp = -dN_dlam * (c - lam_e) / l_star * n - N / l * q
    dphi_dx = -f_lam / l_star * n - f_c / l * q
    g = f_lam * (c - lam_e) / l_star + f_c * (1.0 - c ** 2) / l - dJb   # eq. 21
    return phi, dphi_dx, dr_dlp, g
