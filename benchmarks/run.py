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
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

HERE = Path(__file__).resolve().parent


def log(msg):
    print(msg, flush=True)


# --- scaling orchestration (one process per size and backend) ---------------------------

def _commit(tree):
    """The short commit of the checkout ``tree`` (or "?")."""
    try:
        return subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, timeout=30).stdout.strip() or "?"
    except (OSError, subprocess.SubprocessError):
        return "?"


def scaling(quick, base_tree=None):
    """Three protocols, each size and backend in its own process:

    * onset: 3 increments of du (elastic loading, the first leaves start to
      peel at the largest sizes), every size, both backends: the cost of an
      iteration with a (mostly) symmetric positive definite tangent;
    * peeling: 6 increments (most sizes have thousands of leaves peeling in
      the last two), both backends, up to the size where it stays affordable;
    * path: the 20-increment path (auto backend), small sizes only: how the
      Newton iteration count grows with N.

    With ``base_tree`` (a checkout of an earlier commit, e.g. a git
    worktree), every QDLDL process of the onset and peeling windows at
    N >= 10^4 is run from that checkout too, right beside it (the order
    alternating from one process to the next), so that the side-by-side
    table compares runs made within seconds of each other: this machine's
    speed drifts by tens of per cent within an hour.  Returns
    ``(scaling, baseline or None)``.
    """
    if quick:
        cfg = dict(onset_levels=[3, 4, 5, 6], peeling_levels=[3, 4, 5, 6],
                   path_levels=[3, 4], onset_increments=3, peeling_increments=6,
                   path_increments=20, repeats={3: 3, 4: 3, 5: 3, 6: 1}, timeout=600)
    else:
        cfg = dict(onset_levels=[3, 4, 5, 6, 7, 8, 9], peeling_levels=[3, 4, 5, 6, 7, 8, 9],
                   path_levels=[3, 4, 5, 6], onset_increments=3, peeling_increments=6,
                   path_increments=20, repeats={3: 3, 4: 3, 5: 3, 6: 3, 7: 3, 8: 1, 9: 1},
                   timeout=2400)
        cfg["path_levels"] = [3, 4, 5, 6, 7]
    cfg.update(du=0.1, j_total=1.0, backends=["qdldl", "superlu"])
    # SuperLU's peeling window stops at 349 525 members (at 1.4 M its three
    # processes would take a quarter of an hour: a factorization per
    # iteration costs five times QDLDL's, section 2's tables)
    cfg["superlu_peeling_max_level"] = 8
    from skfem_peel.linsolve import _have_qdldl
    if not _have_qdldl():
        cfg["backends"] = ["superlu"]
    script = HERE / "scaling.py"

    cfg["malloc_env"] = common.MALLOC_ENV
    # glibc's default malloc for every run; the tuned settings side by side at the
    # largest onset size (they measured 0.51x, slower, in the run of 475aa57)
    cfg["primary_malloc"] = "default"

    # the large sizes (one repeat each) in this many processes, the median one
    # kept: on a shared machine one process's time moves by 10-20 %, and more
    # repeats in one process would raise its peak resident set
    cfg["processes"] = {8: 3, 9: 3} if not quick else {}

    base_script = None if base_tree is None else Path(base_tree) / "benchmarks" / "scaling.py"
    base = None if base_script is None else dict(onset=[], peeling=[])

    def median(runs, malloc):
        runs.sort(key=lambda q: q["median_run"]["solve"])
        r = runs[len(runs) // 2]
        r["process_solve_times"] = [q["median_run"]["solve"] for q in runs]
        r["malloc_tuned"] = malloc
        return r

    def one(levels, backend, incs, reps, malloc=False, proto=None):
        args = ["--levels", levels, "--backend", backend, "--increments", incs,
                "--du", cfg["du"], "--repeats", reps, "--j-total", cfg["j_total"]]
        beside = (base is not None and proto in base and backend == "qdldl"
                  and 4 ** (levels + 1) >= 1e4)
        t0 = time.perf_counter()
        try:
            runs, old = [], []
            for k in range(cfg["processes"].get(levels, 1)):
                order = [(script, runs)] + ([(base_script, old)] if beside else [])
                for path, into in (order if k % 2 == 0 else order[::-1]):
                    into.append(common.run_json([path] + args, timeout=cfg["timeout"],
                                                env=cfg["malloc_env"] if malloc else None))
            r = median(runs, malloc)
            if beside:
                base[proto].append(median(old, malloc))
        except Exception as exc:            # noqa: BLE001  (timeout, crash: report it)
            r = dict(levels=levels, backend=backend, increments=incs,
                     error=f"{type(exc).__name__}: {str(exc)[-300:]}")
        wall = time.perf_counter() - t0
        if "error" in r:
            log(f"  scaling: levels {levels}, {backend}: FAILED ({r['error'][:120]})")
        else:
            mr = r["median_run"]
            if r.get("jit_in_runs"):
                log(f"  scaling: levels {levels}, {backend}: kernels compiled inside the timed "
                    f"runs: {', '.join(r['jit_in_runs'])} (the warm-up missed them)")
            log(f"  scaling: levels {levels} (N={r['members']}), {backend}, {incs} incs: "
                f"{mr['iterations']} its, {mr['per_iteration'] * 1e3:.1f} ms/it = "
                f"{mr['per_iteration'] / r['members'] * 1e9:.0f} ns/member, "
                f"peak {r['rss_peak_mb']:.0f} MB ({wall:.0f} s)")
        return r

    out = dict(config=cfg, onset=[], peeling=[], path=[])
    for proto in ("onset", "peeling"):
        for lev in cfg[f"{proto}_levels"]:
            for b in cfg["backends"]:
                if (b == "superlu" and proto == "peeling"
                        and lev > cfg["superlu_peeling_max_level"]):
                    continue
                out[proto].append(one(lev, b, cfg[f"{proto}_increments"], cfg["repeats"][lev],
                                      proto=proto))
    for lev in cfg["path_levels"]:
        out["path"].append(one(lev, "auto", cfg["path_increments"], 1))
    # the malloc settings side by side: the largest onset size with the tuned settings
    out["malloc_tuned"] = [one(cfg["onset_levels"][-1], b, cfg["onset_increments"],
                               cfg["repeats"][cfg["onset_levels"][-1]], malloc=True)
                           for b in cfg["backends"][:1]]
    if base is None:
        return out, None
    return out, dict(commit=_commit(base_tree), interleaved=True,
                     note=f"benchmarks/run.py --baseline-tree {base_tree}: each QDLDL process of "
                          "the onset and peeling windows at N >= 10^4 run from that checkout "
                          "right beside this run's, in alternating order",
                     scaling=base)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes, ~2 minutes")
    ap.add_argument("--only", default="workprec,scaling,speedup")
    ap.add_argument("--out", default=None, help="output directory (default: benchmarks/, "
                    "or benchmarks/quick/ with --quick)")
    ap.add_argument("--dpi", type=int, default=90)
    ap.add_argument("--baseline-tree", default=None,
                    help="a checkout of an earlier commit (e.g. a git worktree): its scaling "
                    "runs interleaved with this one's, for the side-by-side table")
    ap.add_argument("--report-only", action="store_true",
                    help="only regenerate RESULTS.md and the figures from results.json")
    a = ap.parse_args(argv)
    if a.baseline_tree is not None and not (Path(a.baseline_tree) / "benchmarks"
                                            / "scaling.py").is_file():
        ap.error(f"--baseline-tree {a.baseline_tree}: no benchmarks/scaling.py there "
                 "(expected a checkout of this project, e.g. a git worktree)")
    out = Path(a.out) if a.out else (HERE / "quick" if a.quick else HERE)
    out.mkdir(parents=True, exist_ok=True)
    if a.report_only:
        import report
        res = json.loads((out / "results.json").read_text())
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
        res["scaling"], base = scaling(a.quick, a.baseline_tree)
        if base is not None:                # (the side-by-side table reads it first)
            res["scaling"]["baseline"] = base
    if "speedup" in only:
        import speedup
        log("3. speed-up against the per-element loop")
        res["speedup"] = speedup.run(a.quick, log)
    res["wall_time"] = time.perf_counter() - t_start
    (out / "results.json").write_text(json.dumps(res, indent=1, default=float))
    import report
    md, figs = report.write(res, out, a.dpi)
    log(f"wrote {md} and {len(figs)} figures in {out / 'figures'} "
        f"({res['wall_time'] / 60:.1f} min)")


if __name__ == "__main__":
    main()
