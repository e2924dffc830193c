"""ParaView output: one ``.vtu`` per stored increment (through meshio) and a
``.pvd`` collection whose ``timestep`` is the load-path parameter.

Every ``.vtu`` holds the same points and cells (only positions and fields
change), so ParaView's "Plot Data Over Time" and thresholds work over the
series.  Layout (``docs/output.md`` lists every array with units):

points
    ``[0, nnodes)`` mesh nodes (deformed); then one point per peeling strip at
    the inner end of its peeled part (the material point that sat on the
    reference front ``X_e``); then the reference fronts ``X_e`` themselves.
cells, ``cell_kind``
    0: every element; 1: one peeled-part line per peeling strip, from the
    current front to that inner end point, of length ``l_p / l* * l`` (zero
    length while ``l_p = 0``: always present, so cell counts never change);
    2: a vertex per attachment point (reference front ``X_e``);
    3: a vertex per current front.
"""
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .history import load_node, nodal_forces, prescribed_nodes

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
    pn = prescribed_nodes(m)
    R_all = nodal_forces(m, x, N)
    react = np.zeros_like(pts)
    react[:, :, pn] = R_all[:, :, pn]
    presc = np.zeros(pts.shape[2], dtype=np.int32)
    presc[pn] = 1

    # cells
    ids = np.arange(npl, dtype=np.int32)
    cells = [("line", m.t.T.astype(np.int32))]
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

    ln = load_node(m)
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
    return dict(rows=rows, points=np.transpose(pts, (0, 2, 1)), cells=cells,
                point_data={"displacement": np.transpose(disp, (0, 2, 1)),
                            "reaction_force": np.transpose(react, (0, 2, 1)),
                            "prescribed": rep(presc)},
                cell_data=cell_data, field_data=field_data)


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
    width = max(4, len(str(result.n_increments)))
    files = []
    for j, row in enumerate(arr["rows"]):
        name = f"{prefix.name}_{row:0{width}d}.vtu"
        _write_vtu(prefix.parent / name, arr["points"][j], arr["cells"],
                   {k: v[j] for k, v in arr["point_data"].items()},
                   {k: v[j] for k, v in arr["cell_data"].items()},
                   {k: v[j] for k, v in arr["field_data"].items()})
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
    ref = arr["points"][0] - arr["point_data"]["displacement"][0]
    # one block of line cells (elements, then peeled parts): meshio's XDMF
    # writer mangles mixed line/vertex topologies; fronts and attachment
    # points are points of the mesh all the same
    lines = [c for c in arr["cells"] if c[0] == "line"]
    nl = sum(c[1].shape[0] for c in lines)
    cells = [("line", np.vstack([c[1] for c in lines]))]
    with contextlib.redirect_stdout(io.StringIO()):
        with meshio.xdmf.TimeSeriesWriter(path, data_format="XML") as w:
            w.write_points_cells(ref, cells)
            for j, row in enumerate(arr["rows"]):
                w.write_data(float(result.t[row]),
                             point_data={k: np.ascontiguousarray(v[j])
                                         for k, v in arr["point_data"].items()},
                             cell_data={k: [np.ascontiguousarray(v[j][:nl])]
                                        for k, v in arr["cell_data"].items()})
    return path
