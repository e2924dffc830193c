"""Core solver against the exact references of the formulation notes."""
import numpy as np
import pytest
from scipy.optimize import root

import skfem_peel as sp
from references import (phi_ref, single_strip_history, strip_force, v_limit)
from scenes import A, B, E, J, double_peel, stalk_network


@pytest.mark.parametrize("direction", [
    [0.0, 0.0, 1.0], [0.6, 0.0, 0.8], [-0.3, 0.5, 0.81], [0.9, -0.2, 0.39]])
@pytest.mark.parametrize("formulation", ["paper", "consistent"])
def test_single_strip_matches_root_find(direction, formulation):
    """Reference 1: l_p and the reaction of one strip pulled along 3-D directions."""
    X_s = np.array([1.0, 2.0, 6.0])
    Xe = np.array([-3.0, 4.0, 0.0])
    n_p = np.array([-0.8, 0.6, 0.0])
    U = 30.0 * np.array(direction) / np.linalg.norm(direction)
    scene = sp.Scene()
    j = scene.add_node(X_s)
    scene.add_peeling_strip(j, front=Xe, n_p=n_p, E=E, A=A, b=B, J=J)
    scene.prescribe(j, U)
    res = sp.solve(scene, increments=40, formulation=formulation)
    assert res.ok and res.n_increments == 40
    lp_ref, F_ref = single_strip_history(X_s, U, Xe, n_p, E, A, B, J, 40, formulation)
    assert lp_ref[-1] > 1.0                       # it really peels
    np.testing.assert_allclose(res.peel_length[:, 0], lp_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.reaction(j), F_ref, rtol=1e-10, atol=1e-13)
    # no global solve: the junction is prescribed
    assert max(res.newton_iterations) == 0


@pytest.mark.parametrize("case", ["I", "II", "III"])
def test_double_peel_superposition(case):
    """Reference 2: a prescribed apex decouples the arms into single strips."""
    scene, apex, arms, U = double_peel(case, increments=100)
    res = sp.solve(scene, increments=100)
    assert res.ok
    X_s = scene.nodes[apex]
    F_total = np.zeros((101, 3))
    for k, (front, n_p) in enumerate(arms):
        lp_ref, F_ref = single_strip_history(X_s, U, front, n_p, E, A, B, J, 100)
        np.testing.assert_allclose(res.peel_length[:, k], lp_ref, rtol=1e-10, atol=1e-12)
        F_total += F_ref
    np.testing.assert_allclose(res.reaction(apex), F_total, rtol=1e-10, atol=1e-13)


def test_case_II_exact_plateau():
    """Reference 4: Case II sits on theta* = 17.388 deg, F* = 0.0800360 once peeling."""
    scene, apex, arms, U = double_peel("II")
    res = sp.solve(scene, increments=100)
    theta, N_EA, F_EA = v_limit(J * B / (E * A))
    assert np.degrees(theta) == pytest.approx(17.388, abs=5e-4)
    assert E * F_EA == pytest.approx(0.0800360, abs=5e-8)
    peeling = res.peel_length[:, 0] > 0
    assert peeling.sum() > 80                     # it peels early and stays peeling
    F = np.linalg.norm(res.reaction(apex), axis=1)
    np.testing.assert_allclose(F[peeling], E * F_EA, rtol=1e-10)
    np.testing.assert_allclose(res.peel_angle[peeling], np.degrees(theta), rtol=1e-9)
    # before peeling the force is below the plateau
    assert np.all(F[~peeling] < E * F_EA)



def test_free_junction_network_against_scipy_root():
    """A stalk + three arms with a free junction, pulled obliquely: equilibrium at
    every increment and agreement with an independent root solve."""
    n_inc = 25
    scene, top, j = stalk_network()
    res = sp.solve(scene, increments=n_inc, tol=1e-10)
    assert res.ok
    # equilibrium at the free junction at every increment
    assert np.all(np.linalg.norm(res.reaction(j), axis=1) < 1e-10)

    X_top, X_j = scene.nodes[top], scene.nodes[j]
    U = np.array([10.0, 5.0, 40.0])
    arms = [s for s in scene.strips if s.peeling]
    L_stalk = np.linalg.norm(X_top - X_j)

    def forces(xj, lp, xtop):
        """Forces on the junction from the stalk and the arms."""
        d = xtop - xj
        l = np.linalg.norm(d)
        lam = l / L_stalk
        f = 30.0 * np.log(lam) / lam * d / l
        for s, lpi in zip(arms, lp):
            f = f - strip_force(lpi, xj, s.front, s.n_p,
                                np.linalg.norm(s.front - X_j), s.E, s.A)
        return f

    xj = X_j.copy()
    lp = np.zeros(3)
    for k in range(1, n_inc + 1):
        xtop = X_top + U * k / n_inc
        active = np.zeros(3, bool)
        for _ in range(10):                       # active-set loop (eq. 16)
            def eqs(z):
                xx, ll = z[:3], np.where(active, z[3:], lp)
                out = [forces(xx, ll, xtop)]
                out.append(np.array([phi_ref(ll[i], xx, arms[i].front, arms[i].n_p,
                                             np.linalg.norm(arms[i].front - X_j),
                                             E, A, B, J) if active[i] else z[3 + i] - lp[i]
                                     for i in range(3)]))
                return np.concatenate(out)
            sol = root(eqs, np.concatenate((xj, lp)), tol=1e-13, method="hybr")
            assert np.linalg.norm(eqs(sol.x)) < 1e-12, sol.message
            xx, ll = sol.x[:3], np.where(active, sol.x[3:], lp)
            phis = np.array([phi_ref(ll[i], xx, arms[i].front, arms[i].n_p,
                                     np.linalg.norm(arms[i].front - X_j), E, A, B, J)
                             for i in range(3)])
            new_active = active | (phis > 1e-12)
            if np.all(new_active == active):
                break
            active = new_active
        xj, lp = xx, ll
        np.testing.assert_allclose(res.position(j)[k], xj, rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(res.peel_length[k], lp, rtol=1e-8, atol=1e-8)
    assert np.all(lp > 0)                          # every arm peeled by the end


def test_segments_do_not_change_the_history():
    """Invariance 6: one segment or five per strip give the same history."""
    r1 = sp.solve(stalk_network(segments=1)[0], increments=20, tol=1e-11)
    r5 = sp.solve(stalk_network(segments=5)[0], increments=20, tol=1e-11)
    assert r1.ok and r5.ok
    np.testing.assert_allclose(r5.peel_length, r1.peel_length, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(r5.reaction(0), r1.reaction(0), rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(r5.position(1), r1.position(1), rtol=1e-9, atol=1e-9)
    # the peel length sits on the segment touching the substrate only
    scene, apex, _, _ = double_peel("III", segments=5)
    rr = sp.solve(scene, increments=20, tol=1e-12)
    r1c = sp.solve(double_peel("III", segments=1)[0], increments=20)
    np.testing.assert_allclose(rr.peel_length, r1c.peel_length, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rr.reaction(apex), r1c.reaction(apex), rtol=1e-9, atol=1e-12)


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_rigid_motion_invariance():
    """Invariance 6: rotate + translate the whole scene, substrate included."""
    Q = _rotation([1.0, -2.0, 0.5], 0.7)
    shift = np.array([3.0, -1.0, 7.0])

    def build(Q, shift):
        s = sp.Scene(substrate_point=shift, substrate_normal=Q @ [0, 0, 1.0])
        top = s.add_node(Q @ [2.0, 1.0, 20.0] + shift)
        j = s.add_node(Q @ [0.0, 0.0, 5.0] + shift)
        s.add_strip(top, j, E=30.0, A=1.0, segments=2)
        for k in range(3):
            d = np.array([np.cos(2.1 * k), np.sin(2.1 * k), 0.0])
            s.add_peeling_strip(j, front=Q @ (3 * d) + shift, n_p=Q @ d,
                                E=E, A=A, b=B, J=J)
        s.prescribe(top, Q @ [10.0, 5.0, 40.0])
        return s, top, j

    r0 = sp.solve(build(np.eye(3), np.zeros(3))[0], increments=20, tol=1e-11)
    r1 = sp.solve(build(Q, shift)[0], increments=20, tol=1e-11)
    assert r0.ok and r1.ok
    np.testing.assert_allclose(r1.reaction(0), r0.reaction(0) @ Q.T, atol=1e-10)
    np.testing.assert_allclose(np.linalg.norm(r1.reaction(0), axis=1),
                               np.linalg.norm(r0.reaction(0), axis=1), rtol=1e-9,
                               atol=1e-12)
    np.testing.assert_allclose(r1.position(1), r0.position(1) @ Q.T + shift, atol=1e-9)
    np.testing.assert_allclose(r1.peel_length, r0.peel_length, rtol=1e-9, atol=1e-10)


def test_consistent_energy_balance_closes_with_refinement():
    """Reference 5: external work = stored + J b sum l_p, error falling with steps."""
    errs = []
    for n in (25, 50, 100, 200):
        res = sp.solve(stalk_network()[0], increments=n, formulation="consistent")
        assert res.ok
        e = res.energy()
        errs.append(abs(e["balance"][-1]) / e["external"][-1])
    assert errs[0] < 1e-2
    assert all(b < 0.5 * a for a, b in zip(errs, errs[1:]))   # ~second order
    # the paper's pair does not close (the notes: about -1.9 % defect)
    res = sp.solve(stalk_network()[0], increments=200, formulation="paper")
    e = res.energy()
    assert abs(e["balance"][-1]) / e["external"][-1] > 10 * errs[-1]


def test_newton_converges_quadratically():
    """Residual ratios r_{k+1} / r_k^2 stay bounded in the last iterations."""
    res = sp.solve(stalk_network(segments=3)[0], increments=20, tol=1e-10)
    assert res.ok
    checked = 0
    for r in res.residuals[1:]:
        tail = r[r > 1e-13]
        # the asymptotic regime: once the residual is below 1e-3
        for a, b in zip(tail[:-1], tail[1:]):
            if a < 1e-3 and b > 1e-13:
                assert b / a ** 2 < 1e3, r
                checked += 1
    assert checked >= 10


def test_formulations_agree_to_first_order_in_strain():
    """Both criteria agree to first order: small J gives small strains and close
    histories; the default is the paper's."""
    def run(form, Jv):
        s = sp.Scene()
        j = s.add_node([0, 0, 10.0])
        s.add_peeling_strip(j, [0, 0, 0], [1, 0, 0], E=3, A=1, b=1, J=Jv)
        s.prescribe(j, [0, 0, 20.0])
        return sp.solve(s, increments=10, formulation=form).peel_length[-1, 0]
    for Jv, rel in ((1e-6, 1e-3), (1e-2, 1e-1)):
        a, b = run("paper", Jv), run("consistent", Jv)
        assert a != b and abs(a - b) / a < rel
    with pytest.raises(ValueError, match="formulation = 'kendall': expected one of"):
        sp.solve(double_peel("I")[0], formulation="kendall")


def _case_III_exact(scene, apex, arms, U, t):
    """Exact apex force of Case III at the increasing path parameters ``t``."""
    from references import single_strip_step
    X_s = scene.nodes[apex]
    F = np.zeros((t.size, 3))
    for front, n_p in arms:
        l0 = np.linalg.norm(front - X_s)
        lp = 0.0
        for k, tk in enumerate(t):
            xs = X_s + U * tk
            lp = single_strip_step(lp, xs, front, n_p, l0, E, A, B, J)
            F[k] += strip_force(lp, xs, front, n_p, l0, E, A)
    return F


def test_adaptive_increments_meet_rtol_on_the_exact_curve():
    """rtol: the piecewise-linear curve of the adaptive run stays within a few
    rtol of the exact Case III curve, with far fewer increments than equal
    steps need; the load points themselves are exact."""
    scene, apex, arms, U = double_peel("III")
    rtol = 1e-3
    res = sp.solve(scene, increments=10, rtol=rtol)
    assert res.ok and res.t[-1] == 1.0 and np.all(np.diff(res.t) > 0)
    F = np.linalg.norm(res.reaction(apex), axis=1)
    F_at = np.linalg.norm(_case_III_exact(scene, apex, arms, U, res.t), axis=1)
    np.testing.assert_allclose(F, F_at, rtol=1e-9, atol=1e-12)
    grid = np.union1d(np.linspace(0.0, 1.0, 4001), res.t)
    F_ref = np.linalg.norm(_case_III_exact(scene, apex, arms, U, grid), axis=1)
    err = np.max(np.abs(np.interp(grid, res.t, F) - F_ref)) / F_ref.max()
    assert err < 5 * rtol
    uni = sp.solve(scene, increments=res.n_increments)
    F_u = np.linalg.norm(uni.reaction(apex), axis=1)
    err_u = np.max(np.abs(np.interp(grid, uni.t, F_u) - F_ref)) / F_ref.max()
    assert err < 0.1 * err_u                   # same number of solves, 10x better
    # the largest step is 1/increments of the path
    assert np.max(np.diff(res.t)) <= 0.1 + 1e-12


def test_adaptive_rtol_is_checked():
    scene = double_peel("III")[0]
    for bad in (0.0, -1e-3, 2.0, float("nan"), "0.01", [1e-3], True):
        with pytest.raises(sp.SceneError, match="rtol"):
            sp.solve(scene, rtol=bad)


def test_adaptive_increments_through_detachments():
    """Detachments make the force jump: those steps are accepted as events and
    the run ends (it used to retry the same step forever at h_min)."""
    from skfem_peel.build import staple_pin
    scene = staple_pin(contrast=10.0, bc="I", bonded_length=5.0)[0]
    res = sp.solve(scene, increments=50, rtol=1e-2)
    assert res.ok, res.message
    assert res.t[-1] == pytest.approx(res.model.t_end) and len(res.detachments) > 0
    assert res.n_increments < 400 and res.rejected_steps < 100
    assert res.rejected_iterations >= 0
