"""Study 3: skfem_peel against the per-element-loop transcription of Table 1.

Both programs solve the same compiled model with the same increments,
tolerance and slack rule, in the same process, one after the other.  First
the answers are compared at a tight tolerance (1e-10): reactions at every
prescribed node over the whole history and all peel lengths; then both are
timed at the default tolerance (1e-8).  skfem_peel runs with
``linear_solver="auto"`` (QDLDL when installed) and ``"superlu"``.
"""
import time

import numpy as np

import common

TOL_CHECK = 1e-10
TOL_TIME = 1e-8


def scenes(quick):
    from skfem_peel.build import double_peel, staple_pin

    from scaling import scene as hier

    out = [("double peel, Case III", double_peel("III")[0], 200, "stop"),
           ("staple pin, BC II, c = 10", staple_pin(contrast=10, bc="II")[0],
            50 if quick else 100, "slack")]
    for lev in ((3, 4) if quick else (3, 4, 5, 6)):
        out.append((f"hierarchy, {lev} levels", hier(lev, 0.1, 6)[0], 6, "slack"))
    return out


def _compare(res, loop, model):
    nodes = list(loop["presc_nodes"])
    R_s = np.stack([res.reaction(n) for n in nodes], axis=2)
    R_l = loop["reactions"]
    dR = float(np.max(np.abs(R_s - R_l)) / max(np.max(np.abs(R_s)), 1e-300))
    lp_s = res.peel_length
    dlp = float(np.max(np.abs(lp_s - loop["l_p"])) / max(1.0, np.max(np.abs(lp_s))))
    return dR, dlp


def run(quick=False, log=print):
    import skfem_peel as sp
    import loop_reference as L

    rows, profiles = [], []
    for name, scene, n, tension in scenes(quick):
        m = scene.compile()
        row = dict(scene=name, members=int(m.nelems), free_dofs=int(m.free_dofs.size),
                   increments=n, tension_only=tension)
        small = m.nelems <= 2000
        if small:
            res = sp.solve(m, n, tol=TOL_CHECK, tension_only=tension, store="history")
            loop = L.solve(m, n, tol=TOL_CHECK, tension_only=tension)
            assert res.ok, res.message
            row["check_tol"] = TOL_CHECK
            row["diff_reaction"], row["diff_peel"] = _compare(res, loop, m)
        for backend in ("auto", "superlu"):
            tmed, times, res = common.timed(
                lambda: sp.solve(m, n, tol=TOL_TIME, tension_only=tension, store="history",
                                 linear_solver=backend), repeats=3, min_time=0.5)
            assert res.ok, res.message
            row[f"t_{backend}"] = tmed
            row[f"n_{backend}"] = len(times)
            row[f"its_{backend}"] = int(sum(res.newton_iterations))
        reps = 3 if small else 1
        tl, times, loop = common.timed(
            lambda: L.solve(m, n, tol=TOL_TIME, tension_only=tension), repeats=reps)
        row["t_loop"] = tl
        row["n_loop"] = len(times)
        row["its_loop"] = int(sum(loop["iterations"]))
        row["diff_reaction_time_tol"], row["diff_peel_time_tol"] = _compare(res, loop, m)
        for b in ("auto", "superlu"):
            row[f"speedup_{b}"] = tl / row[f"t_{b}"]
            if row["its_loop"] and row[f"its_{b}"]:
                row[f"speedup_per_iteration_{b}"] = (tl / row["its_loop"]) / (
                    row[f"t_{b}"] / row[f"its_{b}"])
        if small:
            row_profile = profile(name, m, n, tension)
            profiles.append(row_profile)
        rows.append(row)
        log(f"  speed-up: {name}: loop {tl:.3g} s, skfem_peel {row['t_auto']:.3g} s "
            f"-> x{row['speedup_auto']:.1f}")
    return dict(rows=rows, profile=profiles, tol_check=TOL_CHECK, tol_time=TOL_TIME)


def profile(name, m, n, tension):
    """One instrumented skfem_peel run: share of each part, return-map work."""
    import skfem_peel as sp

    with common.Instrument(count_return_map=True) as ins:
        t0 = time.perf_counter()
        sp.solve(m, n, tol=TOL_TIME, tension_only=tension, store="history")
        total = time.perf_counter() - t0
    split = ins.split(total)
    # phi_and_slope runs once per (vectorized) local Newton iteration of the
    # NumPy return map; the trial phi (eq. 15) is evaluated without it
    inner = np.array(ins.rm_inner)
    return dict(scene=name, total=total, share={k: v / total for k, v in split.items()},
                rm_calls=int(inner.size),
                rm_inner_per_call=float(inner.mean()) if inner.size else 0.0,
                rm_maxiter_hits=int(np.sum(inner >= 200)))


if __name__ == "__main__":
    import sys
    out = run(quick="--quick" in sys.argv)
    for r in out["rows"]:
        print({k: (f"{v:.3g}" if isinstance(v, float) else v) for k, v in r.items()})
