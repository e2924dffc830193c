"""Sparse direct solves for the Newton corrections (scipy.sparse's SuperLU)."""
import numpy as np
from scipy.sparse.linalg import splu

from .errors import SolveError


def solve_linear(K, rhs):
    """Solve ``K du = rhs``; a singular ``K`` raises :class:`SolveError`."""
    try:
        lu = splu(K.tocsc(), permc_spec="COLAMD")
    except RuntimeError as exc:           # "Factor is exactly singular"
        raise SolveError(f"singular tangent ({exc})", status="singular") from None
    du = lu.solve(rhs)
    if not np.all(np.isfinite(du)):
        raise SolveError("singular tangent (non-finite correction)", status="singular")
    return du
