"""Local relaxation of junctions: it lowers the energy, it finds a node's own
equilibrium, and it changes how many iterations a solve takes, not its result."""
import numpy as np
import pytest

import skfem_peel as sp
from skfem_peel import newton
from skfem_peel.build import hierarchy
from skfem_peel.problem import Problem
from skfem_peel.relax import Relaxation


def _one_free_node():
    """A node held by three strips to fixed points and two peeling arms."""
    s = sp.Scene()
    j = s.add_node([0.1, -0.2, 3.0], name="j")
    anchors = s.add_nodes(np.array([[0.0, 4.0, -4.0], [0.0, 3.0, 3.0], [8.0, 7.0, 7.5]]))
    s.add_strips(np.full(3, j), anchors, E=3.0, A=1.0)
    for d in ([1.0, 0, 0], [0, -1.0, 0]):
        s.add_peeling_strip(j, 2.0 * np.array(d), d, E=3.0, A=1.0, b=1.0, J=0.01)
    for a in anchors:
        s.prescribe(int(a), [0.0, 0.0, 1.5])
    return s, j


def test_relaxing_the_only_free_node_finds_its_equilibrium():
    """With one free node the local problem is the whole problem: repeated
    relaxation reaches the equilibrium the Newton solve finds."""
    scene, j = _one_free_node()
    res = sp.solve(scene, increments=1, formulation="consistent", tol=1e-12)
    assert res.ok
    m = scene.compile()
    pb = Problem(m, "consistent")
    x = m.X.copy()
    pb.place_prescribed(x, 1.0)
    lp_n = np.zeros(m.npeel)
    det = np.zeros(m.npeel, bool)
    rel = Relaxation(pb)
    e0 = sum(map(np.sum, pb.energy(pb.evaluate(x.copy(), lp_n, det))))
    for _ in range(30):
        rel.relax(x, lp_n, det, None, np.array([j]))
    ev = pb.evaluate(x, lp_n, det)
    assert sum(map(np.sum, pb.energy(ev))) < e0
    np.testing.assert_allclose(x[:, j], res.positions[-1][:, j], atol=1e-9)
    np.testing.assert_allclose(ev.l_p, res.peel_length[-1], atol=1e-9)


def test_colouring_is_an_independent_set_cover():
    scene, _ = hierarchy(levels=3, branching=3, leaves="fixed")
    m = scene.compile()
    rel = Relaxation(Problem(m))
    nodes = rel.problem.free_nodes
    classes = rel.colouring(nodes)
    assert np.array_equal(np.sort(np.concatenate(classes)), np.sort(nodes))
    for c in classes:
        inside = np.zeros(m.nnodes, bool)
        inside[c] = True
        assert not np.any(inside[m.t[0]] & inside[m.t[1]])    # no member inside a class


@pytest.mark.parametrize("formulation", ["consistent", "paper"])
def test_relaxation_changes_the_cost_not_the_result(formulation, monkeypatch):
    """A 5-level tree (1365 free nodes, relaxed here): the same reaction curve
    and peel lengths with and without relaxation, to the tolerance."""
    scene, info = hierarchy(levels=5, branching=4, J=1.0 / 4 ** 6, delta=2.0)
    m = scene.compile()
    monkeypatch.setattr(newton, "RELAX_MIN_NODES", 1000)
    local = []
    runs = []
    for relax in (True, False):
        monkeypatch.setattr(newton, "RELAX", relax)
        runs.append(sp.solve(m, increments=20, tension_only="slack", store="history",
                             formulation=formulation,
                             callback=lambda k, s, e, st: local.append(st.local)))
    a, b = runs
    assert a.ok and b.ok
    assert sum(local) > 0
    F = np.abs(a.reactions).max()
    np.testing.assert_allclose(a.reactions, b.reactions, atol=1e-7 * F)
    np.testing.assert_allclose(a.peel_length, b.peel_length, atol=1e-6)


def test_moved_members_of_a_tree_without_fronts(monkeypatch):
    """The same for an elastic tree (leaves fixed: no peeling member at all)."""
    pytest.importorskip("numba")
    monkeypatch.setenv("SKFEM_PEEL_KERNEL", "numba")
    scene, _ = hierarchy(levels=3, branching=3, leaves="fixed")
    m = scene.compile()
    assert m.npeel == 0
    pb = Problem(m, "consistent", tension_only="slack")
    x = m.X.copy()
    pb.place_prescribed(x, 0.3 * m.t_end)
    det = np.zeros(0, bool)
    ev = pb.evaluate(x, np.zeros(0), det)
    hot = pb.free_nodes[:5]
    x1 = x.copy()
    Relaxation(pb).relax(x1, np.zeros(0), det, ev.l_p, hot)
    assert np.any(x1 != x)
    new, _, (W, A) = Relaxation(pb).moved(ev, x1, hot, np.zeros(0), det, pb.energy(ev))
    full = pb.evaluate(x1.copy(), np.zeros(0), det)
    F = np.abs(full.ms.N).max()
    np.testing.assert_allclose(new.g, full.g, rtol=0, atol=1e-12 * F)
    np.testing.assert_allclose(W, pb.energy(full)[0], rtol=1e-10, atol=1e-14 * F)
    assert A.size == 0


@pytest.mark.parametrize("formulation", ["consistent", "paper"])
def test_evaluation_of_the_moved_members_equals_a_full_one(formulation, monkeypatch):
    """After a relaxation the iterate is made from the last one by evaluating
    again only the members of the relaxed junctions (compiled evaluation):
    forces, residual, peel lengths, fronts and energies equal those of a full
    evaluation of the same positions, to round-off."""
    pytest.importorskip("numba")
    monkeypatch.setenv("SKFEM_PEEL_KERNEL", "numba")
    scene, _ = hierarchy(levels=4, branching=4, J=1.0 / 4 ** 5, delta=1.2)
    m = scene.compile()
    res = sp.solve(m, increments=12, tension_only="slack", formulation=formulation)
    assert res.ok and np.any(res.peel_length[-1] > 0)
    pb = Problem(m, formulation, tension_only="slack")
    assert pb._fused
    lp_n = res.peel_length[-1].copy()
    det = np.zeros(m.npeel, bool)
    x = res.positions[-1].copy()
    pb.place_prescribed(x, 1.05 * m.t_end)            # a little further: fronts move
    ev = pb.evaluate(x, lp_n, det)
    assert ev.moving.any()
    rel = Relaxation(pb)
    rn = np.sqrt(np.bincount(pb.free_node, ev.g ** 2, minlength=m.nnodes))
    hot = np.nonzero(rn > 0.05 * rn.max())[0]
    x1 = x.copy()
    rel.relax(x1, lp_n, det, ev.l_p, hot)
    assert np.any(x1 != x)
    new, _, (W, A) = rel.moved(ev, x1, hot, lp_n, det, pb.energy(ev))
    full = pb.evaluate(x1.copy(), lp_n, det, ev.l_p)
    F = np.abs(full.ms.N).max()
    np.testing.assert_allclose(new.g, full.g, rtol=0, atol=1e-12 * F)
    np.testing.assert_allclose(new.ms.N, full.ms.N, rtol=0, atol=1e-12 * F)
    np.testing.assert_allclose(new.ms.l, full.ms.l, rtol=1e-13)
    np.testing.assert_allclose(new.l_p, full.l_p, rtol=0, atol=1e-11)
    np.testing.assert_allclose(new.ms.geometry.x, x1, rtol=0, atol=1e-11)
    assert np.array_equal(new.moving, full.moving) and np.array_equal(new.ms.slack,
                                                                      full.ms.slack)
    # the energies, patched from the last iterate's
    W_full, A_full = pb.energy(full)
    np.testing.assert_allclose(W, W_full, rtol=1e-10, atol=1e-14 * F)
    np.testing.assert_allclose(A, A_full, rtol=1e-10, atol=1e-16)


@pytest.mark.parametrize("formulation", ["consistent", "paper"])
@pytest.mark.parametrize("with_l_p", [True, False])
def test_compiled_relaxation_equals_the_numpy_one(formulation, with_l_p, monkeypatch):
    """The compiled relaxation (node by node, colour class after colour class)
    moves every junction where the NumPy one (class by class, batched) does,
    to round-off, with fronts moving, slack members and fixed components
    (the prescribed root's neighbours), and spends at most its member
    evaluations."""
    pytest.importorskip("numba")
    monkeypatch.setenv("SKFEM_PEEL_KERNEL", "numba")
    scene, _ = hierarchy(levels=4, branching=4, J=1.0 / 4 ** 5, delta=1.2)
    m = scene.compile()
    res = sp.solve(m, increments=12, tension_only="slack", formulation=formulation)
    assert res.ok
    pb = Problem(m, formulation, tension_only="slack")
    assert pb._fused
    lp_n = res.peel_length[-1].copy()
    det = np.zeros(m.npeel, bool)
    det[:3] = True                                    # some strips off
    x = res.positions[-1].copy()
    pb.place_prescribed(x, 1.05 * m.t_end)
    rng = np.random.default_rng(3)                    # junctions off equilibrium: some slack
    x[:, pb.free_nodes] += 0.02 * np.median(m.l0) * rng.standard_normal(
        (3, pb.free_nodes.size))
    ev = pb.evaluate(x.copy(), lp_n, det)
    assert ev.moving.any() and ev.ms.slack.any()
    hot = pb.free_nodes                               # every junction
    rel = Relaxation(pb)
    l_p = ev.l_p if with_l_p else None
    costs = []
    out = []
    for fused in (True, False):
        monkeypatch.setattr(Problem, "_fused", property(lambda self, f=fused: f))
        y = x.copy()
        costs.append(rel.relax(y, lp_n, det, l_p, hot, residual=formulation == "paper"))
        out.append(y)
    a, b = out
    assert np.abs(a - x).max() > 1e-6                 # it moved the junctions
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * np.abs(x).max())
    assert 0 < costs[0] <= costs[1]
