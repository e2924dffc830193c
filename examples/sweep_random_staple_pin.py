"""Peak-force statistics of the random-orientation staple pin over many seeds.

    python examples/sweep_random_staple_pin.py [-o out/sweep] [--seeds 100]
                                               [--dask] [--workers 2]

Runs ``2 x seeds`` independent solves (BC I and BC II, contrast 10, lateral
directions drawn within +-45 deg of +-y) through a process pool, or through a
Dask LocalCluster with ``--dask``, and writes ``sweep.csv`` (one row per run)
and ``peak-force-histogram.png``.
"""
import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from skfem_peel.build import staple_pin
from skfem_peel.plot import figure, save
from skfem_peel.sweep import run_one, sweep, write_csv


def run(seeds=100, increments=50, executor=None):
    params = [dict(orientation="random", seed=s, bc=bc, contrast=10.0)
              for bc in ("I", "II") for s in range(seeds)]
    # random laterals can be pushed into compression: let them go slack; the
    # junctions pulled down onto the substrate rest on it
    return sweep(staple_pin, params, executor=executor,
                 solve_kwargs=dict(increments=increments, tension_only="slack",
                                   substrate="contact"))


def plot(rows, path):
    fig, ax = figure(size=(6, 4), layout="tight")
    done = [r["peak_force"] for r in rows if r["status"] == "completed"]
    bins = np.linspace(min(done) - 1e-3, max(done) + 1e-3, 40)
    for bc, color in (("I", "tab:blue"), ("II", "tab:orange")):
        F = [r["peak_force"] for r in rows if r["bc"] == bc and r["status"] == "completed"]
        ax.hist(F, bins=bins, alpha=0.6, color=color,
                label=f"BC {bc}: mean {np.mean(F):.4f}, sd {np.std(F):.4f} (n={len(F)})")
    for bc, color in (("I", "tab:blue"), ("II", "tab:orange")):
        r = run_one(staple_pin, dict(bc=bc, contrast=10.0), dict(increments=50))
        ax.axvline(r["peak_force"], color=color, ls="--", lw=1)
    ax.set_xlabel("peak force [N] (dashed: regular structure)")
    ax.set_ylabel("runs")
    ax.set_title("Random-orientation staple pin, c = 10")
    ax.legend(fontsize=8)
    return save(fig, path, dpi=100)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", default="out/sweep")
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--increments", type=int, default=50)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--dask", action="store_true", help="run on a Dask LocalCluster")
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    t0 = time.perf_counter()
    if a.dask:
        from dask.distributed import Client, LocalCluster

        with LocalCluster(n_workers=a.workers, threads_per_worker=1,
                          dashboard_address=None) as cluster, Client(cluster) as client:
            rows = run(a.seeds, a.increments, client.get_executor())
    else:
        with ProcessPoolExecutor(a.workers) as pool:
            rows = run(a.seeds, a.increments, pool)
    write_csv(rows, os.path.join(a.out, "sweep.csv"))
    plot(rows, os.path.join(a.out, "peak-force-histogram.png"))
    failed = [r for r in rows if r["status"] != "completed"]
    print(f"{len(rows)} runs in {time.perf_counter() - t0:.1f} s, {len(failed)} not completed;"
          f" wrote {a.out}/sweep.csv and peak-force-histogram.png")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
