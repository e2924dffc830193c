"""Numerical stability: flat starts, huge steps, extreme parameters, big networks.
Every run must finish (or stop with a status naming where and why), never NaN."""
import numpy as np
import pytest

import skfem_peel as sp
from skfem_peel.build import double_peel, hierarchy, staple_pin
from references import single_strip_history


def _assert_clean(res, free_nodes=(), tol=1e-8):
    assert np.all(np.isfinite(res.peel_length))
    assert np.all(np.isfinite(res.reactions))
    if res.store == "full":
        assert np.all(np.isfinite(res.positions))
        for j in free_nodes:                       # equilibrium at free junctions
            R = res.reaction(j)
            assert np.all(np.linalg.norm(R, axis=1) < 10 * tol)


def _free_junctions(info, bc):
    return [int(j) for j in info["junctions"][1:]] if bc == "II" else []


@pytest.mark.parametrize("bc", ["I", "II"])
@pytest.mark.parametrize("theta0", [0.0, 0.1])
def test_flat_start_staple_pin(theta0, bc):
    """Laterals at (or near) 0 deg: the tangent is singular at the undeformed
    state; the regularized, damped Newton still follows the path."""
    scene, info = staple_pin(theta0=theta0, contrast=10.0, bc=bc)
    res = sp.solve(scene, increments=40)
    assert res.ok, res.message
    _assert_clean(res, _free_junctions(info, bc))
    assert res.peel_length[-1].max() > 10.0


@pytest.mark.parametrize("n", [1, 2, 5])
def test_few_increments_case_III(n):
    """With the apex prescribed, any number of increments lands on the exact
    end state (monotonic loading is path-independent for a single strip)."""
    scene, info = double_peel("III")
    res = sp.solve(scene, increments=n)
    assert res.ok
    X = scene.X[:, info["apex"]]
    for k, s in enumerate(scene.strips):
        lp, _ = single_strip_history(X, info["displacement"], s.front, s.n_p,
                                     3.0, 1.0, 1.0, 0.01, 1)
        assert res.peel_length[-1, k] == pytest.approx(lp[-1], rel=1e-10)


@pytest.mark.parametrize("n", [1, 2, 5])
@pytest.mark.parametrize("bc", ["I", "II"])
def test_few_increments_staple_pin(n, bc):
    scene, info = staple_pin(contrast=10.0, bc=bc)
    res = sp.solve(scene, increments=n)
    assert res.ok, res.message
    _assert_clean(res, _free_junctions(info, bc))
    # the end state is close to a finely incremented run
    fine = sp.solve(staple_pin(contrast=10.0, bc=bc)[0], increments=100)
    F, Ff = res.reaction(0)[-1], fine.reaction(0)[-1]
    assert np.linalg.norm(F - Ff) < 0.05 * np.linalg.norm(Ff)


def test_cutbacks_are_automatic_and_reported(monkeypatch):
    """Newton limited to 6 iterations (and no Levenberg-Marquardt fallback)
    cannot take the whole path in one step: the increment is cut back, the
    cuts are counted, the run finishes."""
    from skfem_peel import newton
    monkeypatch.setattr(newton, "DAMPED_ITER", 0)
    scene, info = staple_pin(contrast=10.0, bc="II")
    res = sp.solve(scene, increments=1, max_iter=6)
    assert res.ok and res.cutbacks[1] > 0
    _assert_clean(res, _free_junctions(info, "II"))
    # with no cut-backs allowed it stops, naming increment, iterations, culprit
    res = sp.solve(staple_pin(contrast=10.0, bc="II")[0], increments=1, max_iter=4,
                   max_cutbacks=0)
    assert res.status == "diverged" and res.n_increments == 0
    assert res.message.startswith("increment 1 (t = 1):")
    assert "did not converge in 4 iterations" in res.message
    assert "largest at node" in res.message


@pytest.mark.parametrize("kw", [
    dict(contrast=1e6), dict(contrast=1e6, bc="II"), dict(J=1e-9, bc="II"),
    dict(E_lateral=1e-6, bc="II"), dict(E_lateral=1e6, bc="II"),
], ids=["contrast1e6-I", "contrast1e6-II", "J1e-9", "soft", "stiff"])
def test_extreme_parameters(kw):
    scene, info = staple_pin(**kw)
    res = sp.solve(scene, increments=40)
    assert res.ok, res.message
    _assert_clean(res, _free_junctions(info, kw.get("bc", "I")))


def test_zero_adhesion_is_refused_or_detaches():
    """J = 0 with no bonded length: nothing holds the strip, its energy falls
    without bound as it peels (the old solver returned l_p = 6e17 as
    "completed"): refused, naming the strip.  With a bonded length the strips
    come off as soon as they are stretched, and the run completes."""
    with pytest.raises(sp.SceneError, match=r"strip 5 'lateral1\+': J = 0 .* no bonded_length"):
        staple_pin(J=0.0, bc="II")
    s = sp.Scene()
    j = s.add_node([0, 0, 1.0])
    with pytest.raises(sp.SceneError, match=r"strip 0: J = 0 \(at the end of the peel path\)"):
        s.add_peeling_strip(j, [1, 0, 0], [1, 0, 0], E=1, A=1, b=1,
                            J=[(0.0, 0.01), (1.0, 0.0)])
    scene, info = staple_pin(J=0.0, bc="II", bonded_length=0.5)
    res = sp.solve(scene, increments=20, tension_only="slack", substrate="contact")
    assert res.ok, res.message
    assert res.detached[-1].all()
    assert np.all(np.isfinite(res.positions))


def test_adhesion_so_strong_nothing_peels():
    scene, info = staple_pin(J=1e3, bc="II")
    res = sp.solve(scene, increments=20)
    assert res.ok and np.all(res.peel_length == 0.0)
    assert np.all(res.phi < 0)


def test_random_3d_orientations():
    """Random 3-D stalks and arms, random pull: tension-only with slack."""
    rng = np.random.default_rng(7)
    s = sp.Scene()
    top = s.add_node([0, 0, 20.0])
    js = s.add_nodes(np.vstack((rng.uniform(-4, 4, (2, 6)), rng.uniform(4, 12, (1, 6)))))
    s.add_strips(np.full(6, top), js, E=30.0, A=1.0)
    for j in js:
        ang = rng.uniform(0, 2 * np.pi, 3)
        d = np.vstack((np.cos(ang), np.sin(ang), np.zeros(3)))
        base = s.X[:, j] * np.array([1, 1, 0])
        s.add_peeling_strips(np.full(3, j), base[:, None] + 3 * d, d, E=3.0, A=1.0,
                             b=1.0, J=0.01)
    s.prescribe(top, rng.uniform(-1, 1, 3) * [10, 10, 0] + [0, 0, 30])
    res = sp.solve(s, increments=30, tension_only="slack")
    assert res.ok, res.message
    _assert_clean(res, [int(j) for j in js])
    assert res.peel_length[-1].max() > 1.0


def test_hierarchy_1e5_members():
    scene, info = hierarchy(levels=7, branching=4, delta=2.0)   # 87 381 members
    assert info["n_members"] > 8e4
    res = sp.solve(scene, increments=2, store="history", tension_only="slack",
                   tol=1e-8)
    assert res.ok, res.message
    _assert_clean(res)
    assert res.reactions[-1, 2, 0] > 0


def test_slack_heavy_hierarchy_settles_without_cutbacks():
    """A 5-level tree whose leaves peel one after another and unload their
    siblings (hundreds of slack members): the slack set settles in every
    increment (members at lambda_e = 1 within the force band do not cycle
    between slack and taut), equilibrium to tol, slack members carry nothing
    and no member is in compression beyond the tolerance."""
    scene, info = hierarchy(levels=5, branching=4, J=1.0 / 4 ** 6, delta=2.0)
    res = sp.solve(scene, increments=40, store="full", tension_only="slack")
    assert res.ok, res.message
    _assert_clean(res)
    assert res.slack[-1].sum() > 50                      # slack handling exercised
    assert all(r[-1] <= 1e-8 for r in res.residuals[1:])
    N = res.axial_force
    assert np.all(N[res.slack] == 0.0)
    assert N.min() > -1e-8                                # tension only, to tol
