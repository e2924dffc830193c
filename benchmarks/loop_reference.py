"""A plain per-element-loop transcription of Özdemir (2017), Table 1.

This is the baseline of the speed-up study (issue #5): what a direct,
readable transcription of the paper does.  It is written from the paper
(eqs. 1-26) and does NOT use skfem_peel's kernels; it only reads the input
data of a compiled :class:`skfem_peel.model.Model` (node positions,
connectivity, material, peel fronts, prescribed and free DOFs).

Table 1, per increment:

* update the prescribed displacements;
* with the junction points frozen, compute the peel lengths of every peeling
  member by its return map (eqs. 17-22, a scalar Newton iteration per member)
  and the internal forces (eq. 2-3) element by element;
* while ``||R|| > tol``: with the peel fronts frozen, assemble the tangent
  element by element (6x6 element matrices, plus the consistent term of eqs.
  23-26 for members whose front moves), solve ``K du = -R`` (eq. 5) with
  scipy's ``spsolve``, update the junctions (eq. 6), and redo the return map
  and the forces.

Three things are not in the paper and are done the way skfem_peel does them,
so that both programs compute the same discrete solution:

* unloaded members (the flat start of the staple pin) make ``K`` singular; as
  in skfem_peel the geometric and material stiffness are floored at
  ``regularization * EA / l`` in the tangent only (the residual is exact);
* a halving line search (accept the first of 1, 1/2, 1/4, ... that lowers
  ``||R||``) and a cap on the largest nodal move (the longest element) guard
  the first iterations;
* ``tension_only="slack"``: members shorter than stress-free carry nothing;
  the set of slack members is updated after a converged Newton solve and the
  increment re-solved until it settles (skfem_peel's active-set rule).

Assembly goes through Python lists of COO triplets (row, column, value)
converted once per iteration to a CSR matrix: the textbook finite-element
loop, and faster than inserting into a ``lil_matrix``/``dok_matrix``, so the
speed-ups measured against it are conservative.

Only what the benchmark scenes need: uniform adhesion (no patterned
substrates), infinite bonded lengths (no detachment), the paper's criterion
(eq. 15) or the consistent one, equal increments.
"""
import math
import time

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.linalg import spsolve


# --- element level -------------------------------------------------------------------

def phi_and_partials(lam_e, c, EA, Jb, formulation="paper"):
    """Peel criterion and its partial derivatives in lambda_e and c.

    Paper, eq. 15: phi = tau A (lambda_e - c) - 1/2 tau eps_e A c - J b with
    tau = E eps_e, eps_e = ln lambda_e.  Consistent form (notes):
    phi = N (lambda_e - c) - 1/2 A tau eps_e - J b with N = A tau / lambda_e.
    """
    eps = math.log(lam_e)
    if formulation == "paper":
        phi = EA * eps * (lam_e - c) - 0.5 * EA * eps * eps * c - Jb
        d_lam = EA * (1.0 / lam_e) * (lam_e - c) + EA * eps - EA * eps * c / lam_e
        d_c = -EA * eps - 0.5 * EA * eps * eps
    else:
        N = EA * eps / lam_e
        phi = N * (lam_e - c) - 0.5 * EA * eps * eps - Jb
        dN_dlam = EA * (1.0 - eps) / lam_e ** 2
        d_lam = dN_dlam * (lam_e - c) + N - EA * eps / lam_e
        d_c = -N
    return phi, d_lam, d_c


def peel_geometry(xs, Xe, n_p, l0, lp):
    """Front position (eq. 1/8), length, direction, c = n_p . n, l* (eq. 11)."""
    xe = Xe + lp * n_p
    d = xe - xs
    l = float(np.linalg.norm(d))
    n = d / l
    c = float(np.dot(n_p, n))
    l_star = l0 + lp
    return xe, l, n, c, l_star


def phi_of_lp(xs, Xe, n_p, l0, lp, EA, Jb, formulation):
    """phi at fixed junction as a function of l_p, and g = dphi/dl_p (eq. 21-22)."""
    _, l, n, c, l_star = peel_geometry(xs, Xe, n_p, l0, lp)
    lam_e = l / l_star
    phi, d_lam, d_c = phi_and_partials(lam_e, c, EA, Jb, formulation)
    # d lambda_e / d l_p = (c l* - l) / l*^2,  d c / d l_p = (1 - c^2) / l
    g = d_lam * (c - lam_e) / l_star + d_c * (1.0 - c * c) / l
    return phi, g


def return_map(xs, Xe, n_p, l0, lp_n, EA, Jb, formulation="paper", rtol=1e-13,
               maxiter=100):
    """Eqs. 17-22 for one member: elastic predictor, then local Newton.

    Returns (l_p, peeling).  The Newton iteration is safeguarded by a bracket
    [lo, hi] (phi(lo) > 0 >= phi(hi)) so that l_p never goes below l_p_n and a
    bad step falls back to bisection (or to expanding the bracket).
    """
    phi, g = phi_of_lp(xs, Xe, n_p, l0, lp_n, EA, Jb, formulation)   # eq. 19 (trial)
    if phi <= 0.0:
        return lp_n, False
    lo, hi = lp_n, math.inf
    lp = lp_n
    for _ in range(maxiter):
        if phi > 0.0:
            lo = lp
        else:
            hi = lp
        new = lp - phi / g if g < 0.0 else math.nan                   # eq. 22
        if not (lo < new < hi):                                       # safeguard
            new = 0.5 * (lo + hi) if math.isfinite(hi) else lo + max(2.0 * (lp - lo),
                                                                      0.1 * (l0 + lp))
        if abs(new - lp) <= rtol * (l0 + lp) or phi == 0.0:
            lp = new if phi != 0.0 else lp
            break
        lp = new
        phi, g = phi_of_lp(xs, Xe, n_p, l0, lp, EA, Jb, formulation)
    return lp, True


def member_force(xs, xe, l0, lp, EA):
    """Axial force N = A tau / lambda_e (eq. 2), length and direction."""
    d = xe - xs
    l = float(np.linalg.norm(d))
    n = d / l
    lam_e = l / (l0 + lp)                          # eq. 10-11
    eps_e = math.log(lam_e)                        # eq. 12-13
    N = EA * eps_e / lam_e                         # tau = E eps_e, sigma = tau/lambda_e
    return N, n, l, lam_e


def element_stiffness(N, n, l, lam_e, l_star, EA, floor):
    """3x3 block k of the 6x6 truss matrix [[k, -k], [-k, k]] at fixed l*:
    k = dN/dl n n^T + N/l (I - n n^T), both terms floored at ``floor``."""
    eps_e = math.log(lam_e)
    dN_dl = EA * (1.0 - eps_e) / (lam_e * lam_e * l_star)
    a = max(dN_dl, floor)
    b = max(N / l, floor)
    nn = np.outer(n, n)
    return a * nn + b * (np.eye(3) - nn)


def peel_correction(xs, Xe, n_p, l0, lp, EA, Jb, formulation):
    """Consistent tangent of a member whose front moves (eqs. 23-26).

    The front follows the junction through phi(x_s, l_p) = 0:
    dl_p/dx_s = -(dphi/dx_s) / (dphi/dl_p); the junction force r_s = -N n then
    gains (dr_s/dl_p) (dl_p/dx_s)^T.
    """
    _, l, n, c, l_star = peel_geometry(xs, Xe, n_p, l0, lp)
    lam_e = l / l_star
    eps_e = math.log(lam_e)
    N = EA * eps_e / lam_e
    dN_dlam = EA * (1.0 - eps_e) / lam_e ** 2
    _, d_lam, d_c = phi_and_partials(lam_e, c, EA, Jb, formulation)
    P = np.eye(3) - np.outer(n, n)
    dlam_dx = -n / l_star                          # d lambda_e / d x_s
    dc_dx = -(P @ n_p) / l                         # d c / d x_s
    dphi_dx = d_lam * dlam_dx + d_c * dc_dx
    g = d_lam * (c - lam_e) / l_star + d_c * (1.0 - c * c) / l
    dlp_dx = -dphi_dx / g                          # eq. 26
    # r_s = -N n:  dr_s/dl_p = -dN/dl_p n - N dn/dl_p
    dr_dlp = -dN_dlam * (c - lam_e) / l_star * n - N * (P @ n_p) / l
    return np.outer(dr_dlp, dlp_dx)


# --- the global procedure (Table 1) ---------------------------------------------------

class LoopSolver:
    """Everything the loops need, as Python lists (one entry per element)."""

    def __init__(self, model, formulation="paper", tension_only="stop",
                 regularization=1e-8):
        m = model
        if np.any(np.isfinite(m.bonded)):
            raise NotImplementedError("finite bonded lengths are not transcribed")
        if m.adhesion.any_profile:
            raise NotImplementedError("patterned substrates are not transcribed")
        self.m = m
        self.formulation = formulation
        self.slack_mode = tension_only == "slack"
        self.nel = m.nelems
        self.start = [int(v) for v in m.t[0]]
        self.end = [int(v) for v in m.t[1]]
        self.l0 = [float(v) for v in m.l0]
        self.EA = [float(e * a) for e, a in zip(m.E, m.A)]
        self.floor = [regularization * ea for ea in self.EA]
        # peeling members: element -> peel index
        self.peel_of = {int(e): p for p, e in enumerate(m.peel_elem)}
        self.Xe = [m.X_e[:, p].copy() for p in range(m.npeel)]
        self.n_p = [m.n_p[:, p].copy() for p in range(m.npeel)]
        self.Jb = [float(m.J[p] * m.b[p]) for p in range(m.npeel)]
        self.dof = m.dof                                   # (3, nnodes)
        ndof = m.dof.size
        self.free = [int(d) for d in m.free_dofs]
        self.red = {d: i for i, d in enumerate(self.free)}  # DOF -> row of K_ff
        self.presc = [int(d) for d in m.presc_dofs]
        self.ndof = ndof
        self.max_step = float(np.max(m.l0))

    # positions are a flat array over DOFs: x[dof[c, node]]
    def node_x(self, x, node):
        return x[self.dof[:, node]]

    def peel_update(self, x, lp_n, slack):
        """Return map of every peeling member, junctions frozen; moves the fronts."""
        lp = list(lp_n)
        moving = [False] * len(lp)
        for e, p in self.peel_of.items():
            if not slack[e]:                               # slack: the front stays
                xs = self.node_x(x, self.start[e])
                lp[p], moving[p] = return_map(xs, self.Xe[p], self.n_p[p], self.l0[e],
                                              lp_n[p], self.EA[e], self.Jb[p],
                                              self.formulation)
            x[self.dof[:, self.end[e]]] = self.Xe[p] + lp[p] * self.n_p[p]   # eq. 1
        return lp, moving

    def forces(self, x, lp, slack):
        """Internal force column R (eq. 2-3), element by element; also lambda_e."""
        R = np.zeros(self.ndof)
        lam = [1.0] * self.nel
        for e in range(self.nel):
            s, t = self.start[e], self.end[e]
            p = self.peel_of.get(e)
            lpe = lp[p] if p is not None else 0.0
            N, n, l, lam[e] = member_force(self.node_x(x, s), self.node_x(x, t),
                                           self.l0[e], lpe, self.EA[e])
            if slack[e]:
                continue
            R[self.dof[:, s]] -= N * n                     # F_s = -F_e
            R[self.dof[:, t]] += N * n                     # F_e = A sigma n
        return R, lam

    def tangent(self, x, lp, moving, slack):
        """K_ff assembled element by element from 6x6 matrices."""
        rows, cols, vals = [], [], []
        red = self.red
        for e in range(self.nel):
            s, t = self.start[e], self.end[e]
            p = self.peel_of.get(e)
            lpe = lp[p] if p is not None else 0.0
            xs, xe = self.node_x(x, s), self.node_x(x, t)
            N, n, l, lam_e = member_force(xs, xe, self.l0[e], lpe, self.EA[e])
            if slack[e]:
                N, EA = 0.0, 0.0
            else:
                EA = self.EA[e]
            k = element_stiffness(N, n, l, lam_e, self.l0[e] + lpe, EA, self.floor[e] / l)
            ke = np.block([[k, -k], [-k, k]])
            if p is not None and moving[p] and not slack[e]:
                ke[:3, :3] += peel_correction(xs, self.Xe[p], self.n_p[p], self.l0[e],
                                              lpe, self.EA[e], self.Jb[p], self.formulation)
            edofs = list(self.dof[:, s]) + list(self.dof[:, t])
            for a in range(6):
                ra = red.get(int(edofs[a]))
                if ra is None:
                    continue                               # prescribed / front DOF
                for b in range(6):
                    cb = red.get(int(edofs[b]))
                    if cb is None:
                        continue
                    rows.append(ra)
                    cols.append(cb)
                    vals.append(ke[a, b])
        n = len(self.free)
        return coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsr()

    def evaluate(self, x, lp_n, slack):
        lp, moving = self.peel_update(x, lp_n, slack)
        R, lam = self.forces(x, lp, slack)
        return lp, moving, R, lam

    def newton(self, x, lp_n, slack, tol, max_iter):
        """One increment of Table 1 with the slack set fixed."""
        lp, moving, R, lam = self.evaluate(x, lp_n, slack)
        free = self.free
        res = float(np.linalg.norm(R[free]))
        it = 0
        while res > tol:
            if it >= max_iter:
                raise RuntimeError(f"no convergence in {max_iter} iterations ({res:.3e})")
            K = self.tangent(x, lp, moving, slack)
            du = spsolve(K.tocsc(), -R[free])                         # eq. 5
            big = float(np.max(np.abs(du)))
            if big > self.max_step:
                du *= self.max_step / big
            for alpha in (1.0, 0.5, 0.25, 0.125, 0.0625):             # eq. 6, safeguarded
                xt = x.copy()
                xt[free] += alpha * du
                trial = self.evaluate(xt, lp_n, slack)
                rt = float(np.linalg.norm(trial[2][free]))
                if rt < res:
                    break
            x = xt
            lp, moving, R, lam = trial
            res = rt
            it += 1
        return x, lp, R, lam, it

    def solve(self, increments, tol=1e-8, max_iter=50):
        m = self.m
        x = np.empty(self.ndof)
        for c in range(3):
            x[self.dof[c]] = m.X[c]
        lp = [0.0] * m.npeel
        slack = [False] * self.nel
        presc_nodes = np.unique(np.nonzero(np.isin(self.dof, self.presc))[1])
        out = dict(t=[0.0], l_p=[list(lp)], iterations=[0],
                   reactions=[np.zeros((3, presc_nodes.size))])
        X_presc = np.array([x[d] for d in self.presc])
        for k in range(1, increments + 1):
            tau = m.t_end * k / increments
            x[self.presc] = X_presc + m.prescribed_values(tau)       # prescribed update
            its = 0
            for _ in range(50):                                       # slack set loop
                x, lp_new, R, lam, it = self.newton(x, lp, slack, tol, max_iter)
                its += it
                if not self.slack_mode:
                    if min(lam) < 1.0 - 1e-10:
                        raise RuntimeError("a member went into compression")
                    break
                joins = [not slack[e] and lam[e] < 1.0 - 1e-12 for e in range(self.nel)]
                leaves = [slack[e] and lam[e] > 1.0 + 1e-12 for e in range(self.nel)]
                if not (any(joins) or any(leaves)):
                    break
                slack = [(slack[e] or joins[e]) and not leaves[e] for e in range(self.nel)]
            lp = lp_new
            out["t"].append(tau)
            out["l_p"].append(list(lp))
            out["iterations"].append(its)
            out["reactions"].append(R[self.dof[:, presc_nodes]])
        out["t"] = np.array(out["t"])
        out["l_p"] = np.array(out["l_p"])
        out["reactions"] = np.array(out["reactions"])
        out["presc_nodes"] = presc_nodes
        return out


def solve(model, increments, tol=1e-8, formulation="paper", tension_only="stop",
          max_iter=50):
    """Solve ``model`` (a compiled skfem_peel Model) with the loops; returns a dict
    with ``t``, ``l_p`` (n+1, npeel), ``reactions`` (n+1, 3, n_prescribed_nodes),
    ``presc_nodes``, ``iterations`` (per increment) and ``time`` (s)."""
    t0 = time.perf_counter()
    out = LoopSolver(model, formulation, tension_only).solve(increments, tol, max_iter)
    out["time"] = time.perf_counter() - t0
    return out
