"""Linear-solver back ends: QDLDL is used only where it is safe."""
import numpy as np
import pytest
import scipy.sparse as sps
from scipy.sparse.linalg import spsolve

import skfem_peel as sp
from skfem_peel.build import staple_pin
from skfem_peel.linsolve import LinearSolver

qdldl = pytest.importorskip("qdldl")


def _spd(n=40, seed=0):
    rng = np.random.default_rng(seed)
    B = sps.random(n, n, density=0.1, random_state=seed)
    return (B @ B.T + sps.eye(n) * 2.0).tocsr(), rng.standard_normal(n)


def test_qdldl_on_positive_definite_reuses_symbolic_factorization():
    K, b = _spd()
    ls = LinearSolver("qdldl")
    for scale in (1.0, 2.0, 3.0):          # same pattern, new values: update()
        x = ls.solve(K * scale, b, symmetric=True)
        np.testing.assert_allclose((K * scale) @ x, b, atol=1e-12)
    assert ls.fallbacks == 0 and ls.calls == 3


def test_qdldl_refactors_symbolically_for_a_new_pattern():
    K1, b = _spd(seed=0)
    K2, _ = _spd(seed=5)                              # another sparsity pattern
    ls = LinearSolver("qdldl")
    for K in (K1, K2, K1):
        x = ls.solve(K, b, symmetric=True)
        np.testing.assert_allclose(K @ x, b, atol=1e-12)
    assert ls.fallbacks == 0


def test_indefinite_tangent_is_solved_or_falls_back_to_superlu():
    """An indefinite tangent: QDLDL's answer is used when its residual is at
    round-off (no pivots copied out), SuperLU's when the factorization fails
    (a zero pivot); solve_spd reports it is not positive definite."""
    K, b = _spd()
    K = (K - sps.eye(K.shape[0]) * 6.0).tocsr()       # symmetric, indefinite
    ls = LinearSolver("qdldl")
    x = ls.solve(K, b, symmetric=True)
    np.testing.assert_allclose(x, spsolve(K.tocsc(), b), rtol=1e-10, atol=1e-12)
    assert ls.fallbacks == 0
    du, pd = ls.solve_spd(K, b)
    assert du is None and pd is False
    # a zero pivot (no symmetric permutation avoids it): SuperLU
    Z = sps.block_diag((sps.csr_matrix([[0.0, 1.0], [1.0, 0.0]]), sps.eye(3))).tocsr()
    z = np.arange(1.0, 6.0)
    y = ls.solve(Z, z, symmetric=True)
    assert ls.fallbacks == 1
    np.testing.assert_allclose(Z @ y, z, rtol=1e-12)


def test_convex_tangent_needs_no_pivot_copy():
    """``solve_spd(convex=True)``: a positive definite K is confirmed by the
    descent of its solution, without copying the factor out for the pivots;
    where that fails (an indefinite K and a right-hand side along a negative
    curvature) the pivots are read and K is reported not positive definite."""
    K, b = _spd()
    ls = LinearSolver("qdldl")
    read = []
    real = ls._positive_pivots
    ls._positive_pivots = lambda: read.append(1) or real()
    du, pd = ls.solve_spd(K, b, convex=True)
    assert pd is True and not read
    np.testing.assert_allclose(K @ du, b, atol=1e-12)
    np.testing.assert_allclose(ls.resolve(2 * b), 2 * du, rtol=1e-12)
    du, pd = ls.solve_spd(K, b)                        # the pivots proved
    assert pd is True and len(read) == 1
    w, V = np.linalg.eigh(K.toarray() - 6.0 * np.eye(K.shape[0]))
    assert w[0] < 0
    Kn = (K - sps.eye(K.shape[0]) * 6.0).tocsr()       # indefinite
    du, pd = ls.solve_spd(Kn, V[:, 0], convex=True)    # b . K^-1 b = 1 / w[0] < 0
    assert du is None and pd is False and len(read) == 2


@pytest.mark.parametrize("scale, krylov", [(0.05, False), (3.0, True)])
def test_nonsymmetric_tangent_solved_on_the_true_system(monkeypatch, scale, krylov):
    """QDLDL factors the symmetric part; the splitting iteration (a slightly
    non-symmetric matrix) or GMRES preconditioned with it (a strongly
    non-symmetric one, where the splitting does not contract) solves the true
    system (no SuperLU fallback), which the symmetric part alone would not;
    a chord solve with the same factorization too."""
    import scipy.sparse.linalg as spla

    calls = []
    real = spla.gmres

    def spy(*a, **k):
        calls.append(1)
        return real(*a, **k)
    monkeypatch.setattr(spla, "gmres", spy)
    K, b = _spd()
    N = sps.random(K.shape[0], K.shape[0], density=0.02, random_state=3) * scale
    K = (K + N - N.T).tocsr()                          # symmetric part: the SPD K
    ls = LinearSolver("qdldl")
    x = ls.solve(K, b, symmetric=False, rtol=1e-12)
    assert bool(calls) == krylov and ls.fallbacks == 0
    np.testing.assert_allclose(K @ x, b, atol=1e-10)
    x_sym = spla.spsolve((0.5 * (K + K.T)).tocsc(), b)
    assert np.linalg.norm(K @ x_sym - b) > 1e-6 * np.linalg.norm(b)
    c = np.arange(K.shape[0], dtype=float)
    y = ls.resolve(c, rtol=1e-9)
    assert np.linalg.norm(K @ y - c) <= 1e-8 * np.linalg.norm(c)


def test_backends_agree_on_a_solve_and_bad_name_is_refused():
    runs = [sp.solve(staple_pin(contrast=10.0, bc="II")[0], increments=30,
                     linear_solver=ls, tol=1e-11) for ls in ("superlu", "qdldl")]
    assert all(r.ok for r in runs)
    np.testing.assert_allclose(runs[0].reaction(0), runs[1].reaction(0), rtol=1e-9,
                               atol=1e-12)
    np.testing.assert_allclose(runs[0].peel_length, runs[1].peel_length, rtol=1e-9,
                               atol=1e-10)
    with pytest.raises(ValueError, match="unknown linear solver"):
        LinearSolver("cholmod")


def _peeling_tangent(scene, increments, stop, formulation="paper"):
    """The tangent of an iterate in increment ``stop`` (fronts moving)."""
    from skfem_peel.solver import Problem
    m = scene.compile()
    seen = {}

    def cb(k, state, ev, stats):
        if k == stop:
            seen["state"], seen["ev"] = state, ev
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        sp.solve(m, increments=increments, callback=cb, formulation=formulation,
                 tension_only="slack")
    pb = Problem(m, formulation, "slack")
    x = seen["state"].x
    return pb, pb.tangent(x, seen["ev"]), seen["ev"]


@pytest.mark.parametrize("formulation", ["paper", "consistent"])
def test_tangent_layouts_agree(formulation):
    """The full CSR matrix, the upper triangle QDLDL gets and the products of
    a Tangent (with and without the full matrix: the symmetric part from the
    triangle plus the antisymmetric diagonal blocks) are one matrix (moving
    fronts: non-symmetric for the paper)."""
    from skfem_peel.build import staple_pin
    # random orientations: the mirror pairs of the regular pin cancel the
    # non-symmetric parts of their junction blocks
    pb, T, ev = _peeling_tangent(staple_pin(contrast=10.0, bc="II", orientation="random",
                                            seed=1)[0], 50, 30, formulation)
    assert ev.moving.any()
    # products without the full CSR matrix (QDLDL's pattern builds it on first use)
    v = np.random.default_rng(1).standard_normal(T.shape[0])
    Tv = T @ v
    assert T._full is None and not pb.pattern.has_full
    K = T.full.toarray()
    assert pb.pattern.has_full
    np.testing.assert_allclose(Tv, K @ v, rtol=1e-12, atol=1e-14)
    S = 0.5 * (K + K.T)
    assert (np.abs(K - K.T).max() > 1e-12) == (formulation == "paper")
    np.testing.assert_allclose(T.upper.toarray(), np.triu(S), atol=1e-14)
    np.testing.assert_allclose(T @ v, K @ v, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(T.diagonal(), np.diag(K), atol=0)
    shift = np.linspace(1.0, 2.0, K.shape[0])
    np.testing.assert_allclose(T.shifted(shift).full.toarray(), K + np.diag(shift),
                               atol=1e-14)
    # the two back ends solve it alike
    b = K @ v
    for backend in ("qdldl", "superlu"):
        du = LinearSolver(backend).solve(T, b, rtol=1e-13)
        np.testing.assert_allclose(K @ du, b, rtol=0, atol=1e-9 * np.linalg.norm(b))


def test_released_tangent_is_the_same_matrix():
    """A tangent that has dropped its sources for the factorization (only the
    upper triangle of its symmetric part kept, and the antisymmetric blocks
    of a non-symmetric one) gives the same products, diagonal, shifts, full
    matrix and solves."""
    pb, T, ev = _peeling_tangent(staple_pin(contrast=10.0, bc="II", orientation="random",
                                            seed=1)[0], 50, 30, "consistent")
    assert T.symmetric and ev.moving.any()
    K = T.full.toarray()
    v = np.random.default_rng(2).standard_normal(T.shape[0])
    shift = np.linspace(1.0, 2.0, K.shape[0])
    T2 = type(T)(T.pattern, T.src.copy(), True)
    T2.release_sources()
    assert T2.src is None and T2._full is None
    np.testing.assert_allclose(T2 @ v, K @ v, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(T2.diagonal(), np.diag(K))
    np.testing.assert_allclose(T2.shifted(shift).full.toarray(), K + np.diag(shift),
                               atol=1e-14)
    np.testing.assert_allclose(T2.full.toarray(), K, atol=1e-14)
    b = K @ v
    du = LinearSolver("qdldl").solve(T2, b)
    np.testing.assert_allclose(K @ du, b, rtol=0, atol=1e-9 * np.linalg.norm(b))
    # the paper's tangent (moving fronts, not symmetric): split into the
    # symmetric triangle and the antisymmetric blocks, the same matrix
    _, P, _ = _peeling_tangent(staple_pin(contrast=10.0, bc="II", orientation="random",
                                          seed=1)[0], 50, 30, "paper")
    assert not P.symmetric
    K = P.full.toarray()
    assert np.abs(K - K.T).max() > 1e-12
    P2 = type(P)(P.pattern, P.src.copy(), False)
    P2.release_sources()
    assert P2.src is None and len(P2._asym[0])
    np.testing.assert_allclose(P2 @ v, K @ v, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(P2.full.toarray(), K, atol=1e-14)
    np.testing.assert_allclose(P2.shifted(shift).full.toarray(), K + np.diag(shift),
                               atol=1e-14)
    b = K @ v
    du = LinearSolver("qdldl").solve(P2, b)
    np.testing.assert_allclose(K @ du, b, rtol=0, atol=1e-9 * np.linalg.norm(b))


def test_parallel_strips_sum_into_one_slot():
    """Two strips between the same nodes share CSR slots (the summing gather):
    the assembled tangent equals the dense sum of the element matrices."""
    from skfem_peel.truss import member_state, tangent_blocks
    sc = sp.Scene()
    c = sc.add_node([-1.0, 0.0, 5.0])
    a = sc.add_node([0.0, 0.0, 4.0])
    b = sc.add_node([1.0, 0.5, 3.0])
    d = sc.add_node([2.0, 0.0, 5.0])
    sc.add_strip(c, a, E=2.0, A=1.0)
    sc.add_strip(a, b, E=3.0, A=1.0)
    sc.add_strip(a, b, E=5.0, A=0.5)          # parallel to the first
    sc.add_strip(b, d, E=4.0, A=1.0)
    sc.fix(c)
    sc.prescribe(d, [0.5, 0.0, 1.0])
    m = sc.compile()
    from skfem_peel.solver import Problem
    pb = Problem(m)
    assert not pb.pattern.direct
    x = m.X + 0.1 * np.random.default_rng(0).standard_normal(m.X.shape)
    ms = member_state(x, m.t, m.l0, pb.EA, np.zeros(m.nelems))
    k = tangent_blocks(ms, 0.0)
    T = pb.pattern.assemble(k)
    dense = np.zeros((m.dof.size, m.dof.size))
    for e in range(m.nelems):
        i = np.concatenate((m.dof[:, m.t[0, e]], m.dof[:, m.t[1, e]]))
        ke = k[:, :, e]
        dense[np.ix_(i, i)] += np.block([[ke, -ke], [-ke, ke]])
    f = pb.free
    np.testing.assert_allclose(T.full.toarray(), dense[np.ix_(f, f)], atol=1e-13)
    np.testing.assert_allclose(T.upper.toarray(), np.triu(dense[np.ix_(f, f)]), atol=1e-13)


def test_evaluation_forces_on_demand_and_kept_errors():
    """An evaluation holds only the residual at the free DOFs; its nodal
    forces ``R``, assembled when asked for, are the energy gradient (their
    free part is that residual, and they balance: sum R = 0 for a free
    body's internal forces).  A kept SolveError holds no frames."""
    from skfem_peel.errors import SolveError
    from skfem_peel.solver import Problem
    from skfem_peel.truss import internal_forces
    m = staple_pin(contrast=10.0, bc="II")[0].compile()
    pb = Problem(m, "paper", "slack")
    x = m.X.copy()
    x[2] *= 1.01
    ev = pb.evaluate(x, np.zeros(m.npeel), np.zeros(m.npeel, bool))
    assert ev._R is None
    R = ev.R
    np.testing.assert_array_equal(R, internal_forces(ev.ms.N, ev.ms.n, m.t, m.nnodes))
    np.testing.assert_allclose(ev.g, R[pb.free_comp, pb.free_node], rtol=0, atol=1e-12)
    np.testing.assert_allclose(R.sum(axis=1), 0.0, atol=1e-9 * np.abs(R).max())
    assert ev.R is R                                     # assembled once
    try:
        raise SolveError("x", status="diverged")
    except SolveError as exc:
        kept = exc.kept()
    assert kept.__traceback__ is None and kept.status == "diverged"


def test_problem_knows_when_its_tangent_is_positive_definite():
    """Only the consistent formulation on a uniform substrate, with floors and
    every member at dN/dl >= 0 (lambda_e <= e), certifies its tangent; the
    certified tangents are positive definite (all eigenvalues > 0)."""
    from skfem_peel.solver import Problem
    from skfem_peel.adhesion import Profile

    def evaluation(pb, x):
        k = pb.model.npeel
        return pb.evaluate(x.copy(), np.zeros(k), np.zeros(k, bool))

    m = staple_pin(orientation="random", bc="II", contrast=10.0, seed=3)[0].compile()
    x = m.X.copy()
    x[2] += 0.5                                    # lifted: taut, fronts moving
    pb = Problem(m, "consistent", "slack")
    ev = evaluation(pb, x)
    assert ev.moving.any() and pb.convex(ev)
    assert np.linalg.eigvalsh(pb.tangent(ev.ms.geometry.x if ev.ms.lean else x,
                                         ev).toarray()).min() > 0
    assert not Problem(m, "paper", "slack").convex(ev)
    assert not Problem(m, "consistent", "slack", regularization=0.0).convex(ev)
    far = m.X.copy()                               # an ordinary strip beyond lambda_e = e
    el = int(np.nonzero(pb.peel_of < 0)[0][0])
    a, b = m.t[:, el]
    end = b if pb.pattern.fpos[b] >= 0 else a
    other = a if end == b else b
    far[:, end] = far[:, other] + 4.0 * (far[:, end] - far[:, other])
    ev_far = evaluation(pb, far)
    assert np.min(ev_far.ms.dN_dl) < 0 and not pb.convex(ev_far)
    s = sp.Scene()
    j = s.add_node([0.0, 0.0, 1.0])
    s.add_peeling_strip(j, [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], E=10.0, A=1.0, b=1.0,
                        J=Profile([(0.0, 0.1), (100.0, 0.1)]))
    s.prescribe(j, [0.0, 0.0, 1.0])
    mp = s.compile()
    pp = Problem(mp, "consistent", "slack")
    assert not pp.convex(evaluation(pp, mp.X))
