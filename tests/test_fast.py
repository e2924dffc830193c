"""The compiled kernels of the ``fast`` extra (numba) against the NumPy
reference kernels, at random stretched, slack, detached and peeled states,
and whole solves with either (same histories to round-off)."""
import numpy as np
import pytest

import skfem_peel as sp
from skfem_peel import fast
from skfem_peel.assembly import Pattern
from skfem_peel.truss import internal_forces, member_state, tangent_blocks

pytest.importorskip("numba")


def _state(seed, levels=3):
    """A branched hierarchy with every node moved at random: members taut,
    slack, some detached, random peel lengths."""
    rng = np.random.default_rng(seed)
    scene, _ = sp.build.hierarchy(levels, branching=3)
    m = scene.compile()
    x = m.X * rng.uniform(0.9, 1.3) + rng.normal(scale=0.3, size=m.X.shape)
    lp = np.zeros(m.nelems)
    lp[m.peel_elem] = rng.uniform(0.0, 1.0, m.npeel)
    off = np.zeros(m.nelems, bool)
    off[m.peel_elem[rng.random(m.npeel) < 0.1]] = True
    return m, x, lp, off


@pytest.fixture
def kernel(monkeypatch):
    def use(name):
        monkeypatch.setenv("SKFEM_PEEL_KERNEL", name)
    return use


def _reference(seed, kernel):
    """A random state and its member state by the NumPy kernel."""
    m, x, lp, off = _state(seed)
    kernel("numpy")
    return m, x, lp, off, member_state(x, m.t, m.l0, m.E * m.A, lp, off)


@pytest.mark.parametrize("seed", range(4))
def test_member_state_and_forces_match_numpy(seed, kernel):
    m, x, lp, off, ref = _reference(seed, kernel)
    EA = m.E * m.A
    R_ref = internal_forces(ref.N, ref.n, m.t, m.nnodes)
    kernel("numba")
    got = member_state(x, m.t, m.l0, EA, lp, off)
    assert ref.slack.any() and (~ref.slack).any() and off.any()
    for name in ("l", "n", "l_star", "lambda_e", "N", "dN_dl"):
        np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=1e-14,
                                   atol=1e-300, err_msg=name)
    np.testing.assert_array_equal(got.slack, ref.slack)
    R = internal_forces(got.N, got.n, m.t, m.nnodes)
    np.testing.assert_allclose(R, R_ref, rtol=1e-13, atol=1e-15 * np.abs(R_ref).max())
    with pytest.raises(ValueError):
        got.N[0] = 1.0                               # read-only like the reference


@pytest.mark.parametrize("seed", range(3))
def test_tangent_assembly_matches_numpy(seed, kernel):
    m, x, lp, off, ms = _reference(seed, kernel)
    EA = m.E * m.A
    pat = Pattern(m.t, m.dof, m.free_dofs, m.dof.size)
    floor = 1e-3 * float(EA.min())
    ref = pat.assemble(tangent_blocks(ms, floor)).full.toarray()
    extra = np.random.default_rng(seed).normal(size=(3, 3, 4))
    nodes = m.t[0, m.peel_elem[:4]]
    ref_x = pat.assemble(tangent_blocks(ms, floor), extra, nodes, False).full.toarray()
    kernel("numba")
    got = pat.assemble_state(ms, floor).full.toarray()
    got_x = pat.assemble_state(ms, floor, extra, nodes, False).full.toarray()
    np.testing.assert_allclose(got, ref, rtol=1e-13, atol=1e-14 * np.abs(ref).max())
    np.testing.assert_allclose(got_x, ref_x, rtol=1e-13, atol=1e-14 * np.abs(ref_x).max())


@pytest.mark.parametrize("seed", range(3))
def test_triangle_written_directly_matches_numpy(seed, kernel):
    """QDLDL's pattern (no full CSR): the compiled kernel writes the upper
    triangle itself.  The tangent, its triangle, diagonal, shift and contact
    blocks are those of the NumPy reference; with the paper's non-symmetric
    peel-front blocks (two on one node) the antisymmetric part is kept aside."""
    from skfem_peel.assembly import Tangent
    m, x, lp, off, ms = _reference(seed, kernel)
    pat = Pattern(m.t, m.dof, m.free_dofs, m.dof.size, full=False)
    assert pat.lower_slot is not None
    floor = 1e-3 * float((m.E * m.A).min())
    rng = np.random.default_rng(seed)
    extra = rng.normal(size=(3, 3, 5))
    nodes = m.t[0, m.peel_elem[[0, 1, 2, 3, 3]]]              # one node twice
    ref_pat = Pattern(m.t, m.dof, m.free_dofs, m.dof.size)
    shift = rng.uniform(0.5, 2.0, ref_pat.n)
    hold = rng.normal(size=(3, 3, 2))
    hold = hold + hold.transpose(1, 0, 2)
    hold_nodes = np.unique(m.t[1, :2])
    for sym in (True, False):
        ss = 0.5 * (extra + extra.transpose(1, 0, 2)) if sym else extra
        kernel("numpy")
        ref = ref_pat.assemble(tangent_blocks(ms, floor), ss, nodes, sym)
        K = ref.full.toarray()
        kernel("numba")
        got = pat.assemble_state(ms, floor, ss, nodes, sym)
        assert isinstance(got, Tangent) and got.src is None
        tol = dict(rtol=1e-13, atol=1e-14 * np.abs(K).max())
        v = rng.normal(size=K.shape[0])
        assert got._full is None                     # the product from the triangle
        np.testing.assert_allclose(got @ v, K @ v, rtol=1e-12, atol=1e-13 * np.abs(K @ v).max())
        np.testing.assert_allclose(got.full.toarray(), K, **tol)
        np.testing.assert_allclose(got.upper.toarray(), np.triu(0.5 * (K + K.T)), **tol)
        np.testing.assert_allclose(got.diagonal(), np.diag(K), **tol)
        np.testing.assert_allclose(got.shifted(shift).full.toarray(), K + np.diag(shift), **tol)
        np.testing.assert_allclose(got.with_node_blocks(hold_nodes, hold).full.toarray(),
                                   ref.with_node_blocks(hold_nodes, hold).full.toarray(), **tol)
        assert bool(len(got._asym[0])) is not sym


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
def test_solves_agree(formulation, kernel):
    """The same hierarchy solved with either kernel: the same history to
    round-off (the iterations see the same numbers)."""
    scene, info = sp.build.hierarchy(4, branching=3, J=1.0 / 243, delta=1.0)
    out = {}
    for name in ("numpy", "numba"):
        kernel(name)
        res = sp.solve(scene, increments=8, formulation=formulation, tension_only="slack")
        assert res.ok, res.message
        out[name] = res
    a, b = out["numpy"], out["numba"]
    assert a.newton_iterations == b.newton_iterations
    np.testing.assert_allclose(b.peel_length, a.peel_length, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(b.reactions, a.reactions, rtol=1e-9, atol=1e-12)


def test_kernel_choice(monkeypatch):
    monkeypatch.setenv("SKFEM_PEEL_KERNEL", "numpy")
    assert not fast.enabled(10 ** 7)
    monkeypatch.setenv("SKFEM_PEEL_KERNEL", "auto")
    assert not fast.enabled(fast.MIN_MEMBERS - 1) and fast.enabled(fast.MIN_MEMBERS)
    monkeypatch.setenv("SKFEM_PEEL_KERNEL", "bogus")
    with pytest.raises(ValueError, match="SKFEM_PEEL_KERNEL"):
        fast.enabled(1)


def _fronts(seed, scale, lift):
    """The fronts of a hierarchy with random peel lengths and their
    junctions moved at random (``scale``) and lifted by ``lift``."""
    rng = np.random.default_rng(seed)
    scene, _ = sp.build.hierarchy(4, branching=3, J=0.003)
    m = scene.compile()
    pe = m.peel_elem
    l_p = rng.uniform(0.0, 0.5, m.npeel)
    x_s = m.X[:, m.t[0, pe]] + rng.normal(scale=scale, size=(3, m.npeel)) + [[0], [0], [lift]]
    return rng, m, pe, l_p, x_s


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
@pytest.mark.parametrize("warm", [False, True])
def test_return_map_matches_numpy(formulation, warm, kernel):
    """Random junction positions over the fronts of a hierarchy: the same
    peel lengths, active and moving sets, trial phi."""
    from skfem_peel.peel import criterion, return_map

    rng, m, pe, l_p_n, x_s = _fronts(3, 0.8, 0.5)
    EA = (m.E * m.A)[pe]
    l_p0 = l_p_n + rng.uniform(0.0, 0.3, m.npeel) if warm else None
    args = (x_s, m.X_e, m.n_p, m.l0[pe], l_p_n, EA, m.adhesion, np.arange(m.npeel),
            criterion(formulation))
    out = {}
    for name in ("numpy", "numba"):
        kernel(name)
        out[name] = return_map(*args, tension_only=True, l_p0=l_p0)
    (lp_a, act_a, mov_a, phi_a), (lp_b, act_b, mov_b, phi_b) = out["numpy"], out["numba"]
    assert 0 < act_a.sum() < m.npeel                 # some peel, some do not
    np.testing.assert_array_equal(act_b, act_a)
    np.testing.assert_array_equal(mov_b, mov_a)
    np.testing.assert_allclose(phi_b, phi_a, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(lp_b, lp_a, rtol=1e-11, atol=1e-12)
    assert np.all(lp_b >= l_p_n)                     # eq. 16


@pytest.mark.parametrize("warm", [False, True])
def test_return_map_beyond_e_matches_numpy_and_peels_where_phi_at_e_is_positive(warm,
                                                                               kernel):
    """Junctions lifted far above their fronts (trial stretches beyond
    lambda_e = e, where the consistent criterion falls), with J b from far
    below to far above what phi can reach at lambda_e = e (EA (1/2 - c/e)):
    the compiled return map gives NumPy's peel lengths and sets; a front
    moves exactly where phi at the stretch e is positive, to a root of phi
    below that stretch; the others stay at their bound."""
    from skfem_peel.peel import front_kinematics, phi_consistent, return_map, stretch_e

    rng, m, pe, l_p_n, x_s = _fronts(5, 0.5, 0.0)
    x_s = x_s.copy()
    x_s[2] += rng.uniform(20.0, 200.0, m.npeel)              # far up: lambda_e >> e
    EA = (m.E * m.A)[pe]
    l0 = m.l0[pe]
    members = np.arange(m.npeel)
    _, _, _, _, lam_lo = front_kinematics(x_s, m.X_e, m.n_p, l0, l_p_n)
    l1 = stretch_e(x_s, m.X_e, m.n_p, l0)
    _, _, c1, _, lam1 = front_kinematics(x_s, m.X_e, m.n_p, l0, l1)
    np.testing.assert_allclose(lam1[lam_lo > np.e], np.e, rtol=1e-12)
    cap = EA * (0.5 - c1 / np.e)                             # phi at e, J = 0
    Jb = cap * rng.uniform(0.2, 1.8, m.npeel)                # below and above it
    ad = sp.adhesion.Adhesion(Jb / m.b, m.b)
    l_p0 = l_p_n + rng.uniform(0.0, 0.3, m.npeel) if warm else None
    out = {}
    for name in ("numpy", "numba"):
        kernel(name)
        out[name] = return_map(x_s, m.X_e, m.n_p, l0, l_p_n, EA, ad, members,
                               phi_consistent, tension_only=True, l_p0=l_p0)
    (lp_a, act_a, mov_a, phi_a), (lp_b, act_b, mov_b, phi_b) = out["numpy"], out["numba"]
    far = lam_lo > np.e
    go = far & (Jb < cap)
    assert far.sum() > 0.9 * m.npeel and 0 < go.sum() < far.sum()
    np.testing.assert_array_equal(act_a[far], go[far])
    np.testing.assert_array_equal(act_b, act_a)
    np.testing.assert_array_equal(mov_b, mov_a)
    np.testing.assert_allclose(lp_b, lp_a, rtol=1e-11, atol=1e-12)
    stay = far & ~go
    np.testing.assert_array_equal(lp_a[stay], l_p_n[stay])
    _, _, c, _, lam = front_kinematics(x_s[:, go], m.X_e[:, go], m.n_p[:, go], l0[go],
                                       lp_a[go])
    assert np.all(lam < np.e) and np.all(lp_a[go] > l1[go])
    phi = phi_consistent(lam, c, EA[go], Jb[go])[0]
    assert np.all(np.abs(phi) <= 1e-9 * Jb[go])


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
def test_peel_correction_and_node_sums_match_numpy(formulation, kernel):
    """The peel-front blocks of eq. 26 at the fronts of a hierarchy moved
    at random (stretched, peeled, a varying slope of J b), and their sums per
    junction (every junction has three fronts; fronts on prescribed nodes
    skipped)."""
    from skfem_peel.assembly import Pattern
    from skfem_peel.peel import criterion
    from skfem_peel.truss import peel_tangent_correction

    rng, m, pe, l_p, x_s = _fronts(5, 0.3, 0.8)
    args = (x_s, m.X_e, m.n_p, m.l0[pe], l_p, (m.E * m.A)[pe],
            rng.uniform(0.001, 0.01, m.npeel), rng.normal(scale=1e-3, size=m.npeel),
            criterion(formulation), np.arange(0, m.npeel, 2))
    out = {}
    for name in ("numpy", "numba"):
        kernel(name)
        out[name] = peel_tangent_correction(*args)
    a, b = out["numpy"], out["numba"]
    assert b.shape == a.shape == (3, 3, args[-1].size)
    np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-14 * np.abs(a).max())

    # junctions read in place from all node positions (``starts``): the
    # blocks of the same junctions gathered first
    starts = m.t[0, pe]
    x = m.X + rng.normal(scale=0.3, size=m.X.shape) + [[0], [0], [0.8]]
    ref = peel_tangent_correction(x[:, starts], *args[1:])
    for name in ("numpy", "numba"):
        kernel(name)
        got = peel_tangent_correction(x, *args[1:], starts=starts)
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-14 * np.abs(ref).max())

    pat = Pattern(m.t, m.dof, m.free_dofs, m.dof.size, full=False)
    nodes = m.t[0, pe[args[-1]]]
    nodes[0] = m.t[1, pe[0]]                             # a front node: prescribed, skipped
    assert pat.fpos[nodes[0]] < 0
    sums = {}
    for name in ("numpy", "numba"):
        kernel(name)
        rows, sym, asym = pat._node_blocks(a, nodes, formulation == "consistent")
        o = np.argsort(rows)
        sums[name] = rows[o], sym[o], None if asym is None else asym[o]
    (ra, sa, aa), (rb, sb, ab) = sums["numpy"], sums["numba"]
    np.testing.assert_array_equal(rb, ra)
    assert ra.size == np.unique(pat.fpos[nodes[1:]]).size
    np.testing.assert_allclose(sb, sa, rtol=1e-13, atol=1e-15 * np.abs(sa).max())
    if aa is not None:
        np.testing.assert_allclose(ab, aa, rtol=1e-13, atol=1e-15 * np.abs(aa).max())


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
def test_fused_evaluation_matches_numpy(formulation, kernel):
    """Problem.evaluate in one compiled call (return map, fronts, member
    state, forces) against the NumPy path, with detached strips and a warm
    start."""
    from skfem_peel.problem import Problem

    rng = np.random.default_rng(7)
    scene, _ = sp.build.hierarchy(4, branching=3, J=0.003)
    m = scene.compile()
    pb = Problem(m, formulation)
    x = m.X + rng.normal(scale=0.5, size=m.X.shape) + [[0], [0], [0.4]]
    l_p_n = rng.uniform(0.0, 0.4, m.npeel)
    detached = rng.random(m.npeel) < 0.15
    l_p0 = l_p_n + rng.uniform(0.0, 0.2, m.npeel)
    out = {}
    for name in ("numpy", "numba"):
        kernel(name)
        assert pb._fused == (name == "numba")
        xx = x.copy()
        out[name] = (pb.evaluate(xx, l_p_n, detached, l_p0), xx)
    (a, xa), (b, xb) = out["numpy"], out["numba"]
    assert 0 < a.active.sum() < m.npeel and detached.any()
    np.testing.assert_array_equal(b.active, a.active)
    np.testing.assert_array_equal(b.moving, a.moving)
    np.testing.assert_allclose(b.l_p, a.l_p, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(xb, xa, rtol=1e-12, atol=1e-12)       # fronts moved alike
    # the compiled state is lean (n, l*, lambda_e computed from the positions)
    assert b.ms.lean and not a.ms.lean
    # and its sums are those of the NumPy state's arrays
    assert a.sums is None
    # (the energies' sum of magnitudes where the energy merit needs them)
    E_abs = (sum(np.abs(v).sum() for v in pb.energy(a)) if formulation == "consistent"
             else 0.0)
    want = (a.ms.N.sum(), a.ms.l.sum(), a.l_p.sum(), np.abs(a.ms.N).max(),
            (a.ms.N ** 2).sum(), np.abs(xa).max(), E_abs)
    np.testing.assert_allclose(b.sums, want, rtol=1e-10)
    if formulation == "consistent":   # the energy merit's noise from that sum, no pass
        from skfem_peel.iterate import EPS, Iterate
        it = Iterate(xb, b, b.g, b.g, 0.0, None)
        assert it.noise() == pytest.approx(64 * EPS * E_abs, rel=1e-10)
    assert pb.force_scale(b) == pytest.approx(pb.force_scale(a), rel=1e-10)
    assert pb.roundoff_bound(xb, b) == pytest.approx(pb.roundoff_bound(xa, a), rel=1e-10)
    for name in ("l", "n", "l_star", "lambda_e", "N", "dN_dl"):
        np.testing.assert_allclose(getattr(b.ms, name), getattr(a.ms, name), rtol=1e-10,
                                   atol=1e-13, err_msg=name)
    np.testing.assert_array_equal(b.ms.slack, a.ms.slack)
    np.testing.assert_allclose(b.ms.energy(pb.EA), a.ms.energy(pb.EA), rtol=1e-9,
                               atol=1e-13 * np.abs(a.ms.energy(pb.EA)).max())
    # the consistent formulation's merit: the energies made in the same pass
    assert a.energies is None and (b.energies is not None) == (formulation == "consistent")
    Wa, Aa = pb.energy(a)
    assert Wa.max() > 0 and Aa.max() > 0 and Wa[a.ms.slack].max() == 0
    if b.energies is not None:
        Wb, Ab = pb.energy(b)
        assert Wb is b.energies[0] and not Wb.flags.writeable
        np.testing.assert_allclose(Wb, Wa, rtol=1e-12, atol=1e-15 * Wa.max())
        np.testing.assert_allclose(Ab, Aa, rtol=1e-13, atol=0)
    pe = m.peel_elem
    np.testing.assert_allclose(b.ms.unit(pe), a.ms.n[:, pe], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(b.ms.stretch(pe), a.ms.lambda_e[pe], rtol=1e-12)
    np.testing.assert_allclose(b.phi, a.phi, rtol=1e-9, atol=1e-12)
    # its tangent (unit vectors from the positions) is the NumPy one
    Ta = pb.tangent(xa, a).full.toarray()
    Tb = pb.tangent(xb, b).full.toarray()
    np.testing.assert_allclose(Tb, Ta, rtol=1e-9, atol=1e-12 * np.abs(Ta).max())
    np.testing.assert_allclose(b.R, a.R, rtol=1e-9, atol=1e-12 * np.abs(a.R).max())
    # the second-order forces of a step (some slack members modelled as taut)
    du = rng.normal(scale=0.1, size=pb.free.size)
    taut = np.nonzero(a.ms.slack)[0][:5]
    assert taut.size and a.moving.any()
    kernel("numpy")
    Fa = pb.second_order_forces(a, du, taut)
    kernel("numba")
    Fb = pb.second_order_forces(b, du, taut)
    np.testing.assert_allclose(Fb, Fa, rtol=1e-9, atol=1e-12 * np.abs(Fa).max())
    # their gap forces (only their ends visited): the full assembly's
    F = np.zeros(m.nelems)
    F[taut] = pb.EA[taut] / a.ms.l_star[taut] * (a.ms.l[taut] - a.ms.l_star[taut])
    want = internal_forces(F, a.ms.n, m.t, m.nnodes)[pb.free_comp, pb.free_node]
    assert np.abs(want).max() > 0
    for ev in (a, b):
        np.testing.assert_allclose(pb.gap_forces(ev, taut), want, rtol=1e-10,
                                   atol=1e-13 * np.abs(want).max())


def test_fused_return_map_without_trial_matches_numpy(kernel):
    """The compiled evaluation skips the trial phi at ``l_p_n`` of the
    consistent criterion where phi at the warm start is positive (phi does
    not increase in ``l_p``): warm starts below the root (skipped), above it
    and at inactive fronts (not skipped) give the NumPy reference's peel
    lengths and active sets, which always evaluates the trial."""
    from skfem_peel.problem import Problem

    rng = np.random.default_rng(3)
    scene, _ = sp.build.hierarchy(4, branching=3, J=0.003)
    m = scene.compile()
    pb = Problem(m, "consistent")
    x = m.X + rng.normal(scale=0.3, size=m.X.shape) + [[0], [0], [0.4]]
    l_p_n = rng.uniform(0.0, 0.3, m.npeel)
    detached = np.zeros(m.npeel, bool)
    kernel("numpy")
    root = pb.evaluate(x.copy(), l_p_n, detached)
    act = root.active
    assert 0 < act.sum() < m.npeel
    # below the root (phi > 0 there), above it (phi < 0), and above l_p_n where inactive
    u = rng.random(m.npeel)
    l_p0 = np.where(act, np.where(u < 0.5, l_p_n + u * (root.l_p - l_p_n),
                                  root.l_p + 0.5 * u), l_p_n + u)
    below = act & (u < 0.5) & (l_p0 > l_p_n)
    assert below.sum() > 10 and (act & (u >= 0.5)).sum() > 10
    out = {}
    for name in ("numpy", "numba"):
        kernel(name)
        out[name] = pb.evaluate(x.copy(), l_p_n, detached, l_p0)
    a, b = out["numpy"], out["numba"]
    np.testing.assert_array_equal(a.active, act)
    np.testing.assert_array_equal(b.active, a.active)
    np.testing.assert_array_equal(b.moving, a.moving)
    np.testing.assert_allclose(b.l_p, a.l_p, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(b.l_p, root.l_p, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
def test_linearized_warm_start(formulation, kernel):
    """Problem.warm_start: the moving fronts' peel lengths moved by eq. 26's
    rate of the last tangent, a first-order prediction of the return map at
    the trial (its error falls as the step squared, the iterate's own peel
    lengths only as the step); compiled and NumPy alike."""
    from skfem_peel.problem import Problem

    rng = np.random.default_rng(11)
    scene, _ = sp.build.hierarchy(4, branching=3, J=0.003)
    m = scene.compile()
    x = m.X + rng.normal(scale=0.3, size=m.X.shape) + [[0], [0], [0.4]]
    l_p_n = rng.uniform(0.0, 0.3, m.npeel)
    detached = np.zeros(m.npeel, bool)
    direction = rng.normal(size=3 * m.nnodes)
    out = {}
    for name in ("numpy", "numba"):
        kernel(name)
        pb = Problem(m, formulation)
        xe = x.copy()
        ev = pb.evaluate(xe, l_p_n, detached)           # (moves the fronts in xe)
        mv = ev.moving
        assert mv.sum() > 10
        d = direction[pb.free_flat]
        assert pb.warm_start(ev, d) is ev.l_p           # no tangent at ev yet
        pb.tangent(xe, ev)
        errs = []
        for h in (1e-4, 5e-5):
            step = h * d
            l_p0 = pb.warm_start(ev, step)
            assert np.array_equal(l_p0[~mv], ev.l_p[~mv])
            xt = pb.add_free(x, step)
            exact = pb.evaluate(xt, l_p_n, detached).l_p
            e_lin = np.abs(l_p0 - exact)[mv].max()
            e_old = np.abs(ev.l_p - exact)[mv].max()
            assert e_lin < 1e-2 * e_old
            errs.append(e_lin)
        assert errs[1] < 0.4 * errs[0]                   # second order: a quarter
        out[name] = pb.warm_start(ev, 1e-4 * d)
    np.testing.assert_allclose(out["numba"], out["numpy"], rtol=1e-12, atol=1e-14)


def test_one_compiled_specialization_per_layout(kernel, monkeypatch):
    """The eq. 26 kernels, the relaxation, the scans of the predicted first
    direction and the return map are each called with one numba type
    whoever calls them but for the layout of the front arrays: a view of
    the scene's columns, or a C-ordered array — no
    specialization for a writeable flag, an integer width or a Fortran-ordered
    gather, each of which numba would compile anew inside a solve (half a
    second each)."""
    from skfem_peel import _kernels, newton

    from scenes import stalk_network

    kernel("numba")
    monkeypatch.setattr(newton, "RELAX_MIN_NODES", 0)       # the relaxation too
    mixed = sp.Scene()      # peeling strips 0, 2, 3: the model gathers their columns
    top = mixed.add_node([2.0, 1.0, 20.0])
    j = mixed.add_node([0.0, 0.0, 5.0])
    for k in range(3):
        d = np.array([np.cos(2.1 * k), np.sin(2.1 * k), 0.0])
        mixed.add_peeling_strip(j, front=3.0 * d, n_p=d, E=3.0, A=1.0, b=1.0, J=0.01)
        if k == 0:
            mixed.add_strip(top, j, E=30.0, A=1.0)
    mixed.prescribe(top, [10.0, 5.0, 40.0])
    for scene in (stalk_network()[0], mixed):
        m = scene.compile()
        assert m.X_e.flags.c_contiguous or np.shares_memory(m.X_e, scene.columns()["front"])
        for formulation in ("consistent", "paper"):
            res = sp.solve(m, increments=10, tension_only="slack", formulation=formulation)
            assert res.status == "completed" and res.peel_length[-1].max() > 0
    # the eq. 26 blocks of the paper's tangent, of the consistent one (into the
    # triangle), the compiled relaxation and the return map of relaxed fronts
    # and the scans of the predicted first direction
    for kern, fronts in ((_kernels.peel_correction, (2, 3)), (_kernels.peel_into, (2, 3)),
                         (_kernels.relax_nodes, (10, 11)), (_kernels.starting_fronts, (2, 3)),
                         (_kernels.stretched_slack, ())):
        sigs = kern.signatures
        assert sigs
        assert len({tuple(t for i, t in enumerate(sg) if i not in fronts)
                    for sg in sigs}) == 1
        assert {sg[i].layout for sg in sigs for i in fronts} <= {"A", "C"}
    # the return map of a few fronts (the relaxed junctions'), writeable or not
    x_s, X_e, n_p = np.zeros((3, 2)), np.array([[1.0, 2.0], [0, 0], [0, 0]]), np.eye(3)[:, :2]
    for make in (np.array, fast._read_only):
        fast.return_map(make(x_s), make(X_e), make(n_p), make(np.ones(2)), make(np.zeros(2)),
                        make(np.ones(2)), make(np.full(2, 0.01)), False, True,
                        make(np.zeros(2)), 1e-13, 100)
    assert len(_kernels.return_map.signatures) == 1


def test_detachment_runs_agree(kernel):
    """Finite bonded lengths (strips detach one after another): the same
    events and history with either kernel."""
    scene, _ = sp.build.staple_pin(bonded_length=5.0)
    out = {}
    for name in ("numpy", "numba"):
        kernel(name)
        out[name] = sp.solve(scene, increments=60, tension_only="slack")
    a, b = out["numpy"], out["numba"]
    assert a.status == b.status and len(a.detachments) == len(b.detachments) > 0
    np.testing.assert_allclose(b.peel_length, a.peel_length, rtol=1e-8, atol=1e-10)


def test_zero_length_member_stops_alike(kernel):
    """A member driven to zero length mid-solve: both kernels give NaN and the
    same clean stop (numba's default would raise ZeroDivisionError)."""
    def scene():
        s = sp.Scene()
        j = s.add_node([0, 0, 5.0])
        p = s.add_node([0, 0, 8.0])
        a = s.add_node([2, 0, 8.0])
        q = s.add_node([4, 0, 8.0])
        s.add_peeling_strip(j, [-3, 0, 0], [-1, 0, 0], E=3.0, A=1.0, b=1.0, J=0.01)
        s.add_peeling_strip(j, [3, 0, 0], [1, 0, 0], E=3.0, A=1.0, b=1.0, J=0.01)
        s.add_strip(j, p, 3.0, 1.0)
        s.add_strip(a, q, 3.0, 1.0)
        s.prescribe(p, [0, 0, 10.0])
        s.fix(a)
        s.prescribe(q, [-2.0, 0, 0])                   # q reaches a at t = 1
        return s
    out = {}
    for name in ("numpy", "numba"):
        kernel(name)
        with np.errstate(all="ignore"):             # the NumPy path's NaN warnings
            out[name] = sp.solve(scene(), increments=10, tension_only="slack")
    a, b = out["numpy"], out["numba"]
    assert a.status == b.status != "completed"
    assert a.n_increments == b.n_increments
    np.testing.assert_allclose(b.peel_length, a.peel_length, rtol=1e-12)


def test_add_free_agrees(kernel):
    """A trial's positions (the free-DOF correction added to a copy): the
    compiled scatter is NumPy's, and the iterate's positions stay as they were."""
    from skfem_peel.solver import Problem
    m = sp.build.staple_pin(orientation="random", bc="II", seed=4)[0].compile()
    pb = Problem(m, "paper", "slack")
    rng = np.random.default_rng(1)
    x = m.X + rng.normal(scale=0.1, size=m.X.shape)
    x0 = x.copy()
    du = rng.normal(size=pb.free.size)
    out = {}
    for name in ("numpy", "numba"):
        kernel(name)
        out[name] = pb.add_free(x, du)
    np.testing.assert_array_equal(out["numba"], out["numpy"])
    np.testing.assert_array_equal(x, x0)
    want = x0.copy()
    want[pb.free_comp, pb.free_node] += du
    np.testing.assert_array_equal(out["numpy"], want)


def test_positions_are_recycled_only_when_free():
    """``Problem.copy_positions`` reuses the array of an earlier copy only
    once nothing refers to it (an iterate, an evaluation's frozen positions,
    a view), makes it writable again, and gives the same values as a copy;
    a solve with the pool takes the same path as without."""
    import skfem_peel.problem as P
    if not P._FREE_COUNT:
        pytest.skip("no reference counts to read (not CPython)")
    from skfem_peel.truss import frozen
    m = sp.build.hierarchy(3, branching=3, J=0.003)[0].compile()
    pb = P.Problem(m, "consistent", "slack")
    x = m.X + 0.1
    a = pb.copy_positions(x)
    np.testing.assert_array_equal(a, x)
    view = frozen(a)[:, :2]                 # (an evaluation freezes it)
    b = pb.copy_positions(x)
    assert b is not a                       # a is held (by a and its view)
    del a
    assert pb.copy_positions(x) is not view.base       # its view still holds it
    ida = id(view.base)
    del view
    c = pb.copy_positions(x + 1.0)
    assert id(c) == ida and c.flags.writeable          # recycled, writable again
    np.testing.assert_array_equal(c, x + 1.0)
    del b, c
    runs = {}
    for pool in (0, P.POSITION_POOL):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(P, "POSITION_POOL", pool)
            r = sp.solve(sp.build.hierarchy(4, branching=3, J=0.003)[0].compile(),
                         increments=6, tension_only="slack", formulation="consistent")
        assert r.status == "completed"
        runs[pool] = r
    np.testing.assert_array_equal(runs[0].reactions[-1], runs[P.POSITION_POOL].reactions[-1])
    assert runs[0].newton_iterations == runs[P.POSITION_POOL].newton_iterations


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
@pytest.mark.parametrize("backend", ["qdldl", "superlu"])
@pytest.mark.parametrize("name", ["numpy", "numba"])
def test_taut_remodel_updates_the_last_tangent(formulation, backend, name, kernel):
    """A remodel of the same iterate with more slack members modelled taut
    changes only their blocks of the last tangent, in place: the matrix a
    fresh assembly gives (QDLDL's triangle after the sources are released,
    the sources of SuperLU's pattern, both kernels, moving fronts), with the
    DOFs it changed recorded once the tangent has been factored; the update
    is taken only for the same evaluation and a taut set that keeps the
    last one's members."""
    from skfem_peel.problem import Problem

    rng = np.random.default_rng(11)
    scene, _ = sp.build.hierarchy(4, branching=3, J=0.003)
    m = scene.compile()
    kernel(name)
    pb = Problem(m, formulation, "slack", linear_solver=backend)
    x = m.X + rng.normal(scale=0.5, size=m.X.shape) + [[0], [0], [0.4]]
    ev = pb.evaluate(x, np.zeros(m.npeel), np.zeros(m.npeel, bool))
    slack = np.nonzero(ev.ms.slack)[0]
    inner = pb.pattern.fpos[m.t[:, slack]]
    assert ev.moving.any() and (inner >= 0).all(0).sum() >= 3 and (inner < 0).any(0).sum() >= 1
    first, more = slack[::3], np.union1d(slack[::3], slack[1::3])
    calls = []
    assemble = pb._assemble
    pb._assemble = lambda *a: calls.append(1) or assemble(*a)
    K1 = pb.tangent(x, ev, first)
    before = K1.upper.toarray()                    # (the triangle, as a factorization makes it)
    K1.release_sources() if backend == "qdldl" else None
    assert (K1.src is None) == (backend == "qdldl") and K1.pending is None
    K1.pending = np.zeros(0, np.int64)             # (as a factorization leaves it)
    K2 = pb.tangent(x, ev, more)                   # the remodel: K1 updated
    assert K2 is K1 and len(calls) == 1
    ends = pb.pattern.fpos[m.t[:, np.setdiff1d(more, first)]]
    dofs = pb.pattern.node_dofs[:, ends[ends >= 0]].ravel()
    np.testing.assert_array_equal(K2.pending, np.unique(dofs[dofs >= 0]))
    want = assemble(x, ev, more).full.toarray()
    tri = np.triu(0.5 * (want + want.T))
    assert np.abs(tri - before).max() > 1e-3 * np.abs(want).max()
    np.testing.assert_allclose(K2.upper.toarray(), tri, rtol=0, atol=1e-13 * np.abs(want).max())
    np.testing.assert_allclose(K2.full.toarray(), want, rtol=0, atol=1e-13 * np.abs(want).max())
    pb.tangent(x, ev, first)                       # fewer taut members: assembled
    assert len(calls) == 2
    x2 = x.copy()
    ev2 = pb.evaluate(x2, np.zeros(m.npeel), np.zeros(m.npeel, bool))
    pb.tangent(x2, ev2, more)                      # another evaluation: assembled
    assert len(calls) == 3
    pb.forget_tangent()
    pb.tangent(x2, ev2, np.union1d(more, slack))   # forgotten: assembled
    assert len(calls) == 4


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
def test_peel_blocks_into_the_triangle_match_numpy(formulation, kernel):
    """The consistent criterion's eq. 26 blocks added straight into QDLDL's
    triangle by the compiled kernel (no blocks stored, none summed per
    junction) give the NumPy tangent and rates; the paper's non-symmetric
    blocks go the summed way, which must agree too."""
    from skfem_peel.problem import Problem

    rng = np.random.default_rng(5)
    scene, _ = sp.build.hierarchy(4, branching=3, J=0.003)
    m = scene.compile()
    ref, pb = (Problem(m, formulation, "slack", linear_solver="qdldl") for _ in range(2))
    x = m.X + rng.normal(scale=0.3, size=m.X.shape) + [[0], [0], [0.6]]
    kernel("numpy")
    ev = ref.evaluate(x, np.zeros(m.npeel), np.zeros(m.npeel, bool))
    assert ev.moving.sum() > 10 and np.unique(ref.start_p[ev.moving]).size < ev.moving.sum()
    want = ref.tangent(x, ev).full.toarray()
    rate_want = ref._rate[2]
    kernel("numba")
    assert pb.pattern.writes_triangle
    K = pb.tangent(x, ev)
    assert K.src is None
    np.testing.assert_allclose(K.full.toarray(), want, rtol=0, atol=1e-13 * np.abs(want).max())
    np.testing.assert_allclose(pb._rate[2], rate_want, rtol=1e-12, atol=1e-14)
    assert (np.abs(want - want.T).max() > 1e-10) == (formulation == "paper")


def test_unheld_slack_scan_matches_numpy(kernel):
    """The compiled scan of ``unheld_slack`` (stiff members per node, slack
    members with an unheld free end) finds the NumPy scan's members."""
    from skfem_peel.globalization import unheld_slack
    from skfem_peel.iterate import Stats, iterate
    from skfem_peel.problem import Problem, State

    rng = np.random.default_rng(8)
    m = sp.build.hierarchy(4, branching=3, J=0.003)[0].compile()
    found = {}
    for name in ("numpy", "numba"):
        kernel(name)
        pb = Problem(m, "consistent", "slack")
        st = State(0.0, m.X.copy(), np.zeros(m.npeel), rng.random(m.npeel) < 0.1,
                   np.zeros(m.nelems, bool))
        x = m.X + np.random.default_rng(1).normal(scale=0.4, size=m.X.shape) + [[0], [0], [0.3]]
        it = iterate(pb, st, x, Stats())
        found[name] = unheld_slack(pb, it)
    assert found["numpy"].size >= 3
    np.testing.assert_array_equal(found["numba"], found["numpy"])


def test_energy_change_is_summed_exactly_enough(kernel):
    """The energy merit's difference ``Phi(b) - Phi(a)`` member by member and
    its round-off level: the compiled compensated sum is within a few ulps of
    the exactly rounded sum (``math.fsum``), also where a running sum would
    lose every small change next to a large one, and NumPy's value is within
    the merit's noise; both noise levels are ``64 eps sum(W + A)``."""
    import math

    from skfem_peel.iterate import Iterate
    rng = np.random.default_rng(5)
    n = 200_000
    Wa = rng.lognormal(-8.0, 3.0, n)                      # energies over many decades
    # a large rise at the first member, the same fall at the last, and small
    # changes between, each below half an ulp of the large one
    Wa[0] = Wa[-1] = 1e3
    dW = 4e-14 * rng.random(n)
    dW[0], dW[-1] = 1e3, -1e3
    Wb = Wa + dW
    Aa, Ab = rng.random(50), rng.random(50)
    d = np.concatenate((Wb - Wa, Ab - Aa))
    exact, scale = math.fsum(d), math.fsum(np.abs(d))
    out = {}
    for name in ("numpy", "numba"):
        kernel(name)
        a = Iterate(None, None, None, None, 0.0, None, _energies=(Wa, Aa))
        b = Iterate(None, None, None, None, 0.0, None, _energies=(Wb, Ab))
        out[name] = (a.energy_change(b), a.noise())
        # the last difference is kept for the same other iterate, not for another
        assert a.energy_change(b) == out[name][0]
        c = Iterate(None, None, None, None, 0.0, None, _energies=(Wa, Aa))
        assert a.energy_change(c) == 0.0 and a.energy_change(b) == out[name][0]
    eps = np.finfo(float).eps
    assert abs(out["numba"][0] - exact) <= 4 * eps * scale
    assert abs(out["numpy"][0] - exact) <= out["numpy"][1]
    assert out["numba"][1] == pytest.approx(out["numpy"][1], rel=1e-12)
    assert out["numba"][1] == pytest.approx(64 * eps * (Wa.sum() + Aa.sum()))


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
def test_fused_evaluation_at_rest_length_is_taut(formulation, kernel):
    """At the flat start every member is at its rest length: lambda_e = 1
    exactly, taut (not slack) in both paths.  The compiled evaluation takes a
    peeling member's stretch from its return map's trial; a stretch computed
    as ``l * (1 / l*)`` instead of ``l / l*`` falls one unit in the last place
    below 1 at some of these members, and the first increment then starts
    from a tangent without them."""
    from skfem_peel.problem import Problem

    scene, _ = sp.build.hierarchy(4, branching=3, J=0.003)
    m = scene.compile()
    pb = Problem(m, formulation, "slack")
    lengths = np.linalg.norm(m.X[:, m.t[1]] - m.X[:, m.t[0]], axis=0)[m.peel_elem]
    # (the members this guards: the reciprocal's product is below one there)
    assert np.any(lengths * (1.0 / m.l0[m.peel_elem]) < 1.0)
    out = {}
    for name in ("numpy", "numba"):
        kernel(name)
        assert pb._fused == (name == "numba")
        out[name] = pb.evaluate(m.X.copy(), np.zeros(m.npeel), np.zeros(m.npeel, bool))
    a, b = out["numpy"], out["numba"]
    assert not a.ms.slack.any()
    np.testing.assert_array_equal(b.ms.slack, a.ms.slack)
    np.testing.assert_array_equal(b.active, a.active)


@pytest.mark.parametrize("partial", [False, True])
def test_step_scans_match_numpy(partial, kernel):
    """The scans that read a step at the free nodes — the slack members it
    stretches, the fronts it starts, the linearized peel lengths of the next
    trial, its second-order forces — compiled (the step laid out per free node,
    ``Pattern.node_array``) and in NumPy (per DOF) find the same, also where
    free nodes have a prescribed component (the layout is then filled, 0 at
    those components)."""
    from skfem_peel.globalization import _stretched_slack, starting_fronts
    from skfem_peel.iterate import Stats, iterate
    from skfem_peel.problem import Problem, State

    scene, _ = sp.build.hierarchy(4, branching=3, J=0.003)
    if partial:                                   # a few bottom junctions held in y only
        m = scene.compile()
        for j in np.unique(m.t[0, m.peel_elem])[:5]:
            scene.prescribe(int(j), [None, 0.0, None])
    m = scene.compile()
    rng = np.random.default_rng(5)
    x = m.X + rng.normal(scale=0.01, size=m.X.shape)  # fronts near their threshold
    out = {}
    for name in ("numpy", "numba"):
        kernel(name)
        pb = Problem(m, "consistent", "slack")
        p = pb.pattern
        assert (p.free_slots is not None) == partial
        v = rng.normal(size=pb.free.size)
        F = p.node_array(v)
        assert F.shape == (p.nfn, 3) and not F.flags.writeable
        np.testing.assert_array_equal(p.at_free_dofs(F), v)
        assert np.count_nonzero(F == 0.0) == 3 * p.nfn - v.size
        st = State(0.0, m.X.copy(), np.zeros(m.npeel), np.zeros(m.npeel, bool),
                   np.zeros(m.nelems, bool))
        it = iterate(pb, st, x.copy(), Stats())
        step = 0.2 * np.random.default_rng(2).normal(size=pb.free.size)
        e, lam = _stretched_slack(pb, it, step)
        fr, off = starting_fronts(pb, it, step)
        pb.tangent(it.x, it.ev)
        f2 = pb.second_order_forces(it.ev, step, e[:5])
        out[name] = (e, lam, fr, off, pb.warm_start(it.ev, 0.01 * step), f2)
    (e0, lam0, f0, o0, w0, s0), (e1, lam1, f1, o1, w1, s1) = out["numpy"], out["numba"]
    np.testing.assert_allclose(s1, s0, rtol=1e-9, atol=1e-12 * np.abs(s0).max())
    assert e0.size > 5 and f0.size > 5 and not np.array_equal(w0, it.ev.l_p)
    np.testing.assert_array_equal(e1, e0)
    np.testing.assert_allclose(lam1, lam0, rtol=1e-14)
    np.testing.assert_array_equal(f1, f0)
    np.testing.assert_allclose(o1, o0, rtol=1e-10, atol=1e-14 * np.abs(o0).max())
    np.testing.assert_allclose(w1, w0, rtol=1e-12, atol=1e-14)
