"""Run every benchmark of issue #5 and regenerate RESULTS.md and the figures.

    python benchmarks/run.py            # full run (~11 min on this 2-core machine, one core used)
    python benchmarks/run.py --quick    # smoke run, small sizes (~1 min)

The full run writes ``benchmarks/RESULTS.md``, ``benchmarks/figures/*.png``
and ``benchmarks/results.json``; ``--quick`` writes the same files under
``benchmarks/quick/`` (so a smoke run never overwrites the committed
results) unless ``--out`` says otherwise.  ``--only workprec,scaling,speedup``
runs a subset (the report then has only those sections).

Studies (see the module of each):

1. ``workprec.py`` — work-precision diagrams: double-peel Case III against the
   exact reference, the staple pin (BC II, c = 10) against a converged run;
   uniform increments over increments and Newton tolerances, and adaptive
   increments (``adaptive.py``).
2. ``scaling.py`` — 4-ary hierarchies of 10^3 .. 10^6 members, one process
   per size and backend: time per Newton iteration and its split, iterations
   per increment, peak memory.
3. ``speedup.py`` — skfem_peel against ``loop_reference.py`` (a per-element-loop
   transcription of the paper's Table 1) on the same scenes.
"""
import common  # noqa: F401  (first: pins BLAS threads before numpy)

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

HERE = Path(__file__).resolve().parent


def log(msg):
    print(msg, flush=True)


# --- scaling orchestration (one process per size and backend) ---------------------------

def scaling(quick):
    """Three protocols, each size and backend in its own process:

    * onset: 3 increments of du (elastic loading, the first leaves start to
      peel at the largest sizes), every size, both backends: the cost of an
      iteration with a (mostly) symmetric positive definite tangent;
    * peeling: 6 increments (most sizes have thousands of leaves peeling in
      the last two), both backends, up to the size where it stays affordable;
    * path: the 20-increment path (auto backend), small sizes only: how the
      Newton iteration count grows with N.
    """
    if quick:
        cfg = dict(onset_levels=[3, 4, 5, 6], peeling_levels=[3, 4, 5, 6],
                   path_levels=[3, 4], onset_increments=3, peeling_increments=6,
                   path_increments=20, repeats={3: 3, 4: 3, 5: 3, 6: 1}, timeout=600)
    else:
        cfg = dict(onset_levels=[3, 4, 5, 6, 7, 8, 9], peeling_levels=[3, 4, 5, 6, 7, 8],
                   path_levels=[3, 4, 5, 6], onset_increments=3, peeling_increments=6,
                   path_increments=20, repeats={3: 3, 4: 3, 5: 3, 6: 3, 7: 3, 8: 1, 9: 1},
                   timeout=2400)
        cfg["path_levels"] = [3, 4, 5, 6, 7]
    cfg.update(du=0.1, j_total=1.0, backends=["qdldl", "superlu"])
    from linsolve_probe import have_qdldl
    if not have_qdldl():
        cfg["backends"] = ["superlu"]
    script = HERE / "scaling.py"

    cfg["malloc_env"] = common.MALLOC_ENV

    def one(levels, backend, incs, reps, malloc=True):
        args = [script, "--levels", levels, "--backend", backend, "--increments", incs,
                "--du", cfg["du"], "--repeats", reps, "--j-total", cfg["j_total"]]
        t0 = time.perf_counter()
        try:
            r = common.run_json(args, timeout=cfg["timeout"],
                                env=cfg["malloc_env"] if malloc else None)
            r["malloc_tuned"] = malloc
        except Exception as exc:            # noqa: BLE001  (timeout, crash: report it)
            r = dict(levels=levels, backend=backend, increments=incs,
                     error=f"{type(exc).__name__}: {str(exc)[-300:]}")
        wall = time.perf_counter() - t0
        if "error" in r:
            log(f"  scaling: levels {levels}, {backend}: FAILED ({r['error'][:120]})")
        else:
            mr = r["median_run"]
            log(f"  scaling: levels {levels} (N={r['members']}), {backend}, {incs} incs: "
                f"{mr['iterations']} its, {mr['per_iteration'] * 1e3:.1f} ms/it = "
                f"{mr['per_iteration'] / r['members'] * 1e9:.0f} ns/member, "
                f"peak {r['rss_peak_mb']:.0f} MB ({wall:.0f} s)")
        return r

    out = dict(config=cfg, onset=[], peeling=[], path=[])
    for proto in ("onset", "peeling"):
        for lev in cfg[f"{proto}_levels"]:
            for b in cfg["backends"]:
                out[proto].append(one(lev, b, cfg[f"{proto}_increments"], cfg["repeats"][lev]))
    for lev in cfg["path_levels"]:
        out["path"].append(one(lev, "auto", cfg["path_increments"], 1))
    # the malloc settings side by side: the largest onset size with glibc's defaults
    out["malloc_default"] = [one(cfg["onset_levels"][-1], b, cfg["onset_increments"],
                                 cfg["repeats"][cfg["onset_levels"][-1]], malloc=False)
                             for b in cfg["backends"][:1]]
    return out


# --- observations (from the numbers of this run) ---------------------------------------

def observations(res):
    import report
    obs = []
    sc = res.get("scaling")
    if sc:
        for b, proto in (("qdldl", "onset"), ("superlu", "onset"), ("qdldl", "peeling"),
                         ("superlu", "peeling")):
            rows = report._ok_runs(sc, b, proto)
            if not rows:
                continue
            big = rows[-1]
            mr = big["median_run"]
            sp_ = mr["split_per_iteration"]
            tot = sum(sp_.values())
            parts = ", ".join(f"{report.PART_LABEL[k]} {100 * sp_[k] / tot:.0f} %"
                              for k in report.PARTS)
            obs.append(f"Where an iteration's time goes at N = {big['members']:,} "
                       f"({b}, {proto} window): {parts}.  {mr['calls'].get('Problem.evaluate', 0)} "
                       f"evaluations (return map + forces) for {mr['iterations']} iterations "
                       f"({mr['linear_calls']} linear solves, {mr['fallbacks']} SuperLU "
                       "fallbacks).")
            el = [d for d in mr["increments_detail"] if d["peeling"] == 0]
            pe = [d for d in mr["increments_detail"] if d["peeling"] > 0]
            if el and pe and proto == "peeling":
                def per_it(ds):
                    its = sum(d["iterations"] for d in ds)
                    return sum(d["time"] for d in ds) / max(its, 1), its
                te, ie = per_it(el)
                tp, ip = per_it(pe)
                obs.append(f"Per-iteration cost by phase at N = {big['members']:,} ({b}): "
                           f"{te * 1e3:.0f} ms ({te / big['members'] * 1e9:.0f} ns/member) "
                           f"in the increments before any leaf peels ({ie} iterations) and "
                           f"{tp * 1e3:.0f} ms ({tp / big['members'] * 1e9:.0f} ns/member) "
                           f"once leaves peel ({ip} iterations)"
                           + (": moving fronts make the paper's tangent non-symmetric "
                              "(eq. 26); the QDLDL path then factors the symmetric part and "
                              "runs GMRES, and tangents that are not positive definite are "
                              "refactored by SuperLU." if tp > 1.2 * te else
                              ": about the same."))
        for b in ("qdldl", "superlu"):
            rows = report._ok_runs(sc, b, "onset")
            if rows:
                picks = [r for r in rows if 1e4 <= r["members"] < 1e5][:1] + rows[-1:]
                for big in picks:
                    mr = big["median_run"]
                    per = []
                    for fn in ("member_state", "internal_forces", "tangent_blocks",
                               "Pattern.assemble", "Tangent.gather", "return_map",
                               "linear_solve"):
                        c = mr["calls"].get(fn, 0)
                        if c:
                            per.append(f"`{fn}` "
                                       f"{mr['times'][fn] / c / big['members'] * 1e9:.0f}")
                    obs.append(f"Cost of one call, ns per member, N = {big['members']:,}, {b} "
                               "(onset window): " + ", ".join(per) + f"; one-time setup "
                               f"(`Problem`: sparsity pattern, ...) {mr['setup']:.2f} s, "
                               f"scene build + compile {big['t_build'] + big['t_compile']:.1f} "
                               f"s; peak RSS {big['rss_peak_mb']:.0f} MB.")
                break
        if sc.get("path"):
            p = sorted([r for r in sc["path"] if "error" not in r], key=lambda r: r["members"])
            if p:
                its = [(r["members"], r["median_run"]["iterations"]) for r in p]
                obs.append("Newton iterations for the 20-increment path grow with N: "
                           + ", ".join(f"{i} at N = {n:,}" for n, i in its)
                           + ".  What limits the count and what was tried against it: "
                           "docs/solver.md, 'Many fronts starting together'; the count "
                           "side by side with the previous solver: section 4.")
    spd = res.get("speedup")
    if spd:
        for p in spd.get("profile", []):
            sh = p["share"]
            if sh["return_map"] > 0.5 and p["rm_maxiter_hits"]:
                obs.append(f"{p['scene']}: {100 * sh['return_map']:.0f} % of skfem_peel's "
                           f"time is the return map, {p['rm_inner_per_call']:.1f} inner "
                           f"iterations per call on average and {p['rm_maxiter_hits']} of "
                           f"{p['rm_calls']} calls running into maxiter = 200: the local "
                           "Newton's stopping test does not fire (see the profiling notes).")
            elif sh["return_map"] > 0.4:
                per_call = sh["return_map"] * p["total"] / max(p["rm_calls"], 1)
                obs.append(f"{p['scene']}: {100 * sh['return_map']:.0f} % of skfem_peel's "
                           f"time is the return map ({p['rm_inner_per_call']:.1f} inner "
                           f"iterations per call, {per_call * 1e6:.0f} us per call): on a "
                           "scene this small every vectorized NumPy call costs its fixed "
                           "overhead of a few microseconds, more than the arithmetic.")
    if spd:
        tiny = [r for r in spd["rows"] if r["members"] < 100]
        if tiny:
            obs.append("On the tiny scenes (" + ", ".join(
                f"{r['scene']}: x{r['speedup_auto']:.1f}" for r in tiny) + ") "
                "vectorization buys little or nothing: with a handful of members skfem_peel's per-increment fixed costs "
                "(array set-up, line search copies, bookkeeping, the QDLDL/SuperLU "
                "machinery) dominate; the speed-up grows with N to the values of the "
                "hierarchies.")
    return obs


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes, ~2 minutes")
    ap.add_argument("--only", default="workprec,scaling,speedup")
    ap.add_argument("--out", default=None, help="output directory (default: benchmarks/, "
                    "or benchmarks/quick/ with --quick)")
    ap.add_argument("--dpi", type=int, default=90)
    ap.add_argument("--report-only", action="store_true",
                    help="only regenerate RESULTS.md and the figures from results.json")
    a = ap.parse_args(argv)
    out = Path(a.out) if a.out else (HERE / "quick" if a.quick else HERE)
    out.mkdir(parents=True, exist_ok=True)
    if a.report_only:
        import report
        res = json.loads((out / "results.json").read_text())
        res["observations"] = observations(res)
        md, figs = report.write(res, out, a.dpi)
        log(f"wrote {md} and {len(figs)} figures")
        return
    only = set(a.only.split(","))
    t_start = time.perf_counter()
    res = dict(quick=a.quick, date=datetime.datetime.now().strftime("%Y-%m-%d %H:%M"),
               machine=common.machine(), command=" ".join(["python"] + sys.argv))
    log(f"machine: {res['machine']['cpu']}, {res['machine']['logical_cores']} cores; "
        f"numpy {res['machine']['numpy']}, scipy {res['machine']['scipy']}, "
        f"qdldl {res['machine']['qdldl']}")
    if "workprec" in only:
        import workprec
        log("1. work-precision")
        res["workprec"] = workprec.run(a.quick, log)
    if "scaling" in only:
        log("2. scaling")
        res["scaling"] = scaling(a.quick)
    if "speedup" in only:
        import speedup
        log("3. speed-up against the per-element loop")
        res["speedup"] = speedup.run(a.quick, log)
    res["wall_time"] = time.perf_counter() - t_start
    res["observations"] = observations(res)
    (out / "results.json").write_text(json.dumps(res, indent=1, default=float))
    import report
    md, figs = report.write(res, out, a.dpi)
    log(f"wrote {md} and {len(figs)} figures in {out / 'figures'} "
        f"({res['wall_time'] / 60:.1f} min)")


if __name__ == "__main__":
    main()
