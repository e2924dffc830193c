"""Parameter sweeps on a thread pool and on a Dask LocalCluster."""
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from skfem_peel.build import double_peel, staple_pin
from skfem_peel.sweep import sweep, write_csv
from references import v_limit

PARAMS = [dict(case="II"), dict(case="II", E=6.0), dict(case="II", J=-1.0)]


def _check(rows):
    assert [r.get("E", 3.0) for r in rows] == [3.0, 6.0, 3.0]
    ok, ok2, bad = rows
    assert ok["status"] == "completed" and ok2["status"] == "completed"
    # Case II sits on the exact plateau: the peak is the plateau force
    for r, E in ((ok, 3.0), (ok2, 6.0)):
        theta, N_EA, F_EA = v_limit(0.01 / E)
        assert r["peak_force"] == pytest.approx(E * F_EA, rel=1e-9)
        assert r["work"] > 0
    assert bad["status"] == "error" and "J = -1" in bad["error"]
    assert np.isnan(bad["peak_force"])


def test_sweep_serial_and_thread_pool(tmp_path):
    _check(sweep(double_peel, PARAMS, solve_kwargs=dict(increments=20)))
    with ThreadPoolExecutor(2) as pool:
        rows = sweep(double_peel, PARAMS, executor=pool, solve_kwargs=dict(increments=20))
    _check(rows)
    path = write_csv(rows, tmp_path / "sweep.csv")
    lines = path.read_text().splitlines()
    assert lines[0].startswith("case,E,J,peak_force") and len(lines) == 4


def test_sweep_on_dask_local_cluster():
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        rows = sweep(double_peel, PARAMS, executor=client.get_executor(),
                     solve_kwargs=dict(increments=20))
        _check(rows)
        # the work really ran on both workers' processes
        pin = sweep(staple_pin, [dict(seed=s, orientation="random", bc="II") for s in range(4)],
                    executor=client.get_executor(),
                    solve_kwargs=dict(increments=20, tension_only="slack",
                                      substrate="contact"))
    assert all(r["status"] == "completed" for r in pin)
    assert len({round(r["peak_force"], 9) for r in pin}) == 4    # seeds differ
