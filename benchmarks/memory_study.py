"""Study 6: memory and time of one Newton iteration at 10^6 members, this code
against an earlier version side by side in one run (issue #11).

    python benchmarks/memory_study.py --baseline DIR   # runs, then writes the section
    python benchmarks/memory_study.py --report-only    # the section from memory_results.json

``DIR`` is a checkout of the earlier version (``git worktree add DIR <commit>``).
Every measurement is its own process (its own peak resident set):

* memory: ``memory.py`` (3 increments, ``store="history"``, QDLDL, the
  compiled kernels) on hierarchies of 10^6 members exactly and of 1 070 421
  (:data:`TREES`) and on the 1 398 101-member one of section 2, each with
  glibc's default malloc and
  with ``MALLOC_MMAP_THRESHOLD_=131072`` (every array of 128 kB or more is
  mapped on its own and returned to the system when freed, so the resident
  set follows what is alive); the earlier version runs this ``memory.py``
  with ``SKFEM_PEEL_CODE=DIR`` (``common`` then imports its package);
* time: each version's own ``scaling.py`` in the onset window at 1.4 M members
  and the peeling window at 350 k members (section 2's protocol, QDLDL,
  default malloc; the median of 3 repeats in the peeling window), and this
  version's onset run again with the mmap threshold
  (what that setting costs).

The section of RESULTS.md between ``<!-- memory:begin -->`` and
``<!-- memory:end -->`` is rewritten.  Run with ``OPENBLAS_NUM_THREADS=1``
(``common`` sets it) on an otherwise idle machine.
"""
import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

import common

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OUT = HERE / "memory_results.json"
RESULTS = HERE / "RESULTS.md"
MMAP = {"MALLOC_MMAP_THRESHOLD_": "131072"}
#: 10^6 members exactly (branching 3,4,4,6,3,4,3,5,3,5: 777 600 peeling leaves,
#: 222 221 junctions), the 4-ary-like tree just above it (786 432 leaves,
#: 284 085 junctions: more free DOFs per member) and section 2's largest
TREES = {"1.00M": ["--branching", "3,4,4,6,3,4,3,5,3,5"],
         "1.07M": ["--branching", "4,4,4,4,4,4,4,4,3,4"], "1.4M": ["--levels", "9"]}
TARGET_MB = 1000.0


def _commit(path):
    try:
        return subprocess.run(["git", "-C", str(path), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "?"


def run(baseline: Path, time_only: bool = False):
    codes = {"baseline": baseline.resolve(), "current": ROOT}
    out = dict(machine=common.machine(), commits={k: _commit(v) for k, v in codes.items()},
               memory=[], time=[])
    if time_only:               # the memory rows of the stored run, marked as such
        old = json.loads(OUT.read_text())
        out["memory"], out["memory_commits"] = old["memory"], old.get("memory_commits",
                                                                      old["commits"])
    for tree, args in ([] if time_only else TREES.items()):
        for malloc, env in (("default", {}), ("mmap threshold", MMAP)):
            for code, path in codes.items():
                d = common.run_json([str(HERE / "memory.py")] + args, timeout=3600,
                                    env=dict(env, SKFEM_PEEL_CODE=str(path)))
                assert d["machine"]["skfem_peel_commit"].split()[0] == \
                    out["commits"][code], (d["machine"], code)
                out["memory"].append(dict(d, tree=tree, malloc=malloc, code=code))
                print(f"memory {tree} {malloc} {code}: peak {d['solve']['peak']:.0f} MB",
                      file=sys.stderr)
    # (window, levels, increments, repeats)
    protocols = (("onset", 9, 3, 1), ("peeling", 8, 6, 3))
    for window, levels, incs, reps in protocols:
        runs = [(code, "default", {}) for code in codes]
        if window == "onset":
            runs.append(("current", "mmap threshold", MMAP))
        for code, malloc, env in runs:
            path = codes[code]
            d = common.run_json([str(path / "benchmarks" / "scaling.py"), "--levels", levels,
                                 "--backend", "qdldl", "--increments", incs, "--du", 0.1,
                                 "--repeats", reps],
                                timeout=3600, env=dict(env, PYTHONPATH=str(path)))
            r = d["median_run"]
            out["time"].append(dict(window=window, code=code, malloc=malloc,
                                    members=d["members"], status=r["status"],
                                    iterations=r["iterations"],
                                    factorizations=r.get("factorizations"),
                                    # (with the one-time symbolic analysis: the
                                    # earlier scaling.py does not time it apart)
                                    per_iteration=r.get("per_iteration_all",
                                                        r["per_iteration"]),
                                    per_iteration_excl=r["per_iteration"]
                                    if "per_iteration_all" in r else None,
                                    split=r["split_per_iteration"],
                                    rss_peak_mb=d["rss_peak_mb"]))
            print(f"time {window} {code} {malloc}: "
                  f"{r['per_iteration'] / d['members'] * 1e9:.0f} ns/member/it", file=sys.stderr)
    OUT.write_text(json.dumps(out, indent=1))
    return out


def _row(mem, tree, malloc, code):
    for d in mem:
        if (d["tree"], d["malloc"], d["code"]) == (tree, malloc, code):
            return d
    return None


def section(res):
    c = res["commits"]
    mc = res.get("memory_commits", c)     # (--time-only: the memory rows of an earlier run)
    mem = res["memory"]
    L = ["## 6. Memory at 10^6 members (issue #11)", "",
         f"`python benchmarks/memory_study.py --baseline DIR`: this code "
         f"({mc['current']}) and the version before this round of changes "
         f"({mc['baseline']}), side by side in one run, each measurement in its own "
         "process.  `benchmarks/memory.py`: 3 increments of the hierarchy, "
         "`store=\"history\"`, QDLDL, the compiled kernels; peak resident set of the "
         "whole process (imports, scene, model, solve).  *mmap threshold*: "
         "`MALLOC_MMAP_THRESHOLD_=131072` set before Python starts (glibc then maps "
         "every array of 128 kB or more on its own and gives it back when it is freed; "
         "by default the threshold grows to 32 MB and freed arrays stay in the heap).  "
         "The trees: 10^6 members exactly (branching 3,4,4,6,3,4,3,5,3,5 from the root "
         "to the leaves: 777 600 peeling leaves, 222 221 junctions), 1 070 421 (branching "
         "4 and 3 next to the leaves: 786 432 leaves, 284 085 junctions, so more free "
         "DOFs per member) and section 2's 1 398 101.", "",
         "| members | malloc | peak before [MB] | peak now [MB] | change | now per member [B] "
         "| target <= 1000 MB |", "|---|---|---|---|---|---|---|"]
    for tree in TREES:
        for malloc in ("default", "mmap threshold"):
            b, n = _row(mem, tree, malloc, "baseline"), _row(mem, tree, malloc, "current")
            if not (b and n):
                continue
            pb, pn = b["solve"]["peak"], n["solve"]["peak"]
            verdict = "met" if pn <= TARGET_MB else f"missed by {pn / TARGET_MB - 1:.0%}"
            L.append(f"| {n['members']:,} | {malloc} | {pb:.0f} | **{pn:.0f}** | "
                     f"{pn / pb - 1:+.0%} | {pn * 2**20 / n['members']:.0f} | "
                     f"{verdict if tree == '1.00M' else '(above 10^6)'} |")
    n = _row(mem, "1.00M", "default", "current")
    b = _row(mem, "1.00M", "default", "baseline")
    if n and n.get("parts_mb"):
        p = n["parts_mb"]
        q = b.get("parts_mb", {}) if b else {}
        names = [("scene", "scene (the user's strips: columns per strip)"),
                 ("model", "model (without what it shares with the scene)"),
                 ("pattern", "sparsity pattern"), ("problem_rest", "rest of the problem"),
                 ("qdldl_rss", "the factorization object (resident set it adds): "
                               "the compiled LDL^T (`skfem_peel.ldl`: factor, permuted "
                               "pattern, work arrays) where it serves, else QDLDL's"),
                 ("factor", "the factor: the compiled LDL^T's arrays, else QDLDL's "
                            "(the copy `factors()` returns, made only where the pivots "
                            "are checked)"),
                 ("evaluation", "one evaluation"), ("iterate", "one Newton iterate "
                                                              "(positions + evaluation)"),
                 ("tangent", "one tangent (the triangle QDLDL factors, and the "
                             "per-element sources where the kernel does not write "
                             "the triangle itself: dropped once it is factored)"),
                 ("history", "stored history (4 rows)")]
        L += ["", f"By part at {n['members']:,} members (arrays held, MB; `parts_mb` of "
              "memory.py; a view counts as the array it views):", "",
              "| part | before | now |", "|---|---|---|"]
        for k, label in names:
            if k in p:
                L.append(f"| {label} | {q.get(k, float('nan')):.0f} | {p[k]:.0f} |")
    t = res.get("time", [])
    if t:
        same = mc == c
        L += ["", ("Time per Newton iteration in the same run" if same else
                   f"Time per Newton iteration, run later with `--time-only` ({c['current']} "
                   f"against {c['baseline']}, side by side in one run)")
              + " (section 2's protocol, "
              "QDLDL, numba kernels; onset one repeat, peeling the median of three; "
              "ns per member per iteration, QDLDL's one-time ordering and symbolic "
              "analysis included, as the earlier version measured it; this version "
              "also times it apart; the split columns are this version's without it):",
              "",
              "| window | members | code | malloc | its | factorizations | ns/member/it | "
              "without the symbolic analysis | "
              "kernel | assembly | linear | other | peak RSS [MB] |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in t:
            ns = lambda v: f"{v / r['members'] * 1e9:.0f}"  # noqa: E731
            s = r["split"]
            L.append(f"| {r['window']} | {r['members']:,} | {c[r['code']]} ({r['code']}) | "
                     f"{r['malloc']} | {r['iterations']} | {r.get('factorizations')} | "
                     f"**{ns(r['per_iteration'])}** | "
                     f"{ns(r['per_iteration_excl']) if r.get('per_iteration_excl') else '–'} | "
                     f"{ns(s['kernel'])} | "
                     f"{ns(s['assembly'])} | {ns(s['linear'])} | {ns(s['other'])} | "
                     f"{r['rss_peak_mb']:.0f} |")
        ratios = []
        for window in ("onset", "peeling"):
            b = [r for r in t if (r["window"], r["code"], r["malloc"]) ==
                 (window, "baseline", "default")]
            n = [r for r in t if (r["window"], r["code"], r["malloc"]) ==
                 (window, "current", "default")]
            if b and n:
                ratios.append(f"{window} {b[0]['per_iteration'] / n[0]['per_iteration']:.2f}x")
        if ratios:
            L += ["", "Speed-up per iteration of this code over the earlier one in this run: "
                  + ", ".join(ratios) + " (absolute times on this shared machine move by "
                  "up to 50 % between runs; the ratios within one run hold)."
                  + ("" if all(len({r["iterations"] for r in t if r["window"] == w}) == 1
                               for w in ("onset", "peeling")) else
                     "  Newton counts differ between the versions (round-off and the "
                     "relaxation's colouring priorities move the cascade's count by a few "
                     "per cent: benchmarks/CHANGELOG.md).")]
    return "\n".join(L)


def write(res):
    text = RESULTS.read_text()
    block = "<!-- memory:begin -->\n" + section(res) + "\n<!-- memory:end -->"
    if "<!-- memory:begin -->" in text:
        text = re.sub(r"<!-- memory:begin -->.*<!-- memory:end -->", lambda _: block, text,
                      flags=re.S)
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    RESULTS.write_text(text)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline", type=Path, help="checkout of the earlier version")
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--time-only", action="store_true",
                   help="run only the time windows; keep the stored memory rows")
    a = p.parse_args()
    if a.report_only:
        res = json.loads(OUT.read_text())
    else:
        if a.baseline is None:
            p.error("--baseline DIR is needed to run (or --report-only)")
        res = run(a.baseline, a.time_only)
    write(res)


if __name__ == "__main__":
    main()
