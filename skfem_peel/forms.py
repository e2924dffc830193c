"""The peel truss as scikit-fem forms, for users who assemble their own system.

:func:`skfem_peel.solve` runs on the vectorized kernel of
:mod:`skfem_peel.truss`.  This module states the same element in scikit-fem's
own terms, so that the strips can enter an assembly of your own (add a spring,
a body force, another constitutive law, your own Newton loop):

* :data:`internal_force` (a :class:`skfem.LinearForm`) and :data:`tangent`
  (a :class:`skfem.BilinearForm`) on a :class:`~skfem_peel.mesh.MeshLine3D`
  with ``ElementVector(ElementLineP1(), dim=3)`` (:func:`basis`).  The unknown
  is the field of current positions ``x``; the peel length enters through the
  peeling stretch ``lambda_p = l* / l0 = 1 + l_p / l0`` (eqs. 9, 11) as
  element data;
* :func:`return_map`: the peel criterion (eq. 15, or its consistent form)
  and the return map (eqs. 17-22) as the state update you call between
  assemblies: it moves the fronts to ``X_e + l_p n_p`` (eq. 1);
* :func:`peel_tangent`: the consistent-tangent term of moving fronts
  (eqs. 23-26), a sparse matrix to add to ``asm(tangent, ...)``.

With a gradient taken along the line (``MeshLine3D``'s mapping gives
tangential derivatives ``d/dS``, ``S`` the reference arc length), ``G =
grad(x)`` is ``(dx/dS) t^T`` with ``t`` the unit reference tangent, so

* total stretch ``lambda = |dx/dS| = sqrt(G : G)`` (eq. 9),
* ``lambda_e = lambda / lambda_p`` (eqs. 9-10), ``N = EA ln(lambda_e) / lambda_e``
  (eqs. 2, 12-13; 0 when slack, tension only),
* the virtual work ``int N n . dv/dS dS = int N (G : grad v) / lambda dS``.

Both forms are constant on each element (P1 on straight segments), so they
integrate exactly; ``examples/ex01_own_newton_loop.py`` reproduces
:func:`skfem_peel.solve` with them to 1e-10.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
from skfem import Basis, BilinearForm, ElementLineP1, ElementVector, LinearForm
from skfem.helpers import ddot, grad

from .model import Model
from .peel import criterion
from .peel import return_map as _return_map
from .truss import peel_tangent_correction


def basis(model: Model, intorder: int = 1) -> Basis:
    """``Basis(model.mesh, ElementVector(ElementLineP1(), dim=3))``: its
    ``nodal_dofs`` are ``model.dof`` (the numbering :func:`skfem_peel.solve`
    uses); one quadrature point integrates these forms exactly.

    >>> import numpy as np, skfem_peel as sp
    >>> model = sp.build.double_peel("I")[0].compile()
    >>> b = basis(model)
    >>> int(b.N), bool(np.all(b.nodal_dofs == model.dof))
    (9, True)
    """
    return Basis(model.mesh, ElementVector(ElementLineP1(), dim=3), intorder=intorder)


def _law(w):
    """Stretches and force at the quadrature points (tension only)."""
    G = w["x"].grad
    lam = np.sqrt(ddot(G, G))                                  # eq. 9: l / l0
    lam_e = lam / w["lambda_p"]                                # eqs. 9-10
    eps = np.log(lam_e)                                        # eq. 12
    taut = lam_e >= 1.0
    N = np.where(taut, w["EA"] * eps / lam_e, 0.0)             # eqs. 2, 13
    dN = np.where(taut, w["EA"] * (1.0 - eps) / lam_e ** 2, 0.0)   # dN / dlambda_e
    return G, lam, N, dN


@LinearForm
def internal_force(v, w):
    """Internal force ``int N n . dv/dS dS``: its assembly is the energy
    gradient, equal to the reaction at a prescribed DOF (eq. 3)."""
    G, lam, N, _ = _law(w)
    return N * ddot(G, grad(v)) / lam


@BilinearForm
def tangent(u, v, w):
    """Its derivative in ``x`` at fixed ``l_p`` (fixed fronts): axial term
    ``dN/dl (n . du)(n . dv)`` plus geometric ``N / l (du . dv - (n . du)(n . dv))``,
    both floored at ``N_floor`` like :func:`skfem_peel.truss.tangent_blocks`
    (``w.N_floor``; 0 gives the plain Hessian)."""
    G, lam, N, dN = _law(w)
    a = ddot(G, grad(u)) / lam                       # n . du/dS
    b = ddot(G, grad(v)) / lam                       # n . dv/dS
    floor = w["N_floor"] / lam
    axial = np.maximum(dN / w["lambda_p"], floor)    # dN/dl, times l0
    geo = np.maximum(N / lam, floor)                 # N / l, times l0
    return axial * a * b + geo * (ddot(grad(u), grad(v)) - a * b)


@dataclass(frozen=True)
class PeelState:
    """The state update of :func:`return_map` (arrays over peeling strips
    but ``x`` and ``lambda_p``)."""

    l_p: np.ndarray          # peel lengths, l_p >= l_p_n (eq. 16)
    active: np.ndarray       # trial phi > 0: the front advanced
    moving: np.ndarray       # active and not pinned: eq. 26 applies
    x: np.ndarray            # (3, nnodes) positions with the fronts at X_e + l_p n_p (eq. 1)
    lambda_p: np.ndarray     # (nelems,) peeling stretch l* / l0 of every element
    detached: Optional[np.ndarray] = None   # (npeel,) strips off the substrate: carry nothing


def return_map(model: Model, x: np.ndarray, l_p_n: np.ndarray,
               formulation: str = "paper", l_p0: Optional[np.ndarray] = None,
               detached: Optional[np.ndarray] = None) -> PeelState:
    """Peel every front for the junctions at ``x`` (eqs. 15-22) and move it.

    With the junctions frozen, each strip whose trial criterion
    ``phi(l_p_n) > 0`` solves ``phi(l_p) = 0`` for ``l_p > l_p_n`` (the return
    map, eq. 22, bracketed); the others keep ``l_p_n``.  ``formulation`` is
    "paper" (eq. 15) or "consistent" (the energy-consistent form).  A slack
    strip (``lambda_e < 1``) does not peel.  ``l_p0`` warm-starts the local
    iteration (the last iterate's ``l_p``).  ``detached`` (bool per peeling
    strip) marks strips that have come off the substrate: they neither peel
    nor carry anything.  Deciding when a strip detaches (its ``l_p`` reaching
    ``model.bonded``, located within an increment) is the stepping's job, as
    in :func:`skfem_peel.solve`.

    >>> import numpy as np, skfem_peel as sp
    >>> scene, info = sp.build.double_peel("I")
    >>> model = scene.compile()
    >>> x = model.X.copy(); x[2, info["apex"]] += 30.0      # lift the apex
    >>> st = return_map(model, x, np.zeros(model.npeel))
    >>> bool(np.all(st.l_p > 0)), bool(np.isclose(st.l_p[0], st.l_p[1]))   # symmetric
    (True, True)
    >>> bool(np.allclose(st.x[:, model.front_node], model.X_e + st.l_p * model.n_p))  # eq. 1
    True
    """
    m = model
    pe = m.peel_elem
    x = np.array(x, dtype=float)
    l_p_n = np.asarray(l_p_n, dtype=float)
    EA_p = (m.E * m.A)[pe]
    det = np.zeros(m.npeel, bool) if detached is None else np.asarray(detached, bool)
    att = np.nonzero(~det)[0]
    lp, active, moving = l_p_n.copy(), np.zeros(m.npeel, bool), np.zeros(m.npeel, bool)
    if att.size:
        lp[att], active[att], moving[att], _ = _return_map(
            np.take(x, m.t[0, pe[att]], axis=1), m.X_e[:, att], m.n_p[:, att], m.l0[pe[att]],
            l_p_n[att], EA_p[att], m.adhesion, att, criterion(formulation),
            tension_only=True, l_p0=None if l_p0 is None else np.asarray(l_p0)[att])
    x[:, m.front_node] = m.X_e + lp * m.n_p                  # eq. 1
    lambda_p = np.ones(m.nelems)
    lambda_p[pe] = 1.0 + lp / m.l0[pe]                       # l* / l0 (eq. 11)
    return PeelState(lp, active, moving, x, lambda_p, det)


def data(model: Model, basis: Basis, state: PeelState, N_floor: float = 0.0) -> dict:
    """The keyword arguments of ``asm(internal_force | tangent, basis, **...)``:
    the position field ``x`` (a DOF vector, interpolated by scikit-fem) and
    the element data ``EA``, ``lambda_p`` at the quadrature points."""
    nq = basis.X.shape[-1]
    xv = np.empty(basis.N)
    xv[model.dof] = state.x
    EA = model.E * model.A
    if state.detached is not None and state.detached.any():   # off: carry nothing
        EA = EA.copy()
        EA[model.peel_elem[state.detached]] = 0.0
    return dict(x=xv, EA=np.repeat(EA[:, None], nq, axis=1),
                lambda_p=np.repeat(state.lambda_p[:, None], nq, axis=1),
                N_floor=float(N_floor))


def peel_tangent(model: Model, state: PeelState, formulation: str = "paper"):
    """The consistent-tangent term of the moving fronts (eqs. 23-26) as a
    sparse ``(ndofs, ndofs)`` matrix: at each junction ``x_s`` of a moving
    front, ``(dr/dl_p) (dl_p/dx_s)^T`` with ``dl_p/dx_s = -(dphi/dx_s) / g``
    (eq. 26).  Add it to ``asm(tangent, ...)``; it is not symmetric for the
    paper's criterion (symmetric for the consistent one)."""
    from scipy.sparse import coo_matrix

    m = model
    idx = np.nonzero(state.moving)[0]
    n = m.dof.size
    if idx.size == 0:
        return coo_matrix((n, n)).tocsr()
    pe = m.peel_elem[idx]
    Jb, dJb = m.adhesion.Jb(idx, state.l_p[idx])
    nodes = m.t[0, pe]
    blocks = peel_tangent_correction(
        np.take(state.x, nodes, axis=1), m.X_e[:, idx], m.n_p[:, idx], m.l0[pe],
        state.l_p[idx], (m.E * m.A)[pe], Jb, dJb, criterion(formulation),
        np.arange(idx.size))                                   # (3, 3, k)
    d = m.dof[:, nodes]                                        # (3, k)
    rows = np.broadcast_to(d[:, None, :], blocks.shape).ravel()
    cols = np.broadcast_to(d[None, :, :], blocks.shape).ravel()
    return coo_matrix((blocks.ravel(), (rows, cols)), shape=(n, n)).tocsr()
