"""Figures and RESULTS.md from the results dict of ``run.py``."""
import math
from pathlib import Path

import numpy as np

import common

PARTS = ("kernel", "assembly", "linear", "return_map", "other")
PART_LABEL = {"kernel": "element kernel", "assembly": "assembly",
              "linear": "factorization + solve", "return_map": "return map",
              "other": "other (Newton loop, line search, bookkeeping)"}
COLORS = {"kernel": "#4c72b0", "assembly": "#55a868", "linear": "#c44e52",
          "return_map": "#8172b2", "other": "#aaaaaa"}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.rcParams.update({"font.size": 8, "axes.titlesize": 9, "legend.fontsize": 7})
    return plt


def g(x, digits=3):
    """Compact number formatting for tables."""
    if x is None:
        return "–"
    if isinstance(x, (int, np.integer)):
        return f"{x:,}".replace(",", " ")
    if x == 0:
        return "0"
    if not math.isfinite(x):
        return str(x)
    a = abs(x)
    if a >= 1e5 or a < 1e-3:
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits}g}"


# --- figures ----------------------------------------------------------------------------

def _save(fig, path, dpi):
    """Lay out, write and close a figure; returns its path."""
    import matplotlib.pyplot as plt
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def fig_workprec(wp, outdir, dpi):
    plt = _plt()
    paths = []
    for key, title in (("case3", "Double peel, Case III (exact reference)"),
                       ("staple", "Staple pin, BC II, c = 10 (converged reference)")):
        d = wp[key]
        fig, axes = plt.subplots(1, 3, figsize=(11, 3.4))
        metrics = (("err_curve", "curve error, max norm"),
                   ("err_mean", "curve error, mean (L1 in u)"),
                   ("err_peak", "peak-force error"))
        groups = {}
        for r in d["rows"]:
            if r["method"] == "uniform":
                lab = "uniform" if r["tol"] is None else f"uniform, tol={r['tol']:g}"
            else:
                lab = "adaptive" + ("" if r["tol"] is None else f", tol={r['tol']:g}")
            groups.setdefault(lab, []).append(r)
        marks = ["o-", "s-", "^-", "D--", "v--"]
        for ax, (mk, ylabel) in zip(axes, metrics):
            for i, (lab, rows) in enumerate(groups.items()):
                t = [r["time"] for r in rows]
                e = [max(r[mk], 1e-17) for r in rows]
                ax.loglog(t, e, marks[i % len(marks)], ms=3.5, lw=1, label=lab)
                if mk == "err_curve" and i in (0, len(groups) - 1):
                    for r in rows[::2]:
                        ax.annotate(str(r["increments"]), (r["time"], max(r[mk], 1e-17)),
                                    fontsize=6, xytext=(2, 2), textcoords="offset points")
            if key == "staple" and d.get("checks"):
                c = d["checks"][0]
                ax.axhline(max(c[mk], 1e-17), color="k", lw=0.6, ls=":",
                           label="reference resolution")
            ax.set_xlabel("run time [s]")
            ax.set_ylabel(ylabel)
            from matplotlib.ticker import NullFormatter
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.grid(True, which="both", lw=0.3, alpha=0.5)
        axes[0].legend(loc="best")
        fig.suptitle(title + " — numbers: increments")
        p = _save(fig, outdir / f"workprec_{key}.png", dpi)
        paths.append(p)
    # the curves themselves, with a coarse uniform run
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.0))
    for ax, key, xl in ((axes[0], "case3", "apex displacement along the pull"),
                        (axes[1], "staple", "J1 displacement u_z")):
        d = wp[key]
        x = np.array(d["s" if key == "case3" else "u"])
        y = np.array(d["F"])
        ax.plot(x, y, "k-", lw=1, label="reference")
        ins = ax.inset_axes([0.45, 0.12, 0.5, 0.45])
        ins.plot(x, y, "k-", lw=1)
        lim = 1.0 if key == "case3" else 0.5
        ins.set_xlim(0, lim)
        ins.set_ylim(0, 1.05 * float(np.max(y[x <= lim])))
        ins.tick_params(labelsize=6)
        ax.set_xlabel(xl)
        ax.set_ylabel("force along the pull")
        ax.set_title("Case III" if key == "case3" else "staple pin BC II, c = 10")
        ax.grid(True, lw=0.3, alpha=0.5)
    p = _save(fig, outdir / "workprec_curves.png", dpi)
    paths.append(p)
    return paths


def _ok_runs(sc, backend, proto="onset"):
    rows = [r for r in sc.get(proto, []) if r.get("backend") == backend and "error" not in r]
    return sorted(rows, key=lambda r: r["members"])


STYLE = {("qdldl", "onset"): ("o-", "C0"), ("superlu", "onset"): ("s-", "C1"),
         ("qdldl", "peeling"): ("o--", "C0"), ("superlu", "peeling"): ("s--", "C1")}


def fig_scaling(sc, outdir, dpi):
    plt = _plt()
    paths = []
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    allN = []
    for (backend, proto), (mk, col) in STYLE.items():
        rows = _ok_runs(sc, backend, proto)
        if not rows:
            continue
        N = np.array([r["members"] for r in rows])
        t = np.array([r["median_run"]["per_iteration"] for r in rows])
        allN += list(N)
        lab = f"{backend}, {proto} window"
        ax[0].loglog(N, t, mk, color=col, ms=4, label=lab)
        ax[1].semilogx(N, t / N * 1e9, mk, color=col, ms=4, label=lab)
    if allN:
        Ns = np.array([min(allN), max(allN)], float)
        fl = common.FLOOR_NS_PER_MEMBER
        ax[0].loglog(Ns, fl * 1e-9 * Ns, "k-", lw=1, label="floor, 60 ns/member")
        ax[0].loglog(Ns, 3 * fl * 1e-9 * Ns, "k:", lw=1, label="goal: 3x floor")
        ax[1].axhline(fl, color="k", lw=1)
        ax[1].axhline(3 * fl, color="k", lw=1, ls=":")
    ax[0].set_xlabel("members N")
    ax[0].set_ylabel("time per Newton iteration [s]")
    ax[1].set_xlabel("members N")
    ax[1].set_ylabel("ns per member per iteration")
    ax[1].set_yscale("log")
    for a in ax:
        a.grid(True, which="both", lw=0.3, alpha=0.5)
    ax[0].legend(loc="upper left")
    fig.suptitle("Time per Newton iteration on 4-ary hierarchies")
    p = _save(fig, outdir / "scaling_time.png", dpi)
    paths.append(p)

    # split of time per iteration per member
    panels = [(b, pr) for pr in ("onset", "peeling") for b in ("qdldl", "superlu")
              if _ok_runs(sc, b, pr)]
    fig, axes = plt.subplots(1, max(len(panels), 1), figsize=(3.2 * max(len(panels), 1), 3.6),
                             sharey=True, squeeze=False)
    for ax, (backend, proto) in zip(axes[0], panels):
        rows = _ok_runs(sc, backend, proto)
        x = np.arange(len(rows))
        bottom = np.zeros(len(rows))
        for part in PARTS:
            v = np.array([r["median_run"]["split_per_iteration"][part] / r["members"] * 1e9
                          for r in rows])
            ax.bar(x, v, bottom=bottom, color=COLORS[part], label=PART_LABEL[part])
            bottom += v
        ax.axhline(common.FLOOR_NS_PER_MEMBER, color="k", lw=1)
        ax.axhline(3 * common.FLOOR_NS_PER_MEMBER, color="k", lw=1, ls=":")
        ax.set_xticks(x)
        ax.set_xticklabels([f"{r['members']:.1e}".replace("e+0", "e") for r in rows],
                           rotation=45, fontsize=6)
        ax.set_xlabel("members N")
        ax.set_title(f"{backend}, {proto} window")
        ax.grid(True, axis="y", lw=0.3, alpha=0.5)
    axes[0][0].set_ylabel("ns per member per Newton iteration")
    axes[0][-1].legend(loc="upper right", fontsize=6)
    p = _save(fig, outdir / "scaling_split.png", dpi)
    paths.append(p)

    # iterations per increment and memory
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.4))
    for r in _ok_runs(sc, "qdldl", "peeling") or _ok_runs(sc, "superlu", "peeling"):
        its = r["median_run"]["iterations_per_increment"]
        ax[0].plot(np.arange(1, len(its) + 1), its, "o-", ms=3, label=f"N={r['members']:.2g}")
    ax[0].set_xlabel(f"increment (peeling window, du = {sc['config']['du']:g})")
    ax[0].set_ylabel("Newton iterations")
    ax[0].set_title("peeling window")
    ax[0].legend(loc="upper left")
    for r in sorted([r for r in sc.get("path", []) if "error" not in r],
                    key=lambda r: r["members"]):
        its = r["median_run"]["iterations_per_increment"]
        ax[1].plot(np.arange(1, len(its) + 1), its, "o-", ms=3, label=f"N={r['members']:.2g}")
    ax[1].set_xlabel(f"increment ({sc['config']['path_increments']}-increment path)")
    ax[1].set_ylabel("Newton iterations")
    ax[1].set_yscale("log")
    ax[1].set_title("path, auto backend")
    ax[1].legend(loc="upper left")
    for (backend, proto), (mk, col) in STYLE.items():
        rows = _ok_runs(sc, backend, proto)
        if rows:
            N = np.array([r["members"] for r in rows])
            ax[2].loglog(N, [r["rss_peak_mb"] for r in rows], mk, color=col, ms=4,
                         label=f"{backend}, {proto}")
    ax[2].set_xlabel("members N")
    ax[2].set_ylabel("peak RSS of the process [MB]")
    ax[2].legend(loc="upper left")
    for a in ax:
        a.grid(True, which="both", lw=0.3, alpha=0.5)
    p = _save(fig, outdir / "scaling_iterations_memory.png", dpi)
    paths.append(p)
    return paths


def fig_speedup(sp_, outdir, dpi):
    plt = _plt()
    rows = sp_["rows"]
    fig, ax = plt.subplots(figsize=(8, 3.2))
    x = np.arange(len(rows))
    w = 0.38
    ax.bar(x - w / 2, [r["speedup_auto"] for r in rows], w, label="skfem_peel auto (QDLDL)")
    ax.bar(x + w / 2, [r["speedup_superlu"] for r in rows], w, label="skfem_peel superlu")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_yscale("log")
    ax.set_xticks(x)
    ax.set_xticklabels([f"{r['scene']}\n(N={r['members']})" for r in rows], fontsize=6)
    ax.set_ylabel("speed-up over the per-element loop\n(total run time)")
    ax.legend(loc="upper left")
    ax.grid(True, axis="y", which="both", lw=0.3, alpha=0.5)
    p = _save(fig, outdir / "speedup.png", dpi)
    return [p]


# --- analysis ---------------------------------------------------------------------------

def time_to_reach(rows, key, target):
    """Smallest time among rows whose error ``key`` is <= target (None if none)."""
    ok = [r["time"] for r in rows if r[key] is not None and r[key] <= target]
    return min(ok) if ok else None


def scaling_fit(rows):
    """Exponent of time per iteration against N (least squares in log-log)."""
    if len(rows) < 2:
        return None
    N = np.log([r["members"] for r in rows])
    t = np.log([r["median_run"]["per_iteration"] for r in rows])
    return float(np.polyfit(N, t, 1)[0])


def goals(sc):
    """The issue's scale goals against the measurements (dict of findings)."""
    out = {}
    best = None
    for proto in ("onset", "peeling"):
        for backend in ("qdldl", "superlu"):
            rows = _ok_runs(sc, backend, proto)
            if not rows:
                continue
            big = rows[-1]
            key = f"{proto}_{backend}"
            ns = big["median_run"]["per_iteration"] / big["members"] * 1e9
            out[f"ns_{key}"] = ns
            out[f"N_{key}"] = big["members"]
            out[f"exponent_{key}"] = scaling_fit([r for r in rows if r["members"] >= 1e3])
            out[f"exponent_large_{key}"] = scaling_fit(
                [r for r in rows if r["members"] >= 8e4])
            if proto == "onset" and (best is None or ns < best[1]):
                best = (backend, ns, big)
    if best:
        backend, ns, big = best
        out["best_backend"] = backend
        out["N_largest"] = big["members"]
        mr = big["median_run"]
        out["per_iteration_largest"] = mr["per_iteration"]
        path = sorted([r for r in sc.get("path", []) if "error" not in r],
                      key=lambda r: r["members"])
        if path:
            p = path[-1]
            out["path_members"] = p["members"]
            out["path_iterations"] = p["median_run"]["iterations"]
            out["estimate_20_increments_largest"] = mr["per_iteration"] * p["median_run"][
                "iterations"]
    return out


# --- markdown ---------------------------------------------------------------------------

def _table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(str(c) for c in r) + " |")
    return "\n".join(lines)


def markdown(res, figs, outdir):
    mach = res["machine"]
    q = res["quick"]
    L = []
    L.append("# skfem-peel benchmarks" + (" — QUICK SMOKE RUN (small sizes)" if q else ""))
    L.append("")
    L.append("Generated by `python benchmarks/run.py" + (" --quick" if q else "") +
             f"` on {res['date']} in {res['wall_time'] / 60:.1f} min.  Everything on one "
             "core: `OPENBLAS_NUM_THREADS=OMP_NUM_THREADS=MKL_NUM_THREADS=1` set before "
             "numpy is imported, one process at a time.  Times are medians of repeated "
             "runs (the number of repeats is given; >= 3 wherever a run takes less "
             "than a few seconds).  All ratios are measured side by side in this run.")
    L.append("")
    L.append("## Machine")
    L.append("")
    L.append(_table(["", ""], [(k, v) for k, v in mach.items()]))
    L.append("")
    if "scaling" in res:
        L += _goals_md(res)
    if "workprec" in res:
        L += _workprec_md(res["workprec"], figs, outdir)
    if "scaling" in res:
        L += _scaling_md(res["scaling"], figs, outdir)
    if "speedup" in res:
        L += _speedup_md(res["speedup"], figs, outdir)
    L += _observations_md(res)
    if not res.get("quick"):
        L.append(PROFILING_NOTES)
    return "\n".join(L) + "\n"


def _rel(p, outdir):
    return Path(p).relative_to(outdir).as_posix()


def _goals_md(res):
    sc = res["scaling"]
    gl = goals(sc)
    L = ["## The issue's goals at a glance", ""]
    if not gl:
        return L + ["(no scaling results)", ""]
    fl = common.FLOOR_NS_PER_MEMBER
    rows = []
    for proto in ("onset", "peeling"):
        for b in ("qdldl", "superlu"):
            key = f"{proto}_{b}"
            if f"ns_{key}" in gl:
                ns = gl[f"ns_{key}"]
                rows.append((f"time per Newton iteration within 3x of the floor "
                             f"({fl:g} ns/member): {b}, {proto} window",
                             f"{ns:.0f} ns/member at N = {g(gl[f'N_{key}'])} "
                             f"= {ns / fl:.1f}x the floor",
                             "met" if ns <= 3 * fl else f"missed by {ns / (3 * fl):.1f}x"))
    for proto in ("onset", "peeling"):
        for b in ("qdldl", "superlu"):
            key = f"{proto}_{b}"
            e, el = gl.get(f"exponent_{key}"), gl.get(f"exponent_large_{key}")
            if e is not None:
                rows.append((f"cost per iteration linear in N: {b}, {proto} window",
                             f"fitted exponent {e:.2f} over N >= 10^3"
                             + (f", {el:.2f} over N >= 10^5" if el is not None else ""),
                             "met (at most linear)" if (el if el is not None else e) <= 1.1
                             else "missed (superlinear)"))
    if "estimate_20_increments_largest" in gl and gl["N_largest"] < 5e5:
        rows.append(("20 increments of a 10^6-member hierarchy with peeling leaves in < 60 s",
                     f"not evaluated: largest size measured N = {g(gl['N_largest'])}", "–"))
    elif "estimate_20_increments_largest" in gl:
        est = gl["estimate_20_increments_largest"]
        rows.append(("20 increments of a 10^6-member hierarchy with peeling leaves in < 60 s",
                     f"not run at this size (too long for a benchmark run); estimate >= {est:.0f} s = the onset "
                     f"window's {gl['per_iteration_largest']:.1f} s per iteration at N = "
                     f"{g(gl['N_largest'])} x the {gl['path_iterations']} iterations the "
                     f"20-increment path takes at N = {g(gl['path_members'])} (a lower "
                     "bound twice over: the count grows with N, and an iteration costs "
                     "more once leaves peel)",
                     "met" if est < 60 else f"missed by {est / 60:.0f}x or more"))
    auto = sorted({r["median_run"]["backend"] for r in sc.get("path", [])
                   if "error" not in r and r["median_run"].get("backend")})
    rows.append(("scipy's direct solver always available, faster backend picked "
                 "automatically, documented override",
                 f"`linear_solver=\"auto\"` resolved to {', '.join(auto) or '?'} here "
                 f"(qdldl {res['machine']['qdldl']}); `\"superlu\"` forces SciPy's "
                 "SuperLU, and every QDLDL answer that is not trusted (tangent not positive "
                 "definite, GMRES not converged) is redone by SuperLU; documented in "
                 "`solve` and `skfem_peel.linsolve`, the `fast` extra installs qdldl",
                 "met"))
    L.append(_table(["goal", "measured", "verdict"], rows))
    L.append("")
    return L


def _workprec_md(wp, figs, outdir):
    L = ["## 1. Work–precision", ""]
    a, b = wp["case3"], wp["staple"]
    L.append(
        "Errors are relative to the largest reference force.  *curve* = the computed "
        "points joined piecewise-linearly against the reference curve, max norm over a "
        "fine grid; *mean* = the same, mean absolute value (trapezoidal L1 in "
        "displacement / range); *peak* = largest computed force against the largest "
        "reference force; *points* = error at the computed load points only.  Run time = "
        "`skfem_peel.solve` on the compiled model (compile excluded), median of "
        "`repeats` runs.")
    L.append("")
    L.append(f"![work-precision Case III]({_rel(figs['workprec_case3'], outdir)})")
    L.append("")
    L.append(f"![work-precision staple pin]({_rel(figs['workprec_staple'], outdir)})")
    L.append("")
    L.append(f"![curves]({_rel(figs['workprec_curves'], outdir)})")
    L.append("")
    L.append("### (a) Double peel, Case III, against the exact reference")
    L.append("")
    L.append(
        f"Apex prescribed: the arms are independent single strips; the exact curve is "
        f"the brentq root-find of `tests/references.py` on {a['n_grid']} grid points "
        f"({a['M']} equal steps of the path, 10 000 steps on its first unit of "
        "displacement, plus the two exact kinks where the arms start to peel, at "
        + ", ".join(f"{k:.5f}" for k in a["kinks"]) +
        f"), computed in {a['t_exact']:.1f} s.  The exact force grows monotonically "
        f"({'checked' if a['monotone'] else 'NOT monotone'}), so the peak is the final "
        "force.  No free DOFs: there is no Newton iteration and the tolerance plays no "
        "role (only the number of increments is swept).")
    L.append("")
    L.append(_table(["method", "increments", "time [s]", "repeats", "curve", "mean", "peak",
                     "points"],
                    [(r["method"] + (f" rtol={r['rtol']:g}" if r["method"] == "adaptive" else ""),
                      r["increments"], g(r["time"]), r["repeats"], g(r["err_curve"]),
                      g(r["err_mean"]), g(r["err_peak"]), g(r.get("err_points")))
                     for r in a["rows"]]))
    L.append("")
    L.append("### (b) Staple pin, BC II, c = 10, against a converged reference")
    L.append("")
    ref = b["ref"]
    L.append(
        f"`staple_pin(contrast=10, bc=\"II\")`, `tension_only=\"slack\"` (no member goes "
        "slack here; `\"stop\"` gives the same curve).  The force is the z-reaction at "
        "J1 against its prescribed z-displacement.  Reference: an adaptive run "
        f"(rtol = {ref['rtol']:g}, Newton tol = {ref['tol']:g}, {ref['increments']} "
        f"increments, {ref['time']:.1f} s).  Equal increments are a poor reference for "
        "the whole curve: the laterals start almost flat, the force rises from 0 to the "
        "V-limit plateau (0.080) within the first ~0.3 of displacement and turns sharply "
        "there, and every pair's peel onset is another kink; between load points a "
        "piecewise-linear curve is only first-order accurate at such kinks.  Checks of "
        "the reference (errors of these runs measured against it):")
    L.append("")
    L.append(_table(["check run", "increments", "time [s]", "curve", "mean", "peak",
                     "points"],
                    [(c["what"], c["increments"], g(c["time"]), g(c["err_curve"]),
                      g(c["err_mean"]), g(c["err_peak"]), g(c["err_points"]))
                     for c in b["checks"]]))
    L.append("")
    L.append(_table(["method", "tol", "increments", "time [s]", "repeats", "Newton its",
                     "curve", "mean", "peak", "points"],
                    [(r["method"] + (f" rtol={r['rtol']:g}" if r["method"] == "adaptive" else ""),
                      f"{r['tol']:g}", r["increments"], g(r["time"]), r["repeats"], r["newton"],
                      g(r["err_curve"]), g(r["err_mean"]), g(r["err_peak"]),
                      g(r.get("err_points"))) for r in b["rows"]]))
    L.append("")
    L.append("*points* of the uniform runs: against the uniform 3200-increment, "
             "tol = 1e-12 run at the same load points (where both are exact up to the "
             "Newton tolerance), else against the interpolated reference.")
    L.append("")
    # summary: time to reach a target
    L.append("**Time to reach a given curve error (max norm)** — the smallest run time "
             "in the sweep whose error is below the target (– : not reached by any run "
             "of the sweep):")
    L.append("")
    hdr = ["target"]
    cols = []
    for key, d in (("Case III", a), ("staple pin", b)):
        uni = [r for r in d["rows"] if r["method"] == "uniform"]
        ada = [r for r in d["rows"] if r["method"] == "adaptive"]
        hdr += [f"{key} uniform", f"{key} adaptive"]
        cols.append((uni, ada))
    trs = []
    for target in (1e-1, 1e-2, 1e-3, 1e-4):
        row = [f"{target:g}"]
        for uni, ada in cols:
            row += [g(time_to_reach(uni, "err_curve", target)),
                    g(time_to_reach(ada, "err_curve", target))]
        trs.append(row)
    L.append(_table(hdr, trs))
    L.append("")
    return L


def _scaling_rows(runs):
    hdr = ["levels", "members", "free DOFs", "backend", "repeats", "Newton its per increment",
           "time/it [ms]", "ns/member/it", "x floor", "kernel", "assembly", "fact+solve",
           "return map", "other", "evals/it", "fallbacks", "setup [s]", "peak RSS [MB]"]
    rows = []
    for r in sorted(runs, key=lambda r: (r["levels"], r["backend"])):
        if "error" in r:
            rows.append((r["levels"], "", "", r["backend"], "", r["error"][:80]) + ("",) * 12)
            continue
        mr = r["median_run"]
        N = r["members"]
        ns = mr["per_iteration"] / N * 1e9
        sp_ = mr["split_per_iteration"]
        rows.append((r["levels"], g(N), g(r["free_dofs"]), r["backend"], r["repeats"],
                     " ".join(str(i) for i in mr["iterations_per_increment"]),
                     g(mr["per_iteration"] * 1e3), f"{ns:.0f}",
                     f"{ns / common.FLOOR_NS_PER_MEMBER:.1f}",
                     *[f"{sp_[p] / N * 1e9:.0f}" for p in PARTS],
                     f"{mr['calls'].get('Problem.evaluate', 0) / max(mr['iterations'], 1):.2f}",
                     mr["fallbacks"], g(mr["setup"]), f"{r['rss_peak_mb']:.0f}"))
    return _table(hdr, rows)


def _scaling_md(sc, figs, outdir):
    L = ["## 2. Scaling on branched hierarchies", ""]
    cfg = sc["config"]
    L.append(
        f"`build.hierarchy(levels, branching=4, J={cfg['j_total']:g}/4^(levels+1), "
        "delta=increments*du)`: a root strip, `levels` levels of 4-way junctions and "
        "4^(levels+1) peeling leaves; members = 1 + 4 + ... + 4^(levels+1).  The "
        "adhesion is scaled so that the leaves' total peel force is the same at every "
        "size (with the default J = 0.01 the top strips of a large tree reach their "
        "maximum force E A / e before any leaf peels).  `tension_only=\"slack\"`, "
        "`store=\"history\"`, Newton tol 1e-8, increments of du = "
        f"{cfg['du']:g} of root displacement.  Each size, backend and protocol runs in its "
        "own process (peak RSS = that process: imports + scene + model + solve).")
    L.append("")
    L.append(
        f"* **onset window**: the first {cfg['onset_increments']} increments, every size: "
        "elastic loading, the first leaves start to peel in the last one at the largest "
        "sizes (a mostly symmetric positive definite tangent);\n"
        f"* **peeling window**: the first {cfg['peeling_increments']} increments, up to "
        f"N = {g(max(4 ** (lv + 2) // 3 for lv in cfg['peeling_levels']))}: thousands "
        "of leaves start to peel in the last increments (moving fronts: the paper's "
        "tangent is non-symmetric); at 1.4 M members this takes too long for the "
        "benchmark (in a trial run during development its 4th increment alone took 42 "
        "iterations and 4 minutes);\n"
        f"* **path**: the {cfg['path_increments']}-increment path to u = "
        f"{cfg['path_increments'] * cfg['du']:g} (most leaves peel, some members go "
        "slack), at small sizes: how the iteration count grows with N.")
    L.append("")
    L.append("Time per Newton iteration = solve time (the one-time `Problem` setup "
             "excluded, listed separately) / Newton iterations; it includes everything an "
             "iteration costs: the line-search evaluations, the corrections of rejected "
             "steps, the local relaxation of junctions, QDLDL's GMRES and SuperLU "
             "fallbacks.  "
             "The split: *kernel* = `member_state` + `tangent_blocks` + "
             "`peel_tangent_correction`; *assembly* = `internal_forces` + `Pattern.assemble` "
             "+ the gathers that lay the values out for a solver (`Tangent._gather`); "
             "*fact+solve* = `LinearSolver.solve` without those gathers; *return map* = "
             "`return_map`; *other* = the rest (Newton loop, copies, residual norms, "
             "shifts, the relaxation, bookkeeping).  Every scaling process runs with glibc's "
             "`MALLOC_MMAP_MAX_=0 MALLOC_TRIM_THRESHOLD_=2^36` (freed memory stays in the "
             "heap, so the large NumPy temporaries of an iteration do not page-fault anew "
             "each time); the largest onset size is also run with the defaults, side by "
             "side (table below).  "
             "Split columns in ns per member per iteration; *evals/it* = calls of "
             "`Problem.evaluate` per iteration; *fallbacks* = QDLDL answers not trusted "
             "and redone by SuperLU.")
    L.append("")
    L.append(f"![time per iteration]({_rel(figs['scaling_time'], outdir)})")
    L.append("")
    L.append(f"![split]({_rel(figs['scaling_split'], outdir)})")
    L.append("")
    L.append(f"![iterations and memory]({_rel(figs['scaling_iterations_memory'], outdir)})")
    L.append("")
    for proto in ("onset", "peeling"):
        if sc.get(proto):
            L.append(f"**{proto.capitalize()} window** ({cfg[f'{proto}_increments']} "
                     "increments):")
            L.append("")
            L.append(_scaling_rows(sc[proto]))
            L.append("")
    if sc.get("malloc_default"):
        L.append("**glibc malloc settings**, same size and protocol, side by side:")
        L.append("")
        rows = []
        for r in sc["malloc_default"]:
            if "error" in r:
                continue
            tuned = [t for t in _ok_runs(sc, r["backend"], "onset")
                     if t["levels"] == r["levels"]]
            if not tuned:
                continue
            a, b = r["median_run"]["per_iteration"], tuned[0]["median_run"]["per_iteration"]
            rows.append((g(r["members"]), r["backend"], f"{a / r['members'] * 1e9:.0f}",
                         f"{b / r['members'] * 1e9:.0f}", f"{a / b:.2f}",
                         f"{r['rss_peak_mb']:.0f} / {tuned[0]['rss_peak_mb']:.0f}"))
        L.append(_table(["members", "backend", "default malloc [ns/member/it]",
                         "tuned [ns/member/it]", "speed-up", "peak RSS default / tuned [MB]"],
                        rows))
        L.append("")
    if sc.get("path"):
        L.append(f"**Path** ({cfg['path_increments']} increments, backend auto):")
        L.append("")
        rows = []
        for r in sorted(sc["path"], key=lambda r: r["levels"]):
            if "error" in r:
                rows.append((r["levels"], "", r["error"][:80], "", "", "", "", ""))
                continue
            mr = r["median_run"]
            rows.append((r["levels"], g(r["members"]), " ".join(
                str(i) for i in mr["iterations_per_increment"]), mr["iterations"],
                g(mr["solve"]), g(mr["solve"] / r["increments"]),
                f"{mr['per_iteration'] / r['members'] * 1e9:.0f}",
                f"{mr['peeled_end']} / {r['leaves']}"))
        L.append(_table(["levels", "members", "Newton its per increment", "total its",
                         "time [s]", "time/increment [s]", "ns/member/it",
                         "leaves peeled at the end"], rows))
        L.append("")
    return L


def _speedup_md(sp_, figs, outdir):
    L = ["## 3. Speed-up over a per-element-loop transcription of Table 1", ""]
    L.append(
        "`benchmarks/loop_reference.py` is a plain transcription of the paper written "
        "from its equations (it does not import skfem_peel's kernels; it reads the "
        "compiled `Model` as input): Python loops over elements for the forces and the "
        "6x6 tangents, assembled through COO triplets into a CSR matrix, a scalar Newton "
        "return map per peeling member, `scipy.sparse.linalg.spsolve`, plain Newton with "
        "a halving line search, and the same slack rule and tangent floor as skfem_peel "
        "(so both compute the same discrete solution).  First both solve at tol = "
        f"{sp_['tol_check']:g} and the answers are compared (max difference of the "
        "reactions at every prescribed node over the whole history, relative to the "
        "largest reaction; of the peel lengths, relative to max(1, largest l_p)); then "
        f"both are timed at tol = {sp_['tol_time']:g} on the same scenes, side by side.")
    L.append("")
    L.append(f"![speed-up]({_rel(figs['speedup'], outdir)})")
    L.append("")
    rows = []
    for r in sp_["rows"]:
        rows.append((r["scene"], g(r["members"]), r["increments"],
                     g(r.get("diff_reaction")), g(r.get("diff_peel")),
                     g(r["diff_reaction_time_tol"]),
                     f"{g(r['t_loop'])} ({r['n_loop']})", r["its_loop"],
                     f"{g(r['t_auto'])} ({r['n_auto']})", r["its_auto"],
                     f"{g(r['t_superlu'])} ({r['n_superlu']})",
                     f"**{r['speedup_auto']:.1f}**", f"{r['speedup_superlu']:.1f}",
                     g(r.get("speedup_per_iteration_auto"))))
    L.append(_table(["scene", "members", "increments", "diff R (1e-10)", "diff l_p (1e-10)",
                     "diff R (1e-8)", "loop [s] (repeats)", "loop its",
                     "skfem_peel auto [s] (repeats)", "its", "superlu [s]",
                     "speed-up auto", "speed-up superlu", "per-iteration speed-up auto"],
                    rows))
    L.append("")
    if sp_.get("profile"):
        L.append("Where skfem_peel spends the time on the small scenes (one instrumented "
                 "run, auto backend; return-map inner iterations per call count the "
                 "evaluations of phi inside `return_map`):")
        L.append("")
        rows = []
        for p in sp_["profile"]:
            sh = p["share"]
            rows.append((p["scene"], g(p["total"]),
                         *[f"{100 * sh[k]:.0f} %" for k in PARTS],
                         g(p["rm_inner_per_call"]), p["rm_calls"], p["rm_maxiter_hits"]))
        L.append(_table(["scene", "time [s]", "kernel", "assembly", "fact+solve",
                         "return map", "other", "return-map inner its / call",
                         "return-map calls", "calls that hit maxiter (200)"], rows))
        L.append("")
    return L


def _observations_md(res):
    L = ["## Observations", ""]
    obs = res.get("observations") or []
    for o in obs:
        L.append(f"- {o}")
    L.append("")
    return L


#: Findings of one-off profiling runs made while writing these benchmarks (not
#: regenerated by run.py; the commit they were measured at is named).
PROFILING_NOTES = """\
## Profiling notes (one-off measurements, not regenerated)

Hot spots found with cProfile and by timing the pieces of single calls; the first
list was written with the first version of these benchmarks (commit b211d01), the
second in the second session.  The tables above come from the commit named under
*Machine*.

**First list, and what became of it**

1. *Return map into maxiter* (the local Newton's stopping test below round-off): fixed
   in 57ceac1 (stop at the round-off level of phi).
2. *`Pattern.matrix` superlinear at 10^6* (strided copies of 100 MB arrays into fresh
   allocations): replaced by `Pattern.assemble` + `Tangent` (two source arrays, a
   precomputed gather per slot, the free-node incidence only): 153 -> 61 ns/member
   for the tangent at 350 k members outside a solve.
3. *Linear solves once fronts move*: QDLDL now gets the upper triangle in CSC form
   straight from the sources (no `scipy.sparse.triu`: `update()` 100 -> 30
   ns/member at 350 k) and GMRES runs to an inexact-Newton forcing term
   `min(1e-4, 1e-2 ||r_k|| / ||r_0||)` instead of 1e-13 (the level-6 path: 10.1 ->
   6.1 s, same 317 iterations).  Shift-and-refactor instead of the SuperLU
   fallback on indefinite tangents: not done (the SuperLU answer is the exact
   Newton step; a shift would change the step).
4. *Newton counts grow with N*: partly addressed, see below.
5. *Memory*: int32 indices in the pattern, arrays not needed after set-up dropped;
   peak RSS at 1.4 M members 3.1 -> 2.6 GB.
6. *Set-up*: `Problem(...)` 10.1 -> 1.8 s at 1.4 M members (a lexsort of the entries
   instead of `np.unique` on keys plus `searchsorted`).
7. *Small scenes*: `mechanism_nodes` no longer calls `np.unique` per increment;
   the other fixed costs remain.

**Second session** (its solver was replaced in the third; kept as the record of
what was measured)

* **Return map inside Newton** was the largest single cost once thousands of
  fronts move (10 of 23 s on the 22k-member path, 8.5 local iterations per call):
  warm-starting it from the previous iterate's peel lengths, working on a
  compacted set, and accepting a local Newton step below 1e-8 of the length
  (its successor is at round-off) gives about 2 member-iterations per call
  (return map 10.0 -> 2.9 s on that path).
* **Slack handling**: semismooth Newton (tension-only law inside the iterates for
  10 iterations, then the set frozen and the active-set loop) with a force band
  of `0.01 tol` in the active-set test: 411 -> 279-317 iterations on the 22k path;
  without the band a member at `lambda_e = 1` makes the active set cycle
  (5-level tree, 40 increments: 9 cut-backs, 6 s; with the band: none, 1.4 s).
* **A stale Levenberg-Marquardt term**: `mu` used to shrink only after a full
  step; after a backtracked one it stayed, and on slack-laden hierarchies a
  `mu = 1e-6` then dominated the soft modes of near-mechanisms for the rest of
  the solve: every step cut to one half, the residual down 20 % per iteration
  until `max_iter`, then a cut-back (the undamped Newton step from the same
  iterate: 2.6e-6 -> 8e-8).  Shrinking `mu` after every step that lowers the
  residual: the first 12 increments of the 87k path 886 -> 474 iterations; the
  22k path 317 -> 282.  Holding fronts whose peeling flag flips three times (and
  releasing them if they end with phi > 1e-6 J b): 299 on the 22k path, no gain.
* **Why Newton needs many iterations when many fronts start together**: in
  the pure peeling increments (no slack) the number of moving fronts grows at
  every iteration (2187 -> 2869 over 8 iterations at 22k members; 2505 -> 9050
  over 16 at 87k): the tangent treats the leaves that have not started as stiff,
  each step starts the next shell and the structure softens step by step.
  Tried and measured not to help: a secant extrapolation along the Newton
  direction (Crisfield's line search: the energy slope along `du` after the full
  step is 0-16 % of its initial value, so the length is right and the direction
  is what changes), the peeling tangent for leaves within 5-50 % of the
  threshold (diverges), smaller equal increments (5-level tree: 139 / 226 / 297
  iterations for 20 / 40 / 80 increments), pinning members whose slack flag
  flips (273-475 instead of 317 on the 22k path, depending on settings, no
  systematic gain), the watchdog off (228 instead of 317 at 22k, but 2 of 24
  random BC II staple pins then fail: kept on).  Open ideas: a nonlinear
  preconditioner that equilibrates each leaf junction locally before the global
  step (nonlinear elimination), multilevel (coarse tree first) continuation.
* **Page faults**: at 1.4 M members an iteration allocates NumPy temporaries of
  10-100 MB that glibc returns to the kernel on free; the kernels then run
  1.5-3x slower inside a solve than in isolation (`tangent_blocks` 71 vs 37,
  `Pattern.assemble` 162 vs 46 ns/member, the latter mostly a full-size
  temporary of the peel-front term, since made compact).  `MALLOC_MMAP_MAX_=0
  MALLOC_TRIM_THRESHOLD_=2^36` keeps the memory: 796 -> 564 ns/member per
  iteration before that change, 1.08-1.17x after it (two runs; see the
  side-by-side table).
  Reusing work buffers inside the kernels would remove the dependence on the
  allocator.
"""


def write(res, outdir, dpi=90):
    outdir = Path(outdir)
    figdir = outdir / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    figs = {}
    if "workprec" in res:
        for p in fig_workprec(res["workprec"], figdir, dpi):
            figs[p.stem] = p
    if "scaling" in res:
        for p in fig_scaling(res["scaling"], figdir, dpi):
            figs[p.stem] = p
    if "speedup" in res:
        for p in fig_speedup(res["speedup"], figdir, dpi):
            figs[p.stem] = p
    md = markdown(res, figs, outdir)
    path = outdir / "RESULTS.md"
    # keep the section solver_study.py owns (its results come from another run)
    from solver_report import BEGIN, END
    old = path.read_text() if path.exists() else ""
    if BEGIN in old and END in old:
        md = md.rstrip() + "\n\n" + old[old.index(BEGIN):old.index(END) + len(END)] + "\n"
    path.write_text(md)
    return path, figs
