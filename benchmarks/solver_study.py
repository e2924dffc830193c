"""Study 4 (issue #10): robust increments, side by side with an earlier solver.

    python benchmarks/solver_study.py                 # full: ~20 min on one core here
    python benchmarks/solver_study.py --quick         # smoke run (~2 min)
    python benchmarks/solver_study.py --baseline REF  # another baseline commit

Every case runs in its own process twice: once with this checkout's
``skfem_peel`` and once with the baseline's (a ``git worktree`` of ``REF``,
default the last commit before the issue's work), so that both are measured in
one run on the same machine.  Only the public API is used (``solve``, the
builders, ``Result``); the baseline counts factorizations by wrapping its
``LinearSolver.solve``.

Cases:

* robustness: random staple pins (``build.staple_pin(orientation="random" |
  "random_peel", contrast=10)``, BC I and II, both formulations, 50 and 100
  increments, ``tension_only="slack"``; the current solver with
  ``substrate="contact"``), tension-only trees of 10^4 members with fixed and
  with peeling leaves, stiffness ratios of 1e8, J from 1e-9 to 1e6, scenes
  that drive a node through the substrate.  A run *fails* when it does not
  complete, or completes with a NaN or with a node below the substrate.
* path: the 20-increment hierarchy path of the scaling study
  (``hierarchy(levels, branching=4, J=1/4^(levels+1), delta=2)``) at 341 ..
  87 381 members, both formulations: Newton iterations, factorizations, time.
* larger sizes (350 k, 1.4 M members): ``solver_large.py``, current solver
  only, kept in the same results file.

Writes ``benchmarks/solver_results.json`` and the section "Robust increments"
of ``benchmarks/RESULTS.md`` (between its markers).
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
BASELINE = "4a0f169"          # main before issue #10


# -- one case in this process ------------------------------------------------------

def _import(checkout):
    sys.path.insert(0, str(checkout))
    for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[v] = "1"
    import skfem_peel as sp
    assert Path(sp.__file__).resolve().is_relative_to(Path(checkout).resolve()), sp.__file__
    return sp


def _count_factorizations(sp):
    """Factorizations of a baseline without ``Result.factorizations``: every
    ``LinearSolver.solve`` factors once, a SuperLU fallback once more."""
    from skfem_peel import linsolve
    count = [0]
    orig = linsolve.LinearSolver.solve

    def solve(self, *a, **k):
        f0 = self.fallbacks
        try:
            return orig(self, *a, **k)
        finally:
            count[0] += 1 + (self.fallbacks - f0)
    linsolve.LinearSolver.solve = solve
    return count


def _fixed_tree(sp, levels, branching, delta):
    """The hierarchy's geometry with its leaves ending at fixed points."""
    from skfem_peel.build import hierarchy
    import numpy as np
    sc, _ = hierarchy(levels, branching=branching, delta=delta)
    s2 = sp.Scene()
    s2.add_nodes(sc.X)
    # (the baseline's Scene has the column view only as a private method)
    cols = sc.columns() if hasattr(sc, "columns") else sc._columns()
    peel = cols["end"] < 0
    s2.add_strips(cols["start"][~peel], cols["end"][~peel], E=cols["E"][~peel],
                  A=cols["A"][~peel])
    ends = s2.add_nodes(cols["front"][:, peel])
    s2.add_strips(cols["start"][peel], ends, E=cols["E"][peel], A=cols["A"][peel])
    for n, (u, h) in sc.prescribed.items():
        s2.prescribe(n, u)
    for e in np.asarray(ends):
        s2.fix(int(e))
    return s2


def _stalk(sp, E_stalk, J=0.01):
    """``build.stalk`` (written out for a baseline that has no such builder)."""
    from skfem_peel import build
    if hasattr(build, "stalk"):
        return build.stalk(E_stalk, J=J)[0]
    import numpy as np
    s = sp.Scene()
    top, j = s.add_node([2.0, 1.0, 20.0]), s.add_node([0.0, 0.0, 5.0])
    s.add_strip(top, j, E=E_stalk, A=1.0)
    for k in range(3):
        d = np.array([np.cos(2.1 * k), np.sin(2.1 * k), 0.0])
        s.add_peeling_strip(j, 3.0 * d, d, E=3.0, A=1.0, b=1.0, J=J)
    s.prescribe(top, [10.0, 5.0, 40.0])
    return s


def build_case(sp, case):
    """(scene, solve kwargs) of a case dict."""
    from skfem_peel import build
    kind = case["kind"]
    if kind == "pin":
        sc, _ = build.staple_pin(orientation=case["orientation"], seed=case["seed"],
                                 bc=case["bc"], contrast=10.0)
        return sc, dict(increments=case["increments"], tension_only="slack",
                        formulation=case["formulation"], substrate="contact")
    if kind == "tree":
        lev, br = case["levels"], case.get("branching", 3)
        if case["leaves"] == "fixed":
            sc = _fixed_tree(sp, lev, br, 0.5)
        else:
            sc, _ = build.hierarchy(lev, branching=br, J=1.0 / br ** (lev + 1), delta=2.0)
        return sc, dict(increments=case["increments"], tension_only="slack",
                        formulation=case["formulation"], store="history")
    if kind == "stalk":
        return _stalk(sp, case["E"], case.get("J", 0.01)), dict(
            increments=40, formulation=case["formulation"], tension_only="slack")
    if kind == "pin_extreme":
        sc, _ = build.staple_pin(bc="II", **case["params"])
        return sc, dict(increments=40, formulation=case["formulation"],
                        tension_only="slack", substrate="contact")
    if kind == "substrate":
        if case["scene"] == "pin22":
            sc, _ = build.staple_pin(orientation="random", seed=22, bc="II", contrast=10.0)
            return sc, dict(increments=50, tension_only="slack")
        sc, _ = build.double_peel("I", delta=30.0, alpha=-90.0)
        return sc, dict(increments=20, tension_only="slack")
    if kind == "path":
        lev = case["levels"]
        sc, _ = build.hierarchy(lev, branching=4, J=1.0 / 4 ** (lev + 1), delta=2.0)
        return sc, dict(increments=20, tension_only="slack", store="history",
                        formulation=case["formulation"])
    raise ValueError(kind)


def run_case(checkout, case):
    """Solve one case with the ``skfem_peel`` of ``checkout``; a JSON-able dict."""
    import inspect

    import numpy as np
    sp = _import(checkout)
    count = None if hasattr(sp.solve(sp.build.double_peel("I")[0], increments=1),
                            "factorizations") else _count_factorizations(sp)
    scene, kw = build_case(sp, case)
    known = inspect.signature(sp.solve).parameters
    kw = {k: v for k, v in kw.items() if k in known}
    model = scene.compile()
    if count is not None:
        count[0] = 0
    work = []                  # the factorizations' work, where the solver counts it
    if "callback" in known:
        kw["callback"] = lambda k, s, ev, st: work.append(getattr(st, "factor_work", None))
    t0 = time.perf_counter()
    res = sp.solve(model, **kw)
    seconds = time.perf_counter() - t0
    finite = bool(np.all(np.isfinite(res.peel_length)) and np.all(np.isfinite(res.reactions)))
    below = 0.0
    if res.store == "full":
        x = res.positions
        finite &= bool(np.all(np.isfinite(x)))
        h = np.einsum('kij,i->kj', x - model.substrate_point[None, :, None],
                      model.substrate_normal)
        below = float(max(0.0, -h.min()))
    fact = int(sum(res.factorizations)) if count is None else int(count[0])
    out = dict(status=res.status, message=res.message[:200], increments=res.n_increments,
               iterations=int(sum(res.newton_iterations)), factorizations=fact,
               cutbacks=int(sum(res.cutbacks)), seconds=seconds, finite=finite,
               below=below, members=int(model.nelems),
               force_end=float(np.linalg.norm(res.reactions[-1][:, 0])))
    if work and None not in work:
        out["factor_work"] = float(sum(work))
    # a completed run with a NaN or a node below the substrate is not a success
    out["ok"] = bool(res.status == "completed" and finite and below <= 1e-9)
    # a stop that names the node driven through the substrate is the right outcome
    out["correct"] = out["ok"] or (case["kind"] == "substrate" and res.status == "substrate")
    return out


# -- orchestration -----------------------------------------------------------------

def cases(quick):
    out = []
    seeds = range(4) if quick else range(25)
    for bc in ("I", "II"):
        for orientation in ("random", "random_peel"):
            for formulation in ("paper", "consistent"):
                for increments in ((50,) if quick else (50, 100)):
                    for seed in seeds:
                        out.append(dict(kind="pin", bc=bc, orientation=orientation,
                                        formulation=formulation, increments=increments,
                                        seed=seed))
    # the four BC II pins (seeds 26, 36, 85, 86) that stopped the baseline's
    # sweep example with "Newton did not converge"
    for formulation in ("paper", "consistent"):
        for increments in ((50,) if quick else (50, 100, 200)):
            for seed in (26, 36, 85, 86):
                out.append(dict(kind="pin", bc="II", orientation="random",
                                formulation=formulation, increments=increments, seed=seed,
                                known=True))
    for formulation in ("paper", "consistent"):
        for levels in ((7,) if quick else (7, 8)):
            out.append(dict(kind="tree", leaves="fixed", levels=levels, increments=5,
                            formulation=formulation))
            out.append(dict(kind="tree", leaves="peeling", levels=levels, increments=20,
                            formulation=formulation))
        for E in (3e8, 3e-8):
            out.append(dict(kind="stalk", E=E, formulation=formulation))
        for J in (1e-9, 1e6):
            out.append(dict(kind="stalk", E=30.0, J=J, formulation=formulation))
        for params in (dict(contrast=1e6), dict(E_lateral=1e-6), dict(E_lateral=1e6),
                       dict(J=1e-9)):
            out.append(dict(kind="pin_extreme", params=params, formulation=formulation))
    for scene in ("pin22", "caseI_down"):
        out.append(dict(kind="substrate", scene=scene))
    return out


def path_cases(quick):
    levels = (3, 4, 5) if quick else (3, 4, 5, 6, 7)
    return [dict(kind="path", levels=lev, formulation=f) for lev in levels
            for f in ("paper", "consistent")]


def worker(checkout, cases_, out_path):
    """Run ``cases_`` in this process (one checkout), one JSON line each."""
    with open(out_path, "w") as f:
        for c in cases_:
            try:
                r = run_case(checkout, c)
            except Exception as exc:          # noqa: BLE001 (a crash is a result too)
                r = dict(status="error", message=f"{type(exc).__name__}: {exc}"[:200],
                         ok=False, correct=False, iterations=0, factorizations=0,
                         seconds=0.0)
            f.write(json.dumps(dict(case=c, result=r)) + "\n")
            f.flush()


def run_in_process(checkout, cases_, timeout):
    """The cases in a fresh Python process (own memory, the checkout's code)."""
    with tempfile.NamedTemporaryFile("r", suffix=".jsonl", delete=False) as tmp:
        path = tmp.name
    env = dict(os.environ, PYTHONPATH=str(checkout), OPENBLAS_NUM_THREADS="1",
               OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(checkout), path,
           json.dumps(cases_)]
    try:
        subprocess.run(cmd, env=env, timeout=timeout, check=False, capture_output=True)
    except subprocess.TimeoutExpired:
        pass
    rows = [json.loads(line) for line in Path(path).read_text().splitlines() if line]
    os.unlink(path)
    done = len(rows)
    for c in cases_[done:]:
        rows.append(dict(case=c, result=dict(status="timeout", ok=False, correct=False,
                                             iterations=0, factorizations=0,
                                             seconds=float(timeout), message="")))
    return rows


def baseline_checkout(ref):
    path = Path(tempfile.mkdtemp(prefix="skfem_peel_baseline_"))
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(path), ref],
                   check=True, capture_output=True)
    return path


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--baseline", default=BASELINE)
    ap.add_argument("--only", choices=("robustness", "path"),
                    help="run one part; the other is kept from solver_results.json")
    ap.add_argument("--worker", nargs=3, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        checkout, out, cs = a.worker
        worker(checkout, json.loads(cs), out)
        return 0
    base = baseline_checkout(a.baseline)
    out = HERE / ("quick" if a.quick else ".") / "solver_results.json"
    results = dict(baseline=a.baseline, current=_rev(), quick=a.quick, robustness={},
                   path={})
    old = json.loads(out.read_text()) if out.exists() else {}
    results["large_runs"] = old.get("large_runs", {})     # solver_large.py's
    # the commit each part ran on (a part kept from an earlier run keeps its own)
    for part in ("robustness", "path"):
        results[f"{part}_current"] = results["current"]
    if a.only:
        keep = "path" if a.only == "robustness" else "robustness"
        results[keep] = old.get(keep, {})
        results[f"{keep}_current"] = old.get(f"{keep}_current", old.get("current"))
    try:
        cs = cases(a.quick) if a.only != "path" else []
        for name, checkout in (("current", ROOT), ("baseline", base)) if cs else ():
            t0 = time.perf_counter()
            rows = []
            for i in range(0, len(cs), 40):          # batches: a crash loses little
                rows += run_in_process(checkout, cs[i:i + 40], timeout=3600)
            results["robustness"][name] = rows
            print(f"robustness, {name}: {sum(r['result']['correct'] for r in rows)} / "
                  f"{len(rows)} correct, {time.perf_counter() - t0:.0f} s", flush=True)
        for c in (path_cases(a.quick) if a.only != "robustness" else []):
            key = f"{c['levels']}-{c['formulation']}"
            results["path"][key] = {}
            for name, checkout in (("current", ROOT), ("baseline", base)):
                reps = 3 if c["levels"] <= 5 else 1
                runs = [run_in_process(checkout, [c], timeout=3600)[0]["result"]
                        for _ in range(reps)]
                runs.sort(key=lambda r: r["seconds"])
                results["path"][key][name] = dict(runs[len(runs) // 2], repeats=reps)
                r = results["path"][key][name]
                print(f"path {key} {name}: {r['status']} {r['iterations']} its "
                      f"{r['factorizations']} fact {r['seconds']:.2f} s", flush=True)
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)],
                       capture_output=True)
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(results, indent=1))
    from solver_report import write_section
    write_section(results, HERE / ("quick" if a.quick else ".") / "RESULTS.md")
    return 0


def _rev():
    p = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                       capture_output=True, text=True)
    return p.stdout.strip() or "unknown"


if __name__ == "__main__":
    sys.exit(main())
