"""PNG snapshots of a written ParaView series with pyvista, off-screen.

Members are tubes coloured by a cell array (axial force by default), the
peeled parts are red tubes drawn over them, current fronts black spheres,
attachment points (reference fronts) grey spheres, the substrate a light
plane.  Files are read with meshio; pyvista only draws.  On Linux without a
display, ``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` is set (unless the
user set it) so that rendering needs no X server.
"""
import os
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .errors import show
from .vtk import KIND_ATTACHMENT, KIND_ELEMENT, KIND_FRONT, KIND_PEELED, read_mesh

#: Colour-bar titles and the quantity of each cell array (for its unit).
LABELS = {"axial_force": ("axial force", "force"),
          "cauchy_stress": ("Cauchy stress", "stress"),
          "elastic_stretch": ("elastic stretch", None),
          "peel_length": ("peel length l_p", "length"),
          "peel_function": ("peel function phi", "force"),
          "state": ("state", None), "strip_id": ("strip id", None)}


def _title(scalar, field):
    """Colour-bar title with the unit from the ``.vtu`` field data, if any."""
    from .units import from_codes, label

    units = {q: from_codes(field[f"{q}_unit"]) for q in ("length", "force")
             if f"{q}_unit" in field}
    text, quantity = LABELS.get(scalar, (scalar, None))
    return label(text, quantity, units)
PEELED_RGB = (0.84, 0.08, 0.08)
#: Allowed image sizes (pixels per side).
MIN_SIZE, MAX_SIZE = 16, 8192


def headless():
    """Select EGL off-screen rendering when no display is present (Linux)."""
    if (sys.platform.startswith("linux") and not os.environ.get("DISPLAY")
            and not os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def read_series(pvd):
    """``[(increment, time, vtu path), ...]`` listed in a ``.pvd``."""
    pvd = Path(pvd)
    try:
        root = ET.parse(pvd).getroot()
    except FileNotFoundError:
        raise FileNotFoundError(f"{pvd}: no such file") from None
    except (ET.ParseError, OSError) as exc:
        raise ValueError(f"{pvd}: not a readable .pvd series ({exc})") from None
    out = []
    for ds in root.iter("DataSet"):
        try:
            f = pvd.parent / ds.attrib["file"]
            t = float(ds.attrib["timestep"])
        except (KeyError, ValueError) as exc:
            raise ValueError(f"{pvd}: a DataSet entry without a valid file and timestep "
                             f"({exc})") from None
        m = re.search(r"(\d+)$", f.stem)
        out.append((int(m.group(1)) if m else len(out), t, f))
    if not out:
        raise ValueError(f"{pvd}: the series lists no files")
    return out


def find_series(run_dir):
    """The ``.pvd`` of a run directory (``status.json``'s ``series``, else the
    only ``.pvd`` there)."""
    run_dir = Path(run_dir)
    if run_dir.suffix == ".pvd":
        return run_dir
    try:
        from .history import read_status
        s = read_status(run_dir).get("series")
        if s and (run_dir / s).exists():
            return run_dir / s
    except (OSError, ValueError):
        pass
    found = sorted(run_dir.glob("*.pvd"))
    if len(found) != 1:
        raise FileNotFoundError(f"{run_dir}: expected one .pvd series, found "
                                f"{len(found)}" + (f" ({', '.join(p.name for p in found)})"
                                                   if found else ""))
    return found[0]


def select(series, increments):
    """Entries of ``series`` for increment numbers (negative: from the end of
    the series; None: the last one)."""
    if increments is None:
        return [series[-1]]
    if len(increments) == 0:
        raise ValueError("no increments chosen")
    by_inc = {s[0]: s for s in series}
    out = []
    for k in increments:
        k = int(k)
        if k < 0:
            if -k > len(series):
                raise ValueError(f"increment {k}: the series has only {len(series)} files")
            out.append(series[k])
        elif k in by_inc:
            out.append(by_inc[k])
        else:
            raise ValueError(f"increment {k} is not in the series (it holds "
                             f"{series[0][0]}..{series[-1][0]}, {len(series)} files)")
    seen, uniq = set(), []
    for s in out:
        if s[0] not in seen:
            seen.add(s[0])
            uniq.append(s)
    return uniq


def _frame(path):
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: listed in the series but missing")
    try:
        m = read_mesh(path, file_format="vtu")
    except ValueError as exc:
        raise ValueError(str(exc).replace("mesh file", ".vtu file")) from None
    if not any(c.type == "line" for c in m.cells) or "cell_kind" not in m.cell_data:
        raise ValueError(f"{path}: not a skfem-peel .vtu file (no line cells with "
                         "cell_kind)")
    lines = np.vstack([c.data for c in m.cells if c.type == "line"])
    verts = np.concatenate([c.data[:, 0] for c in m.cells if c.type == "vertex"]
                           or [np.zeros(0, int)])
    cd = {k: np.concatenate(v) for k, v in m.cell_data.items()}
    nl = lines.shape[0]
    return dict(points=m.points, lines=lines, verts=verts, nl=nl,
                line_data={k: v[:nl] for k, v in cd.items()},
                vert_data={k: v[nl:] for k, v in cd.items()},
                field={k: np.ravel(v) for k, v in m.field_data.items()})


def _basis(normal):
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    e1 = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = e1 - np.dot(e1, n) * n
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1), n


def render_series(pvd, increments=None, out_dir=None, scalar="axial_force",
                  size=(1280, 960)):
    """Write one PNG per chosen increment of the series ``pvd``; returns the
    paths (``<out_dir>/<series>_NNNN.png``, default ``out_dir`` = ``render/``
    next to the ``.pvd``)."""
    pvd = Path(pvd)
    if (len(size) != 2 or any(isinstance(v, bool) or not isinstance(v, (int, np.integer))
                              or not MIN_SIZE <= v <= MAX_SIZE for v in size)):
        raise ValueError(f"size {show(tuple(size))}: expected two integers (width, "
                         f"height) from {MIN_SIZE} to {MAX_SIZE} pixels")
    chosen = select(read_series(pvd), increments)
    out_dir = Path(out_dir) if out_dir is not None else pvd.parent / "render"
    frames = [_frame(f) for _, _, f in chosen]
    if scalar not in frames[0]["line_data"]:
        raise ValueError(f"no cell array '{scalar}' in {chosen[0][2].name}; choose one "
                         f"of {', '.join(sorted(frames[0]['line_data']))}")
    headless()
    import pyvista as pv

    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{out_dir}: cannot create the output directory "
                         f"({exc.strerror or exc})") from None
    vals = np.concatenate([f["line_data"][scalar][f["line_data"]["cell_kind"] == KIND_ELEMENT]
                           for f in frames]).astype(float)
    vals = vals[np.isfinite(vals)]
    clim = [float(vals.min()), float(vals.max())] if vals.size else [0.0, 1.0]
    if clim[1] <= clim[0]:
        clim = [clim[0], clim[0] + 1.0]
    stem = pvd.stem
    paths = []
    for (inc, t, _), f in zip(chosen, frames):
        pts = f["points"]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        diag = float(np.linalg.norm(hi - lo)) or 1.0
        r = 0.004 * diag
        fd = f["field"]
        e1, e2, n = _basis(fd.get("substrate_normal", [0.0, 0.0, 1.0]))
        center = 0.5 * (lo + hi)
        foot = center - np.dot(center - fd.get("substrate_point", np.zeros(3)), n) * n
        extent = max(np.ptp(pts @ e1), np.ptp(pts @ e2)) + 0.2 * diag
        pl = pv.Plotter(off_screen=True, window_size=list(size))
        pl.set_background("white")
        pl.add_mesh(pv.Plane(center=foot, direction=n, i_size=extent, j_size=extent,
                             i_resolution=1, j_resolution=1),
                    color=(0.86, 0.86, 0.83), opacity=0.6)
        kind = f["line_data"]["cell_kind"]
        el = kind == KIND_ELEMENT
        tubes = _tubes(pv, f["points"], f["lines"][el], r,
                       {scalar: f["line_data"][scalar][el].astype(float)})
        if tubes is not None:
            pl.add_mesh(tubes, scalars=scalar, cmap="viridis", clim=clim,
                        scalar_bar_args=dict(title=_title(scalar, f["field"]),
                                             color="black", fmt="%.3g",
                                             position_x=0.3, position_y=0.04,
                                             width=0.4, height=0.06))
        pp = f["lines"][kind == KIND_PEELED]
        seg = f["points"][pp[:, 1]] - f["points"][pp[:, 0]]
        pp = pp[np.linalg.norm(seg, axis=1) > 1e-9 * diag]
        peeled = _tubes(pv, f["points"], pp, 1.4 * r, {})
        if peeled is not None:
            pl.add_mesh(peeled, color=PEELED_RGB, opacity=0.6)
        vk = f["vert_data"].get("cell_kind", np.zeros(0))
        for k, rgb, rad in ((KIND_ATTACHMENT, (0.55, 0.55, 0.55), 2.0 * r),
                            (KIND_FRONT, (0.05, 0.05, 0.05), 2.6 * r)):
            ids = f["verts"][vk == k]
            if ids.size:
                pl.add_mesh(pv.PolyData(f["points"][ids]).glyph(
                    geom=pv.Sphere(radius=rad), scale=False, orient=False), color=rgb)
        fld = f["field"]
        text = f"increment {inc}   t = {t:.4g}"
        if "load_displacement" in fld:
            text += (f"   load point: displacement {float(fld['load_displacement'][0]):.4g}"
                     f", reaction {float(fld['load_reaction'][0]):.4g}")
        pl.add_text(text, position="upper_left", font_size=11, color="black")
        pl.add_text("red: peeled length", position="lower_left", font_size=9,
                    color=PEELED_RGB)
        view = 0.3 * e1 - 1.0 * e2 + 0.3 * n
        pl.camera.focal_point = tuple(center)
        pl.camera.position = tuple(center + view / np.linalg.norm(view) * 3 * diag)
        pl.camera.up = tuple(n)
        pl.reset_camera(bounds=(lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]))
        pl.camera.zoom(1.25)
        path = out_dir / f"{stem}_{inc:04d}.png"
        pl.screenshot(str(path))
        pl.close()
        paths.append(path)
    return paths


def _tubes(pv, points, lines, radius, cell_data):
    if lines.shape[0] == 0:
        return None
    used, inv = np.unique(lines.ravel(), return_inverse=True)
    conn = inv.reshape(-1, 2)
    poly = pv.PolyData(np.asarray(points[used], float),
                       lines=np.column_stack((np.full(len(conn), 2), conn)).ravel())
    for k, v in cell_data.items():
        poly.cell_data[k] = v
    return poly.tube(radius=radius, n_sides=20, capping=True)
