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
from skfem_peel.problem import Problem, State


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
    m = s.compile()
    pb = Problem(m, "consistent", tension_only="slack")
    state = State(0.0, m.X.copy(), np.zeros(m.npeel), np.zeros(m.npeel, bool),
                  np.zeros(m.nelems, bool))
    x = m.X.copy()
    pb.place_prescribed(x, 0.0)
    x[:, j] = [0.0, 0.0, 1.5]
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
    scene, info = hierarchy(6, branching=4, J=1.0 / 4 ** 7, delta=2.0)
    out = {}
    for on in (True, False):
        monkeypatch.setattr(globalization, "ANTICIPATE", on)
        seen = []
        res = sp.solve(scene, increments=20, tension_only="slack", formulation=formulation,
                       callback=lambda k, s, ev, st: seen.append(st.anticipated))
        assert res.ok
        out[on] = res, sum(seen)
    (a, na), (b, nb) = out[True], out[False]
    assert na > 0 and nb == 0
    F = np.abs(b.axial_force[-1]).max()
    np.testing.assert_allclose(a.reaction(info["loaded"])[-1], b.reaction(info["loaded"])[-1],
                               atol=1e-6 * F)
    np.testing.assert_allclose(a.peel_length[-1], b.peel_length[-1], atol=1e-6)
