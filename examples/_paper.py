"""Helpers shared by the examples of Özdemir (2017), Sect. 4.

Imported by ``double_peel.py``, ``staple_pin.py`` and
``random_orientation.py`` (and by ``tests/test_paper.py``).  Makes the
package importable from a source checkout, holds the PNG resolution
(:data:`DPI`; the figures come from ``skfem_peel.plot``) and the measurements
(pull force, peel onsets, kinks) the examples and the tests share.
"""
import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
try:                                            # a source checkout, not installed
    import skfem_peel  # noqa: F401
except ImportError:                             # pragma: no cover - depends on setup
    sys.path.insert(0, str(ROOT))

import numpy as np
from scipy.optimize import brentq

import skfem_peel as sp
from skfem_peel.vtk import write_vtk

#: Resolution of the PNGs (``--dpi``).
DPI = 90

#: Table 2 material data; A and b are not in the paper (unit thickness and width).
E, J, A, B = 3.0, 0.01, 1.0, 1.0


def v_limit(E=E, J=J, A=A, b=B):
    """Limit state of a symmetric V pulled perpendicular (notes, reference 4,
    paper form): ``(theta* in degrees, total force F*)``."""
    g = J * b / (E * A)
    c = brentq(lambda c: -np.log(c) * (1 / c - c + 0.5 * c * np.log(c)) - g,
               0.5, 1 - 1e-12, xtol=1e-15)
    return float(np.degrees(np.arccos(c))), float(2 * E * A * (-np.log(c)) * c
                                                  * np.sin(np.arccos(c)))


def pull_force(result, node, direction):
    """Reaction at ``node`` along the unit pull ``direction``, ``(n+1,)``."""
    d = np.asarray(direction, float)
    return result.reaction(node) @ (d / np.linalg.norm(d))


def pull_displacement(result, node, direction):
    """Displacement of ``node`` along the unit pull ``direction``, ``(n+1,)``."""
    d = np.asarray(direction, float)
    return result.displacement(node) @ (d / np.linalg.norm(d))


def onsets(u, lp):
    """Displacement of the first increment in which each column of ``lp``
    (peel lengths, ``(n+1, k)``) is positive; NaN if it never peels."""
    lp = np.atleast_2d(np.asarray(lp).T).T
    on = lp > 0
    return np.where(on.any(axis=0), u[np.argmax(on, axis=0)], np.nan)


def kinks(u, F, ratio=0.5, floor=0.1):
    """Displacements where the force-displacement slope drops abruptly.

    A kink is an increment whose slope falls below ``ratio`` times the slope
    of the increment before, that one being at least ``floor`` times the mean
    slope ``F_max / u(F_max)``; neighbouring hits count once.  A true slope
    discontinuity stays one hit under refinement, a smooth bend spreads over
    more increments and drops out.
    """
    s = np.diff(F) / np.diff(u)
    top = int(np.argmax(F >= 0.999 * np.max(F)))
    mean = np.max(F) / u[max(top, 1)]
    hit = np.nonzero((s[1:] < ratio * s[:-1]) & (s[:-1] > floor * mean))[0]
    if hit.size == 0:
        return np.zeros(0)
    first = hit[np.concatenate(([True], np.diff(hit) > 1))]
    return u[first + 1]


def pair_columns(n_pairs):
    """Columns of the two laterals of each pair in ``peel_length`` (the
    staple-pin builder adds all ``+y`` laterals, then all ``-y`` ones)."""
    k = np.arange(n_pairs)
    return np.stack((k, k + n_pairs))


def pair_peel(result, n_pairs):
    """Larger peel length of the two laterals of each pair, ``(n+1, n_pairs)``."""
    lp = result.peel_length
    return np.maximum(*(lp[:, c] for c in pair_columns(n_pairs)))


def staple_pin_peel_directions(**kw):
    """Staple pin whose laterals stay along +-y while only their peeling
    directions ``n_p`` are turned at random: ``build.staple_pin(orientation=
    "random_peel")`` (the second reading of the paper's "random in-plane
    peeling directions"; ``orientation="random"`` turns strip and ``n_p``
    together, with the same angles)."""
    from skfem_peel.build import staple_pin

    kw.pop("orientation", None)
    return staple_pin(orientation="random_peel", **kw)


# -- output ---------------------------------------------------------------------
def parser(name, doc, increments):
    """Argument parser with ``-o OUTDIR`` (default ``out/<name>``) and
    ``-n INCREMENTS``."""
    p = argparse.ArgumentParser(prog=f"{name}.py", description=doc.strip().split("\n\n")[0])
    p.add_argument("-o", "--out", default=str(Path("out") / name),
                   help=f"output folder (default: out/{name})")
    p.add_argument("-n", "--increments", type=int, default=increments,
                   help=f"load increments per run (default: {increments})")
    p.add_argument("--dpi", type=int, default=DPI, help=f"PNG resolution (default: {DPI})")
    return p


def series(result, out_dir, name):
    """ParaView series ``<out_dir>/<name>/peel.pvd`` (all increments)."""
    return write_vtk(result, Path(out_dir) / name / "peel")


def solve(scene, increments, **kw):
    """``skfem_peel.solve`` that raises if the run did not complete."""
    res = sp.solve(scene, increments=increments, **kw)
    if not res.ok:
        raise RuntimeError(f"solve stopped: {res.status}: {res.message}")
    return res
