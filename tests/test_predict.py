"""Fronts the Newton step starts, modelled moving in its first direction
(:func:`skfem_peel.globalization.starting_fronts`), and fronts it stops,
modelled held at their bound (:func:`skfem_peel.globalization.stopping_fronts`):
the quadratic model of the incremental potential minimized over the peel
length or held at the bound, checked against finite differences of the
potential; both change how a solve gets there, not where."""
import numpy as np
import pytest

import skfem_peel as sp
from skfem_peel import globalization
from skfem_peel.build import hierarchy
from skfem_peel.iterate import Stats, iterate

from scenes import at_rest, same_path_with_and_without

EA, JB = 3.0, 0.05
L0 = np.sqrt(5.0)


def _junction(at=(-0.13, 0.05, 1.2)):
    """A free junction hung from a prescribed root by a strip, with one
    peeling leaf; the junction placed ``at`` (by default so that the leaf is
    stretched just short of peeling: phi < 0, the front does not move)."""
    s = sp.Scene()
    root = s.add_node([0.0, 0.0, 4.0], name="root")
    j = s.add_node([0.0, 0.0, 1.0], name="j")
    s.add_strip(root, j, E=3.0, A=1.0, name="parent")
    s.add_peeling_strip(j, [2.0, 0.0, 0.0], [1.0, 0.0, 0.0], E=EA, A=1.0, b=1.0, J=JB)
    s.prescribe(root, [0.0, 0.0, 0.0])
    pb, state, x = at_rest(s.compile(), at={j: list(at)})
    it = iterate(pb, state, x, Stats())
    return pb, it, j


def _potential(x_s, l_p):
    """The leaf's share of the incremental potential, ``1/2 EA l* (ln
    lambda_e)^2 + J b l_p`` (eqs. 9-13), from its definition: front at
    ``(2 + l_p, 0, 0)`` (X_e + l_p n_p), stress-free length ``L0`` (the
    leaf's length as built: junction at (0, 0, 1))."""
    d = np.array([2.0 + l_p, 0.0, 0.0]) - x_s
    l_star = L0 + l_p
    lam = np.linalg.norm(d) / l_star
    return 0.5 * EA * l_star * np.log(lam) ** 2 + JB * l_p


def _derivatives(x_s, l_p, h=1e-4):
    """Gradient and Hessian of :func:`_potential` in (x_s, l_p), central
    differences."""
    z = np.concatenate((x_s, [l_p]))
    f = lambda v: _potential(v[:3], v[3])
    g, H = np.zeros(4), np.zeros((4, 4))
    E = np.eye(4) * h
    for a in range(4):
        g[a] = (f(z + E[a]) - f(z - E[a])) / (2 * h)
        for b in range(4):
            H[a, b] = (f(z + E[a] + E[b]) - f(z + E[a] - E[b]) - f(z - E[a] + E[b])
                       + f(z - E[a] - E[b])) / (4 * h * h)
    return g, H


def test_a_started_front_is_the_quadratic_model_minimized_over_its_peel_length():
    """Pulled up, the junction raises the leaf's phi above zero at first
    order: the front is predicted to start.  Its model is the quadratic
    Taylor model of the potential in (x_s, l_p) minimized over l_p: the
    gradient gains ``-H_xp g_p / H_pp`` (the offset, ``g_p = -phi > 0``)
    and the junction's block ``-H_xp H_px / H_pp`` (eq. 26), both against
    finite differences of the potential."""
    pb, it, j = _junction()
    front = 0
    assert not it.ev.moving[front] and not it.ev.slack[pb.model.peel_elem[front]]
    dofs = [k for k in range(pb.free_flat.size) if pb.free_node[k] == j]
    du = np.zeros(pb.free_flat.size)
    du[dofs[2]] = 0.5                                   # up: the leaf stretched more
    new, off = globalization.starting_fronts(pb, it, du)
    np.testing.assert_array_equal(new, [front])

    g, H = _derivatives(it.x[:, j], 0.0)
    assert g[3] > 0                                     # -phi: the front does not move yet
    np.testing.assert_allclose(-g[3], it.ev.phi[front], rtol=1e-6)
    offset = H[:3, 3] * g[3] / H[3, 3]
    block = -np.outer(H[:3, 3], H[3, :3]) / H[3, 3]
    np.testing.assert_allclose(off[dofs], offset, rtol=1e-5, atol=1e-9)

    K0 = pb.tangent(it.x, it.ev).full.toarray()[np.ix_(dofs, dofs)]
    pb.forget_tangent()
    K1 = pb.tangent(it.x, it.ev, fronts=new).full.toarray()[np.ix_(dofs, dofs)]
    np.testing.assert_allclose(K1 - K0, block, rtol=1e-5, atol=1e-7)
    # the same in place, on the tangent already made (a remodel of the step)
    pb.forget_tangent()
    K = pb.tangent(it.x, it.ev)
    K2 = pb.tangent(it.x, it.ev, fronts=new)
    assert K2 is K
    np.testing.assert_allclose(K2.full.toarray()[np.ix_(dofs, dofs)], K1, rtol=1e-12,
                               atol=1e-14)

    # pushed down, the junction relaxes the leaf: nothing starts
    du[dofs[2]] = -0.5
    assert globalization.starting_fronts(pb, it, du)[0].size == 0


def test_a_stopped_front_is_the_quadratic_model_held_at_its_bound():
    """Pulled far, the junction peels the leaf (the front moves, l_p > 0 =
    l_p_n); pushed back towards the front, eq. 26's rate heals it through
    its bound at first order: the front is predicted to stop.  Its model is
    the quadratic Taylor model of the potential in (x_s, l_p) at
    ``l_p = l_p_n``: the gradient gains ``H_xp (l_p_n - l_p)`` (minus that in
    the model's right-hand side) and the junction's block loses eq. 26's
    ``-H_xp H_px / H_pp``, both against finite differences."""
    pb, it, j = _junction(at=(-0.6, 0.05, 1.6))
    front = 0
    l_p = it.ev.l_p[front]
    assert it.ev.moving[front] and l_p > 0.01
    dofs = [k for k in range(pb.free_flat.size) if pb.free_node[k] == j]
    K0 = pb.tangent(it.x, it.ev)                        # (the rates of eq. 26)
    K0d = K0.full.toarray()[np.ix_(dofs, dofs)]
    towards = np.array([2.0 + l_p, 0.0, 0.0]) - it.x[:, j]
    du = np.zeros(pb.free_flat.size)
    du[dofs] = 0.2 * towards                            # the leaf relaxed
    l_p_n = np.zeros(1)
    new, off = globalization.stopping_fronts(pb, it, du, l_p_n)
    np.testing.assert_array_equal(new, [front])

    g, H = _derivatives(it.x[:, j], l_p)
    np.testing.assert_allclose(g[3], 0.0, atol=1e-7)   # a moving front: phi = 0
    np.testing.assert_allclose(off[dofs], -H[:3, 3] * (0.0 - l_p), rtol=1e-5, atol=1e-9)
    K1 = pb.tangent(it.x, it.ev, stopped=new)           # in place, on the tangent made
    assert K1 is K0
    np.testing.assert_allclose(K1.full.toarray()[np.ix_(dofs, dofs)] - K0d,
                               np.outer(H[:3, 3], H[3, :3]) / H[3, 3], rtol=1e-5, atol=1e-7)
    # the same assembled afresh: the front left out of eq. 26
    K1d = K1.full.toarray()[np.ix_(dofs, dofs)]
    pb.forget_tangent()
    np.testing.assert_allclose(pb.tangent(it.x, it.ev, stopped=new).full.toarray()[
        np.ix_(dofs, dofs)], K1d, rtol=1e-12, atol=1e-14)
    # a modelled-stopped front is not predicted again; pulled on, none stops
    it.stopped = new
    assert globalization.stopping_fronts(pb, it, du, l_p_n)[0].size == 0
    it.stopped = None
    pb.forget_tangent()
    pb.tangent(it.x, it.ev)
    du[dofs] = -0.2 * towards
    assert globalization.stopping_fronts(pb, it, du, l_p_n)[0].size == 0


def test_compiled_scans_equal_the_numpy_ones(monkeypatch):
    """A hierarchy at the onset of peeling, its junctions shaken so that
    some members are slack, and a step that pulls its root: the compiled
    scans name the same fronts with the same offsets, the same slack
    members made taut (some of them skipped as modelled taut already), and
    give the same proof of a certain rejection."""
    pytest.importorskip("numba")
    scene, info = hierarchy(4, branching=4, J=1.0 / 4 ** 5, delta=0.6)
    m = scene.compile()
    pb, state, x = at_rest(m, tau=1.0)
    rng = np.random.default_rng(3)
    x.reshape(-1)[pb.free_flat] += 0.3 * rng.standard_normal(pb.free_flat.size)
    it = iterate(pb, state, x, Stats())
    slack = np.nonzero(it.ev.slack)[0]
    assert 10 < slack.size < m.nelems // 2
    du = 0.05 * rng.standard_normal(pb.free_flat.size)
    du[pb.free_comp == 2] += 0.2
    # steps that descend a little and shake a lot (orthogonal to the gradient)
    down = -it.g / np.linalg.norm(it.g)
    r = rng.standard_normal(down.size)
    r -= (r @ down) * down
    out = {}
    for name in ("numpy", "numba"):
        monkeypatch.setenv("SKFEM_PEEL_KERNEL", name)
        proofs = [globalization.certain_rejection(pb, it, 1e-3 * down + t * r,
                                                  globalization.Energy())
                  for t in (0.01, 0.1, 0.3)]
        out[name] = (globalization.starting_fronts(pb, it, du),
                     globalization.tautening(pb, it, du, slack[::3]), proofs)
    ((a, fa), ta, pa), ((b, fb), tb, pb_) = out["numpy"], out["numba"]
    assert 0 < a.size < m.npeel
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(fb, fa, rtol=1e-10, atol=1e-14 * np.abs(fa).max())
    assert 0 < ta.size and not np.isin(ta, slack[::3]).any()
    np.testing.assert_array_equal(ta, tb)
    assert any(p is not None for p in pa)
    for p, q in zip(pa, pb_):
        assert (p is None) == (q is None)
        if p is not None:
            np.testing.assert_array_equal(p.members, q.members)
            assert q.lower == pytest.approx(p.lower, rel=1e-12)


def test_predicting_changes_the_count_not_the_result(monkeypatch):
    """The 20-increment hierarchy path at 21 845 members with and without
    it: the same root reaction and peel lengths to the convergence
    tolerance, and the directions were remodelled."""
    same_path_with_and_without(monkeypatch, globalization, "PREDICT_FRONTS", "predicted")


def test_stopping_changes_the_count_not_the_result(monkeypatch):
    """The same with the fronts the step stops modelled held (``STOP_ROUNDS``
    set to True, one round) and without (False, none)."""
    same_path_with_and_without(monkeypatch, globalization, "STOP_ROUNDS", "stopped")
