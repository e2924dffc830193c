"""Complete detachment: a staple pin whose laterals are bonded over 5 mm only.

    python examples/detachment.py [-o out/detachment]

The pairs come off one after the other (each event located inside its
increment) until the force is zero.  Writes ``detachment.png`` and the
ParaView series (state 3 = detached).
"""
import os
import sys


import skfem_peel as sp
from _common import output_dir
from skfem_peel.build import staple_pin
from skfem_peel.plot import figure, save


def run(increments=100):
    scene, info = staple_pin(contrast=10.0, bc="I", bonded_length=5.0)
    return sp.solve(scene, increments=increments, tension_only="slack"), info


def plot(res, info, path):
    u = res.displacement(info["loaded"])[:, 2]
    F = res.reaction(info["loaded"])[:, 2]
    fig, ax = figure(size=(6, 4), layout="tight")
    ax.plot(u, F, "-", label="force")
    for e in res.detachments:
        ax.axvline(e["displacement"][2], color="r", lw=0.6, alpha=0.5)
    ax.set_xlabel("prescribed displacement of J1 [mm]")
    ax.set_ylabel("force [N]")
    ax.set_title("staple pin, bonded length 5 mm: red = detachment events")
    ax.grid(alpha=0.3)
    save(fig, path, dpi=90)


def main(argv=None):
    out = output_dir("detachment", __doc__, argv)
    res, info = run()
    for e in res.detachments:
        print(f"{res.model.strip_names[e['strip']]:>10s} detached at u = "
              f"{e['displacement'][2]:.6f} mm (increment {e['increment']})")
    res.write_vtk(os.path.join(out, "staple_pin"))
    plot(res, info, os.path.join(out, "detachment.png"))
    print(f"{res.status}; final force {res.reaction(info['loaded'])[-1, 2]:.2e} N; "
          f"wrote {out}/detachment.png and staple_pin.pvd")
    return 0 if res.ok else 1


if __name__ == "__main__":
    sys.exit(main())
