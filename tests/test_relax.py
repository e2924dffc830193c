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
    new, _, (W, A), _, _ = Relaxation(pb).moved(ev, x1, hot, np.zeros(0), det, pb.energy(ev))
    full = pb.evaluate(x1.copy(), np.zeros(0), det)
    F = np.abs(full.ms.N).max()
    np.testing.assert_allclose(new.g, full.g, rtol=0, atol=1e-12 * F)
    np.testing.assert_allclose(W, pb.energy(full)[0], rtol=1e-10, atol=1e-14 * F)
    assert A.size == 0


@pytest.mark.parametrize("inplace", [False, True])
@pytest.mark.parametrize("formulation", ["consistent", "paper"])
def test_evaluation_of_the_moved_members_equals_a_full_one(formulation, inplace, monkeypatch):
    """After a relaxation the iterate is made from the last one by evaluating
    again only the members of the relaxed junctions (compiled evaluation):
    forces, residual, peel lengths, fronts, energies, the energy change and
    the sums the iteration's tests read equal those of a full evaluation of
    the same positions, to round-off (the maxima exactly).  Patched in place,
    the last evaluation gets back every value it had when undone."""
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
    # one strip at a hot junction detached (its member off: not returned again)
    det[np.nonzero(np.isin(pb.start_p, hot))[0][0]] = True
    x = x.copy()                                      # (the evaluation froze the positions)
    ev = pb.evaluate(x, lp_n, det)
    x1 = x.copy()
    rel.relax(x1, lp_n, det, ev.l_p, hot)
    assert np.any(x1 != x)
    # the evaluation's own (frozen) energies where it made them, as a solve passes them
    energies = ev.energies if ev.energies is not None else pb.energy(ev)
    before = {k: a.copy() for k, a in (("l_p", ev.l_p), ("active", ev.active),
                                        ("moving", ev.moving), ("g", ev.g), ("l", ev.ms.l),
                                        ("N", ev.ms.N), ("dN_dl", ev.ms.dN_dl),
                                        ("slack", ev.ms.slack), ("W", energies[0]),
                                        ("A", energies[1]))}
    sums0 = ev.sums
    E0 = float(np.sum(energies[0]) + np.sum(energies[1]))
    new, _, (W, A), dW, undo = rel.moved(ev, x1, hot, lp_n, det, energies, inplace=inplace)
    assert (undo is not None) == inplace and (new.ms.N is ev.ms.N) == inplace
    full = pb.evaluate(x1.copy(), lp_n, det, before["l_p"])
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
    E1 = float(np.sum(W_full) + np.sum(A_full))
    assert dW == pytest.approx(E1 - E0, rel=1e-8, abs=1e-13 * abs(E0))
    got, want = new.sums, full.sums
    assert got is not None and want is not None
    assert got.N_max == want.N_max and got.x_max == want.x_max
    for k in ("N", "l", "l_p", "N_sq"):
        assert getattr(got, k) == pytest.approx(getattr(want, k), rel=1e-12, abs=1e-12 * F)
    if formulation == "consistent":      # (the energies made in the evaluation's pass)
        assert got.E_abs == pytest.approx(want.E_abs, rel=1e-12)
    if inplace:
        undo()
        assert ev.sums is sums0
        for k, a in (("l_p", ev.l_p), ("active", ev.active), ("moving", ev.moving),
                     ("g", ev.g), ("l", ev.ms.l), ("N", ev.ms.N), ("dN_dl", ev.ms.dN_dl),
                     ("slack", ev.ms.slack), ("W", energies[0]), ("A", energies[1])):
            assert np.array_equal(a, before[k]), k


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


def test_relaxation_moves_no_junction_farther_than_max_step(monkeypatch):
    """``max_step`` (the largest nodal move of a correction) holds for the
    local relaxations too, measured from where they start: the relaxation of
    a tree's junctions out of equilibrium after a step (``newton._relax``,
    which patches the iterate's arrays in place) is kept without a bound and
    refused under a bound below its largest move — the iterate then has
    every value back, bit for bit — and so is a full step's worst junctions'
    relaxation (``globalization.relaxed_full_step``), also for a step capped
    at ``max_step`` as the line search caps it; the trial it relaxed in place
    then has its values back."""
    pytest.importorskip("numba")
    monkeypatch.setenv("SKFEM_PEEL_KERNEL", "numba")
    from skfem_peel import globalization, relax
    from skfem_peel.iterate import Settings, Stats, iterate
    from skfem_peel.problem import State
    scene, info = hierarchy(levels=4, branching=4, J=1.0 / 4 ** 5, delta=2.0)
    m = scene.compile()
    pb = Problem(m, "consistent", tension_only="slack")
    assert pb._fused                                  # (the patched evaluation)
    n = m.npeel
    state = State(0.0, m.X.copy(), np.zeros(n), np.zeros(n, bool), np.zeros(m.nelems, bool))
    x = m.X.copy()
    pb.place_prescribed(x, 0.2 * m.t_end)          # the root pulled, the junctions left behind

    def fresh():                                   # (a relaxation may consume its iterate)
        return iterate(pb, state, x.copy(), Stats())

    def values(it):
        ev = it.ev
        return [a.copy() for a in (ev.l_p, ev.active, ev.moving, it.g, ev.ms.l, ev.ms.N,
                                   ev.ms.dN_dl, ev.ms.slack, *it._energy())]

    ref = fresh()
    rn = np.sqrt(np.bincount(pb.free_node, ref.r ** 2, minlength=m.nnodes))
    hot = np.nonzero(rn > newton.RELAX_HOT * rn.max())[0]
    it = fresh()
    kept = newton._relax(pb, state, it, Stats(), False)
    assert kept is not it and kept.ev.ms.N is it.ev.ms.N     # kept, patched in place
    assert ref.energy_change(kept) < 0
    move = relax.largest_move(ref.x, kept.x, hot)
    assert move == relax.largest_move(ref.x, kept.x, pb.free_nodes) > 0
    it = fresh()
    before = values(it)
    assert newton._relax(pb, state, it, Stats(), False, 0.5 * move) is it
    assert all(np.array_equal(a, b) for a, b in zip(values(it), before))
    assert newton._relax(pb, state, fresh(), Stats(), False, 2.0 * move) is not None

    # a Newton step with one junction thrown: kept with it relaxed, or refused
    merit = globalization.Energy()
    du = merit.direction(pb, ref, Stats())
    j = pb.free_nodes[pb.free_nodes.size // 2]
    du[pb.free_node == j] += 0.3
    for cap in (np.inf, 0.999 * float(np.abs(du).max())):
        d = globalization._capped(du, Settings(max_step=cap))     # as the search caps it
        at = pb.add_free(ref.x, d)                                   # where the step puts them
        got, _ = globalization.relaxed_full_step(pb, state, ref, d, None, merit, Stats())
        assert got is not None
        own = relax.largest_move(at, got.x, pb.free_nodes)
        assert 0 < own < 0.5 * cap
        for bound, ok in ((cap, True), (own * (1 + 1e-9), True), (0.5 * own, False)):
            got, _ = globalization.relaxed_full_step(pb, state, ref, d, None, merit, Stats(),
                                                     bound)
            assert (got is not None) == ok, (cap, bound)
        # a trial the relaxation patched in place and did not keep is put back whole
        trial = globalization._trial(pb, state, ref, d, Stats())
        before = values(trial)
        got, _ = globalization.relaxed_full_step(pb, state, ref, d, trial, merit, Stats(),
                                                 0.5 * own)
        assert got is None
        assert all(np.array_equal(a, b) for a, b in zip(values(trial), before))


def test_a_problem_with_another_criterion_relaxes_with_its_own(monkeypatch):
    """``Problem.with_criterion`` (the consistent restart of a paper solve)
    shares the relaxation's member lists but not its criterion: a relaxed
    iterate of the consistent problem made after the paper problem has
    relaxed equals a full consistent evaluation of its positions."""
    pytest.importorskip("numba")
    monkeypatch.setenv("SKFEM_PEEL_KERNEL", "numba")
    from skfem_peel import relax
    from skfem_peel.iterate import Stats, iterate
    from skfem_peel.peel import phi_consistent
    from skfem_peel.problem import State
    scene, _ = hierarchy(levels=4, branching=4, J=1.0 / 4 ** 5, delta=1.2)
    m = scene.compile()
    res = sp.solve(m, increments=12, tension_only="slack", formulation="consistent")
    lp_n = res.peel_length[-1].copy()
    det = np.zeros(m.npeel, bool)
    state = State(0.0, res.positions[-1].copy(), lp_n, det, np.zeros(m.nelems, bool))
    paper = Problem(m, "paper", tension_only="slack")
    relax.of(paper)                                   # (the paper iteration relaxed first)
    pc = paper.with_criterion(phi_consistent, "consistent")
    rel = relax.of(pc)
    assert rel.problem is pc and relax.of(paper).problem is paper
    assert rel.members is relax.of(paper).members     # (the lists shared)
    x = res.positions[-1].copy()
    pc.place_prescribed(x, 1.05 * m.t_end)            # a little further: fronts move
    it = iterate(pc, state, x, Stats())
    assert it.ev.moving.any()
    rn = np.sqrt(np.bincount(pc.free_node, it.r ** 2, minlength=m.nnodes))
    hot = np.nonzero(rn > 0.1 * rn.max())[0]
    new = rel.relaxed(state, it, hot, Stats())
    full = iterate(pc, state, new.x.copy(), Stats(), l_p0=new.ev.l_p)
    F = np.abs(full.ev.ms.N).max()
    np.testing.assert_allclose(new.ev.l_p, full.ev.l_p, rtol=0, atol=1e-11)
    np.testing.assert_allclose(new.g, full.g, rtol=0, atol=1e-12 * F)
