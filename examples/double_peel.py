"""Double peeling, Özdemir (2017) Sect. 4.1, Table 2 top, Fig. 4-7.

A V of two strips (E = 3, J = 0.01, arms of length 10; b = 1, A = 1, which
the paper does not give) peels from the substrate while its apex is pulled by
Delta: Case I (arms vertical, pulled up), Case II (arms flat, pulled up),
Case III (arms at 60 deg, pulled at 45 deg by 50 sqrt 2).  Writes per case a
figure like Fig. 5-7 (peel force and peel angles against the prescribed
displacement, the exact V limit of the formulation notes overlaid) and a
ParaView series.

    python examples/double_peel.py [-o OUTDIR] [-n INCREMENTS] [--case I|II|III|all]
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import _paper  # noqa: E402
from skfem_peel.build import double_peel  # noqa: E402
from skfem_peel.plot import figure, save  # noqa: E402

CASES = ("I", "II", "III")
#: Displacement range of the Case III inset (the elastic branch, Fig. 7 inset).
INSET_DELTA = 0.4


def run(case="I", increments=200, delta=None):
    """Solve one case; returns a dict of histories along the load path.

    ``u`` displacement of the apex along the pull, ``force`` reaction
    magnitude ``|R|``, ``pull`` reaction along the pull, ``angle`` peel angle
    of the left and right arm (deg, 0 = flat on the substrate), ``lp`` peel
    lengths, ``onset`` displacement at which each arm starts peeling.
    """
    scene, info = double_peel(case, delta=delta)
    res = _paper.solve(scene, increments)
    apex, d = info["apex"], info["displacement"]
    u = _paper.pull_displacement(res, apex, d)
    return dict(case=case, result=res, info=info, u=u,
                force=np.linalg.norm(res.reaction(apex), axis=1),
                pull=_paper.pull_force(res, apex, d), angle=res.peel_angle,
                lp=res.peel_length, onset=_paper.onsets(u, res.peel_length))


def summary(r):
    """The numbers the paper's text talks about, for one case."""
    theta_s, F_s = _paper.v_limit()
    return dict(case=r["case"], delta=float(r["u"][-1]), force_end=float(r["force"][-1]),
                pull_end=float(r["pull"][-1]), angle_end=r["angle"][-1].tolist(),
                onset=r["onset"].tolist(), F_limit=F_s, theta_limit=theta_s,
                force_gap_end=float(F_s - r["force"][-1]),
                angle_gap_end=(r["angle"][-1] - theta_s).tolist())


def plot_case(r, path, inset=None):
    """Fig. 5-7 like: force (left) and peel angles (right) against the
    prescribed displacement; ``inset`` a fine run of the elastic branch."""
    theta_s, F_s = _paper.v_limit()
    fig, ax = figure(1, 2, size=(9.0, 3.6), squeeze=False)
    a, b = ax[0]
    u, case = r["u"], r["case"]
    a.plot(u, r["force"], "-", color="C0", lw=1.5, label="peel force |F|")
    if case == "III":
        a.plot(u, r["pull"], "--", color="C0", lw=1.0, label="F along the pull")
    if case != "III":                       # the V limit is for symmetric pulls
        a.axhline(F_s, color="k", ls=":", lw=1,
                  label=f"V limit F* = {F_s:.5f} (notes, ref. 4)")
        b.axhline(theta_s, color="k", ls=":", lw=1,
                  label=rf"V limit $\theta^*$ = {theta_s:.3f}$^\circ$")
    if case == "III":
        left, right = r["angle"].T
        b.plot(u, left, "-", color="C1", label=r"$\theta_1$ (left arm)")
        b.plot(u, right, "-", color="C2", label=r"$\theta_2$ (right arm)")
    else:
        b.plot(u, r["angle"][:, 0], "-", color="C1", label=r"$\theta = \theta_1 = \theta_2$")
    for k, x in enumerate(r["onset"]):
        if np.isfinite(x) and case != "III":
            a.axvline(x, color="0.6", lw=0.8, ls="--",
                      label="peel onset" if k == 0 else None)
    if inset is not None:
        ins = a.inset_axes([0.45, 0.12, 0.52, 0.48])
        ins.plot(inset["u"], inset["force"], color="C0", lw=1.2)
        for x, col, nm in zip(inset["onset"], ("C1", "C2"), ("left", "right")):
            ins.axvline(x, color=col, lw=0.9, ls="--", label=f"{nm} arm peels")
        ins.set_xlim(0, inset["u"][-1])
        ins.tick_params(labelsize=7)
        ins.legend(fontsize=6, loc="upper left")
        ins.set_title("elastic branch", fontsize=7)
    a.set_xlabel("prescribed displacement (mm)")
    a.set_ylabel("peel force (N, b = 1 mm, A = 1 mm$^2$)")
    b.set_xlabel("prescribed displacement (mm)")
    b.set_ylabel("peel angle (deg)")
    for x in (a, b):
        x.grid(True, alpha=0.3)
        x.legend(fontsize=7, loc="upper left" if x is a and inset is not None else "best")
    fig.suptitle(f"Double peeling, Case {case} (Table 2 top)", fontsize=10)
    return save(fig, path, _paper.DPI)


def main(argv=None):
    p = _paper.parser("double_peel", __doc__, 200)
    p.add_argument("--case", default="all", choices=CASES + ("all",))
    args = p.parse_args(argv)
    _paper.DPI = args.dpi
    out = Path(args.out)
    cases = CASES if args.case == "all" else (args.case,)
    numbers = {}
    for case in cases:
        r = run(case, args.increments)
        inset = run(case, 200, delta=INSET_DELTA) if case == "III" else None
        pvd = _paper.series(r["result"], out, f"case_{case}")
        png = plot_case(r, out / f"case_{case}.png", inset)
        numbers[case] = s = summary(r)
        if inset is not None:
            s["onset_fine"] = inset["onset"].tolist()
        print(f"Case {case}: F(end) = {s['force_end']:.6f} (F* = {s['F_limit']:.6f}), "
              f"theta(end) = {np.round(s['angle_end'], 3).tolist()} deg "
              f"(theta* = {s['theta_limit']:.3f}), onset = "
              f"{np.round(s.get('onset_fine', s['onset']), 4).tolist()}\n"
              f"  -> {png}, {pvd}")
    return numbers


if __name__ == "__main__":
    main()
