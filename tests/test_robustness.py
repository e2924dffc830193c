"""Robustness suite at CI size (the full suite: benchmarks/robustness.py).

Every solvable scene completes: random staple pins of both readings under
both boundary conditions and both formulations, tension-only trees of 10^4
members with the cone property (checked here by a feasibility LP), stiff and
soft scenes, and the rigid substrate.  A completed run has no NaN, no free
node below the substrate and equilibrium at its free DOFs to the tolerance
the solver reports.
"""
import re
from pathlib import Path

import numpy as np
import pytest

import skfem_peel as sp
from skfem_peel.build import double_peel, hierarchy, stalk, staple_pin
from skfem_peel.truss import internal_forces


def _clean(res, scene_model=None):
    assert res.ok, res.message
    assert np.all(np.isfinite(res.peel_length)) and np.all(np.isfinite(res.reactions))
    if res.store == "full":
        x = res.positions
        assert np.all(np.isfinite(x))
        m = res.model
        h = np.einsum('kij,i->kj', x - m.substrate_point[None, :, None], m.substrate_normal)
        assert h.min() > -1e-9 * max(1.0, float(np.abs(m.X).max()))


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
@pytest.mark.parametrize("orientation", ["random", "random_peel"])
@pytest.mark.parametrize("bc", ["I", "II"])
def test_random_staple_pins_complete(bc, orientation, formulation):
    """Seeds 26, 36, 85, 86 of the random BC II pin stopped the old solver
    ("Newton did not converge in 25 iterations"); all of these complete."""
    for seed in (26, 36, 85, 86):
        scene, info = staple_pin(orientation=orientation, seed=seed, bc=bc, contrast=10.0)
        res = sp.solve(scene, increments=50, tension_only="slack", substrate="contact",
                       formulation=formulation)
        _clean(res)
        # equilibrium at the free junctions to the tolerance (contact forces aside)
        free = info["junctions"][1:] if bc == "II" else []
        for j in free:
            R = res.reaction(int(j))[-1]
            if int(j) not in res.contact_nodes[-1]:
                assert np.linalg.norm(R) < 1e-7


def _strictly_tense_equilibrium_exists(model):
    """Feasibility LP: member forces N >= 1 in equilibrium at every free DOF.
    A tension-only structure that has one carries small loads with every
    member taut (no first-order mechanism)."""
    from scipy.optimize import linprog
    from scipy.sparse import coo_matrix

    m = model
    d = m.X[:, m.t[1]] - m.X[:, m.t[0]]
    n = d / np.linalg.norm(d, axis=0)
    rows, cols, vals = [], [], []
    for c in range(3):              # equilibrium rows of the free DOFs
        for end, sign in ((1, 1.0), (0, -1.0)):
            rows.append(m.dof[c, m.t[end]])
            cols.append(np.arange(m.nelems))
            vals.append(sign * n[c])
    A = coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                   shape=(m.dof.size, m.nelems)).tocsr()[m.free_dofs]
    res = linprog(np.zeros(m.nelems), A_eq=A, b_eq=np.zeros(A.shape[0]),
                  bounds=(1.0, None), method="highs")
    return res.status == 0


def test_tree_generator_has_no_first_order_mechanism():
    scene, info = hierarchy(levels=5, branching=3, leaves="fixed", delta=0.5)
    assert _strictly_tense_equilibrium_exists(scene.compile())
    # a fan that does not surround its parent's direction does not have one
    s = sp.Scene()
    top, j = s.add_node([0, 0, 10.0]), s.add_node([0, 0, 5.0])
    s.add_strip(top, j, E=3.0, A=1.0)
    ends = s.add_nodes(np.array([[1.0, 2.0, 3.0], [0.0, 1.0, -1.0], [0.0, 0.0, 0.0]]))
    s.add_strips(np.full(3, j), ends, E=3.0, A=1.0)
    s.prescribe(top, [0, 0, 0.1])
    for e in ends:
        s.fix(int(e))
    assert not _strictly_tense_equilibrium_exists(s.compile())


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
def test_tension_only_elastic_tree_1e4_members(formulation):
    scene, info = hierarchy(levels=7, branching=3, leaves="fixed", delta=0.5)
    assert info["n_members"] == 9841
    res = sp.solve(scene, increments=5, tension_only="slack", store="history",
                   formulation=formulation)
    _clean(res)
    assert res.reactions[-1, 2, 0] > 0


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
def test_peeling_tree_1e4_members(formulation):
    scene, info = hierarchy(levels=7, branching=3, J=1.0 / 3 ** 8, delta=2.0)
    res = sp.solve(scene, increments=10, tension_only="slack", store="history",
                   formulation=formulation)
    _clean(res)
    assert np.sum(res.peel_length[-1] > 0) > 1000


def _stalk(E_stalk, J=0.01):
    scene, info = stalk(E_stalk, J=J)
    return scene, info["junction"]


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
@pytest.mark.parametrize("E_stalk", [3e-8, 3.0, 3e8])
def test_stiffness_ratios_of_1e8(E_stalk, formulation):
    """A stalk 1e8 times stiffer (or softer) than its arms: the convergence
    test follows the force scale and the round-off level, the run completes
    and the free junction is in equilibrium relative to the forces."""
    s, j = _stalk(E_stalk)
    res = sp.solve(s, increments=40, formulation=formulation)
    _clean(res)
    F = np.abs(res.axial_force[-1]).max()
    assert np.linalg.norm(res.reaction(j)[-1]) < 1e-6 * F + 1e-8


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
@pytest.mark.parametrize("J", [1e-9, 1e-3, 1e6])
def test_adhesion_from_1e_9_to_1e6(J, formulation):
    """J = 1e6: nothing can peel, the arms are stretched far beyond
    lambda_e = e where the log-strain force falls (a non-convex energy):
    the shifted Newton iteration still finds an equilibrium."""
    s, j = _stalk(30.0, J)
    res = sp.solve(s, increments=40, formulation=formulation, tension_only="slack")
    _clean(res)
    if J >= 1e6:
        assert np.all(res.peel_length == 0)
    else:
        assert res.peel_length[-1].min() > 1.0


def test_node_pulled_through_the_substrate_stops_or_rests_on_it():
    """The old solver let a free node cross the rigid substrate and called the
    run completed.  A random staple pin whose end junction goes slack: "stop"
    ends the run naming the node, "contact" keeps it above the substrate (a
    node below the substrate is never held there by taut members, whose ends
    are all above it: it sits in a slack region where any position is an
    equilibrium, and contact picks one above); a prescribed node driven below
    it (Case I pulled down) stops the run in either mode."""
    scene, info = staple_pin(orientation="random", seed=22, bc="II", contrast=10.0)
    res = sp.solve(scene, increments=50, tension_only="slack")
    assert res.status == "substrate", res.message
    assert "node 5 'J6' went below the rigid substrate" in res.message
    assert res.n_increments == res.failed_increment - 1 > 0
    res = sp.solve(scene, increments=50, tension_only="slack", substrate="contact")
    _clean(res)                       # no node below the substrate
    assert res.positions[:, 2, 5].min() >= 0.0
    scene, info = double_peel("I", delta=30.0, alpha=-90.0)
    for mode in ("stop", "contact"):
        res = sp.solve(scene, increments=20, tension_only="slack", substrate=mode)
        assert res.status == "substrate", res.message
        assert "node 0 'apex' is prescribed below the rigid substrate" in res.message
        assert res.positions[:, 2, info["apex"]].min() >= 0


def _in_equilibrium(res):
    """Every free node in equilibrium, assembled anew from the stored forces."""
    m = res.model
    x = res.positions[-1]
    d = x[:, m.t[1]] - x[:, m.t[0]]
    F = internal_forces(res.axial_force[-1], d / np.linalg.norm(d, axis=0), m.t, m.nnodes)
    free = np.isin(m.dof, m.free_dofs).all(axis=0)
    free[res.contact_nodes[-1]] = False
    scale = float(np.abs(res.axial_force[-1]).max())
    assert free.sum() > 0 and np.abs(F[:, free]).max() <= 1e-6 * scale + 1e-8


def test_fuzzer_scene_that_plain_newton_cannot_solve(monkeypatch):
    """A random network the fuzzing suite found (consistent formulation,
    segmented strips that go slack, a junction whose strips nearly lie in one
    plane): the energy Newton iteration without the predicted remodels of
    its first direction does not converge even with 8 cut-backs; its
    Levenberg-Marquardt fallback completes it, with every junction in
    equilibrium.  With them (the default) Newton alone completes it."""
    from skfem_peel import globalization, newton
    scene, settings = sp.load_scene(Path(__file__).parent / "data" / "fuzz_near_mechanism.json")
    solver = dict(settings["solver"])
    res = sp.solve(scene, **solver)              # (its segmented strips straightened: at once)
    assert res.ok and sum(res.newton_iterations) == 0, res.message
    _in_equilibrium(res)
    monkeypatch.setattr(newton, "STRAIGHTEN", False)
    monkeypatch.setattr(newton, "DAMPED_ITER", 0)
    monkeypatch.setattr(globalization, "PREDICT_FRONTS", False)
    assert sp.solve(scene, **solver).status == "diverged"
    for damped, predict in ((4, False), (0, True)):
        monkeypatch.setattr(newton, "DAMPED_ITER", damped)
        monkeypatch.setattr(globalization, "PREDICT_FRONTS", predict)
        res = sp.solve(scene, **solver)
        assert res.ok, res.message
        assert np.all(np.isfinite(res.positions)) and np.all(np.isfinite(res.peel_length))
        _in_equilibrium(res)


def test_fuzzer_detachment_scene_was_a_spurious_peel_root(monkeypatch):
    """A random network with a detachment that the fuzzing suite found
    diverging (8 cut-backs, then only the Levenberg-Marquardt fallback
    solved it).  The cause was the return map: warm-started from a previous
    iterate's peel length, it converged to a root of the log-strain criterion
    in compression (a slack strip "peeling", 12 times too far), whose tangent
    is indefinite.  With slack strips releasing no energy
    (:func:`skfem_peel.peel.phi_and_slope`) plain Newton solves it, every
    junction in equilibrium and every moving front's strip taut."""
    from skfem_peel import newton
    scene, settings = sp.load_scene(Path(__file__).parent / "data" / "fuzz_detachment.toml")
    monkeypatch.setattr(newton, "DAMPED_ITER", 0)
    res = sp.solve(scene, **dict(settings["solver"]))
    assert res.ok, res.message
    assert np.all(np.isfinite(res.positions)) and np.all(np.isfinite(res.peel_length))
    _in_equilibrium(res)
    m = res.model
    grew = np.nonzero(res.peel_length[-1] > res.peel_length[-2])[0]
    grew = grew[~res.detached[-1, grew]]
    assert grew.size and np.all(res.axial_force[-1, m.peel_elem[grew]] > 0)


_BEYOND_E = ["fuzz_paper_stalls.toml", "fuzz_paper_beyond_e.json"]


@pytest.mark.parametrize("name", _BEYOND_E)
def test_paper_failures_from_the_fuzzer_complete_with_straight_strips(name):
    """The paper's criterion stalled on these (a segmented strip stretched
    beyond lambda_e = e, held sideways by geometric stiffness only); with
    the strips straightened (:meth:`Problem.straightened`) they complete,
    every junction in equilibrium."""
    scene, settings = sp.load_scene(Path(__file__).parent / "data" / name)
    res = sp.solve(scene, **dict(settings["solver"]))
    assert res.ok, res.message
    _in_equilibrium(res)


@pytest.mark.xfail(strict=True, reason="known: without the straightened strips the paper's "
                   "criterion stalls where a segmented strip is stretched beyond lambda_e = e "
                   "(the log-strain force softens); found by the fuzzing suite, "
                   "docs/robustness.md")
@pytest.mark.parametrize("name", _BEYOND_E)
def test_known_paper_failures_from_the_fuzzer(name, monkeypatch):
    """Strict: the day these complete, this fails and the marker must go."""
    from skfem_peel import newton
    monkeypatch.setattr(newton, "STRAIGHTEN", False)
    scene, settings = sp.load_scene(Path(__file__).parent / "data" / name)
    res = sp.solve(scene, **dict(settings["solver"]))
    assert res.ok, res.message


@pytest.mark.parametrize("name", _BEYOND_E)
def test_paper_failure_beyond_e_says_why(name, monkeypatch):
    """Those scenes without the straightened strips: the consistent
    formulation completes them, and the paper's run, as long as it fails,
    says which member is beyond ``lambda_e = e`` and that the consistent
    formulation solved the increment."""
    from skfem_peel import newton
    monkeypatch.setattr(newton, "STRAIGHTEN", False)
    scene, settings = sp.load_scene(Path(__file__).parent / "data" / name)
    solver = dict(settings["solver"])
    assert sp.solve(scene, **dict(solver, formulation="consistent")).ok
    res = sp.solve(scene, **solver)
    assert res.ok or re.search(r"strip \d+ segment \d+ is stretched to lambda_e = [\d.]+ > e, "
                               r"where the log-strain force softens \(formulation="
                               r"'consistent' solved this increment\)", res.message), res.message
    assert "\n" not in res.message


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
def test_fuzzer_scene_that_goes_slack_stops_or_completes(formulation):
    """A random network the fuzzing suite kept as a paper failure: in one
    increment (and in the first of 20) a segment goes into compression, so
    ``tension_only="stop"`` stops, naming it, under both criteria, and
    ``tension_only="slack"`` completes."""
    scene, settings = sp.load_scene(Path(__file__).parent / "data"
                                    / "fuzz_paper_one_increment.toml")
    solver = dict(settings["solver"], formulation=formulation)
    res = sp.solve(scene, **solver)
    assert res.status == "slack", res.message
    assert "went into compression" in res.message and "strip 1 segment 0" in res.message
    res = sp.solve(scene, **dict(solver, tension_only="slack"))
    assert res.ok, res.message
    assert np.all(np.isfinite(res.positions)) and np.all(np.isfinite(res.peel_length))


def test_paper_start_from_the_consistent_solution_gives_the_same_path(monkeypatch):
    """The paper formulation started from the predictor and from the
    consistent solution of every increment (what ``PAPER_FIRST = "auto"``
    switches to in a cascade of fronts) converge to the same solutions of
    eq. 15: reactions and peel lengths agree to the Newton tolerance."""
    from skfem_peel import newton
    scene, _ = hierarchy(levels=4, branching=3, J=1.0 / 3 ** 5, delta=2.0)
    runs, restarts = {}, {}
    for mode in ("predictor", "consistent"):
        monkeypatch.setattr(newton, "PAPER_FIRST", mode)
        count = []
        res = sp.solve(scene, increments=10, tension_only="slack", store="history",
                       callback=lambda k, s, ev, st: count.append(st.restarts))
        _clean(res)
        runs[mode], restarts[mode] = res, sum(count)
    assert restarts["predictor"] == 0 and restarts["consistent"] == 10
    a, b = runs["predictor"], runs["consistent"]
    assert np.sum(a.peel_length[-1] > 0) > 50
    scale = float(np.abs(a.reactions).max())
    assert np.abs(a.reactions - b.reactions).max() <= 1e-6 * scale
    assert np.abs(a.peel_length - b.peel_length).max() <= 1e-6 * max(1.0, a.peel_length.max())


def test_paper_start_switches_with_the_cost_of_an_increment(monkeypatch):
    """``PaperStart``: from the predictor until an increment costs more than
    ``SWITCH_ITER`` iterations that way, then from the consistent solution
    until one costs at most ``QUIET``."""
    from skfem_peel import newton
    monkeypatch.setattr(newton, "PAPER_FIRST", "auto")
    start = newton.PaperStart()
    assert not start.consistent
    start.record(True, newton.SWITCH_ITER)
    assert not start.consistent
    start.record(True, newton.SWITCH_ITER + 1)
    assert start.consistent
    start.record(False, newton.QUIET + 1)
    assert start.consistent
    start.record(False, newton.QUIET)
    assert not start.consistent
    monkeypatch.setattr(newton, "PAPER_FIRST", "predictor")
    start = newton.PaperStart()
    start.record(True, 10 ** 6)
    assert not start.consistent


def _v(pull):
    """A symmetric V: a junction 10 above the substrate, two peeling arms of
    length sqrt(125) to fronts at x = -5, 5, pulled straight up by ``pull``."""
    s = sp.Scene()
    a = s.add_node([0.0, 0.0, 10.0])
    for d in (-1.0, 1.0):
        s.add_peeling_strip(a, front=[5.0 * d, 0.0, 0.0], n_p=[d, 0.0, 0.0], E=3.0, A=1.0,
                            b=1.0, J=0.01)
    s.prescribe(a, [0.0, 0.0, pull])
    return s, a


def _v_reference(pull):
    """The peel length of an arm of :func:`_v` pulled by ``pull``, consistent
    criterion, on the branch the loading follows: the root of ``phi`` where
    ``lambda_e < e`` (references.phi_ref; the bracket from brentq on the
    stretch)."""
    from scipy.optimize import brentq

    from references import phi_ref
    xs, Xe, n_p = np.array([0.0, 0.0, 10.0 + pull]), np.array([5.0, 0.0, 0.0]), \
        np.array([1.0, 0.0, 0.0])
    l0 = float(np.hypot(5.0, 10.0))
    lam = lambda lp: np.linalg.norm(Xe + lp * n_p - xs) / (l0 + lp)
    hi = l0
    while lam(hi) > 1.0:
        hi *= 2.0
    lo = brentq(lambda lp: lam(lp) - np.e, 0.0, hi, xtol=1e-12) if lam(0.0) > np.e else 0.0
    f = lambda lp: phi_ref(lp, xs, Xe, n_p, l0, 3.0, 1.0, 1.0, 0.01, "consistent")
    assert f(lo) > 0 > f(hi)
    return brentq(f, lo, hi, xtol=1e-13, rtol=1e-15)


@pytest.mark.parametrize("pull", [1000.0, 1e6])
def test_consistent_increment_does_not_step_over_the_peel_onset(pull):
    """A V pulled by 90 (and 10^5) arm lengths in one increment, consistent
    criterion: the trial stretches the arms to lambda_e = 90 (9e4), where
    ``phi < 0`` (the criterion falls beyond lambda_e = e), so a return map
    from the trial alone leaves them unpeeled (stored energy 680 against 84
    at 1000).  They peel in the same one increment, without cut-backs, to
    the answer of 20 increments and of the exact reference; the paper's
    criterion, which rises with the stretch, peels them too."""
    want = _v_reference(pull)
    assert want > 3 * pull
    for n in (1, 20):
        s, a = _v(pull)
        res = sp.solve(s, increments=n, formulation="consistent")
        assert res.ok, res.message
        assert sum(res.cutbacks) == 0
        np.testing.assert_allclose(res.peel_length[-1], want, rtol=1e-9)
        assert np.all(res.elastic_stretch[-1] < 1.1)
    s, a = _v(pull)
    one = sp.solve(s, increments=1, formulation="paper")
    assert one.ok and np.all(one.peel_length[-1] > 3 * pull)


def test_a_segmented_peeling_strip_peels_and_starts_straight():
    """Case III with 1 000 segments per arm, both criteria: the arms' last
    segments are a hundredth of them, so every increment's trial stretches
    them far beyond lambda_e = e; the increments start from the arms
    straightened (uniformly stretched, the front placed by the return map
    of the whole arm), which is their equilibrium here (the apex, their only
    junction, is prescribed): no Newton iteration, no cut-back, the answer
    of one segment per arm."""
    from skfem_peel.build import double_peel
    for formulation in ("paper", "consistent"):
        one, info = double_peel("III")
        ref = sp.solve(one, increments=50, formulation=formulation)
        many, _ = double_peel("III", segments=1000)
        res = sp.solve(many, increments=50, formulation=formulation)
        assert res.ok and ref.ok, res.message
        assert sum(res.cutbacks) == 0 and sum(res.newton_iterations) == 0
        np.testing.assert_allclose(res.peel_length[-1], ref.peel_length[-1], rtol=1e-7)
        np.testing.assert_allclose(res.reaction(info["apex"])[-1],
                                   ref.reaction(info["apex"])[-1], rtol=1e-7)
