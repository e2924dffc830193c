"""Small scenes shared by the tests."""
import numpy as np

import skfem_peel as sp

E, J, A, B = 3.0, 0.01, 1.0, 1.0


def double_peel(case, segments=1, increments=100, formulation="paper"):
    """Table 2 (top): V of two arms of length 10 peeled by Delta = 50 (Case III:
    50 sqrt 2 at 45 deg).  Returns (scene, apex node, expected arm data)."""
    theta, alpha, delta = {"I": (90, 90, 50.0), "II": (0, 90, 50.0),
                           "III": (60, 45, 50.0 * np.sqrt(2))}[case]
    th, al = np.radians(theta), np.radians(alpha)
    scene = sp.Scene()
    apex = scene.add_node([0.0, 0.0, 10 * np.sin(th)], name="apex")
    arms = []
    for side in (-1.0, 1.0):
        front = np.array([side * 10 * np.cos(th), 0.0, 0.0])
        if abs(front[0]) < 1e-12:
            front[0] = 0.0
        n_p = np.array([side, 0.0, 0.0])
        scene.add_peeling_strip(apex, front=front, n_p=n_p, E=E, A=A, b=B, J=J,
                                segments=segments)
        arms.append((front, n_p))
    U = delta * np.array([np.cos(al), 0.0, np.sin(al)])
    U[np.abs(U) < 1e-12] = 0.0
    scene.prescribe(apex, U)
    return scene, apex, arms, U


def stalk_network(segments=1, n_arms=3, pull=(10.0, 5.0, 40.0), stalk_E=30.0):
    """A stalk from a loaded point to a free junction carrying peeling arms."""
    scene = sp.Scene()
    top = scene.add_node([2.0, 1.0, 20.0], name="top")
    j = scene.add_node([0.0, 0.0, 5.0], name="junction")
    scene.add_strip(top, j, E=stalk_E, A=1.0, segments=segments, name="stalk")
    for k in range(n_arms):
        ang = 2.1 * k
        d = np.array([np.cos(ang), np.sin(ang), 0.0])
        scene.add_peeling_strip(j, front=3.0 * d, n_p=d, E=E, A=A, b=B, J=J,
                                segments=segments, name=f"arm{k}")
    scene.prescribe(top, list(pull))
    return scene, top, j


def same_path_with_and_without(monkeypatch, module, switch, count, formulation="consistent"):
    """The 20-increment hierarchy path at 21 845 members solved with the
    switch ``module.<switch>`` on and off: both complete, the switch acted
    (``Stats.<count>`` summed over the increments) only when on, and the root
    reaction and the peel lengths agree to the convergence tolerance: a
    switch that changes how a solve gets there, not where."""
    from skfem_peel.build import hierarchy
    scene, info = hierarchy(6, branching=4, J=1.0 / 4 ** 7, delta=2.0)
    out = {}
    for on in (True, False):
        monkeypatch.setattr(module, switch, on)
        seen = []
        res = sp.solve(scene, increments=20, tension_only="slack", formulation=formulation,
                       callback=lambda k, s, ev, st: seen.append(getattr(st, count)))
        assert res.ok
        out[on] = res, sum(seen)
    (a, na), (b, nb) = out[True], out[False]
    assert na > 0 and nb == 0
    F = np.abs(b.axial_force[-1]).max()
    np.testing.assert_allclose(a.reaction(info["loaded"])[-1], b.reaction(info["loaded"])[-1],
                               atol=1e-6 * F)
    np.testing.assert_allclose(a.peel_length[-1], b.peel_length[-1], atol=1e-6)


def at_rest(model, tau=0.0, at=None):
    """A consistent, tension-only (``"slack"``) problem of ``model``, the
    state at rest and its positions with the prescribed DOFs at ``tau`` and
    the nodes of ``at`` (node -> position) moved: ``(problem, state, x)``."""
    from skfem_peel.problem import Problem, State
    pb = Problem(model, "consistent", tension_only="slack")
    state = State(0.0, model.X.copy(), np.zeros(model.npeel), np.zeros(model.npeel, bool),
                  np.zeros(model.nelems, bool))
    x = model.X.copy()
    pb.place_prescribed(x, tau)
    for node, pos in (at or {}).items():
        x[:, node] = pos
    return pb, state, x
