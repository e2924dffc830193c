"""The peel truss as scikit-fem forms (skfem_peel.forms) against the solver's
vectorized kernel (skfem_peel.truss) and against finite differences, at
random stretched, slack and peeled states; and the scikit-fem style example
that writes its own Newton loop reproduces skfem_peel.solve."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from skfem import asm

import skfem_peel as sp
from skfem_peel import forms
from skfem_peel.truss import internal_forces, member_state, tangent_blocks

ROOT = Path(__file__).resolve().parents[1]


def _example():
    spec = importlib.util.spec_from_file_location(
        "ex01", ROOT / "examples" / "ex01_own_newton_loop.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _random_state(seed):
    """A stalk on three arms: its nodes moved at random (some members
    stretched by tens of percent, some slack) and random peel lengths."""
    rng = np.random.default_rng(seed)
    scene, info = sp.build.stalk()
    model = scene.compile()
    top, j = info["loaded"], info["junction"]
    x = model.X.copy()
    x[:, j] += rng.normal(scale=1.0, size=3) + [0.0, 0.0, 1.5]
    l_p = rng.uniform(0.0, 4.0, model.npeel)          # arms of length 3: some slack
    # the stalk stretched by a random lambda in (0.8, 1.4), in a random direction
    stalk = np.nonzero(model.elem_strip == 0)[0][0]
    L = model.l0[stalk]
    d = rng.normal(size=3) + [0.0, 0.0, 2.0]
    x[:, top] = x[:, j] + rng.uniform(0.8, 1.4) * L * d / np.linalg.norm(d)
    x[:, model.front_node] = model.X_e + l_p * model.n_p
    lambda_p = np.ones(model.nelems)
    lambda_p[model.peel_elem] = 1.0 + l_p / model.l0[model.peel_elem]
    st = forms.PeelState(l_p, np.zeros(model.npeel, bool), np.zeros(model.npeel, bool),
                         x, lambda_p)
    return model, st


def _vec(model, a):
    out = np.empty(model.dof.size)
    out[model.dof] = a
    return out


@pytest.mark.parametrize("seed", [1, 2, 3, 5, 6])
def test_forms_match_the_kernel_at_random_states(seed):
    model, st = _random_state(seed)
    basis = forms.basis(model)
    EA = model.E * model.A
    lp_elem = np.zeros(model.nelems)
    lp_elem[model.peel_elem] = st.l_p
    ms = member_state(st.x, model.t, model.l0, EA, lp_elem)
    assert ms.slack.any() and (~ms.slack).any()        # both regimes present
    # internal force
    w = forms.data(model, basis, st)
    f = asm(forms.internal_force, basis, **w)
    R = _vec(model, internal_forces(ms.N, ms.n, model.t, model.nnodes))
    np.testing.assert_allclose(f, R, rtol=1e-12, atol=1e-13 * np.abs(R).max())
    # tangent at fixed fronts, with and without the floor of the kernel
    for floor in (0.0, 1e-3 * float(EA.min())):
        K = asm(forms.tangent, basis, **forms.data(model, basis, st, N_floor=floor))
        k = tangent_blocks(ms, floor)                      # (3, 3, nelems)
        d0, d1 = model.dof[:, model.t[0]], model.dof[:, model.t[1]]
        rows, cols, vals = [], [], []
        for a, b, sign in ((d0, d0, 1), (d1, d1, 1), (d0, d1, -1), (d1, d0, -1)):
            rows.append(np.broadcast_to(a[:, None, :], k.shape).ravel())
            cols.append(np.broadcast_to(b[None, :, :], k.shape).ravel())
            vals.append(sign * k.ravel())
        Kk = coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                        shape=K.shape).toarray()
        np.testing.assert_allclose(K.toarray(), Kk, rtol=1e-11,
                                   atol=1e-12 * np.abs(Kk).max())


@pytest.mark.parametrize("seed", [0, 1, 6])
def test_tangent_form_is_the_derivative_of_the_force_form(seed):
    """At fixed l_p: asm(tangent) = d asm(internal_force) / dx (central
    differences), away from the slack kink."""
    model, st = _random_state(seed)
    basis = forms.basis(model)
    K = asm(forms.tangent, basis, **forms.data(model, basis, st)).toarray()
    h = 1e-6
    for j in model.free_dofs:
        xs = []
        for sgn in (1, -1):
            xv = _vec(model, st.x)
            xv[j] += sgn * h
            s2 = forms.PeelState(st.l_p, st.active, st.moving, xv[model.dof], st.lambda_p)
            xs.append(asm(forms.internal_force, basis, **forms.data(model, basis, s2)))
        fd = (xs[0] - xs[1]) / (2 * h)
        np.testing.assert_allclose(K[:, j], fd, rtol=1e-6, atol=1e-7 * np.abs(K).max())


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
def test_peel_tangent_is_the_derivative_through_the_return_map(formulation):
    """With the fronts following the junctions (the return map between
    assemblies), the total derivative of the force at the junctions is
    asm(tangent) + peel_tangent (eqs. 23-26), by central differences."""
    scene, info = sp.build.stalk()
    model = scene.compile()
    basis = forms.basis(model)
    # pull the free junction far enough that every arm peels (and no member
    # beyond lambda_e = e, where the tangent floors the falling axial stiffness)
    x = model.X.copy()
    top, j = info["loaded"], info["junction"]
    x[:, top] += [4.0, 2.0, 16.0]
    x[:, j] += [1.5, 0.75, 5.0]
    l_p_n = np.zeros(model.npeel)
    st = forms.return_map(model, x, l_p_n, formulation)
    assert st.moving.all()
    lp_elem = np.zeros(model.nelems)
    lp_elem[model.peel_elem] = st.l_p
    ms = member_state(st.x, model.t, model.l0, model.E * model.A, lp_elem)
    assert np.all((ms.lambda_e > 1.0) & (ms.lambda_e < np.e))
    K = (asm(forms.tangent, basis, **forms.data(model, basis, st))
         + forms.peel_tangent(model, st, formulation)).toarray()
    if formulation == "consistent":                   # a potential: symmetric Hessian
        np.testing.assert_allclose(K, K.T, atol=1e-12 * np.abs(K).max())
    else:
        assert np.abs(K - K.T).max() > 1e-6 * np.abs(K).max()
    h = 1e-6
    for c in range(3):
        d = model.dof[c, j]
        f = []
        for sgn in (1, -1):
            xx = st.x.copy()
            xx[c, j] += sgn * h
            s2 = forms.return_map(model, xx, l_p_n, formulation, l_p0=st.l_p)
            f.append(asm(forms.internal_force, basis, **forms.data(model, basis, s2)))
        fd = (f[0] - f[1]) / (2 * h)
        junction = model.dof[:, j]
        np.testing.assert_allclose(K[junction, d], fd[junction], rtol=1e-6,
                                   atol=1e-7 * np.abs(K).max())


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
def test_own_newton_loop_example_reproduces_solve(formulation):
    ex = _example()
    for name, (scene, _) in ex.SCENES.items():
        err = ex.compare(scene, increments=20, formulation=formulation)
        assert max(err.values()) <= 1e-10, (name, err)
    if formulation == "paper":                        # the script as a user runs it
        assert ex.main([]) == 0


def test_return_map_state_update():
    """The return map peels only where the trial criterion is positive and
    puts each front at X_e + l_p n_p (eq. 1); a slack strip does not peel."""
    scene, info = sp.build.double_peel("I")
    model = scene.compile()
    x = model.X.copy()
    st0 = forms.return_map(model, x, np.zeros(model.npeel))
    assert not st0.active.any() and np.all(st0.l_p == 0)
    x[2, info["apex"]] += 30.0
    st = forms.return_map(model, x, np.zeros(model.npeel))
    assert st.active.all() and np.all(st.l_p > 0)
    np.testing.assert_allclose(st.x[:, model.front_node], model.X_e + st.l_p * model.n_p)
    # the criterion holds with equality at the returned l_p, eq. 15 written
    # out: tau A (lambda_e - c) - 1/2 tau eps_e A c - J b = 0, tau = E eps_e,
    # n from the junction to the front, c = n_p . n
    d = st.x[:, model.front_node] - st.x[:, info["apex"]][:, None]
    l = np.linalg.norm(d, axis=0)
    lam_e = l / (model.l0[model.peel_elem] + st.l_p)
    c = np.einsum("ij,ij->j", model.n_p, d / l)
    eps = np.log(lam_e)
    tauA = model.E[model.peel_elem] * model.A[model.peel_elem] * eps
    phi = tauA * (lam_e - c) - 0.5 * tauA * eps * c - model.J * model.b
    assert np.all(np.abs(phi) <= 1e-10 * model.J * model.b)
    # never backwards (eq. 16): a smaller pull keeps the longer l_p
    x2 = x.copy()
    x2[2, info["apex"]] -= 10.0
    st2 = forms.return_map(model, x2, st.l_p)
    assert not st2.active.any() and np.all(st2.l_p == st.l_p)


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
def test_forms_hold_at_solve_states(formulation):
    """At every converged state of skfem_peel.solve the forms' residual
    vanishes and the return map gives back its peel lengths: on segmented
    strips, a patterned substrate and detached strips too (states the
    example's plain loop does not reach by itself)."""
    scenes = [sp.build.double_peel("III", segments=3)[0],
              sp.build.staple_pin(segments=2, bonded_length=5.0)[0]]
    s = sp.Scene()
    top = s.add_node([0.0, 0.0, 4.0])
    s.add_peeling_strip(top, [0, 0, 0], [-1, 0, 0], E=3.0, A=1.0, b=1.0,
                        J=[(0.0, 0.01), (2.0, 0.01), (2.0, 0.03), (9.0, 0.03)], segments=2)
    s.add_peeling_strip(top, [0, 0, 0], [1, 0, 0], E=3.0, A=1.0, b=1.0, J=0.01)
    s.prescribe(top, [1.0, 0.0, 20.0])
    scenes.append(s)
    for scene in scenes:
        res = sp.solve(scene, increments=30, formulation=formulation, tol=1e-12,
                       force_rtol=0.0, tension_only="slack")
        assert res.ok, res.message
        m = res.model
        basis = forms.basis(m)
        for k in range(1, res.n_increments + 1, 5):
            det = res.detached[k]                 # a detached strip keeps its final l_p
            l_p_n = np.where(det, res.peel_length[k], res.peel_length[k - 1])
            st = forms.return_map(m, res.positions[k], l_p_n, formulation, detached=det)
            np.testing.assert_allclose(st.l_p, res.peel_length[k], rtol=1e-9, atol=1e-10)
            r = asm(forms.internal_force, basis, **forms.data(m, basis, st))
            scale = np.abs(res.axial_force[k]).max()
            assert np.abs(r[m.free_dofs]).max() <= 1e-9 * scale + 1e-11
        assert res.detached[-1].any() or not np.isfinite(m.bonded).any()


def test_example_refuses_what_its_loop_cannot_do():
    ex = _example()
    with pytest.raises(ValueError, match="segments > 1"):
        ex.compare(sp.build.double_peel("III", segments=2)[0])
    with pytest.raises(ValueError, match="bonded_length"):
        ex.compare(sp.build.staple_pin(bonded_length=5.0)[0])


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("formulation", ["paper", "consistent"])
def test_return_map_has_no_root_in_compression(formulation, compiled):
    """A front that has run past its junction (``c > lambda_e``) makes the
    log-strain criterion positive again in compression; a slack strip releases
    no energy, so the only root is the taut one.  Warm starts from far out
    along the peel path (a previous iterate's) find it, the same root as a
    scalar root-find of eq. 15 (or its consistent form) gives."""
    from scipy.optimize import brentq
    from skfem_peel.adhesion import Adhesion
    from skfem_peel.peel import criterion, front_kinematics, return_map
    if compiled:
        pytest.importorskip("numba")
    x_s = np.array([[0.0], [0.0], [1.2]])
    X_e, n_p = np.zeros((3, 1)), np.array([[1.0], [0.0], [0.0]])
    l0, EA, Jb = np.array([1.0]), np.array([1e4]), 0.01
    phi_fn = criterion(formulation)

    def lam_c(lp):
        _, _, c, _, lam = front_kinematics(x_s, X_e, n_p, l0, np.array([lp]))
        return lam[0], c[0]

    def phi(lp):
        lam, c = lam_c(lp)
        return phi_fn(np.array([lam]), np.array([c]), EA, np.array([Jb]))[0][0]
    taut_end = brentq(lambda lp: lam_c(lp)[0] - 1.0, 0.0, 10.0)     # lambda_e = 1
    root = brentq(phi, 0.0, taut_end, xtol=1e-15, rtol=1e-15)
    assert phi(300.0) > 0 and lam_c(300.0)[0] < 1       # the formula's compressive branch
    ad = Adhesion(np.array([Jb]), np.array([1.0]))
    for warm in (None, 20.0, 150.0, 300.0, 700.0):
        lp, act, mov, _ = return_map(x_s, X_e, n_p, l0, np.zeros(1), EA, ad, np.array([0]),
                                     phi_fn, tension_only=True, compiled=compiled,
                                     l_p0=None if warm is None else np.array([warm]))
        assert act[0] and mov[0]
        assert lp[0] == pytest.approx(root, rel=1e-10), warm
        assert lam_c(lp[0])[0] > 1.0
