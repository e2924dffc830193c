"""Study 5: the compiled kernels of the ``fast`` extra against the NumPy ones,
side by side in one run (issue #11).

    python benchmarks/kernels.py [--quick]        # runs, then writes the section
    python benchmarks/kernels.py --report-only    # the section from kernels_results.json

For each size and window, ``scaling.py`` runs twice, in separate processes,
with ``SKFEM_PEEL_KERNEL=numpy`` and ``SKFEM_PEEL_KERNEL=numba`` (the same
scene, backend QDLDL, the onset and peeling windows of ``run.py``); the
section of RESULTS.md between ``<!-- kernels:begin -->`` and
``<!-- kernels:end -->`` is rewritten with the per-part costs, the speed-up
and the fitted exponents.  Run with ``OPENBLAS_NUM_THREADS=1`` (``common``
sets it) on an otherwise idle machine; medians of the repeats.
"""
import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

import common

HERE = Path(__file__).resolve().parent
OUT = HERE / "kernels_results.json"
RESULTS = HERE / "RESULTS.md"
PARTS = ("kernel", "assembly", "linear", "return_map", "other")


def run(quick=False):
    windows = {"onset": (3, [6, 7] if quick else [6, 7, 8, 9]),
               "peeling": (6, [6] if quick else [6, 7, 8])}
    repeats = {6: 3, 7: 3, 8: 3, 9: 1}
    rows = []
    for window, (incs, levels) in windows.items():
        for lev in levels:
            for kernel in ("numpy", "numba"):
                args = [HERE / "scaling.py", "--levels", lev, "--backend", "qdldl",
                        "--increments", incs, "--du", 0.1, "--repeats", repeats[lev]]
                d = common.run_json([str(a) for a in args], timeout=1800,
                                    env={"SKFEM_PEEL_KERNEL": kernel})
                r = d["median_run"]
                rows.append(dict(window=window, levels=lev, kernel=kernel,
                                 members=d["members"], iterations=r["iterations"],
                                 per_iteration=r["per_iteration"],
                                 split=r["split_per_iteration"], rss_peak_mb=d["rss_peak_mb"],
                                 rss_model_mb=d["rss_model_mb"], solve_times=d["solve_times"],
                                 status=r["status"]))
                print(window, lev, kernel, f"{r['per_iteration'] / d['members'] * 1e9:.0f} "
                      "ns/member/it", file=sys.stderr)
    memory = []
    for kernel in ("numpy", "numba"):
        lev = 7 if quick else 9
        d = common.run_json([str(HERE / "memory.py"), "--levels", str(lev)], timeout=1800,
                            env={"SKFEM_PEEL_KERNEL": kernel})
        memory.append(dict(d, kernel=kernel))
    out = dict(machine=common.machine(), rows=rows, memory=memory)
    OUT.write_text(json.dumps(out, indent=1))
    return out


def _ns(r, t):
    return f"{t / r['members'] * 1e9:.0f}"


def exponent(rows, window, kernel, n_min=1e5):
    sel = [r for r in rows if r["window"] == window and r["kernel"] == kernel
           and r["members"] >= n_min]
    if len(sel) < 2:
        return None
    return float(np.polyfit(np.log([r["members"] for r in sel]),
                            np.log([r["per_iteration"] for r in sel]), 1)[0])


def section(res):
    rows = res["rows"]
    L = ["## 5. Compiled kernels (the `fast` extra, issue #11)", "",
         "`skfem_peel.fast`: numba kernels for one evaluation in a single call (the "
         "return map on uniform substrates, eqs. 17-22, the fronts, eq. 1, the member "
         "state, eqs. 9-13, and the internal forces), and the tangent fused with its "
         "assembly (the 3x3 blocks are never stored); the "
         "NumPy kernels stay the reference they are tested against "
         "(`tests/test_fast.py`) and the default without numba or below "
         "20 000 members.  Same scenes and protocol as section 2 (backend QDLDL, "
         "default malloc), both kernels side by side in this run, "
         "`python benchmarks/kernels.py`.  Costs in ns per member per Newton "
         "iteration; the parts as in section 2, but that with the compiled kernels "
         "an evaluation (return map, fronts, member state, forces) is one call, "
         "counted as *kernel* (its return map and forces included).", "",
         "| window | members | kernel | its | ns/member/it | " + " | ".join(PARTS)
         + " | speed-up | peak RSS [MB] | model RSS [MB] |",
         "|---|---|---|---|---|" + "---|" * len(PARTS) + "---|---|---|"]
    base = {}
    for r in rows:
        key = (r["window"], r["levels"])
        if r["kernel"] == "numpy":
            base[key] = r["per_iteration"]
        sp_ = base.get(key, np.nan) / r["per_iteration"] if r["kernel"] == "numba" else None
        L.append(f"| {r['window']} | {r['members']:,} | {r['kernel']} | {r['iterations']} | "
                 f"**{_ns(r, r['per_iteration'])}** | "
                 + " | ".join(_ns(r, r["split"][p]) for p in PARTS)
                 + f" | {'' if sp_ is None else f'{sp_:.2f}x'} | {r['rss_peak_mb']:.0f} | "
                 f"{r['rss_model_mb']:.0f} |")
    L += ["", "Fitted exponent of the time per iteration over N >= 10^5:", ""]
    for window in ("onset", "peeling"):
        for kernel in ("numpy", "numba"):
            e = exponent(rows, window, kernel)
            if e is not None:
                L.append(f"- {window}, {kernel}: {e:.2f}")
    big = [r for r in rows if r["window"] == "onset" and r["kernel"] == "numba"]
    if big:
        b = max(big, key=lambda r: r["members"])
        L += ["", f"At {b['members']:,} members (onset window) the compiled kernels "
              f"give {_ns(b, b['per_iteration'])} ns/member/iteration against the "
              f"issue's target of 180: the factorization and solve "
              f"({_ns(b, b['split']['linear'])}) and the Newton loop's own work "
              f"({_ns(b, b['split']['other'])}: line-search evaluations, norms, "
              "copies, the relaxation) are now the larger parts."]
    mem = res.get("memory", [])
    if mem:
        L += ["", "Memory by part (resident set in MB after each stage, one process each, "
              "`benchmarks/memory.py`; *peak* is the process's high-water mark so far):", "",
              "| members | kernel | scene | model | problem (peak while built) | solve: peak "
              "| peak per member [B] |", "|---|---|---|---|---|---|---|"]
        for d in mem:
            L.append(f"| {d['members']:,} | {d['kernel']} | {d['scene']['current']:.0f} | "
                     f"{d['model']['current']:.0f} | {d['problem']['current']:.0f} "
                     f"({d['problem']['peak']:.0f}) | {d['solve']['peak']:.0f} | "
                     f"{d['solve']['peak'] * 2**20 / d['members']:.0f} |")
        d = mem[-1]
        base = d["problem"]["current"] * 2**20 / d["members"]
        work = (d["solve"]["peak"] - d["problem"]["current"]) * 2**20 / d["members"]
        L += ["", f"In that run scene, model and problem held {base:.0f} B per member and "
              f"the solve's working set added {work:.0f} B (the iterate and its line-search "
              "trial, the tangent, QDLDL's solver object and the copy `factors()` returns to "
              "check the pivots, GMRES's basis).  The issue's memory target (store='history' "
              "at 10^6 members in <= 1 GB) is measured in section 6, side by side with the "
              "code before it (`benchmarks/memory_study.py`)."]
        parts = d.get("parts_mb")
        if parts:
            L += ["", "The arrays of that run by part (MB; `parts_mb` of memory.py): " + ", ".join(
                f"{k.replace('_', ' ')} {v:.0f}" for k, v in parts.items()
                if k != "factor_nnz") + f" (the factor has {parts['factor_nnz']:,} nonzeros; "
                "an iterate includes its evaluation; the working set holds two or three "
                "iterates and one tangent)."]
    try:                                  # section 2's number at the same size
        sc = json.loads((HERE / "results.json").read_text())
        old = [r for r in sc["scaling"]["onset"] if r.get("backend") == "qdldl"
               and r.get("members") == (b["members"] if big else None)]
    except (OSError, KeyError, ValueError):
        old = []
    if big and old and old[0].get("median_run"):
        o = old[0]
        tuned = o.get("malloc_tuned", True)
        L += ["", f"Section 2 reports {_ns(o, o['median_run']['per_iteration'])} "
              "ns/member/iteration at this size (its own run: the kernels chosen "
              "automatically, numba here, and glibc's "
              f"{'tuned' if tuned else 'default'} malloc).  On this shared 2-core "
              "machine the absolute numbers move between runs by 10-30 % "
              "(CHANGELOG.md); the ratios within a run hold."]
    return "\n".join(L) + "\n"


def write(res):
    text = RESULTS.read_text()
    block = "<!-- kernels:begin -->\n" + section(res) + "<!-- kernels:end -->"
    if "<!-- kernels:begin -->" in text:
        text = re.sub(r"<!-- kernels:begin -->.*?<!-- kernels:end -->", lambda _: block,
                      text, flags=re.S)
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    RESULTS.write_text(text)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--report-only", action="store_true")
    a = p.parse_args(argv)
    res = json.loads(OUT.read_text()) if a.report_only else run(a.quick)
    write(res)


if __name__ == "__main__":
    main()
