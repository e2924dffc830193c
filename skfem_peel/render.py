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
TRACK_RGB = (0.95, 0.45, 0.35)
BONDED_RGB = (0.55, 0.35, 0.15)
FRONT_RGB = (0.05, 0.05, 0.05)
ATTACH_RGB = (0.55, 0.55, 0.55)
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
    nl = lines.shape[0]

    def blocks(kind):
        """Cell data of the blocks of one cell type, in file order (the
        refined peeled elements are a line block after the vertex blocks)."""
        return {k: np.concatenate([b for b, c in zip(v, m.cells) if c.type == kind]
                                  or [np.zeros(0)])
                for k, v in m.cell_data.items()}
    return dict(points=m.points, lines=lines, verts=verts, nl=nl,
                line_data=blocks("line"), vert_data=blocks("vertex"),
                field={k: np.ravel(v) for k, v in m.field_data.items()})


def _basis(normal):
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    e1 = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = e1 - np.dot(e1, n) * n
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1), n


def render_series(pvd, increments=None, out_dir=None, scalar="axial_force",
                  size=(1280, 960), gif=None, fps=5.0):
    """Write one PNG per chosen increment of the series ``pvd``; returns the
    paths (``<out_dir>/<series>_NNNN.png``, default ``out_dir`` = ``render/``
    next to the ``.pvd``).

    Every frame of a call shares one camera, one tube radius and one colour
    scale (fitted to all chosen frames), so snapshots compare.  ``gif`` (a
    path) also writes the frames as an animated GIF at ``fps`` frames per
    second (imageio, the ``render`` extra)."""
    pvd = Path(pvd)
    if (len(size) != 2 or any(isinstance(v, bool) or not isinstance(v, (int, np.integer))
                              or not MIN_SIZE <= v <= MAX_SIZE for v in size)):
        raise ValueError(f"size {show(tuple(size))}: expected two integers (width, "
                         f"height) from {MIN_SIZE} to {MAX_SIZE} pixels")
    if not (isinstance(fps, (int, float)) and 0.1 <= fps <= 60):
        raise ValueError(f"fps {show(fps)}: expected a number from 0.1 to 60")
    chosen = select(read_series(pvd), increments)
    out_dir = Path(out_dir) if out_dir is not None else pvd.parent / "render"
    frames = [_frame(f) for _, _, f in chosen]
    if scalar not in frames[0]["line_data"]:
        raise ValueError(f"no cell array '{scalar}' in {chosen[0][2].name}; choose one "
                         f"of {', '.join(sorted(frames[0]['line_data']))}")
    if gif is not None:
        try:
            import imageio
        except ImportError:
            raise ImportError("an animated GIF needs imageio (pip install imageio, or "
                              "the 'render' extra)") from None
    headless()
    import pyvista as pv

    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{out_dir}: cannot create the output directory "
                         f"({exc.strerror or exc})") from None
    view = _view(frames)
    view["clim"] = _clim(frames, scalar)
    stem = pvd.stem
    paths, images = [], []
    for (inc, t, _), f in zip(chosen, frames):
        pl = pv.Plotter(off_screen=True, window_size=list(size))
        _draw(pv, pl, f, scalar, view, inc, t)
        path = out_dir / f"{stem}_{inc:04d}.png"
        img = pl.screenshot(str(path), return_img=gif is not None)
        if gif is not None:
            images.append(img)
        pl.close()
        paths.append(path)
    if gif is not None:
        gif = Path(gif)
        imageio.mimsave(gif, images, duration=1.0 / fps, loop=0)
        paths.append(gif)
    return paths


#: Above this many members they are drawn as shaded lines, not tube meshes.
TUBE_LIMIT = 20000
LEGEND = (("peeled length", PEELED_RGB), ("peel track", TRACK_RGB),
          ("bonded remainder", BONDED_RGB), ("front", FRONT_RGB),
          ("attachment point", ATTACH_RGB))


def _view(frames):
    """What every frame shares: bounds, camera, tube radius, colour scale."""
    pts = np.vstack([f["points"] for f in frames])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    field = frames[0]["field"]
    n = np.asarray(field.get("substrate_normal", [0.0, 0.0, 1.0]), float)
    e1, e2, n = _basis(n)
    p0 = np.asarray(field.get("substrate_point", np.zeros(3)), float)
    # the substrate's extent: every front track and bonded remainder on it too
    ends = [pts]
    for f in frames:
        rem, d, fronts = _remainders(f)
        if fronts.size:
            ends.append(f["points"][fronts] + rem[:, None] * d)
    ext_pts = np.vstack(ends)
    lo, hi = np.minimum(lo, ext_pts.min(axis=0)), np.maximum(hi, ext_pts.max(axis=0))
    diag = float(np.linalg.norm(hi - lo)) or 1.0
    center = 0.5 * (lo + hi)
    foot = center - np.dot(center - p0, n) * n
    extent = max(np.ptp(ext_pts @ e1), np.ptp(ext_pts @ e2)) + 0.2 * diag
    return dict(lo=lo, hi=hi, diag=diag, center=center, foot=foot, extent=extent,
                e1=e1, e2=e2, n=n, r=0.004 * diag, clim=None, units=_units(field))


def _units(field):
    from .units import from_codes

    return {q: from_codes(field[f"{q}_unit"]) for q in ("length", "force")
            if f"{q}_unit" in field}


def _remainders(f):
    """Bonded remainder ahead of each front: lengths, directions, front points."""
    vk = f["vert_data"].get("cell_kind", np.zeros(0))
    sel = vk == KIND_FRONT
    fronts = f["verts"][sel]
    rem = f["vert_data"].get("bonded_remaining", np.full(vk.shape, np.nan))[sel]
    d = f["vert_data"].get("peel_direction", np.zeros((vk.size, 3)))[sel]
    ok = np.isfinite(rem) & (rem > 0)
    return rem[ok], d[ok], fronts[ok]


def _lines(pv, points, lines, radius, cell_data, many):
    if lines.shape[0] == 0:
        return None
    used, inv = np.unique(lines.ravel(), return_inverse=True)
    conn = inv.reshape(-1, 2)
    poly = pv.PolyData(np.asarray(points[used], float),
                       lines=np.column_stack((np.full(len(conn), 2), conn)).ravel())
    for k, v in cell_data.items():
        poly.cell_data[k] = v
    return poly if many else poly.tube(radius=radius, n_sides=16, capping=True)


def _draw(pv, pl, f, scalar, view, inc, t):
    from .units import label

    r, units = view["r"], view["units"]
    pl.set_background("white")
    pl.add_mesh(pv.Plane(center=view["foot"], direction=view["n"], i_size=view["extent"],
                         j_size=view["extent"], i_resolution=1, j_resolution=1),
                color=(0.86, 0.86, 0.83), opacity=0.6)
    kind = f["line_data"]["cell_kind"]
    el = kind == KIND_ELEMENT
    many = int(el.sum()) > TUBE_LIMIT
    members = _lines(pv, f["points"], f["lines"][el], r,
                     {scalar: f["line_data"][scalar][el].astype(float)}, many)
    style = dict(line_width=3, render_lines_as_tubes=True) if many else {}
    if members is not None:
        pl.add_mesh(members, scalars=scalar, cmap="viridis", clim=view["clim"],
                    scalar_bar_args=dict(title=_title(scalar, f["field"]), color="black",
                                         fmt="%.3g", position_x=0.3, position_y=0.04,
                                         width=0.4, height=0.06), **style)
    pp = f["lines"][kind == KIND_PEELED]
    seg = f["points"][pp[:, 1]] - f["points"][pp[:, 0]] if len(pp) else np.zeros((0, 3))
    pp = pp[np.linalg.norm(seg, axis=1) > 1e-9 * view["diag"]]
    peeled = _lines(pv, f["points"], pp, 1.3 * r, {}, many)
    if peeled is not None:
        pl.add_mesh(peeled, color=PEELED_RGB, opacity=0.35, **style)
    # on the substrate: the track each front has travelled, the bonded remainder
    vk = f["vert_data"].get("cell_kind", np.zeros(0))
    fronts, attach = f["verts"][vk == KIND_FRONT], f["verts"][vk == KIND_ATTACHMENT]
    if fronts.size and fronts.size == attach.size:
        track = np.column_stack((attach, fronts))
        long = np.linalg.norm(f["points"][fronts] - f["points"][attach], axis=1) > \
            1e-9 * view["diag"]
        tr = _lines(pv, f["points"], track[long], 0.6 * r, {}, many)
        if tr is not None:
            pl.add_mesh(tr, color=TRACK_RGB, **style)
    rem, d, fr = _remainders(f)
    if fr.size:
        a = f["points"][fr]
        pts = np.vstack((a, a + rem[:, None] * d))
        conn = np.column_stack((np.arange(fr.size), fr.size + np.arange(fr.size)))
        bd = _lines(pv, pts, conn, 0.6 * r, {}, many)
        if bd is not None:
            pl.add_mesh(bd, color=BONDED_RGB, **style)
    for k, rgb, rad in ((KIND_ATTACHMENT, ATTACH_RGB, 2.0 * r),
                        (KIND_FRONT, FRONT_RGB, 2.6 * r)):
        ids = f["verts"][vk == k]
        if not ids.size:
            continue
        cloud = pv.PolyData(f["points"][ids])
        if ids.size > 2000:                 # many points: sprites, not sphere meshes
            pl.add_mesh(cloud, color=rgb, point_size=6, render_points_as_spheres=True)
        else:
            pl.add_mesh(cloud.glyph(geom=pv.Sphere(radius=rad), scale=False,
                                    orient=False), color=rgb)
    fld = f["field"]
    text = f"increment {inc}   t = {t:.4g}"
    if "load_displacement" in fld:
        text += (f"   load point: displacement "
                 f"{label(format(float(fld['load_displacement'][0]), '.4g'), 'length', units)}"
                 f", reaction {label(format(float(fld['load_reaction'][0]), '.4g'), 'force', units)}")
    pl.add_text(text, position="upper_left", font_size=11, color="black")
    pl.add_legend([[name, rgb] for name, rgb in LEGEND], bcolor="white",
                  background_opacity=0.85, border=True, loc="upper right",
                  size=(0.22, 0.18), face="rectangle")
    lo, hi = view["lo"], view["hi"]
    unit = f" [{units['length']}]" if "length" in units else ""
    pl.show_bounds(bounds=(lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]), grid=False,
                   location="outer", color="black", font_size=9, xtitle="x" + unit,
                   ytitle="y" + unit, ztitle="z" + unit, fmt="%.3g")
    e1, e2, n = view["e1"], view["e2"], view["n"]
    look = 0.3 * e1 - 1.0 * e2 + 0.3 * n
    c = view["center"]
    pl.camera.focal_point = tuple(c)
    pl.camera.position = tuple(c + look / np.linalg.norm(look) * 3 * view["diag"])
    pl.camera.up = tuple(n)
    pl.reset_camera(bounds=(lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]))
    pl.camera.zoom(1.15)


def _clim(frames, scalar):
    """One colour scale for the whole series: the range over every frame."""
    vals = np.concatenate([f["line_data"][scalar][f["line_data"]["cell_kind"] ==
                                                   KIND_ELEMENT] for f in frames]
                          ).astype(float)
    vals = vals[np.isfinite(vals)]
    clim = [float(vals.min()), float(vals.max())] if vals.size else [0.0, 1.0]
    if clim[1] <= clim[0]:
        clim = [clim[0], clim[0] + 1.0]
    return clim
