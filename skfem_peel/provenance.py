"""Where a result comes from: versions, commit, time, platform.

:func:`provenance` is written into ``status.json``, the result file and (as
numbers) the ``.vtu`` field data; ``skfem-peel --version`` prints
:func:`version_line`.
"""
import datetime
import platform
import subprocess
import sys
from functools import lru_cache
from pathlib import Path
from typing import Dict, Optional

#: Distributions whose versions are recorded.
PACKAGES = ("numpy", "scipy", "scikit-fem", "meshio", "qdldl", "pyvista", "matplotlib")


def _version(dist: str) -> Optional[str]:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


@lru_cache(maxsize=1)
def git_commit() -> Optional[str]:
    """The commit of the skfem-peel source tree when it is a git checkout
    (an editable install), else None."""
    src = Path(__file__).resolve().parent.parent
    if not (src / ".git").exists():
        return None
    try:
        out = subprocess.run(["git", "-C", str(src), "rev-parse", "HEAD"],
                             capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "-C", str(src), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def versions() -> Dict[str, Optional[str]]:
    """Versions of skfem-peel, Python and :data:`PACKAGES` (None: not installed)."""
    return dict(_versions())


@lru_cache(maxsize=1)
def _versions():
    from . import __version__

    out = {"skfem-peel": __version__, "python": platform.python_version()}
    out.update({p: _version(p) for p in PACKAGES})
    return tuple(out.items())


def vtk_fields() -> Dict[str, list]:
    """The versions as VTK field data (numbers only): ``skfem_peel_version``
    ``[0, 2, 0]``, ``numpy_version``, ... of what is installed."""
    return {f"{k.replace('-', '_')}_version": version_numbers(v)
            for k, v in versions().items() if v and k in (
                "skfem-peel", "python", "numpy", "scipy", "scikit-fem", "meshio")}


def provenance(solver: Optional[dict] = None) -> dict:
    """Versions, git commit, UTC timestamp, platform, command line and (when
    given) the solver settings of this run."""
    return dict(versions=versions(), git_commit=git_commit(),
                timestamp=datetime.datetime.now(datetime.timezone.utc).isoformat(
                    timespec="seconds"),
                platform=platform.platform(), command=list(sys.argv),
                **({"solver": solver} if solver is not None else {}))


def version_numbers(text: Optional[str]) -> list:
    """``"1.26.4"`` -> ``[1, 26, 4]`` (leading digits of each part; for VTK
    field data, which holds numbers only).

    >>> version_numbers("0.2.0"), version_numbers("12.0.1.dev3"), version_numbers(None)
    ([0, 2, 0], [12, 0, 1, 3], [])
    """
    import re

    return [int(p) for p in re.findall(r"\d+", text or "")]


def version_line() -> str:
    """``skfem-peel 0.2.0 (numpy 2.1.0, scipy ..., Python 3.11.7)``."""
    v = versions()
    deps = ", ".join(f"{k} {v[k]}" for k in ("numpy", "scipy", "scikit-fem", "meshio")
                     if v.get(k))
    commit = git_commit()
    return (f"skfem-peel {v['skfem-peel']}" + (f" ({commit[:12]})" if commit else "")
            + f"; {deps}; Python {v['python']}")
