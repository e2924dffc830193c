"""ParaView output: one ``.vtu`` per stored increment (through meshio) and a
``.pvd`` collection whose ``timestep`` is the load-path parameter.

Every ``.vtu`` holds the same points and cells (only positions and fields
change) but for the peeled elements appended at the end, so ParaView's
"Plot Data Over Time" and thresholds work over the series.  Layout
(``docs/output.md`` lists every array with units):

points
    ``[0, nnodes)`` mesh nodes (deformed); then one point per peeling strip at
    the inner end of its peeled part (the material point that sat on the
    reference front ``X_e``); then the reference fronts ``X_e`` themselves.
cells, ``cell_kind``
    0: every element; the element of a peeling strip that reaches its front
    ends at the inner end point, and its peeled part follows as its own
    elements (the last block, see below); 1: one peeled-part line per peeling
    strip, from the current front to that inner end point, of length
    ``l_p / l* * l`` (zero length while ``l_p = 0``: always present);
    2: a vertex per attachment point (reference front ``X_e``);
    3: a vertex per current front.
refined peeled parts (last cell block, ``cell_kind`` 0, ``peeled_segment`` >= 0)
    The peeled part of each strip is split into material elements of the
    strip's own element length ``h = l0`` (the strip's length over its
    ``segments``; at most :data:`MAX_PEELED_ELEMENTS` per strip, longer ones
    beyond): peeled element ``i`` holds the material that was bonded at
    ``X_e + s n_p``, ``i h <= s <= min((i + 1) h, l_p)``; it carries its
    member's fields (a straight tension member: one ``N``, one ``lambda_e``),
    so the geometry and stresses along a refined strip show as the user meshed
    it.  Their points (the material points ``s = h, 2h, ...``) follow the
    reference fronts.  The number of these cells grows with ``l_p`` (eq. 16:
    never shrinks); the blocks before them keep their ids over a series.
"""
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np


KIND_ELEMENT, KIND_PEELED, KIND_ATTACHMENT, KIND_FRONT = range(4)


def _rows(result, increments):
    n = result.n_increments
    if increments is None:
        return np.arange(n + 1)
    rows = np.atleast_1d(np.asarray(increments))
    if rows.size == 0 or not np.issubdtype(rows.dtype, np.integer):
        raise ValueError(f"increments must be integers, got {increments!r}")
    if np.any((rows < -(n + 1)) | (rows > n)):
        raise ValueError(f"increments {rows.tolist()} out of range: the result "
                         f"holds increments 0..{n}")
    return np.unique(np.where(rows < 0, rows + n + 1, rows))


def series_arrays(result, increments=None):
    """Everything written to the ``.vtu`` files, as arrays over the chosen rows.

    Returns a dict with ``rows``, ``points (k, npts, 3)``, ``cells`` (list of
    ``(type, connectivity)``), ``point_data`` (name -> ``(k, npts[, 3])``),
    ``cell_data`` (name -> ``(k, ncells)``, cells in block order) and
    ``field_data`` (name -> ``(k, ...)``).
    """
    if getattr(result, "store", "full") != "full":
        raise ValueError("VTK output needs the member fields: solve with "
                         "store='full' (this result has store="
                         f"{result.store!r})")
    m = result.model
    rows = _rows(result, increments)
    nn, npl, ne = m.nnodes, m.npeel, m.nelems
    x = result.positions[rows]                                # (k, 3, nn)
    N = result.axial_force[rows]
    sig = result.cauchy_stress[rows]
    lam = result.elastic_stretch[rows]
    state = result.element_state[rows].astype(np.int32)
    lp = result.peel_length[rows]                             # (k, npl)
    phi = result.phi[rows]
    k = rows.size
    pe, fn = m.peel_elem, m.front_node

    # points: nodes, inner ends of peeled parts, reference fronts
    x_front, x_start = x[:, :, fn], x[:, :, m.t[0, pe]]
    frac = lp / (m.l0[pe] + lp)                               # l_p / l*
    inner = x_front + frac[:, None, :] * (x_start - x_front)
    Xe = np.broadcast_to(m.X_e, (k, 3, npl))
    pts = np.concatenate((x, inner, Xe), axis=2)
    disp = np.concatenate((x - m.X, inner - Xe, np.zeros((k, 3, npl))), axis=2)
    pn = m.prescribed_nodes()
    R_all = result.nodal_forces(rows)
    react = np.zeros_like(pts)
    react[:, :, pn] = R_all[:, :, pn]
    presc = np.zeros(pts.shape[2], dtype=np.int32)
    presc[pn] = 1

    # cells
    ids = np.arange(npl, dtype=np.int32)
    conn = m.t.T.astype(np.int32)
    conn[pe, 1] = nn + ids                      # the element ends where its peeled part starts
    cells = [("line", conn)]
    if npl:
        cells += [("line", np.column_stack((fn, nn + ids)).astype(np.int32)),
                  ("vertex", (nn + npl + ids)[:, None].astype(np.int32)),
                  ("vertex", fn[:, None].astype(np.int32))]
    nblocks = len(cells)

    def per_cell(elem_values, peel_values):
        """Element values then the same peel values for the 3 peel blocks."""
        if not npl:
            return elem_values
        return np.concatenate([elem_values] + [peel_values] * 3, axis=1)

    def rep(v):
        return np.broadcast_to(np.asarray(v), (k,) + np.shape(v))

    peel_id = np.full(ne, -1, dtype=np.int32)
    peel_id[pe] = ids
    lp_elem = np.zeros((k, ne))
    lp_elem[:, pe] = lp
    phi_elem = np.full((k, ne), np.nan)
    phi_elem[:, pe] = phi
    kind = np.concatenate([np.full(ne, KIND_ELEMENT)] + [
        np.full(npl, c) for c in (KIND_PEELED, KIND_ATTACHMENT, KIND_FRONT)][:nblocks - 1])
    peeled = (kind == KIND_PEELED).astype(np.int32)
    cell_data = {
        "cell_kind": rep(kind.astype(np.int32)),
        "strip_id": rep(per_cell(m.elem_strip[None].astype(np.int32),
                                 m.peel_strip[None].astype(np.int32))[0]),
        "segment_id": rep(per_cell(m.elem_segment[None].astype(np.int32),
                                   m.elem_segment[pe][None].astype(np.int32))[0]),
        "peel_id": rep(per_cell(peel_id[None], ids[None])[0]),
        "axial_force": per_cell(N, N[:, pe]),
        "cauchy_stress": per_cell(sig, sig[:, pe]),
        "elastic_stretch": per_cell(lam, lam[:, pe]),
        "peel_length": per_cell(lp_elem, lp),
        "peel_function": per_cell(phi_elem, phi),
        "state": per_cell(state, state[:, pe]),
        "peeled": rep(peeled),
        # bonded length still ahead of each front (NaN: unbounded), its direction
        "bonded_remaining": per_cell(np.full((k, ne), np.nan),
                                     np.where(np.isfinite(m.bonded), m.bonded - lp, np.nan)),
    }
    if npl:
        direction = np.zeros((ne + 3 * npl, 3))
        direction[ne:] = np.tile(m.n_p.T, (3, 1))
        cell_data["peel_direction"] = rep(direction)

    ln = m.load_node()
    col = np.nonzero(pn == ln)[0][0]
    field_data = {
        "increment": (rows + getattr(result, "first_row", 0)).astype(np.int32)[:, None],
        "load_parameter": result.t[rows][:, None],
        "load_displacement": np.linalg.norm(disp[:, :, ln], axis=1)[:, None],
        "load_reaction": np.linalg.norm(react[:, :, pn[col]], axis=1)[:, None],
        "substrate_point": np.broadcast_to(m.substrate_point, (k, 3)),
        "substrate_normal": np.broadcast_to(m.substrate_normal, (k, 3)),
    }
    from .provenance import vtk_fields
    from .units import to_codes
    for q, name in getattr(m.scene, "units", {}).items():
        code = to_codes(name)
        field_data[f"{q}_unit"] = np.broadcast_to(np.array(code, np.int32), (k, len(code)))
    for name, v in vtk_fields().items():
        field_data[name] = np.broadcast_to(np.array(v, dtype=np.int32), (k, len(v)))
    cell_data["peeled_segment"] = rep(np.full(ne + 3 * npl if npl else ne, -1, np.int32))
    return dict(rows=rows, points=np.transpose(pts, (0, 2, 1)), cells=cells,
                point_data={"displacement": np.transpose(disp, (0, 2, 1)),
                            "reaction_force": np.transpose(react, (0, 2, 1)),
                            "prescribed": rep(presc)},
                cell_data=cell_data, field_data=field_data,
                peel=dict(l_p=lp, h=m.l0[pe], inner=inner, front=x_front,
                          X_e=m.X_e, n_p=m.n_p, inner_id=nn + ids, front_id=fn,
                          elem=pe))


#: Most peeled elements of one strip: beyond, the peeled part is split into
#: this many equal elements (longer than the strip's own), so that output
#: stays bounded however far a finely meshed strip peels.
MAX_PEELED_ELEMENTS = 1000


def peel_subdivisions(l_p: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Number of peeled elements of each strip: ``ceil(l_p / h)`` (0 while
    ``l_p = 0``; a last part shorter than ``1e-9 h`` is not an element), at
    most :data:`MAX_PEELED_ELEMENTS`.

    >>> peel_subdivisions(np.array([0.0, 2.5, 3.0, 3.0 + 1e-12, 1e6]), np.ones(5))
    array([   0,    3,    3,    3, 1000])
    """
    return np.ceil(l_p / h - 1e-9).clip(0, MAX_PEELED_ELEMENTS).astype(np.int64)


def _peeled_size(l_p: np.ndarray, h: np.ndarray, n_sub: np.ndarray) -> np.ndarray:
    """The material length of one peeled element: ``h``, or ``l_p / n_sub``
    when the count is capped."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(n_sub >= MAX_PEELED_ELEMENTS, np.maximum(h, l_p / n_sub), h)


def refined_peel(peel: dict, j: int, n_sub: np.ndarray, base: int,
                 size: "np.ndarray | None" = None) -> dict:
    """The peeled elements of row ``j`` (``n_sub`` per strip, their points
    numbered from ``base``): ``points (p, 3)``, ``displacement (p, 3)``,
    ``cells (c, 2)``, ``member (c,)`` (the element whose fields each carries)
    and ``segment (c,)`` (``i``: the material ``i h <= s <= (i + 1) h``).  A
    cell beyond the current ``l_p`` (fixed topologies) has zero length at
    the front.  ``size``: the material length of a peeled element (default:
    the strip's element length, or ``l_p / n_sub`` when the count is capped)."""
    lp = peel["l_p"][j]
    h = _peeled_size(lp, peel["h"], n_sub) if size is None else size
    inner, front = peel["inner"][j], peel["front"][j]
    npl = lp.size
    strip = np.repeat(np.arange(npl), n_sub)
    first = np.cumsum(n_sub) - n_sub
    i = np.arange(strip.size) - first[strip]
    npt = np.maximum(n_sub - 1, 0)
    pstrip = np.repeat(np.arange(npl), npt)
    pfirst = np.cumsum(npt) - npt
    s_ref = (1 + np.arange(pstrip.size) - pfirst[pstrip]) * h[pstrip]
    s = np.minimum(s_ref, lp[pstrip])          # not peeled yet: waits at the front
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(lp[pstrip] > 0, s / lp[pstrip], 1.0)
    pts = inner[:, pstrip] + frac * (front - inner)[:, pstrip]
    ref = peel["X_e"][:, pstrip] + s_ref * peel["n_p"][:, pstrip]   # where it is bonded
    start = np.where(i == 0, peel["inner_id"][strip], base + pfirst[strip] + i - 1)
    end = np.where(i == n_sub[strip] - 1, peel["front_id"][strip], base + pfirst[strip] + i)
    return dict(points=pts.T, displacement=(pts - ref).T,
                cells=np.column_stack((start, end)).astype(np.int32),
                member=peel["elem"][strip], segment=i.astype(np.int32))


def row_mesh(arr: dict, j: int, n_sub: "np.ndarray | None" = None,
             size: "np.ndarray | None" = None):
    """Points, cells, point, cell and field data of row ``j`` of
    :func:`series_arrays`, with the peeled parts refined (``n_sub`` per strip:
    default the row's own :func:`peel_subdivisions`)."""
    points = arr["points"][j]
    point_data = {k: v[j] for k, v in arr["point_data"].items()}
    cell_data = {k: v[j] for k, v in arr["cell_data"].items()}
    cells = list(arr["cells"])
    peel = arr["peel"]
    if peel["l_p"].shape[1]:
        if n_sub is None:
            n_sub = peel_subdivisions(peel["l_p"][j], peel["h"])
        r = refined_peel(peel, j, n_sub, points.shape[0], size)
        if r["cells"].shape[0]:
            points = np.vstack((points, r["points"]))
            for k, v in point_data.items():
                extra = r["displacement"] if k == "displacement" else np.zeros(
                    (r["points"].shape[0],) + v.shape[1:], v.dtype)
                point_data[k] = np.concatenate((v, extra))
            cells.append(("line", r["cells"]))
            for k, v in cell_data.items():
                if k == "peeled_segment":
                    extra = r["segment"]
                elif k == "peeled":
                    extra = np.ones(r["member"].size, v.dtype)
                else:
                    extra = v[r["member"]]          # the member's own values
                cell_data[k] = np.concatenate((v, extra))
    return points, cells, point_data, cell_data, {k: v[j] for k, v in arr["field_data"].items()}


def _split(values, cells):
    """Cut a ``(ncells,)`` array into meshio's per-block list."""
    bounds = np.cumsum([0] + [c[1].shape[0] for c in cells])
    return [np.ascontiguousarray(values[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]


def _field_xml(field_data):
    """A ``<FieldData>`` element (meshio's .vtu writer has none)."""
    parts = ["<FieldData>"]
    for name, v in field_data.items():
        v = np.atleast_1d(np.asarray(v))
        typ = "Int32" if np.issubdtype(v.dtype, np.integer) else "Float64"
        text = " ".join(str(int(a)) if typ == "Int32" else repr(float(a)) for a in v)
        parts.append(f'<DataArray type="{typ}" Name={quoteattr(name)} '
                     f'NumberOfTuples="1" NumberOfComponents="{v.size}" '
                     f'format="ascii">{text}</DataArray>')
    parts.append("</FieldData>")
    return "".join(parts)


def _write_vtu(path, points, cells, point_data, cell_data, field_data):
    import meshio

    mesh = meshio.Mesh(points, cells, point_data=point_data,
                       cell_data={k: _split(v, cells) for k, v in cell_data.items()})
    import os

    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.vtu")
    meshio.write(tmp, mesh, file_format="vtu")
    text = tmp.read_text()
    tag = "<UnstructuredGrid>"
    if tag not in text:                       # pragma: no cover - meshio changed
        raise RuntimeError(f"{path}: unexpected meshio output (no {tag})")
    _replace_text(path, text.replace(tag, tag + _field_xml(field_data), 1))
    tmp.unlink()


def write_pvd(path, files, times):
    """Write a ParaView collection listing ``files`` (relative to the .pvd's
    folder) at ``times``; returns the path."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    for f, t in zip(files, times):
        lines.append(f'    <DataSet timestep="{float(t)!r}" group="" part="0" '
                     f"file={quoteattr(str(f))}/>")
    lines += ["  </Collection>", "</VTKFile>", ""]
    _replace_text(Path(path), "\n".join(lines))
    return Path(path)


def _replace_text(path, text):
    """Write ``text`` to ``path`` through a temporary file (atomic)."""
    import os

    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_vtk(result, path_prefix, increments=None):
    """Write ``<prefix>_NNNN.vtu`` for each stored increment (or the chosen
    ``increments``, negative ones counting from the end) and ``<prefix>.pvd``.

    Returns the path of the ``.pvd``.  The ``.pvd`` is written last, so it
    only ever lists complete files.
    """
    prefix = Path(path_prefix)
    if prefix.suffix == ".pvd":
        prefix = prefix.with_suffix("")
    prefix.parent.mkdir(parents=True, exist_ok=True)
    arr = series_arrays(result, increments)
    width = max(4, len(str(result.n_increments + result.first_row)))
    files = []
    for j, row in enumerate(arr["rows"]):
        name = f"{prefix.name}_{row + result.first_row:0{width}d}.vtu"   # the increment
        _write_vtu(prefix.parent / name, *row_mesh(arr, j))
        files.append(name)
    return write_pvd(prefix.parent / f"{prefix.name}.pvd", files, result.t[arr["rows"]])


def read_mesh(path, **kwargs):
    """``meshio.read(path)`` with its failures as one ``ValueError`` naming
    the file (meshio prints and calls ``sys.exit(1)`` when no reader
    succeeds)."""
    import contextlib
    import io

    import meshio

    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        with contextlib.redirect_stdout(io.StringIO()), \
                contextlib.redirect_stderr(io.StringIO()):
            return meshio.read(path, **kwargs)
    except (Exception, SystemExit) as exc:      # ReadError, XML, zlib, sys.exit(1)
        what = f"{type(exc).__name__}: {str(exc)[:100]}" if not isinstance(
            exc, SystemExit) else "no meshio reader could read it"
        raise ValueError(f"{path}: not a readable mesh file ({what})") from None


def write_xdmf(result, path, increments=None):
    """An XDMF time series (``.xdmf``) through meshio's ``TimeSeriesWriter``
    for FEniCS and meshio users: the mesh at its reference positions once,
    then per stored increment (or the chosen ``increments``) at ``t`` the
    point data (``displacement``: warp by it for the deformed geometry,
    ``reaction_force``, ``prescribed``) and every cell array of the ``.vtu``
    files.  Data are written inline (XML), so no HDF5 library is needed.
    Returns the path."""
    import contextlib
    import io

    import meshio

    path = Path(path)
    if path.suffix != ".xdmf":
        path = path.with_suffix(".xdmf")
    arr = series_arrays(result, increments)
    peel = arr["peel"]
    # one fixed topology: the peeled elements of the largest l_p in the series
    # (those not peeled yet in a row have zero length at its front)
    n_fixed = size = None
    if peel["l_p"].shape[1]:
        lp_max = peel["l_p"].max(axis=0)
        n_fixed = peel_subdivisions(lp_max, peel["h"])
        size = _peeled_size(lp_max, peel["h"], n_fixed)
    pts0, cells0, pd0, _, _ = row_mesh(arr, 0, n_fixed, size)
    ref = pts0 - pd0["displacement"]
    # one block of line cells (elements, peeled parts, peeled elements):
    # meshio's XDMF writer mangles mixed line/vertex topologies; fronts and
    # attachment points are points of the mesh all the same
    sizes = [c[1].shape[0] for c in cells0]
    bounds = np.cumsum([0] + sizes)
    keep = np.concatenate([np.arange(bounds[b], bounds[b + 1])
                           for b, c in enumerate(cells0) if c[0] == "line"])
    cells = [("line", np.vstack([c[1] for c in cells0 if c[0] == "line"]))]
    with contextlib.redirect_stdout(io.StringIO()):
        with meshio.xdmf.TimeSeriesWriter(path, data_format="XML") as w:
            w.write_points_cells(ref, cells)
            for j, row in enumerate(arr["rows"]):        # one row in memory at a time
                _, _, pd, cd, _ = row_mesh(arr, j, n_fixed, size)
                w.write_data(float(result.t[row]),
                             point_data={k: np.ascontiguousarray(v) for k, v in pd.items()},
                             cell_data={k: [np.ascontiguousarray(v[keep])]
                                        for k, v in cd.items()})
    return path
