"""The compiled LDL^T (skfem_peel.ldl): QDLDL's ordering, the numeric
factorization compiled, a tangent changed at a few members refactored in part."""
import numpy as np
import pytest
import scipy.sparse as sps
from scipy.sparse.linalg import norm as spnorm, spsolve

import skfem_peel as sp
from skfem_peel import fast

pytest.importorskip("qdldl")
pytestmark = pytest.mark.skipif(not fast.available(), reason="needs numba (the fast extra)")


@pytest.fixture
def tangent(monkeypatch):
    """A hierarchy's tangent at a perturbed configuration with fronts moving
    and members slack (compiled kernels), its problem and evaluation."""
    from skfem_peel.problem import Problem
    monkeypatch.setenv("SKFEM_PEEL_KERNEL", "numba")
    m = sp.build.hierarchy(4, branching=3, J=0.003)[0].compile()
    pb = Problem(m, "consistent", "slack")
    rng = np.random.default_rng(2)
    x = m.X + rng.normal(scale=0.3, size=m.X.shape) + [[0], [0], [0.5]]
    ev = pb.evaluate(x, np.zeros(m.npeel), np.zeros(m.npeel, bool))
    return pb, x, ev, pb.tangent(x, ev)


def _full(U):
    return (U + U.T - sps.diags(U.diagonal())).tocsc()


def _assert_solves(U, y, b):
    """``y`` solves ``K y = b`` (``K`` the symmetric matrix of the triangle
    ``U``) to a backward error of 1e-13, and equals SciPy's direct solve to
    what the conditioning allows (the perturbed tangents here reach 1e8)."""
    K = _full(U)
    scale = spnorm(K, np.inf) * np.abs(y).max() + np.abs(b).max()
    assert np.abs(K @ y - b).max() <= 1e-13 * scale
    want = spsolve(K, b)
    np.testing.assert_allclose(y, want, rtol=1e-6, atol=1e-10 * np.abs(want).max())


def test_factor_and_solve_match_a_direct_solve(tangent):
    from skfem_peel.ldl import LDL
    pb, x, ev, K = tangent
    U = K.upper
    f = LDL(U)                                   # QDLDL's first factorization
    b = np.random.default_rng(0).normal(size=U.shape[0])
    _assert_solves(U, f.solve(b), b)
    D0, L0 = f.D.copy(), f.Lx.copy()
    U2 = U.copy()
    U2.data = U.data * (1.0 + 0.01 * np.random.default_rng(1).random(U.nnz))
    f.update(U2)                                 # the compiled factorization, every row
    assert f.rows_last == f.n
    _assert_solves(U2, f.solve(b), b)
    f.update(U)                                  # back: QDLDL's factors to round-off
    np.testing.assert_allclose(f.D, D0, rtol=0, atol=1e-12 * np.abs(D0).max())
    np.testing.assert_allclose(f.Lx, L0, rtol=0, atol=1e-8 * np.abs(L0).max())
    assert np.all(f.pivots() > 0)


def test_partial_refactorization_is_the_full_one(tangent):
    """A change at a few members recomputes the rows of their DOFs and of
    their ancestors in the elimination tree only, and gives the factors of
    a factorization of every row."""
    from skfem_peel.ldl import LDL
    pb, x, ev, K = tangent
    m = pb.model
    rng = np.random.default_rng(4)
    members = rng.choice(m.nelems, size=6, replace=False)
    dk = rng.normal(size=(6, 3, 3))
    dk = np.einsum("kij,klj->kil", dk, dk).reshape(6, 9)          # symmetric, PSD
    f = LDL(K.upper)
    K.pending = np.zeros(0, np.int64)            # (factored)
    K2 = K.add_member_blocks(members, dk)        # in place
    dofs = K2.pending
    assert K2 is K and dofs.size
    f.update(K2.upper, changed=dofs)
    assert dofs.size <= f.rows_last < f.n // 4                    # only a few rows
    part = (f.Lx.copy(), f.D.copy())
    f.update(K2.upper)
    assert f.rows_last == f.n
    np.testing.assert_allclose(part[1], f.D, rtol=0, atol=1e-12 * np.abs(f.D).max())
    np.testing.assert_allclose(part[0], f.Lx, rtol=0, atol=1e-9 * np.abs(f.Lx).max())
    b = rng.normal(size=f.n)
    _assert_solves(K2.upper, f.solve(b), b)
    # a change reaching most rows is refactored whole
    f.update(K2.upper, changed=np.arange(f.n))
    assert f.rows_last == f.n


def test_zero_pivot_raises():
    from skfem_peel.ldl import LDL
    A = sps.csc_matrix(np.array([[4.0, 1.0, 0.0], [1.0, 2.0, 1.0], [0.0, 1.0, 3.0]]))
    U = sps.triu(A).tocsc()
    f = LDL(U)
    Z = U.copy()
    Z.data[:] = 0.0
    with pytest.raises(ValueError, match="pivot"):
        f.update(Z)


def test_linear_solver_refactors_a_remodel_in_part(tangent):
    """LinearSolver: a tangent changed at a few members from the one it
    factored last is refactored in part, with the answer of SuperLU; from
    any other (a shifted one) in full."""
    from skfem_peel.linsolve import LinearSolver
    pb, x, ev, K = tangent
    slack = np.nonzero(ev.ms.slack)[0][:4]
    assert slack.size == 4
    lin = pb.linear
    assert lin.backend == "qdldl"
    rhs = np.random.default_rng(3).normal(size=K.shape[0])
    du, pd = lin.solve_spd(K, rhs)
    assert pd and lin.partial == 0
    K2 = pb.tangent(x, ev, slack)                # the remodel: K updated in place
    assert K2 is K and K.pending.size
    w = lin.work
    du2, pd2 = lin.solve_spd(K2, rhs)
    assert lin.partial == 1 and lin._qd.rows_last < lin._qd.n // 4
    # (its work: the share of the rows it recomputed)
    assert lin.work - w == pytest.approx(lin._qd.rows_last / lin._qd.n)
    want = LinearSolver("superlu").solve(K2, rhs)
    np.testing.assert_allclose(du2, want, rtol=1e-7, atol=1e-9 * np.abs(want).max())
    assert K.pending.size == 0                   # factored: nothing pending
    S = K.shifted(1e-3 * pb.D)
    lin.solve_spd(S, rhs)
    K.add_member_blocks(slack[:1], np.eye(3).reshape(1, 9))
    w = lin.work
    lin.solve_spd(K, rhs)                        # not the last factored (S was)
    assert lin.partial == 1 and lin._qd.rows_last == lin._qd.n
    assert lin.work - w == 1.0


def test_positive_definite_solve_needs_no_residual_pass(tangent, monkeypatch):
    """``LinearSolver.solve`` of a symmetric tangent whose compiled LDL^T has
    positive pivots takes the answer without the residual's matrix-vector
    product (backward stable, as ``solve_spd``): the product is not called,
    and the answer is SuperLU's; an indefinite one is still checked."""
    from skfem_peel.assembly import Tangent
    from skfem_peel.linsolve import LinearSolver
    pb, x, ev, K = tangent
    lin = pb.linear
    rhs = np.random.default_rng(4).normal(size=K.shape[0])
    calls = []
    matmul = Tangent.__matmul__
    monkeypatch.setattr(Tangent, "__matmul__", lambda T, v: calls.append(1) or matmul(T, v))
    du = lin.solve(K, rhs)
    assert calls == [] and np.all(lin._qd.pivots() > 0)
    want = LinearSolver("superlu").solve(K, rhs)
    np.testing.assert_allclose(du, want, rtol=1e-7, atol=1e-9 * np.abs(want).max())
    S = K.shifted(-2.0 * np.abs(K.diagonal()).max() * np.ones(K.shape[0]))  # indefinite
    lin.solve(S, rhs)
    assert calls                                  # its answer was checked
