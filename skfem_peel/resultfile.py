"""Results on disk: ``Result.save(path)`` and ``load_result(path)``.

The file is a NumPy ``.npz`` archive (portable, no dependency beyond NumPy,
readable without skfem-peel by ``numpy.load``), format ``skfem-peel-result``
version 1:

``meta``
    JSON text: format name and version, status, message, failed increment,
    formulation, tension_only, store, events, the provenance of the run
    (:func:`skfem_peel.provenance.provenance`) and the number of rows.
``scene.*``
    The scene, enough to rebuild it exactly: node positions ``scene.X``
    ``(3, n)`` and names, every strip column (``scene.col.start``, ``.end``,
    ``.E``, ``.A``, ``.segments``, ``.front``, ``.n_p``, ``.b``, ``.J``,
    ``.bonded``; adhesion profiles as ``scene.profile.K`` tables, referenced
    by ``scene.J_profile``), the prescribed nodes (``scene.presc.*``), the
    substrate and the geometric tolerance.
``rows.*``
    One array per history, row ``k`` = increment ``k``: ``rows.t``,
    ``rows.l_p``, ``rows.phi``, ``rows.active``, ``rows.detached``,
    ``rows.x_presc``, ``rows.R_presc``, ``rows.newton_iterations``,
    ``rows.cutbacks``, ``rows.factorizations``; with ``store="full"``
    ``rows.x``, ``rows.R``, ``rows.N``, ``rows.lambda_e``, ``rows.slack``;
    ragged ones (``residuals``, ``mechanisms``, ``contact_nodes``) as the
    concatenated values plus ``.offsets``.

Writing goes to a temporary file that replaces ``path`` when complete, so a
reader never sees half a file.
"""
import json
import os
from pathlib import Path

import numpy as np

from .errors import SceneError

FORMAT, VERSION = "skfem-peel-result", 1

_DENSE = {"t": "_t", "l_p": "_lp", "phi": "_phi", "active": "_active",
          "detached": "_detached", "x_presc": "_xp", "R_presc": "_Rp",
          "newton_iterations": "newton_iterations", "cutbacks": "cutbacks",
          "factorizations": "factorizations"}
_FULL = {"x": "_x", "R": "_R", "N": "_N", "lambda_e": "_lam", "slack": "_slack"}
_RAGGED = {"residuals": ("residuals", float), "mechanisms": ("mechanisms", np.int64),
           "contact_nodes": ("contact_nodes", np.int64)}


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.integer, np.floating, np.bool_)):
        return v.item()
    raise TypeError(type(v))


# -- the scene ---------------------------------------------------------------------
def _scene_arrays(scene) -> dict:
    from .adhesion import Profile

    c = scene.columns()
    out = {"scene.X": scene.X, "scene.substrate": np.vstack(
        (scene.substrate_point, scene.substrate_normal)), "scene.tol": np.array(scene.tol)}
    for k, v in c.items():
        if k == "J" and v.dtype == object:
            profiles: dict = {}
            ids, vals = np.full(v.size, -1, np.int64), np.zeros(v.size)
            for i, j in enumerate(v):
                if isinstance(j, Profile):
                    ids[i] = profiles.setdefault(id(j), (len(profiles), j))[0]
                else:
                    vals[i] = float(j)
            out["scene.col.J"] = vals
            out["scene.J_profile"] = ids
            for n, p in profiles.values():
                out[f"scene.profile.{n}"] = np.column_stack((p.s, p.J))
        else:
            out[f"scene.col.{k}"] = np.asarray(v)
    nodes = sorted(scene.prescribed)
    out["scene.presc.nodes"] = np.array(nodes, np.int64)
    out["scene.presc.u"] = np.array([scene.prescribed[n][0] for n in nodes]).reshape(-1, 3)
    for i, n in enumerate(nodes):
        out[f"scene.presc.history.{i}"] = np.asarray(scene.prescribed[n][1])
    return out


def _scene_from(z, names: dict):
    from .adhesion import Profile
    from .scene import _STRIP_FIELDS, Scene

    sub = z["scene.substrate"]
    scene = Scene(sub[0], sub[1], tol=float(z["scene.tol"]))
    X = z["scene.X"]
    scene.add_nodes(X, names["nodes"])
    cols = {k: z[f"scene.col.{k}"] for k in _STRIP_FIELDS}
    if "scene.J_profile" in z:
        ids = z["scene.J_profile"]
        profiles = {}
        J = np.empty(ids.size, dtype=object)
        for i, pid in enumerate(ids):
            if pid < 0:
                J[i] = float(cols["J"][i])
            else:
                if pid not in profiles:
                    profiles[pid] = Profile(z[f"scene.profile.{pid}"], "J")
                J[i] = profiles[pid]
        cols["J"] = J
    scene._strips = [cols]
    scene._n_strips = int(cols["start"].size)
    scene.strip_names = list(names["strips"])
    for i, n in enumerate(z["scene.presc.nodes"]):
        u = z["scene.presc.u"][i]
        scene.prescribed[int(n)] = (u.copy(), z[f"scene.presc.history.{i}"].copy())
    return scene


# -- save and load -------------------------------------------------------------------
def save_result(result, path) -> Path:
    """Write ``result`` to ``path`` (``.npz`` appended when missing)."""
    from .provenance import provenance

    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    m = result.model
    arrays = _scene_arrays(m.scene)
    first = result.first_row
    rows = len(result._t)
    for name, attr in _DENSE.items():
        arrays[f"rows.{name}"] = np.asarray(getattr(result, attr))
    if result.store == "full":
        for name, attr in _FULL.items():
            arrays[f"rows.{name}"] = np.asarray(getattr(result, attr))
    for name, (attr, dtype) in _RAGGED.items():
        parts = [np.asarray(p, dtype=dtype).ravel() for p in getattr(result, attr)]
        arrays[f"rows.{name}"] = (np.concatenate(parts) if parts else np.zeros(0, dtype))
        arrays[f"rows.{name}.offsets"] = np.cumsum([0] + [p.size for p in parts])
    meta = dict(format=FORMAT, version=VERSION, status=result.status,
                message=result.message, failed_increment=result.failed_increment,
                formulation=result.formulation, tension_only=result.tension_only,
                store=result.store, events=result.events, rows=rows, first_row=first,
                rejected_steps=result.rejected_steps,
                rejected_iterations=result.rejected_iterations,
                names=dict(nodes=list(m.scene.node_names), strips=list(m.scene.strip_names)),
                units=dict(getattr(m.scene, "units", {})),
                provenance=getattr(result, "provenance", None) or provenance())
    arrays["meta"] = np.array(json.dumps(meta, default=_jsonable))
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def load_result(path):
    """Read a result written by :meth:`Result.save` (or by ``skfem-peel run``
    as ``result.npz`` in its output directory; a directory is taken to mean
    that file).  The scene is rebuilt and compiled; every property of the
    :class:`~skfem_peel.result.Result` works as on the one that was saved.
    A file that is not such a result raises :class:`SceneError`."""
    from .result import Result

    path = Path(path)
    if path.is_dir():
        path = path / "result.npz"
    if not path.is_file():
        raise SceneError(f"{path}: no such result file")
    try:
        z = np.load(path, allow_pickle=False)
        meta = json.loads(str(z["meta"]))
    except Exception as exc:                    # not an npz, no meta, bad JSON
        raise SceneError(f"{path}: not a skfem-peel result file ({type(exc).__name__})") \
            from None
    if meta.get("format") != FORMAT:
        raise SceneError(f"{path}: not a skfem-peel result file")
    if int(meta.get("version", 0)) > VERSION:
        raise SceneError(f"{path}: result format version {meta['version']} is newer "
                         f"than this skfem-peel reads ({VERSION}); upgrade skfem-peel")
    try:
        z = {k: z[k] for k in z.files}
        scene = _scene_from(z, meta["names"])
        scene.units = dict(meta.get("units", {}))
        model = scene.compile()
        res = object.__new__(Result)
        res.model = model
        res.formulation, res.tension_only = meta["formulation"], meta["tension_only"]
        res.store, res.status, res.message = meta["store"], meta["status"], meta["message"]
        res.failed_increment, res.events = meta["failed_increment"], meta["events"]
        res.rejected_steps = meta.get("rejected_steps", 0)
        res.rejected_iterations = meta.get("rejected_iterations", 0)
        res.first_row = int(meta.get("first_row", 0))
        res.on_row = None
        res.provenance = meta.get("provenance")
        res._presc_nodes = np.unique(np.nonzero(np.isin(model.dof, model.presc_dofs))[1])
        res._adhesion = model.adhesion
        n = int(meta["rows"])
        for name, attr in _DENSE.items():
            a = z[f"rows.{name}"]
            setattr(res, attr, [a[k] for k in range(n)] if a.ndim > 1 else list(a))
        for name, attr in _FULL.items():
            key = f"rows.{name}"
            setattr(res, attr, [z[key][k] for k in range(n)] if key in z else [])
        for name, (attr, _) in _RAGGED.items():
            v, off = z[f"rows.{name}"], z[f"rows.{name}.offsets"]
            setattr(res, attr, [v[off[k]:off[k + 1]] for k in range(n)])
        res.newton_iterations = [int(v) for v in res.newton_iterations]
        res.cutbacks = [int(v) for v in res.cutbacks]
        res.factorizations = [int(v) for v in res.factorizations]
        res._t = [float(v) for v in res._t]
    except SceneError:
        raise
    except Exception as exc:
        raise SceneError(f"{path}: damaged result file ({type(exc).__name__}: "
                         f"{str(exc)[:80]})") from None
    return res
