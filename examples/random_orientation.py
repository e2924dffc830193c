"""Randomly oriented lateral strips, Özdemir (2017) Sect. 4.2, Fig. 12.

The staple pin of ``staple_pin.py`` (contrast c = 10 unless ``--contrast``)
with the in-plane directions of its 12 laterals turned by seeded uniform
random angles in [-45, 45] deg about +-y, lengths kept.  Two readings of the
paper's "random in-plane peeling directions":

* ``random`` (the formulation notes' reading, ``build.staple_pin(
  orientation="random")``): each lateral *and* its peeling direction turn;
* ``random-peel``: the laterals stay along +-y, only their peeling
  directions ``n_p`` turn (``_paper.staple_pin_peel_directions``).

Writes ``fig12.png`` (top: regular vs random under BC I; bottom: random
under BC I vs BC II), ``fig12_layout.png`` (top views at Delta = 50, peeled
parts red), a ParaView series per run and ``numbers.json``; ``--studies``
adds seeds 0..9 and the spread of the random angles.

    python examples/random_orientation.py [-o OUTDIR] [-n INCREMENTS] [--contrast C]
        [--seed S] [--studies]
"""
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import _paper  # noqa: E402
import staple_pin  # noqa: E402
from skfem_peel.plot import figure, save  # noqa: E402

READINGS = ("regular", "random", "random-peel")
CONTRAST, SEED, SPREAD = 10, 0, 45.0


def run(reading="random", bc="I", contrast=CONTRAST, seed=SEED, spread=SPREAD,
        increments=200, store="full"):
    """Solve one structure; returns :func:`staple_pin.run`'s dict."""
    if reading == "regular":
        return staple_pin.run(contrast, bc, increments, store=store)
    if reading == "random":
        return staple_pin.run(contrast, bc, increments, store=store, orientation="random",
                              seed=seed, spread=spread)
    if reading == "random-peel":
        return staple_pin.run(contrast, bc, increments, store=store, seed=seed,
                              spread=spread, builder=_paper.staple_pin_peel_directions)
    raise ValueError(f"reading must be one of {READINGS}, got {reading!r}")


def run_set(increments=200, contrast=CONTRAST, seed=SEED, spread=SPREAD, store="full"):
    """``{(reading, bc): run}``: regular under BC I and II, both random
    readings under BC I and BC II."""
    return {(rd, bc): run(rd, bc, contrast, seed, spread, increments, store)
            for rd in READINGS for bc in ("I", "II")}


def compare(runs):
    """The Fig. 12 numbers: peaks, their relative differences, kinks."""
    pk = {k: float(r["force"].max()) for k, r in runs.items()}
    reg = pk["regular", "I"]
    out = dict(peak={f"{rd}_bc{bc}": v for (rd, bc), v in pk.items()},
               kinks={f"{rd}_bc{bc}": len(_paper.kinks(r["u"], r["force"]))
                      for (rd, bc), r in runs.items()})
    for rd in ("random", "random-peel"):
        a, b = runs[rd, "I"], runs["regular", "I"]
        out[f"{rd}_vs_regular_bcI"] = dict(
            peak_rel_diff=pk[rd, "I"] / reg - 1,
            curve_max_abs_diff=float(np.max(np.abs(a["force"] - b["force"]))),
            u_peak=float(a["u"][np.argmax(a["force"])]))
        out[f"{rd}_bcII_drop_percent"] = 100 * (1 - pk[rd, "II"] / pk[rd, "I"])
    out["regular_bcII_drop_percent"] = 100 * (1 - pk["regular", "II"] / reg)
    return out


def plot_fig12(runs, path, contrast=CONTRAST, seed=SEED):
    """Fig. 12 like: top regular vs random (BC I), bottom random BC I vs II."""
    fig, ax = figure(2, 1, size=(6.4, 7.0), squeeze=False)
    top, bot = ax[:, 0]
    style = {"regular": ("k", "-", 2.4), "random": ("C0", "-", 1.3),
             "random-peel": ("C3", "-", 1.3)}
    label = {"regular": "regular", "random": "random (strip and $n_p$ turned)",
             "random-peel": "random-peel (only $n_p$ turned)"}
    for rd in READINGS:
        col, ls, lw = style[rd]
        r = runs[rd, "I"]
        top.plot(r["u"], r["force"], color=col, ls=ls, lw=lw, label=label[rd], alpha=0.9)
    for rd in ("random", "random-peel"):
        col = style[rd][0]
        for bc, ls in (("I", "-"), ("II", "--")):
            r = runs[rd, bc]
            bot.plot(r["u"], r["force"], color=col, ls=ls, lw=1.3,
                     label=f"{rd}, BC {bc}")
    top.set_title(f"BC I: regular vs random (c = {contrast}, seed {seed}); "
                  "'random' lies under 'regular'", fontsize=8)
    bot.set_title("random structures: BC I (solid) vs BC II (dashed)", fontsize=9)
    for a in (top, bot):
        a.set_xlabel("displacement of J1 (mm)")
        a.set_ylabel("pull force at J1 (N)")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, loc="lower right")
    return save(fig, path, _paper.DPI)


def plot_layout(runs, path, bc="I", at=50.0):
    """Top views at displacement ``at`` of the three structures, peeled red."""
    fig, ax = figure(1, 3, size=(11.0, 3.6), squeeze=False)
    for a, rd in zip(ax[0], READINGS):
        r = runs[rd, bc]
        inc = int(np.argmin(np.abs(r["u"] - at)))
        pts, lines, peeled = staple_pin._snapshot(r["result"], inc)
        staple_pin._draw(a, pts, lines, peeled, 0, 1)
        jn = r["info"]["junctions"]
        a.plot(pts[jn, 0], pts[jn, 1], "ko", ms=3)
        a.set_title(f"{rd}, BC {bc}, u = {r['u'][inc]:.0f} (red: peeled)", fontsize=9)
        a.set_xlabel("x (mm)")
        a.set_ylabel("y (mm)")
        a.set_aspect("equal", adjustable="datalim")
        a.grid(True, alpha=0.3)
    return save(fig, path, _paper.DPI)


def seed_study(seeds=range(10), increments=100, contrast=CONTRAST, spread=SPREAD):
    """Peaks (relative to the regular BC I peak), BC II drops and kinks of both
    random readings for several seeds.  A run that stops is retried once with
    twice the increments (``retried``), else its error is recorded."""
    reg = run("regular", "I", contrast, increments=increments, store="history")
    F_reg = float(reg["force"].max())
    out = {}
    for s in seeds:
        row = {}
        for rd in ("random", "random-peel"):
            for bc in ("I", "II"):
                key, n = f"{rd}_bc{bc}", increments
                for n in (increments, 2 * increments):
                    try:
                        r = run(rd, bc, contrast, s, spread, n, "history")
                        break
                    except RuntimeError as exc:
                        row[key] = dict(error=str(exc))
                else:
                    continue
                pk = float(r["force"].max())
                row[key] = dict(peak=pk, rel_to_regular_bcI=pk / F_reg - 1,
                                kinks=len(_paper.kinks(r["u"], r["force"])),
                                increments=n, retried=n != increments)
            a, b = row.get(f"{rd}_bcI", {}), row.get(f"{rd}_bcII", {})
            if "peak" in a and "peak" in b:
                row[f"{rd}_bcII_drop_percent"] = 100 * (1 - b["peak"] / a["peak"])
        out[int(s)] = row
    return out


def spread_study(spreads=(15.0, 30.0, 45.0, 90.0), increments=100, contrast=CONTRAST,
                 seed=SEED):
    """Kinks and BC I peak of the random-peel reading against the spread."""
    out = {}
    for sp_ in spreads:
        r = run("random-peel", "I", contrast, seed, sp_, increments, "history")
        out[sp_] = dict(kinks=len(_paper.kinks(r["u"], r["force"])),
                        peak=float(r["force"].max()))
    return out


def main(argv=None):
    p = _paper.parser("random_orientation", __doc__, 200)
    p.add_argument("--contrast", type=float, default=CONTRAST)
    p.add_argument("--seed", type=int, default=SEED)
    p.add_argument("--studies", action="store_true", help="also seeds 0..9 and spreads")
    args = p.parse_args(argv)
    _paper.DPI = args.dpi
    out = Path(args.out)
    c = int(args.contrast) if float(args.contrast).is_integer() else args.contrast
    runs = run_set(args.increments, c, args.seed)
    for (rd, bc), r in runs.items():
        _paper.series(r["result"], out, f"{rd}_bc{bc}")
    numbers = dict(contrast=c, seed=args.seed, spread=SPREAD, **compare(runs),
                   slack_seen={f"{rd}_bc{bc}": bool(r["result"].slack.any())
                               for (rd, bc), r in runs.items()})
    figs = [plot_fig12(runs, out / "fig12.png", c, args.seed),
            plot_layout(runs, out / "fig12_layout.png")]
    if args.studies:
        numbers["seeds"] = seed_study(contrast=c)
        numbers["spreads"] = spread_study(contrast=c, seed=args.seed)
    (out / "numbers.json").write_text(json.dumps(numbers, indent=1, default=float))
    for k, v in numbers["peak"].items():
        print(f"{k:18s} peak {v:.6f}  kinks {numbers['kinks'][k]}")
    for rd in ("random", "random-peel"):
        d = numbers[f"{rd}_vs_regular_bcI"]
        print(f"{rd}: BC I peak vs regular {d['peak_rel_diff']:+.2e} (relative), "
              f"BC II drop {numbers[f'{rd}_bcII_drop_percent']:.2f} %")
    print("figures:", ", ".join(str(f) for f in figs))
    return numbers


if __name__ == "__main__":
    main()
