"""The examples of Özdemir (2017), Sect. 4, and what the paper reports about them.

Each finding of the paper is an assertion on what ``examples/*.py`` compute;
where our measurement differs from the paper's text the test pins our number
and says so (``docs/paper-reproduction.md`` has the table and the reasons).
Exact references come from ``references.py`` (written apart from the
package and the examples).
"""
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

import _paper  # noqa: E402
import double_peel  # noqa: E402
import random_orientation  # noqa: E402
import staple_pin  # noqa: E402
from references import phi_ref, single_strip_history, v_limit  # noqa: E402

E, J, A, B = 3.0, 0.01, 1.0, 1.0
THETA_S, _, F_S_EA = v_limit(J * B / (E * A))
THETA_S, F_S = np.degrees(THETA_S), E * F_S_EA


def exact_onset(case, arm):
    """Prescribed displacement (along the pull) at which an arm starts to
    peel: root of phi(l_p = 0) along the ramp (references 1 and 2)."""
    scene, info = double_peel.double_peel(case)
    m = scene.compile()
    X_s = m.X[:, info["apex"]]
    U = info["displacement"]
    Xe, n_p = m.X_e[:, arm], m.n_p[:, arm]
    l0 = np.linalg.norm(Xe - X_s)
    f = lambda t: phi_ref(0.0, X_s + t * U, Xe, n_p, l0, E, A, B, J)
    ts = np.linspace(1e-9, 1.0, 20001)
    k = int(np.argmax([f(t) > 0 for t in ts]))
    return brentq(f, ts[k - 1], ts[k], xtol=1e-15) * np.linalg.norm(U)


# -- double peeling (Table 2 top, Fig. 5-7) ----------------------------------------
@pytest.fixture(scope="module")
def dp():
    runs = {c: double_peel.run(c, 100) for c in double_peel.CASES}
    runs["III-inset"] = double_peel.run("III", 200, delta=double_peel.INSET_DELTA)
    return runs


def test_limit_state_helper_matches_reference():
    theta, F = _paper.v_limit()
    assert theta == pytest.approx(THETA_S, abs=1e-10)
    assert F == pytest.approx(F_S, rel=1e-12)


@pytest.mark.parametrize("case", double_peel.CASES)
def test_double_peel_matches_superposition(dp, case):
    """The example's force history is the exact superposition (reference 2)."""
    r = dp[case]
    scene, info = double_peel.double_peel(case)
    m = scene.compile()
    F = np.zeros((101, 3))
    for arm in range(2):
        F += single_strip_history(m.X[:, info["apex"]], info["displacement"],
                                  m.X_e[:, arm], m.n_p[:, arm], E, A, B, J, 100)[1]
    np.testing.assert_allclose(r["force"], np.linalg.norm(F, axis=1), rtol=1e-10,
                               atol=1e-13)


def test_case_I_approaches_the_limit_and_is_still_approaching(dp):
    """Fig. 5: force from below, angle from above, slowly: a gap remains at 50."""
    r = dp["I"]
    F, th, u = r["force"], r["angle"], r["u"]
    np.testing.assert_allclose(th[:, 0], th[:, 1], atol=1e-12)      # symmetric
    assert np.all(np.diff(F) > 0) and np.all(F < F_S)               # from below
    assert np.all(np.diff(th[:, 0]) < 0) and np.all(th[:, 0] > THETA_S)  # from above
    gap_F, gap_th = F_S - F, th[:, 0] - THETA_S
    assert np.all(np.diff(gap_F[1:]) < 0) and np.all(np.diff(gap_th) < 0)
    assert u[-1] == pytest.approx(50.0)
    # still far from the limit at Delta = 50: 9 % in force, 8.6 deg in angle
    assert 0.08 < gap_F[-1] / F_S < 0.10
    assert 8.0 < gap_th[-1] < 9.0
    # and still moving: the last 10 % of the displacement closes > 5 % of the gap
    k = int(0.9 * (len(u) - 1))
    assert gap_F[-1] < 0.95 * gap_F[k] and gap_th[-1] < 0.95 * gap_th[k]


def test_case_II_abrupt_change_then_exact_plateau(dp):
    """Fig. 6: elastic rise, then at peel onset constant force and angle equal
    to the exact limit (reference 4) to 1e-9."""
    r = dp["II"]
    F, th, u, lp = r["force"], r["angle"][:, 0], r["u"], r["lp"]
    u_on = exact_onset("II", 0)
    assert u_on == pytest.approx(3.1315, abs=1e-4)
    peeling = lp[:, 0] > 0
    np.testing.assert_array_equal(peeling, u > u_on)                # onset exact
    np.testing.assert_allclose(F[peeling], F_S, rtol=1e-9)
    np.testing.assert_allclose(th[peeling], THETA_S, rtol=1e-9)
    assert np.all(F[~peeling] < F_S) and np.all(th[~peeling] < THETA_S)
    # abrupt: steep rise into the onset, exactly flat after it
    k = int(np.argmax(peeling))
    slope_before = (F[k - 1] - F[k - 2]) / (u[k - 1] - u[k - 2])
    assert slope_before > 2 * F_S / u_on
    assert np.max(np.abs(np.diff(F[k:]))) < 1e-12 * F_S


def test_case_III_arms_start_peeling_apart_with_a_kink(dp):
    """Fig. 7: onsets at different displacements (kinks in the elastic
    branch, inset) and dissimilar angle histories."""
    fine = dp["III-inset"]
    exact = [exact_onset("III", arm) for arm in range(2)]
    du = fine["u"][1] - fine["u"][0]
    for arm in range(2):
        assert exact[arm] <= fine["onset"][arm] < exact[arm] + du + 1e-12
    assert exact[1] > 3 * exact[0]                   # 0.069 and 0.236
    u, F = fine["u"], fine["force"]
    s = np.diff(F) / np.diff(u)
    for x in exact:                                  # slope drops at each onset
        k = int(np.searchsorted(u, x))               # increment (k-1, k) holds x
        assert s[k] < 0.5 * s[k - 2]
    left, right = dp["III"]["angle"].T
    assert np.all(np.diff(left) < 0) and np.all(np.diff(right) > 0)
    assert left[-1] < 6.0 and right[-1] > 85.0


# -- staple pin (Table 2 bottom, Fig. 10-11) ---------------------------------------
@pytest.fixture(scope="module")
def sp_runs():
    return staple_pin.run_all(200)


@pytest.fixture(scope="module")
def sp_numbers(sp_runs):
    return {k: staple_pin.measure(r) for k, r in sp_runs.items()}


@pytest.mark.parametrize("c", staple_pin.CONTRASTS)
def test_bc_I_steps_are_one_v_limit_each(sp_numbers, c):
    """BC I: pair k starts peeling when the pull force reaches k F* (each V
    peels at the Case II plateau), pairs peel front to back, the last
    plateau is 6 F*."""
    m = sp_numbers[c, "I"]
    assert m["pairs_peeling_end"] == 6
    assert np.all(np.diff(m["onset"]) > 0)
    np.testing.assert_allclose(m["level_at_onset"], np.arange(1, 7), atol=0.06)
    assert m["peak"] == pytest.approx(6 * F_S, rel=1e-4)
    # no member in compression: unloaded members sit at lambda_e = 1 to within
    # the Newton tolerance (1e-8 on forces, EA ~ 1), slack or not
    assert m["min_stretch"] > 1.0 - 1e-7


@pytest.mark.parametrize("c, flat", [(1, 0.1), (10, 0.2), (100, 0.55)])
def test_bc_I_step_like_with_short_plateaus(sp_numbers, c, flat):
    """One kink per pair and a near-flat stretch between onsets (shorter, so
    less resolved at 200 increments, for the stiffer backbone)."""
    m = sp_numbers[c, "I"]
    assert len(m["kinks"]) == 6
    assert max(m["plateau_min_slope"]) < flat


def test_stiffer_backbone_peels_faster(sp_numbers):
    last = [sp_numbers[c, "I"]["onset"][-1] for c in staple_pin.CONTRASTS]
    assert last[0] > 2 * last[1] > 4 * last[2]            # 48.25, 19.5, 9.0


def test_c1_front_pairs_peel_and_first_segment_stretches(sp_runs, sp_numbers):
    """c = 1: the paper's "only the front three pairs peel" holds up to
    u = 24 here; by Delta = 50 all six have started (paper: three)."""
    r, m = sp_runs[1, "I"], sp_numbers[1, "I"]
    at = lambda d: int(np.sum(r["pairs"][int(np.argmin(np.abs(r["u"] - d)))] > 0))
    assert at(20.0) == 3 and at(24.0) == 3
    assert m["pairs_peeling_end"] == 6                    # differs from the paper
    assert 48.0 <= m["onset"][-1] <= 48.5
    stretch = np.array(m["backbone_stretch_end"])
    assert np.argmax(stretch) == 0 and stretch[0] > 1.3   # J1-J2 takes the most
    assert sp_numbers[10, "I"]["backbone_stretch_end"][0] < 1.05
    z = np.array(m["junction_z_end"])
    assert np.argmax(-np.diff(z)) == 0                    # largest height drop J1-J2


@pytest.mark.parametrize("c", staple_pin.CONTRASTS)
def test_bc_II_lowers_the_peak_and_softens_the_steps(sp_numbers, sp_runs, c):
    """BC II: peak 22 % below BC I (paper: about 17 %), one kink (J1's V)
    instead of six; the BC II force still rises at Delta = 50."""
    drop = staple_pin.drops(sp_runs)[c]
    assert 21.5 < drop < 23.0
    m1, m2 = sp_numbers[c, "I"], sp_numbers[c, "II"]
    assert len(m2["kinks"]) <= 2 < len(m1["kinks"])
    np.testing.assert_array_less(m2["level_at_onset"][1:], np.arange(2, 7) - 0.1)
    assert m2["u_peak"] == pytest.approx(50.0)            # no interior peak
    F = sp_runs[c, "II"]["force"]
    assert F[-1] > F[-11]


def test_staple_pin_converged_in_increments(sp_runs):
    """Halving the increment (100 -> 200) changes peaks by < 1e-5 and onsets
    by at most one increment."""
    coarse = staple_pin.run_all(100, contrasts=(10,), store="history")
    for bc in staple_pin.BCS:
        a, b = coarse[10, bc], sp_runs[10, bc]
        assert a["force"].max() == pytest.approx(b["force"].max(), rel=1e-5)
        assert np.max(np.abs(a["onset"] - b["onset"])) <= 0.5 + 1e-12
    d_a, d_b = staple_pin.drops(coarse)[10], staple_pin.drops(sp_runs)[10]
    assert abs(d_a - d_b) < 0.01


@pytest.mark.parametrize("theta0", [0.5, 5.0])
def test_theta0_does_not_change_the_findings(sp_numbers, theta0):
    """The initial lateral angle (not in the paper) moves the drop by < 0.1
    percentage point and keeps the BC I steps."""
    runs = staple_pin.run_all(100, contrasts=(10,), theta0=theta0, store="history")
    d = staple_pin.drops(runs)[10]
    assert abs(d - 22.004) < 0.1
    m = staple_pin.measure(runs[10, "I"])
    np.testing.assert_allclose(m["level_at_onset"], np.arange(1, 7), atol=0.06)
    assert m["peak"] == pytest.approx(sp_numbers[10, "I"]["peak"], rel=5e-4)


# -- random orientation (Fig. 12) --------------------------------------------------
@pytest.fixture(scope="module")
def ro_runs(sp_runs):
    runs = {(rd, bc): random_orientation.run(rd, bc, increments=200)
            for rd in ("random", "random-peel") for bc in ("I", "II")}
    runs["regular", "I"], runs["regular", "II"] = sp_runs[10, "I"], sp_runs[10, "II"]
    return runs


def test_random_strips_under_bc_I_change_nothing(ro_runs):
    """Strip and n_p turned together about a junction that only moves
    vertically: the response is rotation invariant, so the BC I curve is the
    regular one to the solver tolerance (peak to 1e-8) - no smoothing (the
    paper sees the kinks smoothed out)."""
    a, b = ro_runs["random", "I"], ro_runs["regular", "I"]
    np.testing.assert_allclose(a["u"], b["u"])
    assert np.max(np.abs(a["force"] - b["force"])) < 1e-7
    assert a["force"].max() == pytest.approx(b["force"].max(), rel=1e-8)
    assert len(_paper.kinks(a["u"], a["force"])) == 6
    d = a["result"].model.n_p                  # while the geometry really is random
    assert np.std(np.degrees(np.arctan2(d[0], np.abs(d[1])))) > 10


def test_random_peel_directions_smooth_the_kinks_and_keep_the_peak(ro_runs):
    """Only n_p turned: kinks gone but the first, the BC I peak within 0.1 %
    of the regular one (it tends to 6 F* as the fronts move off)."""
    a, b = ro_runs["random-peel", "I"], ro_runs["regular", "I"]
    assert len(_paper.kinks(a["u"], a["force"])) <= 2
    assert a["force"].max() == pytest.approx(b["force"].max(), rel=1e-3)
    assert np.max(np.abs(a["force"] - b["force"])) > 0.005  # really a different path


@pytest.mark.parametrize("reading", ["random", "random-peel"])
def test_random_under_bc_II_lower_peak(ro_runs, reading):
    pk1, pk2 = (ro_runs[reading, bc]["force"].max() for bc in ("I", "II"))
    assert pk2 < 0.85 * pk1


# -- the examples run as scripts ---------------------------------------------------
def _pngs_and_series(out, pngs, series):
    for p in pngs:
        f = out / p
        assert f.is_file() and f.stat().st_size > 5000, f
    for s in series:
        pvd = out / s / "peel.pvd"
        assert pvd.is_file(), pvd
        assert len(list((out / s).glob("peel_*.vtu"))) >= 2


def test_double_peel_script(tmp_path):
    numbers = double_peel.main(["-o", str(tmp_path), "-n", "20"])
    _pngs_and_series(tmp_path, [f"case_{c}.png" for c in double_peel.CASES],
                     [f"case_{c}" for c in double_peel.CASES])
    assert numbers["II"]["force_end"] == pytest.approx(F_S, rel=1e-9)


def test_staple_pin_script(tmp_path):
    numbers = staple_pin.main(["-o", str(tmp_path), "-n", "25"])
    _pngs_and_series(tmp_path, ["fig10.png", "fig11.png", "fig11_c100_3d.png",
                                "fig11_c1_3d.png"],
                     [f"c{c}_bc{bc}" for c in staple_pin.CONTRASTS for bc in staple_pin.BCS])
    assert (tmp_path / "numbers.json").is_file()
    assert set(numbers["drop"]) == set(staple_pin.CONTRASTS)


def test_random_orientation_script(tmp_path):
    random_orientation.main(["-o", str(tmp_path), "-n", "25"])
    _pngs_and_series(tmp_path, ["fig12.png", "fig12_layout.png"],
                     [f"{rd}_bc{bc}" for rd in random_orientation.READINGS
                      for bc in ("I", "II")])
