"""Bad input gets a clear error naming the offending item; failed runs keep
what they computed."""
import re

import numpy as np
import pytest

import skfem_peel as sp
from skfem_peel import SceneError
from scenes import double_peel

KW = dict(E=3.0, A=1.0, b=1.0, J=0.01)


def _scene():
    s = sp.Scene()
    j = s.add_node([0, 0, 10.0], name="apex")
    return s, j


def test_zero_length_strips():
    s, j = _scene()
    k = s.add_node([0, 0, 10.0])
    with pytest.raises(SceneError, match="strip 0: zero length"):
        s.add_strip(j, k, E=1, A=1)
    s2 = sp.Scene()
    g = s2.add_node([1.0, 2.0, 0.0])
    with pytest.raises(SceneError, match="zero length"):
        s2.add_peeling_strip(g, [1.0, 2.0, 0.0], [1, 0, 0], **KW)


def test_peel_direction_checks():
    s, j = _scene()
    with pytest.raises(SceneError, match="n_p is the zero vector"):
        s.add_peeling_strip(j, [0, 0, 0], [0, 0, 0], **KW)
    with pytest.raises(SceneError, match="not tangent to the substrate"):
        s.add_peeling_strip(j, [0, 0, 0], [1, 0, 0.1], **KW)
    with pytest.raises(SceneError, match=r"front \[1.0, 0.0, 0.5\] is not on the substrate"):
        s.add_peeling_strip(j, [1, 0, 0.5], [1, 0, 0], **KW)
    # a non-unit n_p is normalized
    s.add_peeling_strip(j, [0, 0, 0], [5.0, 0, 0], **KW)
    np.testing.assert_allclose(s.strips[0].n_p, [1, 0, 0])
    # a configurable substrate: the plane x = 2 with normal -x
    t = sp.Scene(substrate_point=[2, 0, 0], substrate_normal=[-1, 0, 0])
    a = t.add_node([-3, 0, 0])
    t.add_peeling_strip(a, [2, 1, 0], [0, 1, 0], **KW)
    with pytest.raises(SceneError, match="not tangent"):
        t.add_peeling_strip(a, [2, 1, 0], [1, 0, 0], **KW)


def test_node_below_substrate_and_unknown_nodes():
    s, j = _scene()
    low = s.add_node([0, 0, -1.0], name="low")
    s.add_strip(j, low, E=1, A=1)
    s.fix(j)
    s.fix(low)
    with pytest.raises(SceneError, match="node 1 'low' is below the substrate"):
        s.compile()
    s, j = _scene()
    with pytest.raises(SceneError, match="unknown node id 7"):
        s.add_strip(j, 7, E=1, A=1)
    with pytest.raises(SceneError, match="unknown node id -1"):
        s.add_peeling_strip(-1, [0, 0, 0], [1, 0, 0], **KW)
    with pytest.raises(SceneError, match="unknown node id 3"):
        s.prescribe(3, [0, 0, 1])
    with pytest.raises(SceneError, match="node id must be an integer"):
        s.fix("apex")


def test_prescriptions():
    s, j = _scene()
    s.add_peeling_strip(j, [0, 0, 0], [1, 0, 0], **KW)
    with pytest.raises(SceneError, match="no node is prescribed"):
        s.compile()
    s.prescribe(j, [0.0, None, 5.0])
    s.prescribe(j, [0.0, 1.0, None])          # consistent: fills in y
    np.testing.assert_allclose(s.prescribed[j][0], [0, 1, 5])
    with pytest.raises(SceneError, match="node 0 is prescribed twice with different values"):
        s.prescribe(j, [0.0, 2.0, 5.0])
    with pytest.raises(SceneError, match="expected 3 components"):
        s.prescribe(j, [0.0, 2.0])
    with pytest.raises(SceneError, match="history must start at"):
        s.prescribe(j, [0.0, 1.0, 5.0], history=[(0, 1), (1, 1)])


@pytest.mark.parametrize("key, value, msg", [
    ("E", 0.0, "E = 0; it must be positive"), ("A", -1.0, "A = -1; it must be positive"),
    ("b", 0.0, "b = 0; it must be positive"), ("J", -0.1, "J = -0.1; it must be non-negative"),
    ("E", float("nan"), "E = nan; it must be finite"), ("J", float("inf"), "J = inf"),
])
def test_material_checks(key, value, msg):
    s, j = _scene()
    kw = dict(KW)
    kw[key] = value
    with pytest.raises(SceneError, match=f"strip 0: {msg}"):
        s.add_peeling_strip(j, [0, 0, 0], [1, 0, 0], **kw)


def test_nan_positions_and_displacements():
    s = sp.Scene()
    with pytest.raises(SceneError, match="node 0 position: component 1 is nan"):
        s.add_node([0, float("nan"), 1])
    j = s.add_node([0, 0, 1.0])
    with pytest.raises(SceneError, match="component 2 is inf"):
        s.prescribe(j, [0, 0, float("inf")])
    with pytest.raises(SceneError, match="front: component 0"):
        s.add_peeling_strip(j, [float("nan"), 0, 0], [1, 0, 0], **KW)


def test_mechanisms_are_refused():
    # a free node hanging from one strip
    s, j = _scene()
    k = s.add_node([5, 0, 10.0], name="dangling")
    s.add_strip(j, k, E=1, A=1)
    s.add_peeling_strip(j, [0, 0, 0], [1, 0, 0], **KW)
    s.prescribe(j, [0, 0, 1.0])
    with pytest.raises(SceneError, match="node 1 'dangling' is held by a single strip"):
        s.compile()
    # a node that nothing touches
    s, j = _scene()
    s.add_node([5, 0, 10.0], name="lonely")
    s.add_peeling_strip(j, [0, 0, 0], [1, 0, 0], **KW)
    s.prescribe(j, [0, 0, 1.0])
    with pytest.raises(SceneError, match="node 1 'lonely' is connected to no strip"):
        s.compile()
    # a floating triangle
    s, j = _scene()
    s.add_peeling_strip(j, [0, 0, 0], [1, 0, 0], **KW)
    s.prescribe(j, [0, 0, 1.0])
    tri = [s.add_node(p) for p in ([5, 0, 3.0], [6, 0, 3.0], [5, 1, 3.0])]
    for a, b in ((0, 1), (1, 2), (2, 0)):
        s.add_strip(tri[a], tri[b], E=1, A=1)
    with pytest.raises(SceneError, match="floating mechanism"):
        s.compile()


@pytest.mark.parametrize("kw, msg", [
    (dict(increments=0), r"increments = 0: expected an integer >= 1"),
    (dict(increments=1.5), r"increments = 1\.5: expected an integer"),
    (dict(tension_only="maybe"), r"tension_only = 'maybe': expected one of 'stop', 'slack'"),
    (dict(formulation="kendall"), r"formulation = 'kendall': expected one of"),
    (dict(tol=0.0), r"tol = 0\.0: expected a number > 0"),
    (dict(tol=float("nan")), r"tol = nan: expected a finite number"),
    (dict(tol="1e-8"), r"tol = '1e-8': expected a number"),
    (dict(max_iter=0), r"max_iter = 0: expected an integer >= 1"),
    (dict(max_cutbacks=-1), r"max_cutbacks = -1: expected an integer >= 0"),
    (dict(max_step=-1.0), r"max_step = -1\.0: expected a number > 0"),
    (dict(regularization=-1.0), r"regularization = -1\.0: expected a number >= 0"),
    (dict(force_rtol=2.0), r"force_rtol = 2\.0: expected a number >= 0 and < 1"),
    (dict(substrate="soft"), r"substrate = 'soft': expected one of 'stop', 'contact'"),
    (dict(rtol=0.0), r"rtol = 0\.0: expected a number > 0 and < 1"),
    (dict(callback=3), r"callback = 3: expected a callable"),
])
def test_bad_solver_arguments(kw, msg):
    """One clear line naming the argument and what it must be."""
    scene = double_peel("I")[0]
    with pytest.raises(SceneError, match=msg):
        sp.solve(scene, **kw)


@pytest.mark.parametrize("what", ["x.toml", None, 3])
def test_solve_needs_a_scene(what):
    with pytest.raises(SceneError, match="expected a Scene"):
        sp.solve(what)


def test_compression_stops_and_keeps_increments():
    """A tension-only member pushed into compression ends the run with status
    'slack', naming the increment and the member; earlier increments stay."""
    s = sp.Scene()
    top = s.add_node([0, 0, 10.0])
    j = s.add_node([0, 0, 5.0], name="junction")
    s.add_strip(top, j, E=30.0, A=1.0, name="stalk")
    for d in ([1, 0, 0], [-1, 0, 0], [0, 1, 0]):
        s.add_peeling_strip(j, np.array(d) * 3.0, d, **KW)
    # up by 4, then down to 2 below the start: the stalk must be compressed
    s.prescribe(top, [0, 0, 4.0], history=[(0, 0), (1, 1), (2, -0.5)])
    res = sp.solve(s, increments=20)
    assert res.status == "slack"
    # unloading: a member left shorter than stress-free is named (when every
    # member at the junction is slack the junction is a mechanism: which one
    # is shortest depends on where the iteration left it)
    assert re.search(r"strip \d( '\w+')? segment 0 went into compression "
                     r"\(lambda_e = 0\.9\d+\)", res.message)
    assert res.message.startswith(f"increment {res.failed_increment} ")
    assert 10 <= res.n_increments < 20          # every loading increment kept
    assert res.n_increments == res.failed_increment - 1
    assert np.all(np.isfinite(res.reaction(top)))
    assert np.all(np.isfinite(res.peel_length))
    assert res.peel_length.shape == (res.n_increments + 1, 3)


def test_singular_tangent_is_shifted_not_fatal():
    """Without the tangent regularization a flat start is exactly singular (an
    unloaded straight chain has no sideways stiffness): the tangent is shifted
    until it is positive definite, the run completes, the unloaded node stays
    exactly where it is and is reported as held by no loaded member."""
    s = sp.Scene()
    top = s.add_node([0, 0, 10.0])
    j = s.add_node([0, 0, 5.0])
    s.add_strip(top, j, E=30.0, A=1.0)
    for d in ([1, 0, 0], [-1, 0, 0], [0, 1, 0]):
        s.add_peeling_strip(j, np.array(d) * 3.0, d, **KW)
    s.prescribe(top, [1.0, 0, 4.0])
    # an unloaded chain a - middle - b, straight: no sideways stiffness at all
    a = s.add_node([-5, 0, 2.0])
    m = s.add_node([0, 0, 2.0], name="middle")
    b = s.add_node([5, 0, 2.0])
    s.add_strip(a, m, E=1, A=1)
    s.add_strip(m, b, E=1, A=1)
    s.fix(a)
    s.fix(b)
    for reg in (0.0, 1e-8):
        res = sp.solve(s, increments=5, regularization=reg, max_cutbacks=0)
        assert res.ok, res.message
        np.testing.assert_allclose(res.position(m)[-1], [0.0, 0, 2.0], atol=1e-12)
        assert all(m in nodes for nodes in res.mechanisms[1:])


def test_J_profile_as_an_array_of_pairs():
    """A patterned substrate may be given as a ``(k, 2)`` array as well as a
    list of ``(s, J)`` pairs (the same scene); an array of another shape is
    refused with one line naming the strip."""
    def scene(J):
        sc = sp.Scene()
        top = sc.add_node([0.0, 0.0, 1.0], name="top")
        sc.add_peeling_strip(top, [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], E=3.0, A=1.0, b=1.0,
                             J=J, name="tape")
        sc.prescribe(top, [0.0, 0.0, 1.0])
        return sc

    pairs = [(0.0, 0.01), (0.5, 0.01), (0.5, 0.03), (4.0, 0.03)]
    a = sp.solve(scene(np.array(pairs)), increments=8)
    b = sp.solve(scene(pairs), increments=8)
    assert a.status == b.status == "completed"
    assert np.array_equal(a.peel_length, b.peel_length)
    assert a.peel_length[-1, 0] > 0.5            # the front crossed the jump
    with pytest.raises(sp.SceneError, match=r"strip 0 'tape': J: .*pairs, got shape \(2, 3\)"):
        scene(np.array([[0.0, 0.01, 1.0], [1.0, 0.03, 1.0]]))
