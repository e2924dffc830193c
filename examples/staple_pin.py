"""Staple-pin anchorage, Özdemir (2017) Sect. 4.2, Table 2 bottom, Fig. 8-11.

Six V pairs of lateral strips (l = 1, E_lateral = 3, J = 0.01) branch off a
backbone through junctions J1..J6 spaced s = 15; J1 is pulled perpendicular
to the substrate by Delta = 50.  BC I holds x and y of J2..J6, BC II leaves
them free; the contrast c = E_backbone / E_lateral is 1, 10 or 100.  The
paper's Fig. 8-9 are not in its text: the geometry is the reading of the
formulation notes (``skfem_peel.build.staple_pin``), with b = 1, A = 1 and an
initial lateral angle theta0 = 1 deg (``docs/paper-reproduction.md``).

Writes ``fig10.png`` (force-displacement: backbone stiffness; BC I vs
BC II), ``fig11.png`` (deformed shapes, peeled parts red, c = 100 and c = 1)
with 3-D renders ``fig11_c100_3d.png`` and ``fig11_c1_3d.png``, a ParaView
series per run (``c<c>_bc<BC>/peel.pvd``) and ``numbers.json``.  With
``--studies`` also the theta0 sensitivity, the convergence check (doubled
increments) and the backbone-area sensitivity of the c = 1 case.

    python examples/staple_pin.py [-o OUTDIR] [-n INCREMENTS] [--studies]
"""
import json
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import _paper  # noqa: E402
from skfem_peel.build import staple_pin  # noqa: E402
from skfem_peel.plot import figure, save  # noqa: E402

CONTRASTS = (1, 10, 100)
BCS = ("I", "II")
N_PAIRS = 6
THETA0 = 1.0


def run(contrast=10, bc="I", increments=200, theta0=THETA0, store="full", builder=None,
        **kw):
    """Solve one staple pin (``tension_only="slack"``); returns a dict with
    ``u`` (J1 displacement along the pull), ``force`` (reaction along the
    pull: the z component for alpha = 90 deg), ``pairs`` (peel length of each
    pair, the larger of its two laterals) and ``onset`` (displacement at which
    each pair starts peeling)."""
    build = staple_pin if builder is None else builder
    scene, info = build(n_pairs=N_PAIRS, contrast=contrast, bc=bc, theta0=theta0, **kw)
    # the backbone runs just above the substrate: junctions pulled down by
    # their laterals rest on it (frictionless contact) instead of crossing it
    res = _paper.solve(scene, increments, tension_only="slack", substrate="contact",
                       store=store)
    node, d = info["loaded"], info["displacement"]
    u = _paper.pull_displacement(res, node, d)
    pairs = _paper.pair_peel(res, N_PAIRS)
    return dict(contrast=contrast, bc=bc, theta0=theta0, result=res, info=info, u=u,
                force=_paper.pull_force(res, node, d), pairs=pairs,
                onset=_paper.onsets(u, pairs))


def run_all(increments=200, contrasts=CONTRASTS, bcs=BCS, **kw):
    """``{(contrast, bc): run(...)}`` for every combination."""
    return {(c, bc): run(c, bc, increments, **kw) for c in contrasts for bc in bcs}


def measure(r):
    """Numbers of one run: peak force, plateaus, kinks, peeled pairs, ..."""
    _, F_s = _paper.v_limit()
    u, F, res = r["u"], r["force"], r["result"]
    on = r["onset"]
    idx = [int(np.argmax(u >= x)) for x in on if np.isfinite(x)]
    s = np.diff(F) / np.diff(u)
    mean = F.max() / u[max(int(np.argmax(F >= 0.999 * F.max())), 1)]
    flat = [float(s[a:b].min() / mean) for a, b in zip(idx[:-1], idx[1:]) if b > a]
    out = dict(contrast=r["contrast"], bc=r["bc"], theta0=r["theta0"],
               increments=res.n_increments, peak=float(F.max()),
               u_peak=float(u[np.argmax(F)]), force_end=float(F[-1]),
               onset=on.tolist(), level_at_onset=(F[idx] / F_s).tolist(),
               plateau_min_slope=flat, kinks=_paper.kinks(u, F).tolist(),
               pairs_peeling_end=int(np.sum(r["pairs"][-1] > 0)),
               peel_end=r["pairs"][-1].tolist())
    if res.store == "full":
        x = res.positions[-1]
        out.update(junction_z_end=x[2, r["info"]["junctions"]].tolist(),
                   backbone_stretch_end=res.elastic_stretch[-1][:N_PAIRS - 1].tolist(),
                   min_stretch=float(res.elastic_stretch.min()),
                   slack_seen=bool(res.slack.any()))
    return out


def drops(runs):
    """BC II peak drop relative to BC I, percent, per contrast."""
    cs = sorted({c for c, _ in runs})
    return {c: 100.0 * (1.0 - runs[c, "II"]["force"].max() / runs[c, "I"]["force"].max())
            for c in cs if (c, "I") in runs and (c, "II") in runs}


# -- figures -------------------------------------------------------------------
def plot_fig10(runs, path):
    """Fig. 10 like: top BC I for each contrast; bottom BC I vs BC II."""
    _, F_s = _paper.v_limit()
    fig, ax = figure(2, 1, size=(6.4, 7.0), squeeze=False)
    top, bot = ax[:, 0]
    for k in range(1, N_PAIRS + 1):
        for a in (top, bot):
            a.axhline(k * F_s, color="0.85", lw=0.8, zorder=0)
    cs = sorted({c for c, _ in runs})
    for i, c in enumerate(cs):
        r = runs[c, "I"]
        top.plot(r["u"], r["force"], color=f"C{i}", lw=1.3, label=f"c = {c}")
        bot.plot(r["u"], r["force"], color=f"C{i}", lw=1.3, label=f"c = {c}, BC I")
        if (c, "II") in runs:
            r = runs[c, "II"]
            bot.plot(r["u"], r["force"], color=f"C{i}", lw=1.3, ls="--",
                     label=f"c = {c}, BC II")
    top.set_title(r"BC I: effect of backbone stiffness (grey: $k F^*$, k = 1..6)",
                  fontsize=9)
    bot.set_title("effect of boundary conditions (solid BC I, dashed BC II)", fontsize=9)
    for a in (top, bot):
        a.set_xlabel("displacement of J1 (mm)")
        a.set_ylabel("pull force at J1 (N)")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, loc="lower right", ncol=2 if a is bot else 1)
    return save(fig, path, _paper.DPI)


def _snapshot(result, row):
    """Element lines and peeled-part lines of one stored increment (the
    ParaView series' own geometry, ``skfem_peel.vtk.series_arrays``)."""
    from skfem_peel.vtk import series_arrays

    arr = series_arrays(result, [row])
    pts = arr["points"][0]
    lines = [c[1] for c in arr["cells"] if c[0] == "line"]
    return pts, lines[0], lines[1] if len(lines) > 1 else np.zeros((0, 2), int)


def _draw(a, pts, lines, peeled, i, j):
    """Draw element lines black, peeled parts red, projected on axes i, j."""
    from matplotlib.collections import LineCollection

    a.add_collection(LineCollection(pts[lines][:, :, [i, j]], colors="k", lw=0.8))
    seg = pts[peeled][:, :, [i, j]]
    keep = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1) > 1e-9
    a.add_collection(LineCollection(seg[keep], colors="red", lw=2.2, alpha=0.8))
    a.autoscale()


def plot_fig11(runs, path, contrasts=(100, 1), bc="I", at=(10.0, 20.0, 35.0, 50.0),
               plans=(20.0, 50.0)):
    """Fig. 11 like: per contrast a side view (x-z) of the backbone at the
    displacements ``at`` and top views (x-y) at ``plans``, peeled parts red."""
    fig, ax = figure(len(contrasts), 1 + len(plans), squeeze=False,
                     size=(4.0 * (1 + len(plans)), 3.2 * len(contrasts)))
    for row, c in enumerate(contrasts):
        r = runs[c, bc]
        jn = r["info"]["junctions"]
        side = ax[row, 0]
        for k, d in enumerate(at):
            inc = int(np.argmin(np.abs(r["u"] - d)))
            pts = _snapshot(r["result"], inc)[0]
            side.plot(pts[jn, 0], pts[jn, 2], "o-", ms=3, color=f"C{k}",
                      label=f"u = {r['u'][inc]:.0f}")
        side.set_title(f"c = {c}, BC {bc}: backbone J1..J6, side view", fontsize=9)
        side.set_xlabel("x (mm)")
        side.set_ylabel("z (mm)")
        side.legend(fontsize=7)
        for plan, d in zip(ax[row, 1:], plans):
            inc = int(np.argmin(np.abs(r["u"] - d)))
            pts, lines, peeled = _snapshot(r["result"], inc)
            _draw(plan, pts, lines, peeled, 0, 1)
            plan.plot(pts[jn, 0], pts[jn, 1], "ko", ms=3)
            plan.set_title(f"c = {c}: top view, u = {r['u'][inc]:.0f}, "
                           f"{int(np.sum(r['pairs'][inc] > 0))} pairs peeling", fontsize=9)
            plan.set_xlabel("x (mm)")
            plan.set_ylabel("y (mm)  (red: peeled)")
        for a in ax[row]:
            a.grid(True, alpha=0.3)
    return save(fig, path, _paper.DPI)


def render_3d(pvd, path, size=(640, 480)):
    """3-D snapshot of the last increment of a series through
    ``skfem_peel.render.render_series``, copied to ``path``."""
    from skfem_peel.render import render_series

    png = render_series(pvd, [-1], out_dir=Path(pvd).parent / "render", size=size)[0]
    return Path(shutil.copyfile(png, path))


# -- studies -------------------------------------------------------------------
def theta0_study(values=(0.5, 1.0, 2.0, 5.0), increments=100, contrasts=CONTRASTS):
    """Peaks, BC II drops and onsets for each initial lateral angle."""
    out = {}
    for th in values:
        runs = run_all(increments, contrasts, theta0=th, store="history")
        out[th] = dict(drop=drops(runs), **{f"c{c}_bc{bc}": measure(r)
                                            for (c, bc), r in runs.items()})
    return out


def convergence(increments=200, contrasts=CONTRASTS):
    """Largest change of peak force, drop and onsets between ``increments``
    and ``2 increments``."""
    a = run_all(increments, contrasts, store="history")
    b = run_all(2 * increments, contrasts, store="history")
    out = {}
    for key in a:
        ma, mb = measure(a[key]), measure(b[key])
        out[f"c{key[0]}_bc{key[1]}"] = dict(
            peak=(ma["peak"], mb["peak"]), peak_rel_change=abs(mb["peak"] / ma["peak"] - 1),
            onset_max_change=float(np.nanmax(np.abs(np.subtract(ma["onset"], mb["onset"])))),
            step=50.0 / increments)
    da, db = drops(a), drops(b)
    out["drop"] = {c: (da[c], db[c]) for c in da}
    return out


def backbone_area_study(values=(0.1, 0.25, 0.5, 1.0, 2.0), increments=100):
    """c = 1, BC I: pairs peeling at Delta = 50 for backbone areas A_b / A."""
    out = {}
    for ab in values:
        r = run(1, "I", increments, A_backbone=ab * _paper.A, store="history")
        out[ab] = dict(pairs_peeling_end=int(np.sum(r["pairs"][-1] > 0)),
                       onset=r["onset"].tolist())
    return out


def main(argv=None):
    p = _paper.parser("staple_pin", __doc__, 200)
    p.add_argument("--studies", action="store_true",
                   help="also theta0 sensitivity, convergence and backbone-area studies")
    args = p.parse_args(argv)
    _paper.DPI = args.dpi
    out = Path(args.out)
    runs = run_all(args.increments)
    numbers = dict(F_limit=_paper.v_limit()[1], runs={}, drop=drops(runs))
    for (c, bc), r in runs.items():
        name = f"c{c}_bc{bc}"
        pvd = _paper.series(r["result"], out, name)
        numbers["runs"][name] = m = measure(r)
        print(f"c = {c:3d} BC {bc:2s}: peak {m['peak']:.5f} at u = {m['u_peak']:.2f}, "
              f"onsets {np.round(m['onset'], 2).tolist()}, {len(m['kinks'])} kinks  "
              f"-> {pvd}")
    for c, d in numbers["drop"].items():
        print(f"c = {c:3d}: BC II peak is {d:.2f} % below BC I")
    figs = [plot_fig10(runs, out / "fig10.png"), plot_fig11(runs, out / "fig11.png")]
    for c in (100, 1):
        figs.append(render_3d(out / f"c{c}_bcI" / "peel.pvd", out / f"fig11_c{c}_3d.png"))
    if args.studies:
        numbers["theta0"] = theta0_study()
        numbers["convergence"] = convergence(args.increments)
        numbers["backbone_area"] = backbone_area_study()
        print(json.dumps({k: numbers[k] for k in ("convergence", "backbone_area")},
                         indent=1))
    (out / "numbers.json").write_text(json.dumps(numbers, indent=1, default=float))
    print("figures:", ", ".join(str(f) for f in figs))
    return numbers


if __name__ == "__main__":
    main()
