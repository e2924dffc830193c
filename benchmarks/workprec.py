"""Study 1: work-precision (run time against error).

(a) Double-peel Case III (``build.double_peel("III")``).  The apex is
    prescribed, so the two arms are independent single strips and the exact
    state at any apex displacement is the scalar root-find of
    ``tests/references.py`` (reference 1 of the formulation notes).  Under
    monotonic loading that state is path-independent, so the exact
    force-displacement curve is evaluated directly on a fine grid (M points)
    and every computed increment lands on a grid point.  There are no free
    DOFs: no Newton iterations, the tolerance plays no role; the only knob is
    the number of increments.
(b) Staple pin, BC II, contrast c = 10 (``build.staple_pin(contrast=10,
    bc="II")``, ``tension_only="slack"`` as in the examples; with these
    settings no member actually goes slack and "stop" gives the same curve).
    Reference: a converged run at tol = 1e-12 with adaptive increments (see
    :func:`staple`): a uniform run is exact at its load points up to the Newton
    tolerance, but joined piecewise-linearly it is only first-order accurate
    at the kinks (the flat start, where the force rises to the V-limit plateau
    within ~0.3 of displacement, and every pair's peel onset).

Errors, relative to the largest force of the reference curve:

* curve: the computed points joined piecewise-linearly, against the
  reference on its (fine) grid, max norm; "mean": the same, mean absolute
  value over the grid (an L1 norm in displacement);
* peak: the largest computed force against the largest reference force;
* points (Case III): at the computed load points only (the discrete
  solution's own error, without the interpolation).

Time: median wall time of ``skfem_peel.solve`` on the compiled model
(compile excluded), ``store="history"``.
"""
import sys
import time

import numpy as np

import common  # noqa: F401  (thread pinning, sys.path)

sys.path.insert(0, str(common.ROOT / "tests"))


def _pull(info):
    d = np.asarray(info["displacement"], float)
    return d / np.linalg.norm(d)


# --- (a) Case III ---------------------------------------------------------------------

def case3_exact(M, fine_start=1.0, n_start=10000):
    """Exact pull-direction force of Case III on a fine grid.

    The grid is ``M`` equal steps of the apex path, plus ``n_start`` equal
    steps on the first ``fine_start`` of displacement (the curve rises
    steeply and has both its kinks there), plus the exact kinks themselves
    (the displacement where each arm starts to peel: the root of its trial
    ``phi`` at ``l_p = 0``), so that the max norm of a piecewise-linear
    curve's error is not missed between grid points.  Every state is the
    scalar root-find of reference 1, taken in order along the grid (the state
    is path-independent under monotonic loading, so any ordered grid gives
    the exact curve).  Returns (s, F_pull, F_vector, kinks).
    """
    from scipy.optimize import brentq

    from references import phi_ref, single_strip_step, strip_force
    from skfem_peel.build import double_peel

    scene, info = double_peel("III")
    m = scene.compile()
    apex = info["apex"]
    U = np.asarray(info["displacement"], float)
    S = float(np.linalg.norm(U))
    X_s = m.X[:, apex]
    arms = []
    for p in range(m.npeel):
        e = m.peel_elem[p]
        arms.append((m.X_e[:, p], m.n_p[:, p], float(m.l0[e]), float(m.E[e]),
                     float(m.A[e]), float(m.b[p]), float(m.J[p])))
    kinks = []
    for Xe, n_p, l0, E, A, b, J in arms:
        f = lambda s: phi_ref(0.0, X_s + U * s / S, Xe, n_p, l0, E, A, b, J)  # noqa: E731
        if f(0.0) < 0 < f(S):
            kinks.append(brentq(f, 0.0, S, xtol=1e-15, rtol=1e-15))
    s = np.unique(np.concatenate((np.linspace(0.0, S, M + 1),
                                  np.linspace(0.0, fine_start, n_start + 1), kinks)))
    F = np.zeros((s.size, 3))
    for Xe, n_p, l0, E, A, b, J in arms:
        lp = 0.0
        for i, si in enumerate(s):
            xs = X_s + U * si / S
            lp = single_strip_step(lp, xs, Xe, n_p, l0, E, A, b, J)
            F[i] += strip_force(lp, xs, Xe, n_p, l0, E, A)
    return s, F @ _pull(info), F, sorted(kinks)


def _trapz(y, x):
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))


def case3(ns, M, repeats=3, adaptive_rtols=()):
    import skfem_peel as sp
    from skfem_peel.build import double_peel
    from adaptive import solve_adaptive

    t0 = time.perf_counter()
    s_ex, F_ex, _, kinks = case3_exact(M)
    Fmax = float(np.max(np.abs(F_ex)))
    t_exact = time.perf_counter() - t0
    S = s_ex[-1]

    def errors(s, F):
        Fi = np.interp(s_ex, s, F)
        d = np.abs(Fi - F_ex)
        return (float(np.max(d) / Fmax), _trapz(d, s_ex) / (S * Fmax),
                float(abs(F.max() - F_ex.max()) / Fmax),
                float(np.max(np.abs(F - np.interp(s, s_ex, F_ex))) / Fmax))

    scene, info = double_peel("III")
    m = scene.compile()
    apex, pull = info["apex"], _pull(info)
    rows = []
    for n in ns:
        assert M % n == 0
        tmed, times, res = common.timed(lambda: sp.solve(m, n, store="history"),
                                        repeats=repeats, min_time=0.3)
        assert res.ok, res.message
        F = res.reaction(apex) @ pull
        ec, em, ep, epts = errors(res.t / m.t_end * S, F)
        rows.append(dict(method="uniform", increments=n, tol=None, time=tmed,
                         repeats=len(times), newton=int(sum(res.newton_iterations)),
                         err_curve=ec, err_mean=em, err_peak=ep, err_points=epts))
    for rt in adaptive_rtols:
        tmed, times, out = common.timed(lambda: solve_adaptive(m, rt), repeats=repeats,
                                        min_time=0.3)
        j = list(out["presc_nodes"]).index(apex)
        F = out["reactions"][:, :, j] @ pull
        ec, em, ep, _ = errors(out["t"] / m.t_end * S, F)
        rows.append(dict(method="adaptive", rtol=rt, increments=len(out["t"]) - 1,
                         rejected=out["rejected"], tol=None, time=tmed,
                         repeats=len(times), newton=int(out["newton_total"]),
                         err_curve=ec, err_mean=em, err_peak=ep))
    monotone = bool(np.all(np.diff(F_ex) >= -1e-14 * Fmax))
    keep = np.unique(np.concatenate((np.arange(0, s_ex.size, max(s_ex.size // 3000, 1)),
                                     np.searchsorted(s_ex, kinks), [s_ex.size - 1])))
    return dict(M=M, n_grid=int(s_ex.size), kinks=kinks, t_exact=t_exact, F_max=Fmax,
                monotone=monotone, s=s_ex[keep].tolist(), F=F_ex[keep].tolist(),
                rows=rows)


# --- (b) staple pin -----------------------------------------------------------------

STAPLE = dict(contrast=10, bc="II")
# the BC II junctions sit on the substrate and dip onto it once laterals go
# slack: unilateral contact (the stop rule would end the run at increment 2)
STAPLE_SOLVE = dict(tension_only="slack", substrate="contact")


def _staple_curve(res, info):
    node = info["loaded"]
    return res.displacement(node)[:, 2], res.reaction(node)[:, 2]


def staple(ns, tols, ref_rtol, check_rtol, n_uniform_ref, tol_ref=1e-12, repeats=3,
           adaptive_rtols=(), adaptive_tol=1e-10):
    """Staple-pin sweep.  Reference: an adaptive run (``adaptive.py``) with
    ``ref_rtol`` and Newton tol ``tol_ref``: dense where the curve turns (the
    flat start, where the force jumps to the V-limit plateau within a
    fraction of a unit of displacement, and every pair's peel onset).  Its
    own resolution is measured against an adaptive run with ``check_rtol``,
    and a uniform run with ``n_uniform_ref`` increments is compared with it
    too (at the uniform run's load points the two must agree to the Newton
    tolerance: uniform runs are exact there)."""
    import skfem_peel as sp
    from skfem_peel.build import staple_pin
    from adaptive import solve_adaptive

    scene, info = staple_pin(**STAPLE)
    m = scene.compile()
    node = info["loaded"]
    Uz = float(info["displacement"][2])

    def adaptive_curve(rt, tol):
        out = solve_adaptive(m, rt, tol=tol, **STAPLE_SOLVE)
        j = list(out["presc_nodes"]).index(node)
        return out["t"] / m.t_end * Uz, out["reactions"][:, 2, j], out

    t0 = time.perf_counter()
    u_ref, F_ref, ref = adaptive_curve(ref_rtol, tol_ref)
    t_ref = time.perf_counter() - t0
    Fmax = float(np.max(np.abs(F_ref)))

    def errors(u, F):
        d = np.abs(np.interp(u_ref, u, F) - F_ref)
        pts = float(np.max(np.abs(F - np.interp(u, u_ref, F_ref))) / Fmax)
        return (float(np.max(d) / Fmax), _trapz(d, u_ref) / (Uz * Fmax),
                float(abs(F.max() - F_ref.max()) / Fmax), pts)

    checks = []
    t0 = time.perf_counter()
    u2, F2, chk = adaptive_curve(check_rtol, tol_ref)
    t_chk = time.perf_counter() - t0
    e = errors(u2, F2)
    checks.append(dict(what=f"adaptive rtol={check_rtol:g}, tol={tol_ref:g}",
                       increments=len(u2) - 1, time=t_chk, err_curve=e[0], err_mean=e[1],
                       err_peak=e[2], err_points=e[3]))
    F3 = None
    if n_uniform_ref:
        t0 = time.perf_counter()
        uni = sp.solve(m, n_uniform_ref, tol=tol_ref, store="history", **STAPLE_SOLVE)
        t_uni = time.perf_counter() - t0
        assert uni.ok, uni.message
        u3, F3 = _staple_curve(uni, info)
        e = errors(u3, F3)
        checks.append(dict(what=f"uniform {n_uniform_ref} increments, tol={tol_ref:g}",
                           increments=n_uniform_ref, time=t_uni, err_curve=e[0],
                           err_mean=e[1], err_peak=e[2], err_points=e[3]))
    rows = []
    for tol in tols:
        for n in ns:
            tmed, times, res = common.timed(
                lambda: sp.solve(m, n, tol=tol, store="history", **STAPLE_SOLVE),
                repeats=repeats, min_time=0.3)
            assert res.ok, res.message
            u, F = _staple_curve(res, info)
            ec, em, ep, epts = errors(u, F)
            if F3 is not None and n_uniform_ref % n == 0:
                # at the load points, against the uniform tol_ref run (same points)
                epts = float(np.max(np.abs(F - F3[::n_uniform_ref // n])) / Fmax)
            rows.append(dict(method="uniform", increments=n, tol=tol, time=tmed,
                             repeats=len(times), newton=int(sum(res.newton_iterations)),
                             err_curve=ec, err_mean=em, err_peak=ep, err_points=epts))
    for rt in adaptive_rtols:
        tmed, times, (u, F, out) = common.timed(lambda: adaptive_curve(rt, adaptive_tol),
                                                repeats=repeats, min_time=0.3)
        ec, em, ep, _ = errors(u, F)
        rows.append(dict(method="adaptive", rtol=rt, increments=len(u) - 1,
                         rejected=out["rejected"], tol=adaptive_tol, time=tmed,
                         repeats=len(times), newton=int(out["newton_total"]),
                         err_curve=ec, err_mean=em, err_peak=ep))
    keep = np.unique(np.concatenate((np.arange(0, u_ref.size, max(u_ref.size // 3000, 1)),
                                     [u_ref.size - 1])))
    return dict(ref=dict(rtol=ref_rtol, tol=tol_ref, increments=int(u_ref.size - 1),
                         rejected=ref["rejected"], time=t_ref),
                checks=checks, F_max=Fmax, u=u_ref[keep].tolist(), F=F_ref[keep].tolist(),
                u_peak=float(u_ref[np.argmax(F_ref)]), rows=rows)


def run(quick=False, log=print):
    if quick:
        c3 = dict(ns=[10, 20, 40, 80, 160, 320], M=20480, repeats=3,
                  adaptive_rtols=[1e-2, 1e-3, 1e-4])
        st = dict(ns=[25, 50, 100, 200], tols=[1e-6, 1e-8, 1e-10], ref_rtol=1e-5,
                  check_rtol=3e-5, n_uniform_ref=0, repeats=1,
                  adaptive_rtols=[1e-2, 1e-3])
    else:
        c3 = dict(ns=[10, 20, 40, 80, 160, 320, 640, 1280, 2560], M=20480, repeats=3,
                  adaptive_rtols=[3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5])
        st = dict(ns=[25, 50, 100, 200, 400, 800, 1600], tols=[1e-6, 1e-8, 1e-10],
                  ref_rtol=1e-6, check_rtol=4e-6, n_uniform_ref=3200, repeats=3,
                  adaptive_rtols=[1e-2, 3e-3, 1e-3, 3e-4, 1e-4])
    t0 = time.perf_counter()
    a = case3(**c3)
    log(f"  work-precision (a) Case III: {len(a['rows'])} runs, "
        f"{time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    b = staple(**st)
    log(f"  work-precision (b) staple pin: {len(b['rows'])} runs, "
        f"{time.perf_counter() - t0:.1f} s")
    return dict(case3=a, staple=b)


if __name__ == "__main__":
    import json
    out = run(quick="--quick" in sys.argv)
    for k in ("case3", "staple"):
        for r in out[k]["rows"]:
            print(k, {kk: (f"{v:.3g}" if isinstance(v, float) else v) for kk, v in r.items()})
    print(json.dumps({k: {kk: vv for kk, vv in v.items() if kk not in ("s", "F", "u")}
                      for k, v in out.items()}, default=str)[:2000])
