"""RESULTS.md and its figures from the results dict of ``run.py``.

The tables are made here; the text around them is RESULTS.template.md, whose
``$name`` placeholders (``string.Template``) are numbers computed here.  A part
after ``<!-- section: KEY ... -->`` is kept when the results have one of those
studies (``run.py --only``).  Earlier runs and what they found: CHANGELOG.md.
"""
import json
import math
import os
import re
import string
from pathlib import Path

import numpy as np

import common
import plots
from plots import PARTS, ok_runs

HERE = Path(__file__).resolve().parent
TEMPLATE = HERE / "RESULTS.template.md"
SECTION = re.compile(r"^<!-- section: ([\w ]+) -->\n", re.M)
FL = common.FLOOR_NS_PER_MEMBER
#: The iteration-cost issue's targets: ns per member per Newton iteration at
#: the largest size of each window, and the fitted exponent over the large
#: sizes (from :data:`BIG`: 87 381 members and up, three sizes, where the
#: issue says N >= 10^5, which holds two of them; both are reported).
BIG = 8e4
TARGET = {"onset": 3 * FL, "peeling": 300.0}
EXPONENT = 1.05
CALLS = ("member_state", "internal_forces", "tangent_blocks", "Pattern.assemble",
         "Tangent.gather", "return_map", "linear_solve")


def g(x, digits=3):
    """Compact number formatting for tables."""
    if x is None:
        return "–"
    if isinstance(x, (int, np.integer)):
        return f"{x:,}".replace(",", " ")
    if x == 0 or not math.isfinite(x):
        return str(x) if x else "0"
    return f"{x:.{digits - 1}e}" if abs(x) >= 1e5 or abs(x) < 1e-3 else f"{x:.{digits}g}"


def ns(t, N):                           # seconds as whole nanoseconds per member
    return f"{t / N * 1e9:.0f}"


def rows(items):
    """The body of a Markdown table (its header is in the template)."""
    return "\n".join("| " + " | ".join(map(str, r)) + " |" for r in items) or "| – |"


def time_to_reach(runs, key, target):
    """Smallest time among runs whose error ``key`` is <= target (None if none)."""
    ok = [r["time"] for r in runs if r[key] is not None and r[key] <= target]
    return min(ok) if ok else None


def scaling_fit(runs):
    """Exponent of time per iteration against N (least squares in log-log)."""
    if len(runs) < 2:
        return None
    return float(np.polyfit(np.log([r["members"] for r in runs]),
                            np.log([r["median_run"]["per_iteration"] for r in runs]), 1)[0])


def _method(r):
    return r["method"] + (f" rtol={r['rtol']:g}" if r["method"] == "adaptive" else "")


def _errs(r):
    return [g(r[k]) for k in ("err_curve", "err_mean", "err_peak")] + [g(r.get("err_points"))]


def workprec(wp):
    a, b = wp["case3"], wp["staple"]
    u, F = np.array(b["u"]), np.array(b["F"])
    plateau = float(np.interp(1.0, u, F))            # the V-limit, reached well before u = 1
    uni = [c["what"] for c in b["checks"] if c["what"].startswith("uniform")]
    cols = [[r for r in d["rows"] if r["method"] == m] for d in (a, b)
            for m in ("uniform", "adaptive")]
    return dict(
        case3_grid=a["n_grid"], case3_M=a["M"], case3_t_exact=f"{a['t_exact']:.1f}",
        case3_kinks=", ".join(f"{k:.5f}" for k in a["kinks"]),
        case3_monotone="checked" if a["monotone"] else "NOT monotone",
        case3_rows=rows((_method(r), r["increments"], g(r["time"]), r["repeats"], *_errs(r))
                        for r in a["rows"]),
        ref_rtol=f"{b['ref']['rtol']:g}", ref_tol=f"{b['ref']['tol']:g}",
        ref_increments=b["ref"]["increments"], ref_time=f"{b['ref']['time']:.1f}",
        staple_plateau=f"{plateau:.3f}", staple_rise=f"{u[np.argmax(F >= 0.99 * plateau)]:.1f}",
        staple_checks_rows=rows((c["what"], c["increments"], g(c["time"]), *_errs(c))
                                for c in b["checks"]),
        staple_rows=rows((_method(r), f"{r['tol']:g}", r["increments"], g(r["time"]),
                          r["repeats"], r["newton"], *_errs(r)) for r in b["rows"]),
        points_reference="against the interpolated reference" if not uni else (
            f"against the {uni[0].replace(' increments, tol=', '-increment, tol = ')} run at "
            "the same load points (where both are exact up to the Newton tolerance), else "
            "against the interpolated reference"),
        time_to_reach_rows=rows([f"{t:g}"] + [g(time_to_reach(c, "err_curve", t)) for c in cols]
                                for t in (1e-1, 1e-2, 1e-3, 1e-4)))


def memory_goal(path=HERE / "memory_results.json"):
    """The memory goal's row from memory_study.py's run (section 6), if any."""
    try:
        mem = json.loads(Path(path).read_text())["memory"]
    except (OSError, KeyError, ValueError):
        return []
    now = [d for d in mem if d["code"] == "current" and d["tree"] == "1.00M"]
    if not now:
        return []
    text = "; ".join(f"{d['solve']['peak']:.0f} MB ({d['malloc']} malloc)" for d in now)
    best = min(d["solve"]["peak"] for d in now)
    ok = [d["malloc"] for d in now if d["solve"]["peak"] <= 1000]
    return [("a solve with store='history' at 10^6 members in <= 1 GB peak RSS "
             "(section 6)", f"N = {g(now[0]['members'])}: {text}",
             "met with " + " and ".join(ok) + " malloc" if ok
             else f"missed by {best / 1000 - 1:.0%}")]


def windows(sc, path):
    """The goals and the observations of the scaling windows, at each one's largest size."""
    goals, fits, split, phase, calls, ratios, best = [], [], [], [], [], [], None
    for proto, b in ((p, b) for p in ("onset", "peeling") for b in ("qdldl", "superlu")):
        runs = ok_runs(sc, b, proto)
        if not runs:
            continue
        mr, N = runs[-1]["median_run"], runs[-1]["members"]
        x = mr["per_iteration"] / N * 1e9
        T = TARGET[proto]
        goals.append((f"time per Newton iteration <= {T:g} ns/member ({T / FL:.0f}x the floor "
                      f"of {FL:g}): {b}, {proto} window", f"{x:.0f} ns/member at N = {g(N)} = "
                      f"{x / FL:.1f}x the floor", "met" if x <= T else f"missed by {x / T:.2f}x"))
        e, el, e5 = (scaling_fit([r for r in runs if r["members"] >= n])
                     for n in (1e3, BIG, 1e5))
        if e is not None:
            big = [r["members"] for r in runs if r["members"] >= BIG]
            fits.append((f"cost per iteration linear in N: {b}, {proto} window",
                         f"fitted exponent {e:.2f} over N >= 10^3"
                         + (f", {el:.2f} over N = {g(big[0])} to {g(big[-1])}"
                            if el is not None else "")
                         + (f" ({e5:.2f} over N >= 10^5 alone, {len(big) - 1} sizes)"
                            if e5 is not None and len(big) > 2 else ""),
                         f"met (<= {EXPONENT:g})" if (e if el is None else el) <= EXPONENT
                         else f"missed (> {EXPONENT:g})"))
        if proto == "onset" and (best is None or x < best[0]):
            best = (x, N, mr["per_iteration"])
        sp_ = mr["split_per_iteration"]
        split.append((g(N), b, proto, *[f"{100 * sp_[k] / sum(sp_.values()):.0f} %" for k in PARTS],
                      mr["calls"].get("Problem.evaluate", 0), mr["iterations"],
                      mr["linear_calls"], mr["fallbacks"]))
        its, sec = ([sum(d[k] for d in mr["increments_detail"] if (d["peeling"] > 0) == pe)
                     for pe in (False, True)] for k in ("iterations", "time"))
        if proto == "peeling" and all(its):
            te, tp = sec[0] / its[0], sec[1] / its[1]
            ratios.append((tp / te, mr["fallbacks"], b))
            phase.append((g(N), b, f"{te * 1e3:.0f}", ns(te, N), its[0], f"{tp * 1e3:.0f}",
                          ns(tp, N), its[1], f"{tp / te:.2f}"))
        for r in ([r for r in runs if 1e4 <= r["members"] < 1e5][:1] + runs[-1:]
                  if proto == "onset" else []):
            m = r["median_run"]
            calls.append((g(r["members"]), b, *[
                ns(m["times"][f] / m["calls"][f], r["members"]) if m["calls"].get(f) else "–"
                for f in CALLS], g(m["setup"]), g(r["t_build"] + r["t_compile"]),
                f"{r['rss_peak_mb']:.0f}"))
    goals += memory_goal()
    n = [r["median_run"]["iterations"] for r in path]
    est = dict(est="–", est_per_it="–", est_N="–", est_its="–", est_path_N="–", est_verdict="–")
    if best and path:            # time per iteration at the largest size x the path's iterations
        _, N, t = best
        bound = t * n[-1]
        big = large_paths()
        # the estimate is a lower bound: it can show the goal missed, never met;
        # a measured run at >= 10^6 members (solver_large.py) decides
        verdict = (f"not evaluated: largest size measured N = {g(N)}" if N < 5e5 else
                   f"missed by {bound / 60:.2f}x or more" if bound >= 60 else
                   "not established by the estimate (a lower bound below 60 s)")
        if big:
            d = min(big, key=lambda d: d["seconds"])
            verdict = ("met" if d["seconds"] < 60 else f"missed by {d['seconds'] / 60:.0f}x") + (
                f": measured {d['seconds']:.0f} s, {d['iterations']} Newton iterations "
                f"({d['formulation']}, N = {g(d['members'])}, `solver_large.py`, section 4)")
        est.update(est=f"{bound:.0f}", est_per_it=g(t), est_N=g(N), est_its=n[-1],
                   est_path_N=g(path[-1]["members"]), est_verdict=verdict)
    return dict(
        est, goals_rows=rows(goals + fits), split_rows=rows(split), phase_rows=rows(phase),
        call_rows=rows(calls), peeling_fallbacks=sum(f for _, f, _ in ratios),
        phase_ratios=" and ".join(f"{x:.2f} ({b})" for x, _, b in ratios) or "–",
        phase_verdict="about the same" if ratios and max(ratios)[0] <= 1.2 else "dearer",
        path_trend="grow with N" if n and n == sorted(n) and n[-1] > n[0] else "vary with N",
        path_its=", ".join(f"{i} at N = {g(r['members'])}" for i, r in zip(n, path)) or "–")


#: the operations of an iteration, by the instrumented calls that time them
OPS = (("evaluation", ("Problem.evaluate",)), ("tangent", ("Problem.assemble",)),
       ("taut update", ("Problem.taut_update",)),
       ("factorization", ("qdldl.update", "ldl.factor")),
       ("partial refactorization", ("ldl.refactor",)), ("solve", ("linear_solve",)))


def _op_costs(m):
    """Seconds per call of each operation of :data:`OPS` (``solve``: the
    linear solves without the factorizations they start, the first one with
    its symbolic analysis included) and calls per Newton iteration."""
    t, c, its = m["times"], m["calls"], max(m["iterations"], 1)
    out = {}
    for op, keys in OPS:
        n = sum(c.get(k, 0) for k in keys)
        sec = sum(t.get(k, 0.0) for k in keys) - (common.factor_time(t) if op == "solve" else 0.0)
        out[op] = (sec / n if n else None, n / its)
    return out


#: the scaling study of an earlier commit, run in the same session as this
#: one (``python benchmarks/run.py --only scaling --out DIR`` on a worktree
#: of it; ``{"commit": ..., "scaling": DIR/results.json's "scaling"}``): the
#: machine's speed drifts by tens of per cent over hours, so only runs made
#: side by side compare
BASELINE = HERE / "scaling_baseline.json"


#: how the side-by-side table was measured (RESULTS.template.md)
_BESIDE = {True: "every process of this table run from a worktree of that commit right beside "
                 "this run's process of the same size and window, the order alternating "
                 "(`run.py --baseline-tree`; the median process of each is shown)",
           False: "the same study run on a worktree of that commit in the same session, one "
                  "run after the other"}


def baseline(sc, b=None):
    """Time per Newton iteration, QDLDL, N >= 10^4, of the baseline run
    beside this run's: ``b`` (the interleaved run of ``run.py
    --baseline-tree``, stored in results.json), else the stored one
    (:data:`BASELINE`)."""
    if b is None:
        if not BASELINE.exists():
            return dict(baseline_rows=rows([("–",) * 8]), baseline_commit="–",
                        baseline_how=_BESIDE[False])
        b = json.loads(BASELINE.read_text())
    out = []
    for proto in ("onset", "peeling"):
        cur = {r["members"]: r for r in ok_runs(sc, "qdldl", proto) if r["members"] >= 1e4}
        old = {r["members"]: r for r in ok_runs(b["scaling"], "qdldl", proto)
               if r["members"] >= 1e4}
        for N in sorted(set(cur) & set(old)):
            mo, mc = old[N]["median_run"], cur[N]["median_run"]
            out.append((proto, g(N), mo["iterations"], mc["iterations"],
                        ns(mo["per_iteration"], N), ns(mc["per_iteration"], N),
                        f"{mo['per_iteration'] / mc['per_iteration']:.2f}",
                        f"{(mo['solve'] - mo['analysis']) / (mc['solve'] - mc['analysis']):.2f}"))
    return dict(baseline_rows=rows(out or [("–",) * 8]), baseline_commit=b.get("commit", "?"),
                baseline_how=_BESIDE[bool(b.get("interleaved"))])


def operations(sc):
    """Cost of one operation (QDLDL runs, N >= 10^4) against N, per window:
    the issue's 'cost of one evaluation, assembly and solve', apart from how
    many of them an iteration takes; the fitted exponents over N >= :data:`BIG`."""
    table, fits = [], []
    for proto in ("onset", "peeling"):
        runs = [r for r in ok_runs(sc, "qdldl", proto) if r["members"] >= 1e4]
        for r in runs:
            N, m = r["members"], r["median_run"]
            oc = _op_costs(m)
            table.append((proto, g(N), *[f"{oc[op][1]:.2f}" for op, _ in OPS],
                          *[ns(oc[op][0], N) if oc[op][0] else "–" for op, _ in OPS],
                          ns(m["per_iteration"], N)))
        big = [r for r in runs if r["members"] >= BIG]
        if len(big) >= 2:
            ex = []
            for op, _ in OPS:
                pts = [(r["members"], _op_costs(r["median_run"])[op][0]) for r in big]
                pts = [(n, s) for n, s in pts if s]
                if len(pts) >= 2:
                    e = float(np.polyfit(np.log([n for n, _ in pts]),
                                         np.log([s for _, s in pts]), 1)[0])
                    ex.append(f"{op} {e:.2f}")
            fits.append(f"{proto} window: " + ", ".join(ex) + f" (N = {g(big[0]['members'])} "
                        f"to {g(big[-1]['members'])})")
    return dict(op_rows=rows(table or [("–",) * (3 + 2 * len(OPS))]),
                op_fits="; ".join(fits) or "–")


def large_paths():
    """The completed 20-increment paths at >= 10^6 members that
    ``solver_large.py`` recorded (``solver_large_L*_*.json``)."""
    out = []
    for f in sorted(HERE.glob("solver_large_L*_*.json")):
        d = json.loads(f.read_text())
        if d.get("members", 0) >= 1e6 and d.get("status") == "completed":
            out.append(d)
    return out


def _repeats(r):
    """Repeats of a scaling row: in one process, or one in each of several
    processes (the median process kept)."""
    n = len(r.get("process_solve_times", ()))
    return f"{r['repeats']} x {n} processes" if n > 1 else r["repeats"]


def _scaling_rows(runs):
    return rows((r["levels"], "", "", r["backend"], "", r["error"][:80], *[""] * 13)
                if "error" in r else (
        r["levels"], g(N), g(r["free_dofs"]), r["backend"], _repeats(r),
        " ".join(map(str, m["iterations_per_increment"])), g(m["per_iteration"] * 1e3),
        ns(m["per_iteration"], N), f"{m['per_iteration'] / N * 1e9 / FL:.1f}",
        *[ns(m["split_per_iteration"][p], N) for p in PARTS],
        g(m.get("per_iteration_all", m["per_iteration"]) * 1e3),
        f"{m['calls'].get('Problem.evaluate', 0) / max(m['iterations'], 1):.2f}",
        m["fallbacks"], f"{g(m['setup'])} + {g(m.get('analysis', 0.0))}",
        f"{r['rss_peak_mb']:.0f}")
        for r, m, N in ((r, r.get("median_run"), r.get("members"))
                        for r in sorted(runs, key=lambda r: (r["levels"], r["backend"]))))


def scaling(sc):
    cfg, malloc = sc["config"], []
    # the side-by-side runs: tuned settings (primary runs with glibc's defaults) or,
    # in results of older runs, the defaults (primary runs tuned)
    primary_default = cfg.get("primary_malloc") == "default"
    side = sc.get("malloc_tuned" if primary_default else "malloc_default", [])
    for r in [r for r in side if "error" not in r]:
        for t in [t for t in ok_runs(sc, r["backend"]) if t["levels"] == r["levels"]][:1]:
            d, tu = (t, r) if primary_default else (r, t)
            a, b = d["median_run"]["per_iteration"], tu["median_run"]["per_iteration"]
            malloc.append((g(r["members"]), r["backend"], ns(a, r["members"]),
                           ns(b, r["members"]), f"{a / b:.2f}",
                           f"{d['rss_peak_mb']:.0f} / {tu['rss_peak_mb']:.0f}"))
    malloc_text = (
        "Every scaling process runs with glibc's default malloc; the largest onset size "
        "is also run with `MALLOC_MMAP_MAX_=0 MALLOC_TRIM_THRESHOLD_=2^36` (freed memory "
        "stays in the heap, so the large NumPy temporaries of an iteration do not "
        "page-fault anew each time), side by side" if primary_default else
        "Every scaling process runs with glibc's `MALLOC_MMAP_MAX_=0 "
        "MALLOC_TRIM_THRESHOLD_=2^36` (freed memory stays in the heap, so the large NumPy "
        "temporaries of an iteration do not page-fault anew each time); the largest onset "
        "size is also run with the defaults, side by side")
    path = sorted(sc.get("path", []), key=lambda r: r["levels"])
    path_rows = rows((r["levels"], "", r["error"][:80], *[""] * 5) if "error" in r else (
        r["levels"], g(r["members"]), " ".join(map(str, m["iterations_per_increment"])),
        m["iterations"], g(m["solve"]), g(m["solve"] / r["increments"]),
        ns(m["per_iteration"], r["members"]), f"{m['peeled_end']} / {r['leaves']}")
        for r, m in ((r, r.get("median_run")) for r in path))
    path = [r for r in path if "error" not in r]
    return dict(
        path_rows=path_rows,
        auto_backend=", ".join(sorted({r["median_run"].get("backend") for r in path} - {None}))
        or "?", j_total=f"{cfg['j_total']:g}", du=f"{cfg['du']:g}",
        onset_increments=cfg["onset_increments"], peeling_increments=cfg["peeling_increments"],
        peeling_N=g(max(4 ** (lv + 2) // 3 for lv in cfg["peeling_levels"])),
        path_increments=cfg["path_increments"], path_u=f"{cfg['path_increments'] * cfg['du']:g}",
        onset_rows=_scaling_rows(sc.get("onset", [])),
        peeling_rows=_scaling_rows(sc.get("peeling", [])), malloc_rows=rows(malloc),
        malloc_ratio=", ".join(f"{m[4]} ({m[1]}, N = {m[0]})" for m in malloc) or "–",
        malloc_text=malloc_text,
        **baseline(sc, sc.get("baseline")),
        **operations(sc),
        **windows(sc, path))


def speedup(sp_):
    prof = sp_.get("profile", [])
    us = [p["share"]["return_map"] * p["total"] / max(p["rm_calls"], 1) * 1e6 for p in prof]
    return dict(
        tol_check=f"{sp_['tol_check']:g}", tol_time=f"{sp_['tol_time']:g}",
        speedup_rows=rows((
            r["scene"], g(r["members"]), r["increments"], g(r.get("diff_reaction")),
            g(r.get("diff_peel")), g(r["diff_reaction_time_tol"]),
            f"{g(r['t_loop'])} ({r['n_loop']})", r["its_loop"],
            f"{g(r['t_auto'])} ({r['n_auto']})", r["its_auto"],
            f"{g(r['t_superlu'])} ({r['n_superlu']})", f"**{r['speedup_auto']:.1f}**",
            f"{r['speedup_superlu']:.1f}", g(r.get("speedup_per_iteration_auto")))
            for r in sp_["rows"]),
        profile_rows=rows((
            p["scene"], g(p["total"]), *[f"{100 * p['share'][k]:.0f} %" for k in PARTS],
            g(p["rm_inner_per_call"]), p["rm_calls"], p["rm_maxiter_hits"], f"{t:.0f}")
            for p, t in zip(prof, us)),
        rm_heavy="; ".join(f"{p['scene']}: {100 * p['share']['return_map']:.0f} %, "
                           f"{p['rm_inner_per_call']:.1f} inner iterations and {t:.0f} us per "
                           "call" for p, t in zip(prof, us) if p["share"]["return_map"] > 0.4)
        or "none above 40 %",
        rm_maxiter=sum(p["rm_maxiter_hits"] for p in prof),
        rm_calls=sum(p["rm_calls"] for p in prof),
        tiny_speedups=", ".join(f"{r['scene']}: x{r['speedup_auto']:.1f}"
                                for r in sp_["rows"] if r["members"] < 100) or "none")


def render(fields, studies, template=TEMPLATE):
    """The template's parts for ``studies``, every placeholder filled (else KeyError)."""
    parts = SECTION.split(Path(template).read_text())
    text = parts[0] + "".join(chunk for keys, chunk in zip(parts[1::2], parts[2::2])
                              if set(keys.split()) & set(studies))
    return string.Template(text).substitute(fields)


def markdown(res, figs, outdir):
    q = res.get("quick")
    fields = dict(quick_title=" — QUICK SMOKE RUN (small sizes)" if q else "",
                  quick_flag=" --quick" if q else "", date=res["date"],
                  wall_min=f"{res['wall_time'] / 60:.1f}",
                  changelog=Path(os.path.relpath(HERE / "CHANGELOG.md", outdir)).as_posix(),
                  machine_rows=rows(res["machine"].items()), qdldl_version=res["machine"]["qdldl"],
                  **{f"fig_{k}": Path(p).relative_to(outdir).as_posix() for k, p in figs.items()})
    for key, fn in (("workprec", workprec), ("scaling", scaling), ("speedup", speedup)):
        fields.update(fn(res[key]) if key in res else {})
    return render(fields, [k for k in res if k in ("workprec", "scaling", "speedup")])


def write(res, outdir, dpi=90):
    """Figures into ``outdir/figures``, then ``outdir/RESULTS.md``, keeping the
    sections solver_study.py and kernels.py own (their results come from
    other runs)."""
    from solver_report import BEGIN, END
    outdir = Path(outdir)
    figs = plots.draw(res, outdir / "figures", dpi)
    md, path = markdown(res, figs, outdir), outdir / "RESULTS.md"
    old = path.read_text() if path.exists() else ""
    for begin, end in ((BEGIN, END), ("<!-- kernels:begin -->", "<!-- kernels:end -->"),
                       ("<!-- memory:begin -->", "<!-- memory:end -->")):
        if begin in old and end in old:
            md = md.rstrip() + "\n\n" + old[old.index(begin):old.index(end) + len(end)] + "\n"
    path.write_text(md)
    return path, figs
