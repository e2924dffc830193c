"""ParaView output: the .vtu/.pvd series read back with meshio and pyvista
holds exactly the result object's arrays."""
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import skfem_peel as sp
from scenes import double_peel, stalk_network
from skfem_peel.result import STATE_NAMES
from skfem_peel.vtk import write_vtk

CELL_INT = ("cell_kind", "strip_id", "segment_id", "peel_id", "state", "peeled",
            "peeled_segment")
CELL_FLOAT = ("axial_force", "cauchy_stress", "elastic_stretch", "peel_length",
              "peel_function")


@pytest.fixture(scope="module")
def network():
    """Stalk + three arms (ordinary strip, free junction, 2 segments each)."""
    scene, top, j = stalk_network(segments=2)
    res = sp.solve(scene, increments=6)
    assert res.ok and np.all(res.peel_length[-1] > 0)
    return res, top, j


def _expected_cells(res, k):
    """Cell arrays built independently from the result, in file order:
    elements, peeled parts, attachment points, fronts."""
    m = res.model
    pe = m.peel_elem
    lp = res.peel_length[k]
    lp_el = np.zeros(m.nelems)
    lp_el[pe] = lp
    phi_el = np.full(m.nelems, np.nan)
    phi_el[pe] = res.phi[k]

    def cat(el, peel):
        return np.concatenate([el, peel, peel, peel])
    st = res.element_state[k]
    return {
        "cell_kind": np.repeat([0, 1, 2, 3], [m.nelems, m.npeel, m.npeel, m.npeel]),
        "strip_id": cat(m.elem_strip, m.peel_strip),
        "segment_id": cat(m.elem_segment, m.elem_segment[pe]),
        "peel_id": cat(np.where(np.isin(np.arange(m.nelems), pe),
                                np.searchsorted(pe, np.arange(m.nelems)), -1),
                       np.arange(m.npeel)),
        "axial_force": cat(res.axial_force[k], res.axial_force[k, pe]),
        "cauchy_stress": cat(res.cauchy_stress[k], res.cauchy_stress[k, pe]),
        "elastic_stretch": cat(res.elastic_stretch[k], res.elastic_stretch[k, pe]),
        "peel_length": cat(lp_el, lp),
        "peel_function": cat(phi_el, res.phi[k]),
        "state": cat(st, st[pe]),
        "peeled": np.repeat([0, 1, 0, 0], [m.nelems, m.npeel, m.npeel, m.npeel]),
        "peeled_segment": np.full(m.nelems + 3 * m.npeel, -1),
    }


def _peeled_elements(res, k):
    """Peeled elements of each strip at row ``k``: ceil(l_p / h), h = the
    strip's element length (its length over its segments)."""
    m = res.model
    h = m.l0[m.peel_elem]
    return np.ceil(res.peel_length[k] / h - 1e-9).astype(int)


def test_vtu_files_read_back_with_meshio(network, tmp_path):
    import meshio

    res, top, j = network
    m = res.model
    pvd = write_vtk(res, tmp_path / "out" / "run")
    assert pvd == tmp_path / "out" / "run.pvd"
    nn, npl = m.nnodes, m.npeel
    x_all = res.positions
    for k in range(res.n_increments + 1):
        back = meshio.read(tmp_path / "out" / f"run_{k:04d}.vtu")
        x = x_all[k]
        # points: nodes, inner ends of the peeled parts, reference fronts,
        # then the points between peeled elements
        n_sub = _peeled_elements(res, k)
        n_extra = int(np.maximum(n_sub - 1, 0).sum())
        assert back.points.shape == (nn + 2 * npl + n_extra, 3)
        np.testing.assert_allclose(back.points[:nn], x.T, rtol=0, atol=0)
        np.testing.assert_array_equal(back.points[nn + npl:nn + 2 * npl], m.X_e.T)
        # cells: lines (elements then peeled parts), vertices (attachments,
        # fronts), then the peeled elements once a front has moved
        assert [c.type for c in back.cells] == ["line", "vertex"] + ["line"] * int(n_sub.sum() > 0)
        lines, verts = back.cells[0].data, back.cells[1].data[:, 0]
        conn = m.t.T.copy()
        conn[m.peel_elem, 1] = nn + np.arange(npl)     # ends where its peeled part starts
        np.testing.assert_array_equal(lines[:m.nelems], conn)
        np.testing.assert_array_equal(lines[m.nelems:, 0], m.front_node)
        np.testing.assert_array_equal(verts[npl:], m.front_node)
        # current fronts sit at X_e + l_p n_p (eq. 1)
        np.testing.assert_allclose(back.points[verts[npl:]],
                                   (m.X_e + res.peel_length[k] * m.n_p).T, atol=1e-12)
        np.testing.assert_array_equal(back.points[verts[:npl]], m.X_e.T)
        # the peeled part: l_p / l* of the peel segment's current length, on it
        seg = x[:, m.t[0, m.peel_elem]] - x[:, m.front_node]
        lp = res.peel_length[k]
        frac = lp / (m.l0[m.peel_elem] + lp)
        p_len = np.linalg.norm(back.points[lines[m.nelems:, 1]]
                               - back.points[lines[m.nelems:, 0]], axis=1)
        assert lines.shape[0] == m.nelems + npl
        np.testing.assert_allclose(p_len, frac * np.linalg.norm(seg, axis=0),
                                   rtol=1e-12, atol=1e-12)
        if k > 0:
            assert np.all(p_len > 0)
        # cell data
        cd = {key: np.concatenate(v) for key, v in back.cell_data.items()}
        for key, val in _expected_cells(res, k).items():
            assert cd[key].shape == (m.nelems + 3 * npl + n_sub.sum(),), key
            np.testing.assert_array_equal(cd[key][:m.nelems + 3 * npl], val, err_msg=key)
        for key in CELL_INT:
            assert cd[key].dtype == np.int32, key
        for key in CELL_FLOAT:
            assert cd[key].dtype == np.float64, key
        # point data: displacement, reaction at prescribed nodes only
        u = back.point_data["displacement"]
        assert u.shape == (nn + 2 * npl + n_extra, 3)
        np.testing.assert_allclose(u[:nn], (x - m.X).T, atol=1e-12)
        np.testing.assert_allclose(u[top], res.displacement(top)[k], atol=1e-12)
        R = back.point_data["reaction_force"]
        np.testing.assert_allclose(R[top], res.reaction(top)[k], rtol=1e-12, atol=1e-14)
        assert np.all(R[np.arange(len(R)) != top] == 0)
        assert back.point_data["prescribed"].tolist() == [int(i == top) for i in range(len(R))]
        # field data
        fd = back.field_data
        assert fd["increment"].ravel().tolist() == [k]
        assert fd["load_parameter"].ravel()[0] == res.t[k]
        assert fd["load_displacement"].ravel()[0] == pytest.approx(
            np.linalg.norm(res.displacement(top)[k]), rel=1e-14, abs=1e-14)
        assert fd["load_reaction"].ravel()[0] == pytest.approx(
            np.linalg.norm(res.reaction(top)[k]), rel=1e-12, abs=1e-14)
        np.testing.assert_array_equal(fd["substrate_normal"].ravel(), [0, 0, 1.0])
    # the state codes are the documented ones; the peel segments peeled
    assert set(np.unique(res.element_state)) <= set(range(len(STATE_NAMES)))
    assert np.any(res.element_state == STATE_NAMES.index("peeling"))


def test_pvd_series_opens_in_pyvista(network, tmp_path):
    import pyvista as pv

    res, top, j = network
    m = res.model
    pvd = write_vtk(res, tmp_path / "run")
    entries = ET.parse(pvd).getroot().findall("./Collection/DataSet")
    assert [float(e.attrib["timestep"]) for e in entries] == res.t.tolist()
    reader = pv.get_reader(str(pvd))
    assert reader.number_time_points == res.n_increments + 1
    np.testing.assert_array_equal(reader.time_values, res.t)
    for k in (0, 3, res.n_increments):
        reader.set_active_time_point(k)
        block = reader.read()
        grid = block[0] if isinstance(block, pv.MultiBlock) else block
        n_sub = _peeled_elements(res, k)
        assert grid.n_points == m.nnodes + 2 * m.npeel + np.maximum(n_sub - 1, 0).sum()
        assert grid.n_cells == m.nelems + 3 * m.npeel + n_sub.sum()
        np.testing.assert_allclose(grid.points[:m.nnodes], res.positions[k].T)
        exp = _expected_cells(res, k)
        for key in CELL_INT + CELL_FLOAT:
            got = np.asarray(grid.cell_data[key])
            assert got.shape == (grid.n_cells,), key
            np.testing.assert_array_equal(got[:exp[key].size], exp[key], err_msg=key)
        assert grid.point_data["displacement"].shape == (grid.n_points, 3)
        np.testing.assert_allclose(grid.point_data["reaction_force"][top],
                                   res.reaction(top)[k], rtol=1e-12, atol=1e-14)
        assert float(np.ravel(grid.field_data["load_parameter"])[0]) == res.t[k]


def test_chosen_increments_and_refusals(tmp_path):
    scene = double_peel("III")[0]
    res = sp.solve(scene, increments=4)
    pvd = write_vtk(res, tmp_path / "sel.pvd", increments=[0, -1, 2])
    files = [e.attrib["file"] for e in ET.parse(pvd).getroot().iter("DataSet")]
    assert files == ["sel_0000.vtu", "sel_0002.vtu", "sel_0004.vtu"]
    assert sorted(p.name for p in tmp_path.glob("*.vtu")) == files
    with pytest.raises(ValueError, match="out of range"):
        write_vtk(res, tmp_path / "bad", increments=[5])
    light = sp.solve(scene, increments=2, store="history")
    with pytest.raises(ValueError, match="store='full'"):
        write_vtk(light, tmp_path / "light")


def _strip_cells(grid_points, lines, cd, strip):
    """Element cells (cell_kind 0) of one strip: their end points and data."""
    nl = lines.shape[0]
    sel = (cd["cell_kind"][:nl] == 0) & (cd["strip_id"][:nl] == strip)
    return grid_points[lines[sel]], {k: v[:nl][sel] for k, v in cd.items()}


def test_refined_peeled_strips_keep_their_element_size(tmp_path):
    """A strip meshed with 4 segments shows its peeled part as elements of its
    own element length: the strip's cells tile the straight member from the
    junction to the front, every one carries the member's force, and a strip
    with 1 segment gives the same member to round-off."""
    import meshio

    out = {}
    for segs in (1, 4):
        scene, apex, arms, _ = double_peel("III", segments=segs)
        res = sp.solve(scene, increments=20, tol=1e-12)
        assert res.ok
        write_vtk(res, tmp_path / f"s{segs}" / "run", increments=[-1])
        back = meshio.read(tmp_path / f"s{segs}" / "run_0020.vtu")
        lines = np.vstack([c.data for c in back.cells if c.type == "line"])
        cd = {}
        for key, blocks in back.cell_data.items():
            # line blocks only, in file order (the vertex block sits between)
            cd[key] = np.concatenate([b for b, c in zip(blocks, back.cells) if c.type == "line"])
        out[segs] = (res, back.points, lines, cd)
    for segs, (res, pts, lines, cd) in out.items():
        m = res.model
        L = 10.0                                  # arm length of the scene
        h = L / segs
        for i, strip in enumerate(m.peel_strip):
            ends, data = _strip_cells(pts, lines, cd, strip)
            lp = res.peel_length[-1, i]
            lam = res.elastic_stretch[-1, m.peel_elem[i]]
            n_peeled = int(np.ceil(lp / h - 1e-9))
            assert lp > 4 * h                     # the scene peels far past its mesh
            assert (data["peeled_segment"] >= 0).sum() == n_peeled
            assert sorted(data["peeled_segment"][data["peeled_segment"] >= 0]) == list(
                range(n_peeled))
            seg_len = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
            # material length of every cell at most the strip's element size
            assert np.all(seg_len / lam <= h * (1 + 1e-10))
            # the cells tile the member: total length lambda_e (L + l_p)
            assert seg_len.sum() == pytest.approx(lam * (L + lp), rel=1e-12)
            # all on the straight line from the junction to the current front
            x0 = res.position(0)[-1]              # the apex (junction)
            xf = m.X_e[:, i] + lp * m.n_p[:, i]
            d = (xf - x0) / np.linalg.norm(xf - x0)
            rel = ends.reshape(-1, 3) - x0
            off = rel - np.outer(rel @ d, d)
            assert np.abs(off).max() <= 1e-9 * L
            # one force along a straight tension member (the interior nodes
            # balance it to the solver's tolerance; peeled elements carry the
            # peel element's own value exactly)
            np.testing.assert_allclose(data["axial_force"], res.strip_force(strip)[-1],
                                       rtol=1e-9)
            peeled = data["peeled_segment"] >= 0
            assert np.all(data["axial_force"][peeled] == res.strip_force(strip)[-1])
    # the refined strip and the unrefined one are the same member
    r1, r4 = out[1][0], out[4][0]
    np.testing.assert_allclose(r4.peel_length, r1.peel_length, rtol=1e-10)
    np.testing.assert_allclose(r4.reaction(0), r1.reaction(0), rtol=1e-9, atol=1e-12)
    for i, strip in enumerate(r1.model.peel_strip):
        l1 = np.linalg.norm(np.diff(_strip_cells(*out[1][1:3], out[1][3], strip)[0], axis=1),
                            axis=2).sum()
        l4 = np.linalg.norm(np.diff(_strip_cells(*out[4][1:3], out[4][3], strip)[0], axis=1),
                            axis=2).sum()
        assert l4 == pytest.approx(l1, rel=1e-10)


def test_peeled_points_are_material_points(tmp_path):
    """The points between peeled elements are the material that was bonded
    at X_e + s n_p, s = h, 2h, ...: position minus displacement puts them
    back there."""
    import meshio

    scene, apex, arms, _ = double_peel("III", segments=2)
    res = sp.solve(scene, increments=10)
    write_vtk(res, tmp_path / "run", increments=[-1])
    back = meshio.read(tmp_path / "run_0010.vtu")
    m = res.model
    base = m.nnodes + 2 * m.npeel
    ref = back.points[base:] - back.point_data["displacement"][base:]
    h = m.l0[m.peel_elem]
    got = []
    for i in range(m.npeel):
        n = int(np.ceil(res.peel_length[-1, i] / h[i] - 1e-9))
        s = h[i] * np.arange(1, n)
        got.append(m.X_e[:, i][:, None] + s * m.n_p[:, i][:, None])
    np.testing.assert_allclose(ref, np.hstack(got).T, atol=1e-12)
    # and they sit on the substrate's normal side of nothing: z = 0 before peeling
    assert np.all(np.abs(ref[:, 2]) <= 1e-12)


def test_render_frame_reads_the_refined_blocks(tmp_path):
    """The renderer's reader takes line and vertex data block by block: the
    refined peeled elements (a line block after the vertices) keep their own
    kind and force, the vertices are the attachment points and fronts."""
    from skfem_peel.render import _frame

    scene, apex, arms, _ = double_peel("III", segments=4)
    res = sp.solve(scene, increments=10)
    write_vtk(res, tmp_path / "run", increments=[-1])
    f = _frame(tmp_path / "run_0010.vtu")
    m = res.model
    kind = f["line_data"]["cell_kind"]
    assert f["lines"].shape[0] == kind.size > m.nelems + m.npeel       # refined cells
    assert set(np.unique(kind)) == {0, 1}
    assert sorted(f["vert_data"]["cell_kind"].tolist()) == [2] * m.npeel + [3] * m.npeel
    strip = f["line_data"]["strip_id"]
    for s in m.peel_strip:
        sel = (strip == s) & (f["line_data"]["peeled_segment"] >= 0)
        assert sel.sum() > 0
        assert np.all(f["line_data"]["axial_force"][sel] == res.strip_force(s)[-1])


def test_peeled_elements_are_capped(tmp_path):
    """A finely meshed strip peeled far: at most MAX_PEELED_ELEMENTS peeled
    elements (then equal ones longer than the strip's own), still tiling it."""
    from skfem_peel.vtk import MAX_PEELED_ELEMENTS

    s = sp.Scene()
    top = s.add_node([0.0, 0.0, 0.14])
    s.add_peeling_strip(top, [0, 0, 0], [-1, 0, 0], E=3.0, A=1.0, b=1.0, J=0.01, segments=20)
    s.add_peeling_strip(top, [0, 0, 0], [1, 0, 0], E=3.0, A=1.0, b=1.0, J=0.01)
    s.prescribe(top, [0.0, 0.0, 60.0])
    res = sp.solve(s, increments=10)
    assert res.ok and res.peel_length[-1, 0] / (0.14 / 20) > 2 * MAX_PEELED_ELEMENTS
    write_vtk(res, tmp_path / "run", increments=[-1])
    import meshio
    back = meshio.read(tmp_path / "run_0010.vtu")
    lines = np.vstack([c.data for c in back.cells if c.type == "line"])
    cd = {k: np.concatenate([b for b, c in zip(v, back.cells) if c.type == "line"])
          for k, v in back.cell_data.items()}
    for strip in (0, 1):
        sel = (cd["cell_kind"] == 0) & (cd["strip_id"] == strip)
        assert (cd["peeled_segment"][sel] >= 0).sum() <= MAX_PEELED_ELEMENTS
        seg = np.linalg.norm(back.points[lines[sel, 1]] - back.points[lines[sel, 0]], axis=1)
        m = res.model
        full = np.linalg.norm(res.positions[-1][:, m.front_node[strip]]
                              - res.positions[-1][:, top])
        assert seg.sum() == pytest.approx(full, rel=1e-10)
