"""Beyond the paper: load histories, slack members, detachment, patterned
substrates (checked against exact references)."""
import numpy as np
import pytest
from scipy.optimize import brentq

import skfem_peel as sp
from skfem_peel.adhesion import Profile, stripes
from references import (phi_ref, profile_step, single_strip_step, strip_force,
                        strip_force_slack)

E, A, B, J = 3.0, 1.0, 1.0, 0.01
X_S = np.array([0.0, 0.0, 10.0])
XE = np.array([-2.0, 0.0, 0.0])
NP = np.array([-1.0, 0.0, 0.0])
L0 = np.linalg.norm(XE - X_S)


def _one_strip(U, history=None, **kw):
    s = sp.Scene()
    j = s.add_node(X_S)
    s.add_peeling_strip(j, XE, NP, E=E, A=A, b=B, J=kw.pop("J", J), **kw)
    s.prescribe(j, U, history=history)
    return s, j


def test_unload_reload_follows_elastic_line_and_resumes_peeling():
    U = np.array([3.0, 0.0, 30.0])
    hist = [(0, 0), (1, 1), (1.5, 0.5), (2.5, 1.5)]
    n = 50
    s, j = _one_strip(U, hist)
    res = sp.solve(s, increments=n, tension_only="slack")
    assert res.ok
    t = res.t
    amp = np.interp(t, [h[0] for h in hist], [h[1] for h in hist])
    lp, lps, Fs = 0.0, [0.0], [np.zeros(3)]
    for a in amp[1:]:
        xs = X_S + a * U
        lp = single_strip_step(lp, xs, XE, NP, L0, E, A, B, J)
        lps.append(lp)
        Fs.append(strip_force_slack(lp, xs, XE, NP, L0, E, A))
    lps, Fs = np.array(lps), np.array(Fs)
    np.testing.assert_allclose(res.peel_length[:, 0], lps, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.reaction(j), Fs, rtol=1e-10, atol=1e-13)
    unload = (t > 1) & (t < 2.0)            # down to 0.5 and back up to 1.0
    # l_p frozen while unloading and reloading up to the old maximum
    assert np.all(res.peel_length[unload, 0] == res.peel_length[t == 1.0, 0])
    assert np.any(res.element_state[unload, 0] == 2)       # the strip went slack
    # peeling resumes past the old maximum, on the monotonic curve
    mono = sp.solve(_one_strip(1.5 * U)[0], increments=30)
    after = t >= 2.0
    np.testing.assert_allclose(np.interp(amp[after], mono.t * 1.5, mono.peel_length[:, 0]),
                               res.peel_length[after, 0], rtol=1e-3)
    assert res.peel_length[-1, 0] > res.peel_length[t == 1.0, 0][0] + 1.0


def test_slack_stalk_network_unload_reload_equilibrium():
    s = sp.Scene()
    top = s.add_node([0.0, 0.0, 12.0])
    j = s.add_node([0.0, 0.0, 5.0], name="junction")
    s.add_strip(top, j, E=30.0, A=1.0, name="stalk")
    for k in range(3):
        d = np.array([np.cos(2.1 * k), np.sin(2.1 * k), 0.0])
        s.add_peeling_strip(j, 3 * d, d, E=E, A=A, b=B, J=J)
    s.prescribe(top, [1.0, 0.5, 8.0], history=[(0, 0), (1, 1), (2, -0.2), (3, 1.3)])
    res = sp.solve(s, increments=60, tension_only="slack", tol=1e-10)
    assert res.ok, res.message
    st = res.element_state
    slack_rows = np.nonzero((st == 2).any(axis=1))[0]
    assert slack_rows.size > 5
    assert not (st[-1] == 2).any()            # taut again at the end
    # equilibrium at the free junction at every increment
    assert np.all(np.linalg.norm(res.reaction(j), axis=1) < 1e-10)
    # while everything is slack the junction is reported as a mechanism
    assert any(j in m for m in res.mechanisms)
    assert np.all(np.isfinite(res.positions))
    # peeling never heals
    assert np.all(np.diff(res.peel_length, axis=0) >= 0)


def test_detachment_displacement_is_exact():
    Lb = 4.0
    U = np.array([0.0, 0.0, 40.0])
    s, j = _one_strip(U, bonded_length=Lb)
    res = sp.solve(s, increments=20)
    assert res.ok
    (ev,) = res.detachments
    # exact: phi(l_p = Lb) = 0 at junction X_S + u e_z
    u_star = brentq(lambda u: phi_ref(Lb, X_S + u * U / 40.0, XE, NP, L0, E, A, B, J),
                    0.0, 40.0, xtol=1e-14)
    assert ev["displacement"][2] == pytest.approx(u_star, rel=1e-9)
    assert ev["t"] == pytest.approx(u_star / 40.0, rel=1e-9)
    assert ev["strip"] == 0
    k = ev["increment"]
    assert (k - 1) / 20 < ev["t"] < k / 20              # located inside the increment
    det = res.detached[:, 0]
    assert not det[:k].any() and det[k:].all()
    F = np.linalg.norm(res.reaction(j), axis=1)
    assert np.all(F[k:] == 0.0) and F[k - 1] > 0
    assert np.all(res.peel_length[k:, 0] == Lb)
    assert np.all(res.element_state[k:, 0] == 3)


def test_patterned_substrate_arrest_and_resume():
    Jw, Js, sb = 0.01, 0.5, 2.0
    prof = [(0.0, Jw), (sb, Jw), (sb, Js), (100.0, Js)]
    U = np.array([0.0, 0.0, 60.0])
    n = 120
    s, j = _one_strip(U, J=prof)
    res = sp.solve(s, increments=n)
    assert res.ok
    J_of = lambda lp: Jw if lp < sb else Js
    lp, lps, Fs = 0.0, [0.0], [np.zeros(3)]
    for k in range(1, n + 1):
        xs = X_S + U * k / n
        lp = profile_step(lp, xs, XE, NP, L0, E, A, B, J_of, [sb])
        lps.append(lp)
        Fs.append(strip_force(lp, xs, XE, NP, L0, E, A))
    lps = np.array(lps)
    np.testing.assert_allclose(res.peel_length[:, 0], lps, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.reaction(j), np.array(Fs), rtol=1e-10, atol=1e-13)
    pinned = lps == sb
    assert pinned.sum() >= 3                 # arrested for several increments
    F = np.linalg.norm(res.reaction(j), axis=1)
    # force while pinned rises from the weak to the strong peel level
    assert np.all(np.diff(F[pinned]) > 0)
    assert lps[-1] > sb + 1.0
    # adhesion energy counts J along the path
    e = res.energy()
    assert e["adhesion"][-1] == pytest.approx(B * (Jw * sb + Js * (lps[-1] - sb)), rel=1e-12)


def test_profile_validation_and_stripes():
    with pytest.raises(sp.SceneError, match="must not decrease"):
        Profile([(1, 0.1), (0, 0.1)])
    with pytest.raises(sp.SceneError, match="negative J"):
        Profile([(0, -0.1), (1, 0.1)])
    p = stripes(2.0, 0.01, 0.05)
    v, _ = p.value_and_slope(np.array([0.5, 1.0, 1.5, 2.0, 3.2]))
    np.testing.assert_allclose(v, [0.01, 0.05, 0.05, 0.01, 0.05])


def test_staple_pin_detaches_pair_by_pair_until_force_is_zero():
    from skfem_peel.build import staple_pin

    scene, info = staple_pin(contrast=10.0, bc="I", bonded_length=5.0)
    res = sp.solve(scene, increments=100, tension_only="slack")
    assert res.ok, res.message
    ev = res.detachments
    assert len(ev) == 12
    lat = np.asarray(info["laterals"])
    pair = {int(s): k % 6 for k, s in enumerate(lat)}       # + and - of pair k
    times = {}
    for e in ev:
        times.setdefault(pair[e["strip"]], []).append(e["t"])
    # the two laterals of a pair detach together, the pairs one after the other
    t_pair = [np.mean(times[k]) for k in range(6)]
    assert all(np.ptp(times[k]) < 1e-9 for k in range(6))
    assert np.all(np.diff(t_pair) > 0)
    assert res.detached[-1].all()
    Fz = res.reaction(info["loaded"])[:, 2]
    assert Fz.max() > 0.1 and abs(Fz[-1]) < 1e-8
