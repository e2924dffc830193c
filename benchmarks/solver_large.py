"""The 20-increment hierarchy path at 350 k / 1.4 M members, with per-increment
progress (study 4's large case; current solver only).

    python benchmarks/solver_large.py --levels 9            # ~1.4 M members
    python benchmarks/solver_large.py --levels 8 --formulation paper

Prints one line per increment on stderr and writes
``benchmarks/solver_large_L<levels>_<formulation>.json`` after every increment
(so a run stopped part-way keeps what it measured); ``--merge`` puts the result
into ``solver_results.json`` and re-renders the RESULTS.md section.
"""
import common  # noqa: F401  (first: pins BLAS threads before numpy)

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

HERE = Path(__file__).resolve().parent


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--levels", type=int, default=9)
    ap.add_argument("--formulation", default="consistent")
    ap.add_argument("--merge", action="store_true")
    a = ap.parse_args(argv)
    import numpy as np

    import skfem_peel as sp
    from skfem_peel.build import hierarchy

    lev = a.levels
    t0 = time.perf_counter()
    sc, _ = hierarchy(lev, branching=4, J=1.0 / 4 ** (lev + 1), delta=2.0)
    model = sc.compile()
    t_build = time.perf_counter() - t0
    out = HERE / f"solver_large_L{lev}_{a.formulation}.json"
    rec = dict(levels=lev, members=int(model.nelems), formulation=a.formulation,
               build_seconds=t_build, increments=[], status="running",
               rss_mb=None)
    last = [time.perf_counter()]

    def cb(k, state, ev, stats):
        now = time.perf_counter()
        rec["increments"].append(dict(increment=k, seconds=now - last[0],
                                      iterations=stats.iterations,
                                      factorizations=stats.factorizations,
                                      evaluations=stats.evaluations,
                                      moving=int(ev.moving.sum()), slack=int(ev.slack.sum())))
        rec["rss_mb"] = common.peak_rss_mb()
        print(f"increment {k}: {stats.iterations} its, {stats.factorizations} fact, "
              f"{now - last[0]:.1f} s, {int(ev.moving.sum())} moving, "
              f"{int(ev.slack.sum())} slack", file=sys.stderr, flush=True)
        out.write_text(json.dumps(rec, indent=1))
        last[0] = time.perf_counter()

    t0 = time.perf_counter()
    res = sp.solve(model, increments=20, tension_only="slack", store="history",
                   formulation=a.formulation, callback=cb)
    rec.update(status=res.status, message=res.message, seconds=time.perf_counter() - t0,
               iterations=int(sum(res.newton_iterations)),
               factorizations=int(sum(res.factorizations)),
               force_end=float(np.linalg.norm(res.reactions[-1][:, 0])))
    out.write_text(json.dumps(rec, indent=1))
    print(json.dumps({k: v for k, v in rec.items() if k != "increments"}))
    if a.merge:
        from solver_report import write_section
        path = HERE / "solver_results.json"
        results = json.loads(path.read_text())
        results.setdefault("large_runs", {})[f"{lev}-{a.formulation}"] = rec
        path.write_text(json.dumps(results, indent=1))
        write_section(results, HERE / "RESULTS.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
