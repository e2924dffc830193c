"""Load-path history on disk: ``history.csv`` (one row per stored increment)
and ``status.json`` (how a run ended).  See ``docs/output.md`` for the columns.

Also the column labels made from node and strip names.  Physics helpers live
elsewhere: nodal forces in :class:`~skfem_peel.result.Result`, prescribed
nodes and the load point on :class:`~skfem_peel.model.Model`.
"""
import csv
import json
import logging
import re
from pathlib import Path

import numpy as np

from .result import DETACHED, ELASTIC, PEELING

logger = logging.getLogger(__name__)

#: Trailing per-increment columns of ``history.csv`` after the node and strip ones.
STAT_COLUMNS = ("n_peeling", "n_slack", "n_detached", "n_mechanism_nodes",
                "n_contact_nodes", "newton_iterations", "factorizations", "residual",
                "cutbacks")


def _unique(labels):
    """Make labels unique by appending ``_k`` to repeats."""
    seen, out = {}, []
    for lab in labels:
        k = seen.get(lab, 0)
        seen[lab] = k + 1
        out.append(lab if k == 0 else f"{lab}_{k}")
    return out


def column_label(name: str) -> str:
    """A name as a column label that ``numpy.genfromtxt(names=True)``, pandas
    and most tools keep as it is: letters, digits and ``_`` (others become
    ``_``; a leading digit gets a ``_`` in front).

    >>> column_label("left arm"), column_label("j-1"), column_label("2nd")
    ('left_arm', 'j_1', '_2nd')
    """
    out = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return "_" + out if out[:1].isdigit() else out


def _named(name, fallback):
    """``column_label(name)``, or ``fallback`` where the name has no letter
    or digit of ``A-Za-z0-9`` left (a Greek name, a blank one)."""
    lab = column_label(name) if name else ""
    return lab if re.search(r"[A-Za-z0-9]", lab) else fallback


def node_labels(model, nodes):
    """Column labels of ``nodes``: the node name, else ``node<id>``."""
    return _unique([_named(model.node_names[n] if n < model.n_user_nodes else "",
                           f"node{n}") for n in nodes])


def strip_labels(model, strips):
    """Column labels of ``strips``: the strip name, else ``strip<id>``."""
    return _unique([_named(model.strip_names[s], f"strip{s}") for s in strips])


def prescribed_data(result):
    """Displacements and reactions of the prescribed nodes:
    ``(nodes, u, R)`` with ``u, R`` shaped ``(n+1, 3, len(nodes))``."""
    m = result.model
    nodes = m.prescribed_nodes()
    if getattr(result, "store", "full") == "full":
        x = result.positions
        u = x[:, :, nodes] - m.X[:, nodes]
        R = result.nodal_forces()[:, :, nodes]
    else:  # history-only results keep prescribed-node data; one call per node
        u = np.stack([result.displacement(n) for n in nodes], axis=2)
        R = np.stack([result.reaction(n) for n in nodes], axis=2)
    return nodes, u, R


def history_table(result):
    """Column names and the ``(n+1, ncols)`` table written to ``history.csv``."""
    m = result.model
    nodes, u, R = prescribed_data(result)
    labels = node_labels(m, nodes)
    names = ["increment", "t"]
    cols = [np.arange(result.n_increments + 1, dtype=float) + result.first_row,
            result.t]
    for j, lab in enumerate(labels):
        names += [f"{lab}_u_{c}" for c in "xyz"] + [f"{lab}_R_{c}" for c in "xyz"]
        cols += [u[:, 0, j], u[:, 1, j], u[:, 2, j], R[:, 0, j], R[:, 1, j], R[:, 2, j]]
    lp = result.peel_length
    plabels = strip_labels(m, m.peel_strip)
    names += [f"{lab}_l_p" for lab in plabels]
    cols += list(lp.T)
    # state code of each peeling strip (result.STATE_NAMES)
    if result.store == "full":
        pstate = result.element_state[:, m.peel_elem]
        n_slack = result.slack.sum(axis=1)
    else:
        pstate = np.where(result.detached, DETACHED, ELASTIC)
        adv = np.zeros_like(lp, dtype=bool)
        adv[1:] = lp[1:] > lp[:-1]
        pstate = np.where(adv & ~result.detached, PEELING, pstate)
        n_slack = np.full(lp.shape[0], np.nan)
    names += [f"{lab}_state" for lab in plabels]
    cols += list(pstate.T.astype(float))
    names += list(STAT_COLUMNS)
    cols += [result.peeling.sum(axis=1).astype(float),
             np.asarray(n_slack, dtype=float),
             result.detached.sum(axis=1).astype(float),
             np.array([len(mm) for mm in result.mechanisms], dtype=float),
             np.array([len(c) for c in result.contact_nodes], dtype=float),
             np.asarray(result.newton_iterations, dtype=float),
             np.asarray(result.factorizations, dtype=float),
             np.array([r[-1] if len(r) else 0.0 for r in result.residuals]),
             np.asarray(result.cutbacks, dtype=float)]
    return names, np.column_stack(cols)


#: Integer columns of ``history.csv`` (besides the ``.state`` ones).
INT_COLUMNS = {"increment", "n_peeling", "n_slack", "n_detached", "n_mechanism_nodes",
               "n_contact_nodes", "newton_iterations", "factorizations", "cutbacks"}


def csv_lines(names, table, header=True):
    """``history.csv`` text lines for the rows of ``table`` (integer columns
    as integers; a count that is not known, NaN, stays ``nan``)."""
    import io

    is_int = [n in INT_COLUMNS or n.endswith("_state") for n in names]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    if header:
        w.writerow(names)
    for row in table:              # one line per increment
        w.writerow([str(int(v)) if k and np.isfinite(v) else repr(float(v))
                    for v, k in zip(row, is_int)])
    return buf.getvalue()


def write_history(result, path):
    """Write ``history.csv`` for ``result``; returns the path."""
    names, table = history_table(result)
    path = Path(path)
    with open(path, "w", newline="") as f:
        f.write(csv_lines(names, table))
    return path


def read_history(path):
    """Read ``history.csv`` (a file or the directory holding it) into an
    ordered ``{column: (n+1,) float array}``."""
    path = Path(path)
    if path.is_dir():
        path = path / "history.csv"
    try:
        with open(path, newline="", encoding="utf-8") as f:
            text = f.read()
        rows = list(csv.reader(text.splitlines()))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(f"{path}: not a history.csv ({exc})") from None
    if not rows:
        raise ValueError(f"{path}: empty file (no header)")
    names, body = rows[0], [r for r in rows[1:] if r]

    def numeric(r):
        try:
            return len(r) == len(names) and all(isinstance(float(v), float) for v in r)
        except ValueError:
            return False
    if body and not text.endswith("\n") and not numeric(body[-1]):
        # the last row was cut mid-line (a run killed while writing): drop it
        logger.warning("%s: the last row is incomplete (cut mid-line); it is left out",
                       path)
        body = body[:-1]
    try:
        data = np.array(body, dtype=float).reshape(len(body), len(names))
    except ValueError:              # rows of other lengths or non-numbers: say which
        bad = next((i for i, r in enumerate(body) if not numeric(r)), 0)
        raise ValueError(f"{path}: row {bad + 2} does not match the {len(names)} "
                         "header columns or holds non-numbers") from None
    return {n: data[:, k] for k, n in enumerate(names)}


def write_status(path, **fields):
    """Write ``status.json`` (``fields`` merged into a JSON object), through a
    temporary file that replaces it: a reader never sees half of it."""
    import os

    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as f:
        json.dump(fields, f, indent=2, default=_jsonable)
        f.write("\n")
    os.replace(tmp, path)
    return path


def read_status(path):
    """Read ``status.json`` (a file or the directory holding it)."""
    path = Path(path)
    if path.is_dir():
        path = path / "status.json"
    with open(path) as f:
        return json.load(f)


def result_status(result):
    """The ``status.json`` fields describing how ``result`` ended."""
    return dict(status=result.status, message=result.message,
                completed_increments=result.n_increments,
                failed_increment=result.failed_increment,
                t_reached=float(result.t[-1]), t_end=float(result.model.t_end),
                events=[dict(kind=e["kind"], strip=e["strip"],
                             name=result.model.strip_names[e["strip"]], t=e["t"],
                             increment=e.get("increment"),
                             displacement=None if e["displacement"] is None
                             else [float(v) for v in e["displacement"]])
                        for e in result.events])


def _jsonable(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (np.ndarray, tuple)):
        return list(v)
    if isinstance(v, Path):
        return str(v)
    raise TypeError(f"not JSON serializable: {type(v).__name__}")
