"""Parameter sweeps: many independent solves through any executor.

``sweep(factory, parameters, executor=None)`` calls ``factory(**p)`` for every
parameter set ``p``, solves the scene and reduces the result to one row of a
tidy table: the parameters, the peak force along the loading direction, the
displacement at the peak, the work done on the structure (the external work,
equal to the work of detachment once everything has come off), the status
and, for a run that raised, the error.  Any :class:`concurrent.futures.Executor`
runs the solves; with Dask, ``dask.distributed.Client(...).get_executor()``
runs the same call on a cluster.  ``factory`` must be picklable (a module-level
function, e.g. :func:`skfem_peel.build.staple_pin`) for process pools and Dask.
"""
import traceback

import numpy as np

COLUMNS = ("peak_force", "displacement_at_peak", "work", "status", "increments",
           "newton_iterations", "error")


def run_one(factory, params, solve_kwargs=None):
    """Build, solve and summarize one scene; never raises (errors become rows)."""
    row = dict(params)
    try:
        from .solver import solve

        built = factory(**params)
        scene, info = built if isinstance(built, tuple) else (built, {})
        res = solve(scene, store="history", **(solve_kwargs or {}))
        row.update(summarize(res, info.get("loaded")))
    except Exception as exc:                      # the row records it
        row.update(peak_force=np.nan, displacement_at_peak=np.nan, work=np.nan,
                   status="error", increments=0, newton_iterations=0,
                   error=f"{type(exc).__name__}: {exc}",
                   traceback=traceback.format_exc(limit=3))
    return row


def summarize(result, loaded=None):
    """Peak force, displacement at peak and work of one result.

    The force is the reaction of the ``loaded`` node (default: the first
    prescribed node) projected on the direction of its total displacement.
    """
    nodes = result.prescribed_nodes
    col = 0 if loaded is None else int(np.nonzero(nodes == loaded)[0][0])
    node = int(nodes[col])
    u = result.displacement(node)
    R = result.reactions[:, :, col]
    d = u[-1] / max(np.linalg.norm(u[-1]), 1e-300)
    F = R @ d
    k = int(np.argmax(F))
    work = float(result.external_work[-1])
    return dict(peak_force=float(F[k]), displacement_at_peak=float(np.linalg.norm(u[k])),
                work=work, status=result.status, increments=result.n_increments,
                newton_iterations=int(np.sum(result.newton_iterations)),
                error=result.message if result.status != "completed" else "")


def sweep(factory, parameters, executor=None, solve_kwargs=None):
    """Run ``factory(**p)`` + solve for every ``p`` in ``parameters``.

    Returns a list of dict rows (one per parameter set, in order).  With
    ``executor=None`` the runs happen one after the other in this process.
    """
    parameters = [dict(p) for p in parameters]
    if executor is None:
        return [run_one(factory, p, solve_kwargs) for p in parameters]
    futures = [executor.submit(run_one, factory, p, solve_kwargs) for p in parameters]
    rows = []
    for p, f in zip(parameters, futures):
        try:
            rows.append(f.result())
        except Exception as exc:                  # the worker itself died
            row = dict(p)
            row.update(peak_force=np.nan, displacement_at_peak=np.nan, work=np.nan,
                       status="error", increments=0, newton_iterations=0,
                       error=f"{type(exc).__name__}: {exc}")
            rows.append(row)
    return rows


def write_csv(rows, path):
    """Write sweep rows as CSV (parameter columns first, then the results)."""
    import csv

    keys = []
    for r in rows:
        for k in r:
            if k not in keys and k != "traceback":
                keys.append(k)
    params = [k for k in keys if k not in COLUMNS]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=params + [c for c in COLUMNS if c in keys],
                           extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    return path
