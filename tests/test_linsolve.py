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


def test_indefinite_tangent_falls_back_to_superlu():
    K, b = _spd()
    K = (K - sps.eye(K.shape[0]) * 6.0).tocsr()       # symmetric, indefinite
    ls = LinearSolver("qdldl")
    x = ls.solve(K, b, symmetric=True)
    assert ls.fallbacks == 1
    np.testing.assert_allclose(x, spsolve(K.tocsc(), b), rtol=1e-10, atol=1e-12)


def test_nonsymmetric_tangent_uses_gmres_on_the_true_system():
    K, b = _spd()
    N = sps.random(K.shape[0], K.shape[0], density=0.02, random_state=3) * 0.05
    K = (K + N).tocsr()                                # slightly non-symmetric
    ls = LinearSolver("qdldl")
    x = ls.solve(K, b, symmetric=False)
    np.testing.assert_allclose(K @ x, b, atol=1e-10)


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
