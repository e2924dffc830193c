"""Sparse direct solves for the Newton corrections.

Backends (``solve(..., linear_solver=...)``):

* ``"superlu"`` — scipy's SuperLU (``splu``, COLAMD ordering): always there,
  handles non-symmetric and indefinite tangents.
* ``"qdldl"`` — the QDLDL LDL^T factorization (pip package ``qdldl``, the
  ``fast`` extra), which keeps its symbolic analysis across Newton iterations
  and is several times faster on trees.  LDL^T without pivoting can be
  inaccurate on an indefinite matrix: :meth:`LinearSolver.solve_spd` (the
  consistent formulation, which needs to know) reports whether every pivot is
  positive; :meth:`LinearSolver.solve` trusts an answer whose residual is at
  round-off, and one that is not (an unstable factorization near a limit
  point or a mechanism, a zero pivot) falls back to SuperLU and is counted.  The paper's formulation
  gives a slightly non-symmetric tangent at moving fronts (eq. 26): QDLDL then
  factors its symmetric part and GMRES, preconditioned with it, solves the
  true system; an inaccurate answer falls back to SuperLU too.  Where the
  compiled kernels serve, QDLDL gives the ordering and the symbolic
  factorization and :class:`skfem_peel.ldl.LDL` the numeric factorizations
  and solves, refactoring in part a tangent changed at a few members
  (:data:`COMPILED_LDL`).
* ``"auto"`` (default) — QDLDL when it is installed, else SuperLU.
"""
import weakref
from typing import Any

import numpy as np
from scipy.sparse import triu
from scipy.sparse.linalg import splu

from . import fast
from .assembly import Tangent
from .errors import SolveError
from .ldl import LDL

#: Whether the compiled LDL^T (:class:`skfem_peel.ldl.LDL`: QDLDL's ordering
#: and symbolic factorization, the numeric factorizations compiled) serves
#: the ``"qdldl"`` back end where the compiled kernels do: a tangent that
#: differs from the last one factored only at a few members (a taut
#: remodel) is then refactored in part.
COMPILED_LDL = True


#: GMRES on the paper's non-symmetric tangent, preconditioned by the LDL^T
#: factors of its symmetric part: the Krylov basis held (``GMRES_RESTART + 1``
#: vectors of the free DOFs; scipy allocates them up front) and the restart
#: cycles.  It converges in 1-3 iterations (the 20-increment hierarchy path at
#: 21 845 members: 157 of 180 calls in 1, none in more than 3), so a short
#: basis costs nothing and saves ``(30 - 8) * 8`` bytes per free DOF of the
#: former ``restart=30``.
GMRES_RESTART = 8
GMRES_CYCLES = 20
#: Splitting iterations (``x += M^-1 r`` with ``M`` the factored symmetric
#: part) tried on a non-symmetric tangent before GMRES.
SPLIT_ITER = 8


def _have_qdldl():
    try:
        import qdldl  # noqa: F401
    except ImportError:
        return False
    return True


class LinearSolver:
    """Factorize-and-solve with a fixed sparsity pattern (one per solve)."""

    def __init__(self, backend="auto", members: int = 0):
        if backend not in ("auto", "superlu", "qdldl"):
            raise ValueError(f"unknown linear solver {backend!r}; choose 'auto', "
                             "'superlu' or 'qdldl'")
        if backend == "qdldl" and not _have_qdldl():
            raise ValueError("linear_solver='qdldl' needs the qdldl package "
                             "(pip install qdldl, or the 'fast' extra)")
        self.backend = "qdldl" if backend == "auto" and _have_qdldl() else (
            "superlu" if backend == "auto" else backend)
        self._qd: Any = None        # the factorization (LDL or qdldl.Solver)
        self._key: Any = None
        self.members = members      # the model's size: whether the compiled kernels serve
        self._factored = None       # weak reference to the tangent last factored
        self.partial = 0            # factorizations of QDLDL's pattern redone in part
        self.fallbacks = 0          # QDLDL answers not trusted, solved by SuperLU
        self.calls = 0
        self.factorizations = 0     # numeric factorizations (QDLDL and SuperLU)
        #: their work in whole factorizations (a partial refactorization
        #: counts the share of the rows it recomputes)
        self.work = 0.0
        self._last = None           # solve with the last factorization (chord steps)

    def solve(self, K, rhs, symmetric=None, rtol=1e-13):
        """Solve ``K du = rhs``; a singular ``K`` raises :class:`SolveError`.

        ``K`` is an :class:`~skfem_peel.assembly.Tangent` (which knows whether
        it is symmetric) or a SciPy sparse matrix, then ``symmetric`` says
        whether it is (otherwise the QDLDL path uses GMRES).  ``rtol`` is the
        relative accuracy GMRES needs (Newton's forcing term); direct solves
        are exact to round-off.
        """
        self.calls += 1
        T = K if isinstance(K, Tangent) else _Matrix(K, bool(symmetric))
        self._last = None
        if self.backend == "qdldl":
            du = self._qdldl(T, rhs, rtol)
            if du is not None:
                return du
            self.fallbacks += 1
        self.factorizations += 1
        self.work += 1.0
        du, lu = _superlu(T.full, rhs)
        self._last = _exact(lu.solve)
        return du

    def solve_spd(self, K, rhs, convex=False):
        """Solve ``K du = rhs`` for a symmetric ``K`` that should be positive
        definite (the Hessian of a convex energy); returns ``(du, pd)``.

        ``pd`` is True when ``K`` is known to be positive definite, False when
        the factorization proved it is not (then ``du`` is None: the caller
        shifts ``K``), None when the back end cannot tell (SuperLU: the caller
        checks the curvature of ``du``).  QDLDL proves it by the signs of the
        pivots, which it copies out with all of L (``factors()``); with
        ``convex`` (the caller knows ``K`` is positive definite by construction)
        a descent direction, ``rhs . du > 0``, is taken as the confirmation and
        the pivots are read only where it fails.  A singular ``K`` raises
        :class:`SolveError` with SuperLU.
        """
        self.calls += 1
        self.factorizations += 1
        T = K if isinstance(K, Tangent) else _Matrix(K, True)
        self._last = None
        if self.backend == "qdldl":
            if not self._factor(T, pivots=not convex):
                return None, False
            du = self._qd.solve(rhs)
            if convex and not (np.all(np.isfinite(du)) and rhs @ du > 0) \
                    and not self._positive_pivots():
                return None, False
            self._last = _exact(self._qd.solve)
            return du, True
        self.work += 1.0
        du, lu = _superlu(T.full, rhs)
        self._last = _exact(lu.solve)
        return du, None

    def release(self) -> None:
        """Forget the last factorization's solve (chord steps end with the
        Newton iteration): its tangent, GMRES operator or SuperLU factors are
        then not held between increments.  QDLDL's factor object stays (its
        symbolic analysis serves the next factorization)."""
        self._last = None

    def resolve(self, rhs, rtol=None):
        """Solve with the factorization of the last :meth:`solve_spd` or
        :meth:`solve` again (a chord step: no new factorization); None when
        there is none.  ``rtol``: the relative accuracy the caller needs
        when the last solve was iterative (GMRES: never tighter than that
        solve's; a direct solve is exact whatever it is)."""
        if self._last is None:
            return None
        du = self._last(rhs, rtol)
        return du if np.all(np.isfinite(du)) else None

    def _factor(self, T, pivots=True):
        """QDLDL factorization of the upper triangle of ``T``; True when every
        pivot is positive (a positive definite matrix), or with ``pivots=False``
        when the factorization went through (the caller checks the answer:
        the pivots are then not copied out, ``factors()`` copies all of L)."""
        import qdldl

        U = T.upper                     # upper triangle of the symmetric part, CSC
        if isinstance(T, Tangent):
            T.release_sources()         # (symmetric: the triangle is all of it)
        # the symbolic factorization is reused only for the same pattern
        # (qdldl's update() does not check it)
        key = T.pattern if isinstance(T, Tangent) else (U.shape, U.indptr.tobytes(),
                                                        U.indices.tobytes())
        last, self._factored = self._factored, None
        try:
            if self._qd is None or key is not self._key and key != self._key:
                own = COMPILED_LDL and fast.enabled(max(self.members, U.shape[0]))
                self._qd = LDL(U) if own else qdldl.Solver(U, upper=True)
                self._key = key
            elif isinstance(self._qd, LDL):
                # the same tangent, changed since it was factored at a few DOFs
                pending = getattr(T, "pending", None)
                part = pending is not None and last is not None and last() is T
                self._qd.update(U, changed=pending if part else None)
                self.partial += int(self._qd.rows_last < self._qd.n)
            else:
                self._qd.update(U, upper=True)
        except Exception:               # structurally singular, a zero pivot, ...
            self._qd = None
            self.work += 1.0
            return False
        self.work += (self._qd.rows_last / self._qd.n if isinstance(self._qd, LDL) else 1.0)
        self._factored = weakref.ref(T)
        if isinstance(T, Tangent):
            T.pending = np.zeros(0, np.int64)       # factored: no change since
        return self._positive_pivots() if pivots else True

    def _positive_pivots(self) -> bool:
        """Whether every pivot of the last QDLDL factorization is positive
        (``factors()`` copies all of L to give them)."""
        try:
            D = self._qd.pivots() if isinstance(self._qd, LDL) else self._qd.factors()[1]
        except Exception:
            self._qd = None
            return False
        return bool(np.all(np.isfinite(D)) and np.all(D > 0))

    def _qdldl(self, T, rhs, rtol):
        # (LDL^T without pivoting of an indefinite matrix can be inaccurate: the
        # residual of the answer decides, below, not the signs of the pivots)
        self.factorizations += 1
        if not self._factor(T, pivots=False):
            return None                 # a zero pivot or a structurally singular matrix
        if T.symmetric:
            du = self._qd.solve(rhs)
            self._last = _exact(self._qd.solve)
            if isinstance(self._qd, LDL) and np.all(np.isfinite(du)) \
                    and self._positive_pivots():
                # positive definite (its pivots, a view here): LDL^T without
                # pivoting is backward stable, as for solve_spd: no residual pass
                return du
        else:
            du = _nonsymmetric(self._qd.solve, T, rhs, rtol)
            if du is None:
                return None
            solve = self._qd.solve
            self._last = lambda b, tol=None: _nonsymmetric(
                solve, T, b, rtol if tol is None else max(tol, rtol))
        res = np.linalg.norm(T @ du - rhs)
        if not np.isfinite(res) or res > max(10 * rtol, 1e-10) * max(np.linalg.norm(rhs),
                                                                    1e-300):
            return None
        return du


def _nonsymmetric(solve, T, b, rtol):
    """``T x = b`` for ``T = M + S``, ``M`` its symmetric part (``solve``:
    its factorization) and ``S`` its antisymmetric part, to the relative
    residual ``rtol``; None when that fails.

    First the splitting iteration ``x += M^-1 r``, whose new residual is
    ``r = -S M^-1 r`` (``M`` solved exactly): one solve and a product with
    ``S`` alone (for the paper's tangent the antisymmetric diagonal blocks of
    the moving fronts' junctions, a few numbers) per iteration, and no
    product with all of ``T``.  ``S`` is small next to ``M`` (the two
    criteria agree to first order in strain), so it contracts by orders of
    magnitude per solve.  Where it does not (``|r|`` falls by less than half)
    GMRES preconditioned by ``M`` takes over from where it got to."""
    bn = float(np.linalg.norm(b))
    if bn == 0.0:
        return np.zeros_like(b)
    x = z = solve(b)
    prev = bn
    for _ in range(SPLIT_ITER):
        r = -T.antisymmetric_product(z)
        rn = float(np.linalg.norm(r))
        if not np.isfinite(rn):
            return None
        if rn <= rtol * bn:
            return x
        if rn > 0.5 * prev:
            break                       # not contracting: GMRES
        prev = rn
        z = solve(r)
        x += z                          # (x is the first z: not read again)
    from scipy.sparse.linalg import LinearOperator, gmres

    prec = LinearOperator(T.shape, matvec=solve, dtype=float)
    A = LinearOperator(T.shape, matvec=T.__matmul__, dtype=float)
    x, info = gmres(A, b, x0=x, M=prec, rtol=rtol, atol=0.0, restart=GMRES_RESTART,
                    maxiter=GMRES_CYCLES)
    return x if info == 0 else None


def _exact(solve):
    """A direct solve as a chord solve (the accuracy asked for is moot)."""
    return lambda b, tol=None: solve(b)


class _Matrix:
    """A plain sparse matrix with the interface of a Tangent."""

    def __init__(self, K, symmetric):
        self.full = K.tocsr()
        self.symmetric = symmetric
        self.shape = K.shape

    @property
    def upper(self):
        M = self.full if self.symmetric else 0.5 * (self.full + self.full.T)
        return triu(M, format="csc")

    def __matmul__(self, v):
        return self.full @ v

    def antisymmetric_product(self, v):
        """``(K - K^T) v / 2``."""
        return 0.5 * (self.full @ v - self.full.T @ v)


def _superlu(K, rhs):
    try:
        lu = splu(K.tocsc(), permc_spec="COLAMD")
    except RuntimeError as exc:           # "Factor is exactly singular"
        raise SolveError(f"singular tangent ({exc})", status="singular") from None
    du = lu.solve(rhs)
    if not np.all(np.isfinite(du)):
        raise SolveError("singular tangent (non-finite correction)", status="singular")
    return du, lu
