"""Memory limits: what a scene and a run will need, checked before allocating.

A scene file can ask for a hundred million segments or a trillion increments
in one line.  :func:`require` compares an :class:`Estimate` with the memory
the machine has available (``MemAvailable`` on Linux) or, when it is set, the
cap ``SKFEM_PEEL_MAX_MEMORY`` (bytes, or with a suffix: ``"8G"``, ``"512M"``),
and refuses with a :class:`~skfem_peel.errors.SceneError` that gives the
estimate.  The per-element and per-increment figures are measured peaks of
this code (``benchmarks/RESULTS.md``), rounded up; they are estimates, meant
to stop what cannot fit, not to budget to the megabyte.

>>> e = run_estimate(nelems=2, nnodes=3, npeel=2, npresc=1, increments=100,
...                  store="full")
>>> e.total < 2**20, e.parts["results"] > 0
(True, True)
"""
import os
import re
from dataclasses import dataclass, field
from typing import Dict, Optional, Tuple

from .errors import SceneError

#: Peak bytes per element while a scene is compiled (mesh, DOF numbering,
#: mechanism check); measured 0.30-0.38 kB at 0.35-1.4 M members (the DOF
#: numbering comes from skfem.assembly.Dofs: no Basis is evaluated).  Until
#: then 0.84-1.5 kB.
COMPILE_BYTES_PER_ELEMENT = 800
#: Peak bytes per element of a solve's working set (state, kernels, tangent
#: pattern, factorization); measured 0.7-2.5 kB (1.9 kB at 1.4 M members).
SOLVE_BYTES_PER_ELEMENT = 2600
#: Fixed bytes kept per stored increment (Python objects of the history).
INCREMENT_BYTES = 1600
#: Environment variable with a memory cap for one process.
ENV = "SKFEM_PEEL_MAX_MEMORY"


@dataclass
class Estimate:
    """Bytes a scene or a run needs, by part."""
    parts: Dict[str, int] = field(default_factory=dict)

    @property
    def total(self) -> int:
        return int(sum(self.parts.values()))

    def describe(self) -> str:
        """``"1.2 GiB (model 0.4 GiB, results 0.8 GiB)"``."""
        inner = ", ".join(f"{k} {fmt_bytes(v)}" for k, v in self.parts.items() if v)
        return fmt_bytes(self.total) + (f" ({inner})" if inner else "")


def fmt_bytes(n: float) -> str:
    """Bytes in binary units, three significant digits.

    >>> fmt_bytes(0), fmt_bytes(1536), fmt_bytes(7.28 * 2**40)
    ('0 B', '1.5 KiB', '7.28 TiB')
    """
    n = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} B" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} EiB"  # pragma: no cover


def compile_estimate(nelems: int, nnodes: int) -> Estimate:
    """Peak memory of :meth:`Scene.compile` for ``nelems`` elements."""
    return Estimate({"model": int(nelems) * COMPILE_BYTES_PER_ELEMENT + int(nnodes) * 200})


def run_estimate(nelems: int, nnodes: int, npeel: int, npresc: int, increments: int,
                 store: str = "full") -> Estimate:
    """Peak memory of a solve: the model and its working set, and the stored
    results of ``increments + 1`` rows (``store`` "full" keeps positions,
    reactions and member fields of every increment, "history" only what the
    prescribed nodes and the fronts need)."""
    nelems, nnodes, npeel = int(nelems), int(nnodes), int(npeel)
    rows = int(increments) + 1
    per_row = INCREMENT_BYTES + 18 * npeel + 48 * int(npresc) + 8
    if store == "full":
        per_row += 17 * nelems + 48 * nnodes
    return Estimate({"model": nelems * COMPILE_BYTES_PER_ELEMENT // 2 + nnodes * 100,
                     "solve": nelems * SOLVE_BYTES_PER_ELEMENT,
                     "results": rows * per_row})


def _parse_bytes(text: str) -> Optional[int]:
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([kKmMgGtT]?)(i?[bB])?\s*", text)
    if not m:
        return None
    scale = {"": 1, "k": 2**10, "m": 2**20, "g": 2**30, "t": 2**40}[m.group(2).lower()]
    return int(float(m.group(1)) * scale)


def available() -> Tuple[Optional[int], str]:
    """``(bytes, where from)``: the cap ``SKFEM_PEEL_MAX_MEMORY`` when set,
    else the memory available now (``MemAvailable``), else the physical
    memory; ``(None, ...)`` when none can be found out."""
    cap = os.environ.get(ENV)
    if cap:
        b = _parse_bytes(cap)
        if b is None:
            raise SceneError(f"{ENV} = {cap!r}: expected bytes, e.g. 8G or 512M")
        return b, f"the cap {ENV}={cap}"
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024, "available memory"
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"), "physical memory"
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return None, "unknown"


def require(estimate: Estimate, what: str, hint: str = "") -> None:
    """Raise :class:`SceneError` when ``estimate`` exceeds what is available."""
    have, where = available()
    if have is not None and estimate.total > have:
        raise SceneError(f"{what} would need about {estimate.describe()}; "
                         f"{where} is {fmt_bytes(have)}" + (f": {hint}" if hint else ""))
