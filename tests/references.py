"""Exact references of ../shared/notes/formulation.md, written independently of
the package (own formulas, scipy root-finds) so the tests can fail."""
import numpy as np
from scipy.optimize import brentq


def phi_ref(lp, xs, Xe, n_p, l0, E, A, b, J, formulation="paper"):
    """Peel function of one strip with its junction held at xs (reference 1)."""
    d = Xe + lp * n_p - xs
    l = np.linalg.norm(d)
    c = float(np.dot(n_p, d / l))
    lam_e = l / (l0 + lp)
    eps = np.log(lam_e)
    tau = E * eps
    if formulation == "paper":          # eq. 15
        return tau * A * (lam_e - c) - 0.5 * tau * eps * A * c - J * b
    N = A * tau / lam_e                 # consistent form
    return N * (lam_e - c) - 0.5 * A * tau * eps - J * b


def single_strip_step(lp_old, xs, Xe, n_p, l0, E, A, b, J, formulation="paper"):
    """Peel length after a step (reference 1), by brentq to 1e-14."""
    f = lambda lp: phi_ref(lp, xs, Xe, n_p, l0, E, A, b, J, formulation)
    if f(lp_old) <= 0:
        return lp_old
    hi = lp_old + max(1.0, l0)
    while f(hi) > 0:
        hi = lp_old + 2 * (hi - lp_old)
    return brentq(f, lp_old, hi, xtol=1e-14, rtol=1e-15, maxiter=500)


def strip_force(lp, xs, Xe, n_p, l0, E, A):
    """Force applied at the junction to hold one peeling strip: N (xs - xe)/l."""
    d = Xe + lp * n_p - xs
    l = np.linalg.norm(d)
    lam_e = l / (l0 + lp)
    N = E * A * np.log(lam_e) / lam_e
    return -N * d / l


def single_strip_history(X_s, U, Xe, n_p, E, A, b, J, increments, formulation="paper"):
    """Peel lengths and junction forces along a straight ramp of the junction."""
    l0 = np.linalg.norm(Xe - X_s)
    lp, lps, forces = 0.0, [0.0], [np.zeros(3)]
    for k in range(1, increments + 1):
        xs = X_s + U * k / increments
        lp = single_strip_step(lp, xs, Xe, n_p, l0, E, A, b, J, formulation)
        lps.append(lp)
        forces.append(strip_force(lp, xs, Xe, n_p, l0, E, A))
    return np.array(lps), np.array(forces)


def v_limit(g):
    """Reference 4: symmetric V limit state, paper form: c = cos theta*, N*, F*/EA."""
    f = lambda c: (-np.log(c)) * (1 / c - c + 0.5 * c * np.log(c)) - g
    c = brentq(f, 0.5, 1 - 1e-12, xtol=1e-15)
    theta = np.arccos(c)
    N_over_EA = -np.log(c) * c
    return theta, N_over_EA, 2 * N_over_EA * np.sin(theta)


def strip_force_slack(lp, xs, Xe, n_p, l0, E, A):
    """As strip_force, zero when the strip is shorter than stress-free."""
    d = Xe + lp * n_p - xs
    l = np.linalg.norm(d)
    if l < l0 + lp:
        return np.zeros(3)
    return strip_force(lp, xs, Xe, n_p, l0, E, A)


def profile_step(lp_old, xs, Xe, n_p, l0, E, A, b, J_of, breaks):
    """Reference 1 on a patterned substrate: J piecewise constant with jumps at
    ``breaks`` (right-continuous).  Root-find stripe by stripe; a front that
    reaches a jump it cannot pass stays pinned there."""
    edges = [s for s in breaks if s > lp_old] + [np.inf]
    lo = lp_old
    for hi in edges:
        Jv = J_of(lo)
        f = lambda lp: phi_ref(lp, xs, Xe, n_p, l0, E, A, b, Jv)
        if f(lo) <= 0:
            return lo                      # no progress in this stripe
        top = hi if np.isfinite(hi) else lo + max(1.0, l0)
        while not np.isfinite(hi) and f(top) > 0:
            top = lo + 2 * (top - lo)
        if np.isfinite(hi) and f(hi) > 0:  # passes the whole stripe
            lo = hi
            continue
        return brentq(f, lo, top, xtol=1e-14, rtol=1e-15, maxiter=500)
    return lo
