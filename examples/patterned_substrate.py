"""Peeling across a patterned substrate: stripes of weak and strong adhesion.

    python examples/patterned_substrate.py [-o out/patterned_substrate]

A strip pulled vertically peels steadily over the weak stripes and is pinned
at every boundary to a strong one until the force reaches the strong-adhesion
level: a stick-slip force history.  Writes ``patterned.png`` and the series.
"""
import os
import sys

import skfem_peel as sp
from _common import output_dir
from skfem_peel.adhesion import stripes
from skfem_peel.plot import figure, save


def run(increments=300):
    s = sp.Scene()
    j = s.add_node([0.0, 0.0, 10.0], name="junction")
    s.add_peeling_strip(j, [-2.0, 0, 0], [-1.0, 0, 0], E=3.0, A=1.0, b=1.0,
                        J=stripes(period=4.0, J_weak=0.01, J_strong=0.05), name="strip")
    s.prescribe(j, [0.0, 0.0, 60.0])
    return sp.solve(s, increments=increments), j


def plot(res, j, path):
    fig, (a1, a2) = figure(1, 2, size=(10, 4), layout="tight")
    u = res.displacement(j)[:, 2]
    a1.plot(u, res.reaction(j)[:, 2])
    a1.set_xlabel("displacement [mm]")
    a1.set_ylabel("force [N]")
    a2.plot(u, res.peel_length[:, 0])
    a2.set_xlabel("displacement [mm]")
    a2.set_ylabel("peel length l_p [mm] (stripes 2 mm weak / 2 mm strong)")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    save(fig, path, dpi=90)


def main(argv=None):
    out = output_dir("patterned_substrate", __doc__, argv)
    res, j = run()
    res.write_vtk(os.path.join(out, "strip"))
    plot(res, j, os.path.join(out, "patterned.png"))
    print(f"{res.status}; l_p = {res.peel_length[-1, 0]:.3f} mm; wrote {out}/patterned.png")
    return 0 if res.ok else 1


if __name__ == "__main__":
    sys.exit(main())
