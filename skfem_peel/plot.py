"""Plots of a run's ``history.csv`` and the figure helpers the examples and
the benchmarks share (matplotlib, imported only when a figure is made, no
pyplot: works without a display).

``force-displacement.png``: reaction magnitude ``|R|`` against displacement
magnitude ``|u|`` of every prescribed node that moves; ``peel-lengths.png``:
every ``l_p`` against ``|u|`` of the load point.

:func:`figure` makes a figure on the Agg canvas and its axes, :func:`save`
writes it atomically.
"""
import os
import sys
import uuid
from pathlib import Path
from typing import Any, Literal, Optional, Tuple, Union

import numpy as np

from .history import read_history, read_status
from .units import label


#: Above this many peeling strips the peel-length plot shows their spread.
MAX_CURVES = 40


def _shown(text: str) -> str:
    """A column label as a legend entry: matplotlib leaves out entries that
    begin with ``_`` (``_2nd``, the column of a strip named ``2nd``)."""
    return text.lstrip("_") or text


def _moving_nodes(hist):
    """Labels of prescribed nodes whose displacement is not identically zero,
    in column order."""
    labels = [c[:-len("_u_x")] for c in hist if c.endswith("_u_x")]
    return [lab for lab in labels
            if any(np.any(hist[f"{lab}_u_{c}"] != 0) for c in "xyz")] or labels[:1]


def _magnitude(hist, lab, q):
    return np.sqrt(sum(hist[f"{lab}_{q}_{c}"] ** 2 for c in "xyz"))


def figure(nrows: int = 1, ncols: int = 1, size: Tuple[float, float] = (6.4, 4.4),
           layout: Optional[Literal["constrained", "compressed", "tight"]] = "constrained",
           **subplots: Any) -> Tuple[Any, Any]:
    """``(fig, axes)``: a matplotlib figure of ``size`` inches drawn on the Agg
    canvas (no pyplot, no display; matplotlib is imported here, on first use)
    and ``fig.subplots(nrows, ncols, **subplots)`` (``squeeze``, ``sharey``,
    ...); ``layout``: matplotlib's layout engine, or ``None``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout=layout)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **subplots)


def save(fig: Any, path: Union[str, Path], dpi: Optional[float] = None) -> Path:
    """Write ``fig`` to ``path`` (format from its suffix; ``dpi`` default: the
    figure's) and close it; returns the path as a ``Path``.  Atomic: the
    figure goes to a temporary file in the same folder (created if missing),
    which then replaces ``path``, so a reader never sees half a PNG."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "xb") as fh:
            fig.savefig(fh, format=path.suffix[1:] or None, dpi=dpi)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)            # only there if writing failed
        if "matplotlib.pyplot" in sys.modules:  # a pyplot figure: release it
            sys.modules["matplotlib.pyplot"].close(fig)
    return path


def plot_history(source, out_dir=None, dpi=150, units=None):
    """Draw the plots of a run directory (or of a ``history.csv``) into
    ``out_dir`` (default: next to the CSV).  Axis labels carry ``units``
    (``{"length": ..., "force": ...}``; default: the run's ``status.json``).
    Returns the PNG paths."""
    source = Path(source)
    csv_path = source / "history.csv" if source.is_dir() else source
    hist = read_history(csv_path)
    out_dir = Path(out_dir) if out_dir is not None else csv_path.parent
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        status = read_status(csv_path.parent)
    except (OSError, ValueError):
        status = {}
    units = units if units is not None else (status.get("units") or {})
    stopped = status.get("status", "completed") not in ("completed", "running")
    title = status.get("title") or ""
    note = (f"stopped ({status['status']}) after increment "
            f"{int(hist['increment'][-1])}") if stopped else ""

    nodes = _moving_nodes(hist)
    fig, ax = figure()
    for lab in nodes:
        ax.plot(_magnitude(hist, lab, "u"), _magnitude(hist, lab, "R"),
                ".-", ms=3, lw=1.2, label=_shown(lab))
    ax.set_xlabel(label("displacement |u| of " + (nodes[0] if len(nodes) == 1
                                                   else "each prescribed node"),
                        "length", units))
    ax.set_ylabel(label("reaction force |R|", "force", units))
    ax.grid(True, alpha=0.3)
    if len(nodes) > 1:
        ax.legend(title="node")
    ax.set_title("\n".join(s for s in (title, note) if s) or "force–displacement",
                 fontsize=10)
    paths = [save(fig, out_dir / "force-displacement.png", dpi)]

    lp_cols = [c for c in hist if c.endswith("_l_p")]
    if lp_cols:
        fig, ax = figure()
        u = _magnitude(hist, nodes[0], "u")
        if len(lp_cols) <= MAX_CURVES:
            for c in lp_cols:
                ax.plot(u, hist[c], lw=1.2, label=_shown(c[:-len("_l_p")]))
        else:                     # many strips: their spread, not a curve each
            L = np.column_stack([hist[c] for c in lp_cols])
            q = np.percentile(L, [0, 10, 50, 90, 100], axis=1)
            ax.fill_between(u, q[0], q[4], color="C0", alpha=0.15, lw=0,
                            label=f"all {len(lp_cols)} strips (min to max)")
            ax.fill_between(u, q[1], q[3], color="C0", alpha=0.3, lw=0,
                            label="10 % to 90 %")
            ax.plot(u, q[2], color="C0", lw=1.4, label="median")
            ax.plot(u, L.mean(axis=1), color="C1", lw=1.2, ls="--", label="mean")
        ax.set_xlabel(label(f"displacement |u| of {nodes[0]}", "length", units))
        ax.set_ylabel(label("peel length $l_p$", "length", units))
        ax.grid(True, alpha=0.3)
        if len(lp_cols) <= 12 or len(lp_cols) > MAX_CURVES:
            ax.legend(title="strip" if len(lp_cols) <= 12 else None, fontsize=8)
        ax.set_title("\n".join(s for s in (title, note) if s) or "peel lengths",
                     fontsize=10)
        paths.append(save(fig, out_dir / "peel-lengths.png", dpi))
    return paths
