"""The first direction of a Newton step: slack members of junctions the
quadratic model leaves unheld are modelled taut from the start
(:func:`skfem_peel.globalization.unheld_slack`); it changes how a solve
gets there, not where."""
import numpy as np
import pytest

import skfem_peel as sp
from skfem_peel import globalization
from skfem_peel.build import hierarchy
from skfem_peel.iterate import Stats, iterate
from skfem_peel.problem import State

from scenes import at_rest, same_path_with_and_without


def _hanging_junction(J):
    """A junction hanging from a prescribed root by one strip, with two
    peeling leaves; the junction lifted towards the root, so that the
    strip is slack and the leaves are stretched.  Returns the problem, the
    iterate there and the strip's member index."""
    s = sp.Scene()
    root = s.add_node([0.0, 0.0, 3.0], name="root")
    j = s.add_node([0.0, 0.0, 1.0], name="j")
    s.add_strip(root, j, E=3.0, A=1.0, name="parent")
    for d in ([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]):
        s.add_peeling_strip(j, 2.0 * np.array(d), d, E=3.0, A=1.0, b=1.0, J=J)
    s.prescribe(root, [0.0, 0.0, 0.0])
    pb, state, x = at_rest(s.compile(), at={j: [0.0, 0.0, 1.5]})
    it = iterate(pb, state, x, Stats())
    parent = int(np.nonzero(pb.peel_of < 0)[0][0])
    return pb, it, parent


def test_slack_strip_of_a_junction_held_only_by_moving_fronts_is_foreseen():
    """Both leaves peel (their fronts keep their force: no axial stiffness in
    the model) and the strip is slack: the junction is unheld, its
    out-of-balance force pulls it away from the root, so the strip is the
    member the step makes taut."""
    pb, it, parent = _hanging_junction(J=1e-3)
    assert it.ev.moving.all() and it.ev.slack[parent]
    np.testing.assert_array_equal(globalization.unheld_slack(pb, it), [parent])
    # a motion towards the root shortens the strip: nothing foreseen
    it.r = -it.r
    assert globalization.unheld_slack(pb, it).size == 0


def test_a_junction_held_by_stuck_fronts_is_left_alone():
    """The same junction with adhesion too strong to peel: its leaves are
    taut members with their full axial stiffness, the model holds it."""
    pb, it, parent = _hanging_junction(J=1e3)
    assert not it.ev.moving.any() and it.ev.slack[parent]
    assert globalization.unheld_slack(pb, it).size == 0


@pytest.mark.parametrize("formulation", ["consistent", "paper"])
def test_foreseeing_changes_the_count_not_the_result(formulation, monkeypatch):
    """The 20-increment hierarchy path at 21 845 members with and without it:
    the same root reaction and peel lengths to the convergence tolerance,
    and the first directions did model members taut."""
    same_path_with_and_without(monkeypatch, globalization, "ANTICIPATE", "anticipated",
                               formulation)


def test_a_full_step_whose_rejection_is_certain_is_not_tried():
    """The hanging junction moved down by the step: the slack strip to the
    root is stretched (lambda_e = 1.75).  Its energy alone exceeds what the
    step is to gain at first order, so convexity proves the energy merit
    rejects the step, and :func:`certain_rejection` names the strip; the trial,
    evaluated here all the same, is rejected and obeys the bound.  A short
    step that leaves the strip slack proves nothing."""
    pb, it, parent = _hanging_junction(J=1e-3)
    j = pb.model.node_names.index("j")
    down = np.zeros(pb.free_flat.size)
    dofs = [k for k in range(pb.free_flat.size)
            if pb.free_node[k] == j and pb.free_comp[k] == 2]
    merit = globalization.Energy()
    for dz, doomed in ((-2.0, True), (-0.1, False)):
        du = down.copy()
        du[dofs] = dz
        dec = float(it.g @ du)
        assert dec < 0                                   # the leaves pull it down
        proof = globalization.certain_rejection(pb, it, du, merit)
        trial = iterate(pb, State(0.0, pb.model.X.copy(), np.zeros(pb.model.npeel),
                                  np.zeros(pb.model.npeel, bool),
                                  np.zeros(pb.model.nelems, bool)),
                        pb.add_free(it.x, du), Stats())
        change = it.energy_change(trial)
        if doomed:
            np.testing.assert_array_equal(proof.members, [parent])
            W = float(trial.W[parent])
            assert proof.dec == pytest.approx(dec) and proof.lower == pytest.approx(dec + W)
            assert W > -dec and change >= proof.lower - 1e-12
            assert not merit.accepts(it, trial, du, dec, 1.0)
        else:
            assert proof is None and trial.ev.slack[parent]


def _proofs_checked(monkeypatch, excess_only=False):
    """Every trial of the energy line search evaluated all the same (the
    proofs off in the search) and each proof :func:`certain_rejection`
    gives for it recorded: ``(accepted, dPhi - bound, bound)``; with
    ``excess_only`` only those that the slack members alone do not give."""
    monkeypatch.setattr(globalization, "FORESEE", False)
    accepts = globalization.Energy.accepts
    seen = []

    def proof_of(it, step, merit, excess):
        monkeypatch.setattr(globalization, "FORESEE", True)
        monkeypatch.setattr(globalization, "FORESEE_EXCESS", excess)
        try:
            return globalization.certain_rejection(it.ev.problem, it, step, merit)
        finally:
            monkeypatch.setattr(globalization, "FORESEE", False)
            monkeypatch.setattr(globalization, "FORESEE_EXCESS", True)

    def checked(self, it, trial, step, dec, alpha):
        ok = accepts(self, it, trial, step, dec, alpha)
        proof = proof_of(it, step, self, True)
        if proof is not None and not (excess_only and proof_of(it, step, self, False)):
            seen.append((ok, it.energy_change(trial) - proof.lower, proof.lower))
        return ok

    monkeypatch.setattr(globalization.Energy, "accepts", checked)
    return seen


def test_a_trial_proven_rejected_is_rejected(monkeypatch):
    """Every trial of the energy line search on a 10-increment hierarchy
    path at 21 845 members (slack members going taut, fronts starting and
    stopping) evaluated all the same: whenever :func:`certain_rejection`
    gives a proof, the energy merit rejects the trial and its energy change
    is above the proven bound."""
    # (the predicted remodels of the first direction leave few doomed trials)
    monkeypatch.setattr(globalization, "PREDICT_FRONTS", False)
    seen = _proofs_checked(monkeypatch)
    scene, _ = hierarchy(6, branching=4, J=1.0 / 4 ** 7, delta=2.0)
    res = sp.solve(scene, increments=10, tension_only="slack", formulation="consistent")
    assert res.ok and len(seen) >= 5
    for ok, above, lower in seen:
        assert not ok and above >= -1e-9 * abs(lower)


def _with_and_without(monkeypatch, scene, flag, on, increments):
    """A consistent hierarchy path with ``globalization.<flag>`` set to
    ``on``: the result and its counts summed over the increments."""
    monkeypatch.setattr(globalization, flag, on)
    seen = []
    res = sp.solve(scene, increments=increments, tension_only="slack",
                   formulation="consistent", callback=lambda k, s, ev, st: seen.append(st))
    assert res.ok, res.message
    return res, {k: sum(getattr(st, k) for st in seen)
                 for k in ("iterations", "factorizations", "evaluations", "corrections",
                           "second_order", "foreseen", "cuts")}


def test_certain_rejections_change_neither_the_path_nor_the_result(monkeypatch):
    """A 5-increment hierarchy path at 21 845 members with and without
    skipping the trials whose rejection is certain: the same Newton
    iterations, factorizations, remodels and second-order corrections (here
    every skipped trial is a full step, whose rejection the search goes on
    from without its value), one evaluation fewer per skipped trial, the
    same result."""
    scene, info = hierarchy(6, branching=4, J=1.0 / 4 ** 7, delta=2.0)
    # (the predicted remodels of the first direction leave few doomed trials;
    # a cut sized from a bound is another path)
    monkeypatch.setattr(globalization, "PREDICT_FRONTS", False)
    monkeypatch.setattr(globalization, "SIZE_FROM_BOUND", False)
    (a, ca), (b, cb) = (_with_and_without(monkeypatch, scene, "FORESEE", on, 5)
                        for on in (True, False))
    assert ca["foreseen"] > 0 and cb["foreseen"] == 0
    assert ca["iterations"] == cb["iterations"]
    for k in ("factorizations", "corrections", "second_order"):
        assert ca[k] == cb[k]
    assert ca["evaluations"] == cb["evaluations"] - ca["foreseen"]
    np.testing.assert_allclose(a.reaction(info["loaded"])[-1], b.reaction(info["loaded"])[-1],
                               rtol=1e-10, atol=0)


def test_ordinary_excess_is_exact_and_the_compiled_pass_agrees(monkeypatch):
    """:func:`globalization.ordinary_excess` on the hanging junction: the
    parent strip is its only ordinary member, so the excess is its energy
    change less its first-order part, which a direct computation gives; on
    a hierarchy at a perturbed configuration (members slack and taut, a
    random step) the NumPy and the compiled passes agree to round-off."""
    from skfem_peel import fast
    pb, it, parent = _hanging_junction(J=1e-3)
    j = pb.model.node_names.index("j")
    rng = np.random.default_rng(5)
    step = 0.3 * rng.normal(size=pb.free_flat.size)
    x1 = pb.add_free(it.x, step)
    m = pb.model
    a, b = m.t[:, parent]
    d0, d1 = it.x[:, b] - it.x[:, a], x1[:, b] - x1[:, a]
    lam = np.linalg.norm(d1) / m.l0[parent]
    w1 = 0.5 * pb.EA[parent] * m.l0[parent] * np.log(max(lam, 1.0)) ** 2
    N, l = it.ev.ms.N[parent], it.ev.ms.l[parent]
    want = w1 - it.W[parent] - N * d0 @ (d1 - d0) / l
    got, mag = globalization.ordinary_excess(pb, it, step)
    assert got == pytest.approx(want, rel=1e-12, abs=1e-15) and mag >= abs(got)
    assert j in pb.free_node
    if not fast.available():
        return
    from skfem_peel.problem import Problem
    scene, _ = hierarchy(4, branching=3, J=0.003)
    mdl = scene.compile()
    x = mdl.X + rng.normal(scale=0.2, size=mdl.X.shape) + [[0], [0], [0.4]]
    out = []
    for mode in ("numpy", "numba"):
        monkeypatch.setenv("SKFEM_PEEL_KERNEL", mode)
        P = Problem(mdl, "consistent", "slack")
        st = State(0.0, mdl.X.copy(), np.zeros(mdl.npeel), np.zeros(mdl.npeel, bool),
                   np.zeros(mdl.nelems, bool))
        itx = iterate(P, st, x.copy(), Stats())
        assert itx.ev.ms.slack.any() and not itx.ev.ms.slack.all()
        s = 0.05 * np.random.default_rng(6).normal(size=P.free_flat.size)
        out.append(globalization.ordinary_excess(P, itx, s))
    (e0, m0), (e1, m1) = out
    assert m0 > 0 and abs(e0 - e1) <= 1e-12 * m0 and m1 == pytest.approx(m0, rel=1e-12)


def test_the_excess_bound_proves_more_and_changes_neither_path_nor_result(monkeypatch):
    """The 10-increment hierarchy path at 21 845 members with the ordinary
    members' excess in the proof of rejection and without: the same Newton
    iterations, factorizations and cuts, no more evaluations, the same
    result; and a trial it proves rejected (evaluated all the same) is
    rejected, above its bound, where the slack members alone prove
    nothing."""
    scene, info = hierarchy(6, branching=4, J=1.0 / 4 ** 7, delta=2.0)
    monkeypatch.setattr(globalization, "PREDICT_FRONTS", False)
    monkeypatch.setattr(globalization, "SIZE_FROM_BOUND", False)
    (a, ca), (b, cb) = (_with_and_without(monkeypatch, scene, "FORESEE_EXCESS", on, 10)
                        for on in (True, False))
    for k in ("iterations", "factorizations", "cuts"):
        assert ca[k] == cb[k], k
    assert ca["evaluations"] <= cb["evaluations"]
    np.testing.assert_allclose(a.reaction(info["loaded"])[-1], b.reaction(info["loaded"])[-1],
                               rtol=1e-9, atol=0)
    # the proofs that need the excess, each checked against its trial
    monkeypatch.setattr(globalization, "FORESEE_EXCESS", True)
    seen = _proofs_checked(monkeypatch, excess_only=True)
    res = sp.solve(scene, increments=10, tension_only="slack", formulation="consistent")
    assert res.ok and len(seen) >= 3
    for ok, above, lower in seen:
        assert not ok and above >= -1e-9 * abs(lower)


def test_cuts_sized_from_the_bound_reach_the_same_result(monkeypatch):
    """The 10-increment hierarchy path at 21 845 members with the cuts of
    proven rejections sized from their bound and from their value: both
    complete, more trials skipped from the bound, the same end reaction to
    the tolerance; a cut sized from a bound ``B`` is never shorter than the
    one the trial's value ``V >= B`` would give."""
    scene, info = hierarchy(6, branching=4, J=1.0 / 4 ** 7, delta=2.0)
    monkeypatch.setattr(globalization, "PREDICT_FRONTS", False)
    # (a rejected full step relaxed at its worst junctions evaluates its trial)
    monkeypatch.setattr(globalization, "RELAX_REJECTED", False)
    (a, ca), (b, cb) = (_with_and_without(monkeypatch, scene, "SIZE_FROM_BOUND", on, 10)
                        for on in (True, False))
    assert ca["foreseen"] > cb["foreseen"]
    for B in (-0.5, 0.0, 0.3, 2.0, 3.99, 10.0):
        cut = globalization._bound_cut(globalization.Proof(np.zeros(0, np.int64), -1.0, B), 0.8)
        assert 0.08 <= cut <= 0.4
        for V in (B, B + 0.1, B + 5.0):
            assert cut >= min(max(-(-1.0) * 0.8 / (2.0 * (V + 1.0)), 0.08), 0.4)
    np.testing.assert_allclose(a.reaction(info["loaded"])[-1], b.reaction(info["loaded"])[-1],
                               rtol=1e-7, atol=0)


def test_member_excess_adds_up_to_the_energy_change_and_the_compiled_pass_agrees(
        monkeypatch):
    """:func:`globalization.member_excess` on a hierarchy at a perturbed
    configuration (members slack and taut, fronts moving in the trial) and
    a random step: the shares add up to ``Phi(trial) - Phi(it) - g . step``,
    a member the step does not move has its own energy change (zero), and
    the NumPy and compiled passes agree member by member."""
    from skfem_peel import fast
    from skfem_peel.problem import Problem
    scene, _ = hierarchy(4, branching=3, J=0.003)
    mdl = scene.compile()
    rng = np.random.default_rng(11)
    x = mdl.X + rng.normal(scale=0.2, size=mdl.X.shape) + [[0], [0], [0.4]]
    out = []
    for mode in ("numpy", "numba") if fast.available() else ("numpy",):
        monkeypatch.setenv("SKFEM_PEEL_KERNEL", mode)
        P = Problem(mdl, "consistent", "slack")
        st = State(0.0, mdl.X.copy(), np.zeros(mdl.npeel), np.zeros(mdl.npeel, bool),
                   np.zeros(mdl.nelems, bool))
        it = iterate(P, st, x.copy(), Stats())
        step = 0.05 * np.random.default_rng(12).normal(size=P.free_flat.size)
        trial = iterate(P, st, P.add_free(it.x, step), Stats())
        assert it.ev.ms.slack.any() and not it.ev.ms.slack.all() and trial.ev.moving.any()
        ex, total = globalization.member_excess(P, it, trial, step)
        assert total == pytest.approx(np.sum(ex), abs=1e-13 * np.sum(np.abs(ex)))
        scale = np.sum(np.abs(it.W)) + np.sum(np.abs(trial.W)) + np.sum(np.abs(trial.A))
        assert np.sum(ex) == pytest.approx(it.energy_change(trial) - it.g @ step,
                                           abs=1e-12 * scale)
        out.append(ex)
    # a step at one free node only: the members elsewhere change nothing
    node = P.free_node[0]
    one = np.zeros(P.free_flat.size)
    one[np.nonzero(P.free_node == node)[0]] = 0.01
    t1 = iterate(P, st, P.add_free(it.x, one), Stats())
    ex1 = globalization.member_excess(P, it, t1, one)[0]
    far = ~np.any(mdl.t == node, axis=0) & (P.peel_of < 0)
    assert far.any() and np.all(ex1[far] == 0.0)
    if len(out) == 2:
        np.testing.assert_allclose(out[0], out[1], rtol=1e-12, atol=1e-15 * scale)


def test_largest_shares_are_the_fewest_that_reach_the_need():
    """:func:`globalization._largest`: the largest entries first, as few as
    reach the sum asked for; None when more than the cap would be needed,
    or when all of them do not reach it."""
    ex = np.array([0.1, -2.0, 3.0, 0.5, 1.0, 0.0])
    np.testing.assert_array_equal(globalization._largest(ex, 2.9, 6), [2])
    np.testing.assert_array_equal(globalization._largest(ex, 3.5, 6), [2, 4])
    np.testing.assert_array_equal(globalization._largest(ex, 4.2, 6), [2, 4, 3])
    assert globalization._largest(ex, 4.2, 2) is None             # three are needed
    assert globalization._largest(ex, 4.7, 6) is None             # all positive: 4.6
    big = np.random.default_rng(3).random(10_000)
    few = np.zeros(10_000)
    few[::500] = np.random.default_rng(4).random(20)
    for v, need, cap in ((big, 5.0, 100), (big, 5.0, 6), (big, 40.0, 100),
                         (few, 0.5 * few.sum(), 100), (few, 0.9 * few.sum(), 8)):
        # (the capped O(n) path, the few entries above need / 4 cap, none)
        got = globalization._largest(v, need, cap)
        order = np.argsort(-v, kind="stable")
        k = int(np.searchsorted(np.cumsum(v[order]), need)) + 1
        if k > cap:
            assert got is None
        else:
            np.testing.assert_array_equal(got, order[:k])


def test_relaxed_full_steps_change_the_count_not_the_result(monkeypatch):
    """The 10-increment hierarchy path at 21 845 members (without the
    prediction of fronts, which leaves more full steps rejected) with
    rejected full steps relaxed at their worst junctions and without: both
    complete with the same end reaction to the tolerance; with them, steps
    are kept that the search would have cut, fewer cuts and iterations; and
    every kept step lowers the energy by Armijo's test along it."""
    from skfem_peel import newton
    scene, info = hierarchy(6, branching=4, J=1.0 / 4 ** 7, delta=2.0)
    monkeypatch.setattr(globalization, "PREDICT_FRONTS", False)
    from skfem_peel.problem import Problem
    assert newton._relaxes(Problem(scene.compile(), "consistent", "slack"))
    kept = []
    real = globalization.relaxed_full_step

    def watched(problem, state, it, du, trial, merit, stats, *rest):
        out = real(problem, state, it, du, trial, merit, stats, *rest)
        if out[0] is not None:
            step = np.take(out[0].x, problem.free_flat) - np.take(it.x, problem.free_flat)
            kept.append((it.energy_change(out[0]), float(it.g @ step), it.noise()))
        return out

    monkeypatch.setattr(globalization, "relaxed_full_step", watched)
    runs = {}
    for on in (True, False):
        monkeypatch.setattr(globalization, "RELAX_REJECTED", on)
        seen = []
        res = sp.solve(scene, increments=10, tension_only="slack", formulation="consistent",
                       callback=lambda k, s, ev, st: seen.append(st))
        assert res.ok, res.message
        runs[on] = res, {k: sum(getattr(st, k) for st in seen)
                         for k in ("iterations", "cuts", "relaxed")}
    (a, ca), (b, cb) = runs[True], runs[False]
    assert ca["relaxed"] == len(kept) > 0 and cb["relaxed"] == 0
    assert ca["cuts"] < cb["cuts"] and ca["iterations"] < cb["iterations"]
    for dphi, dec, noise in kept:    # (below its round-off the gradients decide)
        assert dec < 0 and (dphi <= globalization.SIGMA * dec or -dec < 1e3 * noise)
    np.testing.assert_allclose(a.reaction(info["loaded"])[-1], b.reaction(info["loaded"])[-1],
                               rtol=1e-8, atol=0)
