"""Input validation shared by the scene builder and the adhesion profiles.

Each function turns user input into a finite NumPy value or raises one
:class:`~skfem_peel.errors.SceneError` line naming the offending item.
"""
import numpy as np

from .errors import SceneError, show


def label(kind, i, names):
    nm = names[i] if names is not None and i < len(names) else ""
    return f"{kind} {i}" + (f" '{nm}'" if nm else "")


#: Largest coordinate or displacement component (squares stay finite).
COORD_MAX = 1e100


def vector(value, what, allow_none=False):
    """A finite 3-vector (NaN marks a free component), or a clear error."""
    try:
        items = list(value)
    except TypeError:
        raise SceneError(f"{what}: expected 3 numbers, got {show(value)}") from None
    if len(items) != 3:
        raise SceneError(f"{what}: expected 3 components, got {len(items)}")
    out = np.full(3, np.nan)
    for i, v in enumerate(items):
        if v is None and allow_none:
            continue
        try:
            out[i] = float(v)
        except (TypeError, ValueError, OverflowError):
            raise SceneError(f"{what}: component {i} is not a number: {show(v)}") from None
        if not np.isfinite(out[i]):
            raise SceneError(f"{what}: component {i} is {show(v)}; it must be finite")
        if abs(out[i]) > COORD_MAX:
            raise SceneError(f"{what}: component {i} is {out[i]:.3g}; coordinates and "
                             f"displacements must be at most {COORD_MAX:g} in size")
    return out


def vectors(value, n, what):
    """``(3, n)`` finite array (a single 3-vector is broadcast)."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(f"{what}: not an array of numbers") from None
    if a.shape == (3,):
        a = np.repeat(a[:, None], n, axis=1)
    if a.shape != (3, n):
        raise SceneError(f"{what}: expected shape (3, {n}), got {a.shape}")
    bad = np.nonzero(~np.all(np.isfinite(a), axis=0))[0]
    if bad.size:
        raise SceneError(f"{what}: column {bad[0]} is {a[:, bad[0]].tolist()}; "
                         "it must be finite")
    bad = np.nonzero(np.any(np.abs(a) > COORD_MAX, axis=0))[0]
    if bad.size:
        raise SceneError(f"{what}: column {bad[0]} is {a[:, bad[0]].tolist()}; "
                         f"coordinates must be at most {COORD_MAX:g} in size")
    return a


def scalars(value, n, what, allow_zero=False, names=None, kind="strip", first=0):
    """``(n,)`` array of positive (or non-negative) finite numbers (not
    ``None``, strings or booleans, which NumPy would turn into numbers)."""
    if not (isinstance(value, np.ndarray) and value.dtype.kind in "fiu"):   # (arrays: numbers)
        items = value if isinstance(value, (list, tuple, np.ndarray)) else [value]
        for v in np.asarray(items, dtype=object).ravel():
            if v is None or isinstance(v, (str, bytes, bool, np.bool_)):
                raise SceneError(f"{label(kind, first, names)}: {what}: not a number: "
                                 f"{show(v)}")
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(f"{label(kind, first, names)}: {what}: not a number: {show(value)}") from None
    a = np.broadcast_to(a, (n,)).copy() if a.ndim == 0 or a.shape == (n,) else None
    if a is None:
        raise SceneError(f"{what}: expected a number" + ("" if n == 1 else f" or {n} numbers"))
    for test, msg in ((~np.isfinite(a), "it must be finite"),
                      ((a < 0) if allow_zero else (a <= 0),
                       "it must be " + ("non-negative" if allow_zero else "positive"))):
        bad = np.nonzero(test)[0]
        if bad.size:
            i = bad[0]
            raise SceneError(f"{label(kind, first + i, names)}: {what} = {a[i]:g}; {msg}")
    return a


#: Range of the force scales ``E A`` and ``J b`` (their squares stay finite).
FORCE_RANGE = (1e-150, 1e150)
#: Smallest elastic strain at peeling, ``J b / (E A)``, double precision resolves.
MIN_PEEL_STRAIN = 1e-12
#: Largest geometric tolerance of a scene (relative to its size): beyond it
#: "on the substrate" and "zero length" would take in real geometry.
MAX_TOL = 1e-3


def tolerance(tol):
    """The scene's relative geometric tolerance, in ``(0, MAX_TOL]``."""
    if isinstance(tol, bool):
        raise SceneError(f"Scene tol = {tol!r}: expected a number")
    try:
        t = float(tol)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(f"Scene tol = {show(tol)}: expected a number") from None
    if not (0.0 < t <= MAX_TOL):
        raise SceneError(f"Scene tol = {show(tol)}: expected a relative geometric "
                         f"tolerance > 0 and <= {MAX_TOL:g} (default 1e-9)")
    return t


def pair_table(value, what, label, pair, min_rows=1):
    """A finite ``(k, 2)`` array of pairs (histories, J profiles) or a clear error."""
    try:
        tab = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(f"{what}: {label} must be a list of {pair} pairs") from None
    if tab.ndim != 2 or tab.shape[1] != 2 or tab.shape[0] < min_rows:
        raise SceneError(f"{what}: {label} must be a list of at least {min_rows} "
                         f"{pair} pairs, got shape {tab.shape}")
    if not np.all(np.isfinite(tab)):
        raise SceneError(f"{what}: {label} contains NaN or inf")
    return tab


def amplitude(history, what):
    """Piecewise-linear amplitude as ``(2, k)`` array: times, factors."""
    if history is None:                       # straight ramp t in [0, 1]
        return np.array([[0.0, 1.0], [0.0, 1.0]])
    h = pair_table(history, what, "history", "(t, factor)", min_rows=2)
    if h[0, 0] != 0.0 or h[0, 1] != 0.0:
        raise SceneError(f"{what}: history must start at (0, 0), got {tuple(h[0])}")
    if np.any(np.diff(h[:, 0]) <= 0):
        raise SceneError(f"{what}: history times must increase strictly")
    return h.T.copy()
