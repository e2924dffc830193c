"""The figures of RESULTS.md (``report.write`` calls :func:`draw`).

Drawn with ``skfem_peel.plot.figure`` / ``save`` (Agg canvas, tight layout,
small fonts); matplotlib is imported only here.
"""
import numpy as np

import common
from skfem_peel.plot import figure, save

PARTS = ("kernel", "assembly", "linear", "return_map", "other")
PART_LABEL = {"kernel": "element kernel", "assembly": "assembly",
              "linear": "factorization + solve", "return_map": "return map",
              "other": "other (Newton loop, line search, bookkeeping)"}
COLORS = {"kernel": "#4c72b0", "assembly": "#55a868", "linear": "#c44e52",
          "return_map": "#8172b2", "other": "#aaaaaa"}
STYLE = {("qdldl", "onset"): ("o-", "C0"), ("superlu", "onset"): ("s-", "C1"),
         ("qdldl", "peeling"): ("o--", "C0"), ("superlu", "peeling"): ("s--", "C1")}
RC = {"font.size": 8, "axes.titlesize": 9, "legend.fontsize": 7}


def ok_runs(sc, backend, proto="onset"):
    """The runs of one backend and protocol that did not fail, by size."""
    rows = [r for r in sc.get(proto, []) if r.get("backend") == backend and "error" not in r]
    return sorted(rows, key=lambda r: r["members"])


def _fig(*args, **kw):
    return figure(*args, layout="tight", **kw)


def _grid(axes, **kw):
    for a in np.ravel(axes):
        a.grid(True, lw=0.3, alpha=0.5, **kw)


def fig_workprec(wp, outdir, dpi):
    from matplotlib.ticker import NullFormatter
    paths = []
    for key, title in (("case3", "Double peel, Case III (exact reference)"),
                       ("staple", "Staple pin, BC II, c = 10 (converged reference)")):
        d = wp[key]
        fig, axes = _fig(1, 3, size=(11, 3.4))
        groups = {}
        for r in d["rows"]:
            tol = "" if r["tol"] is None else f", tol={r['tol']:g}"
            groups.setdefault(r["method"] + tol, []).append(r)
        marks = ["o-", "s-", "^-", "D--", "v--"]
        for ax, (mk, ylabel) in zip(axes, (("err_curve", "curve error, max norm"),
                                           ("err_mean", "curve error, mean (L1 in u)"),
                                           ("err_peak", "peak-force error"))):
            for i, (lab, rows) in enumerate(groups.items()):
                e = [max(r[mk], 1e-17) for r in rows]
                ax.loglog([r["time"] for r in rows], e, marks[i % len(marks)], ms=3.5, lw=1,
                          label=lab)
                if mk == "err_curve" and i in (0, len(groups) - 1):
                    for r in rows[::2]:
                        ax.annotate(str(r["increments"]), (r["time"], max(r[mk], 1e-17)),
                                    fontsize=6, xytext=(2, 2), textcoords="offset points")
            if key == "staple" and d.get("checks"):
                ax.axhline(max(d["checks"][0][mk], 1e-17), color="k", lw=0.6, ls=":",
                           label="reference resolution")
            ax.set_xlabel("run time [s]")
            ax.set_ylabel(ylabel)
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.grid(True, which="both", lw=0.3, alpha=0.5)
        axes[0].legend(loc="best")
        fig.suptitle(title + " — numbers: increments")
        paths.append(save(fig, outdir / f"workprec_{key}.png", dpi))
    # the curves themselves
    fig, axes = _fig(1, 2, size=(9, 3.0))
    for ax, key, xl in ((axes[0], "case3", "apex displacement along the pull"),
                        (axes[1], "staple", "J1 displacement u_z")):
        x, y = np.array(wp[key]["s" if key == "case3" else "u"]), np.array(wp[key]["F"])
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
    _grid(axes)
    paths.append(save(fig, outdir / "workprec_curves.png", dpi))
    return paths


def _loglog_runs(ax, sc, y, **kw):
    """One line per backend and protocol: ``y(rows)`` against N."""
    for (backend, proto), (mk, col) in STYLE.items():
        rows = ok_runs(sc, backend, proto)
        if rows:
            ax.loglog([r["members"] for r in rows], y(rows), mk, color=col, ms=4,
                      label=f"{backend}, {proto}" + kw.get("suffix", ""))


def fig_scaling(sc, outdir, dpi):
    fl = common.FLOOR_NS_PER_MEMBER
    fig, ax = _fig(1, 2, size=(10, 3.8))
    _loglog_runs(ax[0], sc, lambda rows: [r["median_run"]["per_iteration"] for r in rows],
                 suffix=" window")
    _loglog_runs(ax[1], sc, lambda rows: [r["median_run"]["per_iteration"] / r["members"] * 1e9
                                          for r in rows], suffix=" window")
    allN = [r["members"] for b, p in STYLE for r in ok_runs(sc, b, p)]
    if allN:
        Ns = np.array([min(allN), max(allN)], float)
        ax[0].loglog(Ns, fl * 1e-9 * Ns, "k-", lw=1, label="floor, 60 ns/member")
        ax[0].loglog(Ns, 3 * fl * 1e-9 * Ns, "k:", lw=1, label="goal: 3x floor")
        ax[1].axhline(fl, color="k", lw=1)
        ax[1].axhline(3 * fl, color="k", lw=1, ls=":")
    for a, yl in zip(ax, ("time per Newton iteration [s]", "ns per member per iteration")):
        a.set_xlabel("members N")
        a.set_ylabel(yl)
    _grid(ax, which="both")
    ax[0].legend(loc="upper left")
    fig.suptitle("Time per Newton iteration on 4-ary hierarchies")
    paths = [save(fig, outdir / "scaling_time.png", dpi)]

    # split of time per iteration per member
    panels = [(b, pr) for pr in ("onset", "peeling") for b in ("qdldl", "superlu")
              if ok_runs(sc, b, pr)]
    n = max(len(panels), 1)
    fig, axes = _fig(1, n, size=(3.2 * n, 3.6), sharey=True, squeeze=False)
    for ax, (backend, proto) in zip(axes[0], panels):
        rows = ok_runs(sc, backend, proto)
        x, bottom = np.arange(len(rows)), np.zeros(len(rows))
        for part in PARTS:
            v = np.array([r["median_run"]["split_per_iteration"][part] / r["members"] * 1e9
                          for r in rows])
            ax.bar(x, v, bottom=bottom, color=COLORS[part], label=PART_LABEL[part])
            bottom += v
        ax.axhline(fl, color="k", lw=1)
        ax.axhline(3 * fl, color="k", lw=1, ls=":")
        ax.set_xticks(x)
        ax.set_xticklabels([f"{r['members']:.1e}".replace("e+0", "e") for r in rows],
                           rotation=45, fontsize=6)
        ax.set_xlabel("members N")
        ax.set_title(f"{backend}, {proto} window")
        ax.grid(True, axis="y", lw=0.3, alpha=0.5)
    axes[0][0].set_ylabel("ns per member per Newton iteration")
    axes[0][-1].legend(loc="upper right", fontsize=6)
    paths.append(save(fig, outdir / "scaling_split.png", dpi))

    # iterations per increment and memory
    fig, ax = _fig(1, 3, size=(12, 3.4))
    path = sorted([r for r in sc.get("path", []) if "error" not in r], key=lambda r: r["members"])
    for a, runs, what in ((ax[0], ok_runs(sc, "qdldl", "peeling")
                           or ok_runs(sc, "superlu", "peeling"),
                           f"peeling window, du = {sc['config']['du']:g}"),
                          (ax[1], path, f"{sc['config']['path_increments']}-increment path")):
        for r in runs:
            its = r["median_run"]["iterations_per_increment"]
            a.plot(np.arange(1, len(its) + 1), its, "o-", ms=3, label=f"N={r['members']:.2g}")
        a.set_xlabel(f"increment ({what})")
        a.set_ylabel("Newton iterations")
        a.legend(loc="upper left")
    ax[0].set_title("peeling window")
    ax[1].set_yscale("log")
    ax[1].set_title("path, auto backend")
    _loglog_runs(ax[2], sc, lambda rows: [r["rss_peak_mb"] for r in rows])
    ax[2].set_xlabel("members N")
    ax[2].set_ylabel("peak RSS of the process [MB]")
    ax[2].legend(loc="upper left")
    _grid(ax, which="both")
    paths.append(save(fig, outdir / "scaling_iterations_memory.png", dpi))
    return paths


def fig_speedup(sp_, outdir, dpi):
    rows = sp_["rows"]
    fig, ax = _fig(size=(8, 3.2))
    x, w = np.arange(len(rows)), 0.38
    ax.bar(x - w / 2, [r["speedup_auto"] for r in rows], w, label="skfem_peel auto (QDLDL)")
    ax.bar(x + w / 2, [r["speedup_superlu"] for r in rows], w, label="skfem_peel superlu")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_yscale("log")
    ax.set_xticks(x)
    ax.set_xticklabels([f"{r['scene']}\n(N={r['members']})" for r in rows], fontsize=6)
    ax.set_ylabel("speed-up over the per-element loop\n(total run time)")
    ax.legend(loc="upper left")
    ax.grid(True, axis="y", which="both", lw=0.3, alpha=0.5)
    return [save(fig, outdir / "speedup.png", dpi)]


def draw(res, figdir, dpi):
    """Every figure of the studies in ``res``: ``{stem: path}``."""
    import matplotlib
    figs = {}
    with matplotlib.rc_context(RC):
        for key, fn in (("workprec", fig_workprec), ("scaling", fig_scaling),
                        ("speedup", fig_speedup)):
            if key in res:
                figs.update((p.stem, p) for p in fn(res[key], figdir, dpi))
    return figs
