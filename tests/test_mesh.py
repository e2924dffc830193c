"""MeshLine3D: scikit-fem's machinery on line meshes embedded in 3-D."""
import numpy as np
import pytest
from skfem import (Basis, BilinearForm, ElementLineP1, ElementVector, Functional,
                   MeshLine1, condense, solve)
from skfem.helpers import dot, grad

import skfem_peel as sp
from skfem_peel.mesh import MeshLine3D
from skfem_peel.truss import member_state, tangent_blocks
from skfem_peel.assembly import Pattern


def _helix(n=12):
    s = np.linspace(0, 2 * np.pi, n + 1)
    p = np.vstack((np.cos(s), np.sin(s), 0.3 * s))
    t = np.vstack((np.arange(n), np.arange(1, n + 1)))
    return MeshLine3D(p, t)


def test_upstream_meshline1_is_still_broken_in_3d():
    """An early warning on an upstream bug, not a test of this package: in
    scikit-fem 12, MeshLine1 with 3-D points measures only the x-extent (the
    reason MeshLine3D exists).  The day scikit-fem fixes it this test fails —
    then MeshLine3D can give way to the stock mesh."""
    p = np.array([[0.0, 0.0], [0.0, 3.0], [0.0, 4.0]])     # length 5, along y-z
    t = np.array([[0], [1]])
    good = Functional(lambda w: 1.0).assemble(Basis(MeshLine3D(p, t), ElementLineP1()))
    assert good == pytest.approx(5.0, rel=1e-14)
    stock = MeshLine1(p, t)
    with np.errstate(all="ignore"):
        try:
            bad = Functional(lambda w: 1.0).assemble(Basis(stock, ElementLineP1()))
        except Exception:
            bad = np.nan
    assert not bad == pytest.approx(5.0), "scikit-fem's MeshLine1 now works in 3-D"


def test_measure_mapping_and_refinement():
    m = _helix()
    b = Basis(m, ElementLineP1())
    L = np.sum(m.lengths())
    assert Functional(lambda w: 1.0).assemble(b) == pytest.approx(L, rel=1e-13)
    # a linear field integrates exactly: int z ds over straight chords
    zint = np.sum(m.lengths() * 0.5 * (m.p[2, m.t[0]] + m.p[2, m.t[1]]))
    assert Functional(lambda w: w.x[2]).assemble(b) == pytest.approx(zint, rel=1e-13)
    # gradients are tangential derivatives: d/ds of a nodal interpolant of z
    z = b.project(lambda x: x[2])
    dz = Functional(lambda w: dot(grad(w["z"]), grad(w["z"]))).assemble(b, z=z)
    expected = np.sum((m.p[2, m.t[1]] - m.p[2, m.t[0]]) ** 2 / m.lengths())
    assert dz == pytest.approx(expected, rel=1e-12)
    r = m.refined(2)
    assert isinstance(r, MeshLine3D) and r.t.shape[1] == 4 * m.t.shape[1]
    assert Functional(lambda w: 1.0).assemble(Basis(r, ElementLineP1())) == pytest.approx(L)
    np.testing.assert_allclose(MeshLine3D(m.p, m.t).mapping().invF(
        m.mapping().F(np.array([[0.25, 0.5]]))), np.tile([0.25, 0.5], (12, 1))[None])


def test_vector_dofs_and_truss_stiffness_against_bilinear_form():
    """ElementVector(ElementLineP1(), dim=3) numbering, COOData and the kernel:
    the linear truss stiffness EA/l t t^T from a BilinearForm equals the
    vectorized tangent at the reference state."""
    m = _helix(7)
    e = ElementVector(ElementLineP1(), dim=3)
    b = Basis(m, e)
    assert b.nodal_dofs.shape == (3, m.p.shape[1])
    tang = (m.p[:, m.t[1]] - m.p[:, m.t[0]]) / m.lengths()
    tt = np.repeat(tang[:, :, None], b.X.shape[1], axis=2)

    @BilinearForm
    def truss(u, v, w):   # EA (t . du/ds)(t . dv/ds), EA = 2
        return 2.0 * (np.einsum('ijk,ijk->jk', w["tt"], np.einsum('ij...,j...->i...', grad(u), w["tt"]))
                      * np.einsum('ijk,ijk->jk', w["tt"], np.einsum('ij...,j...->i...', grad(v), w["tt"])))
    coo = truss.coo_data(b, tt=tt)
    K_form = coo.tocsr().toarray()
    ms = member_state(m.p, m.t, m.lengths(), np.full(m.t.shape[1], 2.0), np.zeros(m.t.shape[1]))
    k = tangent_blocks(ms, 0.0)
    all_dofs = np.arange(b.N)
    K_ours = Pattern(m.t, b.nodal_dofs, all_dofs, b.N).matrix(k).toarray()
    np.testing.assert_allclose(K_ours, K_form, atol=1e-12)
    # condense/solve: fix node 0, pull the last node along its tangent
    f = np.zeros(b.N)
    last = m.p.shape[1] - 1
    f[b.nodal_dofs[:, last]] = tang[:, -1]
    D = np.concatenate((b.nodal_dofs[:, 0], b.nodal_dofs[1:, 1:].ravel()))
    K_reg = K_form + 1e-12 * np.eye(b.N)
    from scipy.sparse import csr_matrix
    u = solve(*condense(csr_matrix(K_reg), f, D=D))
    # condense + solve is the reduced system, solved densely here, and zero on D
    free = np.setdiff1d(np.arange(b.N), D)
    np.testing.assert_allclose(u[free], np.linalg.solve(K_reg[np.ix_(free, free)], f[free]),
                               rtol=1e-9)
    assert np.all(u[D] == 0) and np.linalg.norm(u) > 0


def test_scene_mesh_save_roundtrip(tmp_path):
    """A compiled scene's mesh is a scikit-fem mesh: Mesh.save writes it, meshio
    reads the 3-D points back."""
    import meshio
    scene = sp.Scene()
    top = scene.add_node([1.0, 2.0, 10.0])
    scene.add_peeling_strip(top, [0, 0, 0], [-1, 0, 0], E=3, A=1, b=1, J=0.01, segments=3)
    scene.prescribe(top, [0, 0, 5.0])
    model = scene.compile()
    assert isinstance(model.mesh, MeshLine3D)
    assert model.mesh.t.shape == (2, 3)
    model.mesh.save(str(tmp_path / "strip.vtu"))
    back = meshio.read(tmp_path / "strip.vtu")
    np.testing.assert_allclose(back.points, model.mesh.p.T)
    again = MeshLine3D.load(str(tmp_path / "strip.vtu"))
    np.testing.assert_array_equal(again.t, model.mesh.t)
    np.testing.assert_allclose(again.p, model.mesh.p)
    np.testing.assert_allclose(sum(model.mesh.lengths()), np.sqrt(1 + 4 + 100))


def test_skfem_mesh_load_keeps_a_3d_line_mesh(tmp_path):
    """scikit-fem 12's Mesh.load turns a saved line mesh with 3-D points into a
    MeshLine1 of the x-coordinates (silently another mesh); with skfem_peel's
    mesh module imported it comes back as the MeshLine3D that was saved.
    Genuine 1-D line meshes and other meshes load as before."""
    import skfem

    p = np.array([[0.0, 1.0, 2.0], [0.0, 0.5, 1.0], [0.0, 0.0, 3.0]])
    m = MeshLine3D(p, np.array([[0, 1], [1, 2]]))
    m.save(tmp_path / "l3.vtu")
    back = skfem.Mesh.load(tmp_path / "l3.vtu")
    assert type(back) is MeshLine3D
    np.testing.assert_array_equal(back.p, p)
    np.testing.assert_array_equal(back.t, m.t)
    np.testing.assert_allclose(back.lengths(), m.lengths())
    MeshLine1(np.array([[0.0, 1.0, 2.0]]), np.array([[0, 1], [1, 2]])).save(
        tmp_path / "l1.vtu")
    assert type(skfem.Mesh.load(tmp_path / "l1.vtu")) is MeshLine1
    skfem.MeshTri().save(tmp_path / "t.vtk")
    assert type(skfem.Mesh.load(tmp_path / "t.vtk")).__name__ == "MeshTri1"
