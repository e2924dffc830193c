"""Load, unload, reload: peel fronts never heal (eq. 16), members go slack.

    python examples/cyclic_loading.py [-o out/cyclic_loading]

1. One strip peeled by a vertical pull, unloaded to half, reloaded past the old
   maximum: it unloads along the elastic line with ``l_p`` frozen, goes slack,
   and resumes peeling on the monotonic curve.
2. A stalk + three arms pulled, pushed back below the start (everything goes
   slack: the junction is a mechanism and stays put) and pulled again.
Writes ``cyclic.png`` and the ParaView series of both runs.
"""
import os
import sys

import numpy as np

import skfem_peel as sp
from _common import output_dir
from skfem_peel.plot import figure, save


def single_strip(increments=120):
    s = sp.Scene()
    j = s.add_node([0.0, 0.0, 10.0], name="junction")
    s.add_peeling_strip(j, [-2.0, 0, 0], [-1.0, 0, 0], E=3.0, A=1.0, b=1.0, J=0.01,
                        name="strip")
    s.prescribe(j, [3.0, 0.0, 30.0], history=[(0, 0), (1, 1), (1.5, 0.5), (2.5, 1.5)])
    return sp.solve(s, increments=increments, tension_only="slack"), j


def network(increments=120):
    s = sp.Scene()
    top = s.add_node([0.0, 0.0, 12.0], name="top")
    j = s.add_node([0.0, 0.0, 5.0], name="junction")
    s.add_strip(top, j, E=30.0, A=1.0, name="stalk")
    for k in range(3):
        d = [np.cos(2.1 * k), np.sin(2.1 * k), 0.0]
        s.add_peeling_strip(j, 3 * np.array(d), d, E=3.0, A=1.0, b=1.0, J=0.01,
                            name=f"arm{k}")
    s.prescribe(top, [1.0, 0.5, 8.0], history=[(0, 0), (1, 1), (2, -0.2), (3, 1.3)])
    return sp.solve(s, increments=increments, tension_only="slack"), top


def plot(runs, path):
    fig, axes = figure(1, 2, size=(10, 4), layout="tight")
    for ax, (title, res, node) in zip(axes, runs):
        u = res.displacement(node)
        d = u[-1] / np.linalg.norm(u[-1])
        ax.plot(u @ d, res.reaction(node) @ d, ".-", ms=3)
        ax.set_xlabel("displacement along the pull [mm]")
        ax.set_ylabel("force [N]")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    save(fig, path, dpi=90)


def main(argv=None):
    out = output_dir("cyclic_loading", __doc__, argv)
    r1, j = single_strip()
    r2, top = network()
    for name, r in (("strip", r1), ("network", r2)):
        print(f"{name}: {r.status}, {r.n_increments} increments, final l_p "
              f"{np.round(r.peel_length[-1], 4)}")
        r.write_vtk(os.path.join(out, name))
    plot([("one strip: load, unload, reload", r1, j),
          ("stalk + 3 arms: slack and taut again", r2, top)],
         os.path.join(out, "cyclic.png"))
    print(f"wrote {out}/cyclic.png, strip.pvd, network.pvd")
    return 0 if r1.ok and r2.ok else 1


if __name__ == "__main__":
    sys.exit(main())
