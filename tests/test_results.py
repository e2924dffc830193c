"""Results users keep (issue 13): the result file round trip, streamed run
directories that survive Ctrl-C, SIGTERM and exceptions, earlier runs moved
aside rather than deleted, provenance, ``--version``, CSV column names."""
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import skfem_peel as sp
from skfem_peel.build import staple_pin
from skfem_peel.cli import main
from skfem_peel.errors import SceneError
from skfem_peel.history import read_history
from skfem_peel.render import read_series
from skfem_peel.resultfile import load_result

ROOT = Path(__file__).resolve().parents[1]
CASE_III = ROOT / "examples" / "double_peel_case_III.toml"

FIELDS = ("t", "peel_length", "phi", "peeling", "detached", "reactions", "positions",
          "axial_force", "elastic_stretch", "element_state", "slack", "cauchy_stress")


def _same(a, b, store="full"):
    for name in FIELDS:
        if store == "history" and name in ("positions", "axial_force", "elastic_stretch",
                                           "element_state", "slack", "cauchy_stress"):
            continue
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.newton_iterations == b.newton_iterations
    assert a.factorizations == b.factorizations and a.cutbacks == b.cutbacks
    for ra, rb in zip(a.residuals, b.residuals):
        np.testing.assert_array_equal(ra, rb)
    assert (a.status, a.message, a.failed_increment) == (b.status, b.message,
                                                         b.failed_increment)
    for k, v in (a.energy().items() if store == "full" else ()):
        np.testing.assert_array_equal(v, b.energy()[k])


@pytest.mark.parametrize("store", ["full", "history"])
def test_result_file_round_trip(tmp_path, store):
    """A staple pin with slack members, a J profile and a finite bonded length:
    every history, the scene and the statistics come back bit for bit."""
    scene, _ = staple_pin(contrast=10.0, bc="II")
    res = sp.solve(scene, increments=12, tension_only="slack", store=store)
    path = res.save(tmp_path / "r")
    assert path.name == "r.npz"
    back = load_result(path)
    _same(res, back, store)
    assert back.model.nelems == res.model.nelems
    np.testing.assert_array_equal(back.model.X, res.model.X)
    assert back.provenance["versions"]["skfem-peel"] == sp.__version__
    # the file is plain NumPy: readable without skfem-peel
    z = np.load(path)
    assert json.loads(str(z["meta"]))["format"] == "skfem-peel-result"


def test_result_file_with_profiles_and_detachment(tmp_path):
    s = sp.Scene()
    j = s.add_node([0.0, 0.0, 4.0], name="junction")
    s.add_peeling_strip(j, [3, 0, 0], [1, 0, 0], E=3, A=1, b=1, J=[[0, 0.01], [2, 0.03]],
                        name="profile")
    s.add_peeling_strip(j, [-3, 0, 0], [-1, 0, 0], E=3, A=1, b=1, J=0.01,
                        bonded_length=1.0, name="short")
    s.add_peeling_strip(j, [0, 3, 0], [0, 1, 0], E=3, A=1, b=1, J=0.01, segments=3)
    s.prescribe(j, [0.0, 0.0, 6.0])
    res = sp.solve(s, increments=20, tension_only="slack")
    assert res.detachments
    back = load_result(res.save(tmp_path / "d.npz"))
    _same(res, back)
    assert [e["strip"] for e in back.detachments] == [e["strip"] for e in res.detachments]
    assert back.model.strip_names == ["profile", "short", ""]


def test_a_damaged_or_foreign_file_is_one_error(tmp_path):
    (tmp_path / "x.npz").write_bytes(b"not a zip")
    with pytest.raises(SceneError, match="not a skfem-peel result file"):
        load_result(tmp_path / "x.npz")
    np.savez(tmp_path / "y.npz", a=np.zeros(2))
    with pytest.raises(SceneError, match="not a skfem-peel result file"):
        load_result(tmp_path / "y.npz")
    with pytest.raises(SceneError, match="no such result file"):
        load_result(tmp_path / "none.npz")


def test_run_directory_is_complete_and_reloads(tmp_path):
    d = tmp_path / "d"
    assert main(["run", str(CASE_III), "-o", str(d), "-q", "-n", "20"]) == 0
    status = json.loads((d / "status.json").read_text())
    assert status["status"] == "completed" and status["files"]["result"] == "result.npz"
    prov = status["provenance"]
    assert {"numpy", "scipy", "scikit-fem", "meshio"} <= set(prov["versions"])
    assert prov["timestamp"] and prov["platform"] and prov["solver"]["increments"] == 20
    res = load_result(d)
    ref = sp.solve(sp.load_scene(CASE_III)[0], increments=20)
    _same(ref, res)
    h = read_history(d)
    np.testing.assert_array_equal(h["left_l_p"], ref.peel_length[:, 0])
    assert len(read_series(d / "peel.pvd")) == 21
    # plot and render work from the result file alone
    for f in ("history.csv", "force-displacement.png"):
        (d / f).unlink()
    assert main(["plot", str(d / "result.npz")]) == 0
    assert (d / "force-displacement.png").is_file()


def test_vtu_field_data_carries_versions(tmp_path):
    from skfem_peel.vtk import read_mesh

    d = tmp_path / "d"
    assert main(["run", str(CASE_III), "-o", str(d), "-q", "-n", "2"]) == 0
    m = read_mesh(d / "peel_0002.vtu")
    assert list(m.field_data["skfem_peel_version"].ravel()) == [
        int(v) for v in sp.__version__.split(".")]
    assert "numpy_version" in m.field_data and "increment" in m.field_data
    assert int(m.field_data["increment"].ravel()[0]) == 2


def test_csv_names_survive_genfromtxt(tmp_path):
    s = sp.Scene()
    j = s.add_node([0.0, 0.0, 4.0], name="left arm")
    for d, name in (([1, 0, 0], "a-1"), ([-1, 0, 0], "2nd"), ([0, 1, 0], "c")):
        s.add_peeling_strip(j, np.array(d) * 3.0, d, E=3, A=1, b=1, J=0.01, name=name)
    s.prescribe(j, [0.0, 0.0, 2.0])
    from skfem_peel.history import write_history
    path = write_history(sp.solve(s, increments=3, store="history"), tmp_path / "h.csv")
    g = np.genfromtxt(path, delimiter=",", names=True)
    assert {"left_arm_u_x", "a_1_l_p", "_2nd_state", "n_slack"} <= set(g.dtype.names)
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    row = dict(zip(header, lines[-1].split(",")))
    assert row["n_peeling"].isdigit() and row["newton_iterations"].isdigit()
    assert row["n_slack"] == "nan"           # unknown with store="history"


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    out = capsys.readouterr().out.strip()
    assert out.startswith(f"skfem-peel {sp.__version__}") and "numpy" in out
    assert "\n" not in out


def _start(d, n, tmp_path):
    """``skfem-peel run`` with a long path in a subprocess (SIGINT not ignored)."""
    return subprocess.Popen(
        [sys.executable, "-m", "skfem_peel.cli", "run", str(CASE_III), "-o", str(d), "-q",
         "-n", str(n)], stderr=subprocess.PIPE, text=True, cwd=tmp_path,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _wait_for_rows(d, rows, proc, limit=60.0):
    t0 = time.time()
    while time.time() - t0 < limit and proc.poll() is None:
        h = d / "history.csv"
        if h.is_file() and h.read_text().count("\n") > rows:
            return
        time.sleep(0.1)
    raise AssertionError("the run did not get going")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_run_keeps_every_increment(tmp_path, sig):
    """Ctrl-C (or SIGTERM) mid-run: exit 130, status "interrupted" saying
    where it stopped, every computed increment readable (history, series,
    result file), the earlier run moved to previous/, not deleted."""
    d = tmp_path / "d"
    assert main(["run", str(CASE_III), "-o", str(d), "-q", "-n", "5"]) == 0
    earlier = (d / "history.csv").read_text()
    p = _start(d, 200000, tmp_path)
    _wait_for_rows(d, 30, p)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    status = json.loads((d / "status.json").read_text())
    assert status["status"] == "interrupted"
    n = status["completed_increments"]
    assert n >= 29 and f"increments 0..{n} are in" in status["message"]   # 30 rows seen
    assert status["previous_run"] == "previous/"
    assert (d / "previous" / "history.csv").read_text() == earlier
    res = load_result(d)
    assert res.n_increments == n and res.status == "interrupted"
    h = read_history(d)
    assert len(h["t"]) == n + 1
    series = read_series(d / "peel.pvd")
    assert len(series) == n + 1 and all(f.is_file() for _, _, f in series)
    np.testing.assert_array_equal(h["left_l_p"], res.peel_length[:, 0])


@pytest.mark.parametrize("where", ["after the line", "before the line"])
def test_interrupt_inside_a_row_leaves_history_result_and_status_agreeing(tmp_path, monkeypatch,
                                                                           where):
    """Ctrl-C inside the booking of a row (after its history line is out but
    before it is counted, or before the line): history.csv, the result file
    and status.json name the same increments, the booked row included."""
    from skfem_peel import stream

    real = stream.RunDirectory.__call__

    def cut(self, result, row):
        if row < 6:
            return real(self, result, row)
        if where == "after the line":
            names, table = stream.history_table(result.tail(row - 1))
            self._csv.write(stream.csv_lines(names, table[-1:], header=False))
            self._csv.flush()
        raise KeyboardInterrupt
    monkeypatch.setattr(stream.RunDirectory, "__call__", cut)
    d = tmp_path / "d"
    assert main(["run", str(CASE_III), "-o", str(d), "-q", "-n", "50"]) == 130
    status = json.loads((d / "status.json").read_text())
    assert status["status"] == "interrupted" and status["completed_increments"] == 6
    res = load_result(d)
    assert res.n_increments == 6
    h = read_history(d)
    assert len(h["t"]) == 7
    np.testing.assert_array_equal(h["left_l_p"], res.peel_length[:, 0])


def test_an_exception_mid_run_is_recorded(tmp_path, capsys, monkeypatch):
    """A failure after some increments: status "error", the increments kept."""
    import skfem_peel

    real = skfem_peel.solve

    def failing(*a, **k):
        k["callback"] = _boom_after(3)
        return real(*a, **k)
    monkeypatch.setattr(skfem_peel, "solve", failing)
    d = tmp_path / "d"
    assert main(["run", str(CASE_III), "-o", str(d), "-q", "-n", "10"]) == 1
    status = json.loads((d / "status.json").read_text())
    assert status["status"] == "error" and "RuntimeError: boom" in status["message"]
    assert len(read_history(d)["t"]) == 5 and load_result(d).n_increments == 4
    assert "internal error" in capsys.readouterr().err


def _boom_after(k):
    def cb(n, *args):
        if n > k:
            raise RuntimeError("boom")
    return cb


def test_rerun_with_another_prefix_does_not_mix(tmp_path, capsys):
    d = tmp_path / "d"
    assert main(["run", str(CASE_III), "-o", str(d), "-q", "-n", "3"]) == 0
    other = tmp_path / "other.toml"
    other.write_text(CASE_III.read_text().replace('prefix = "peel"', 'prefix = "other"'))
    assert main(["run", str(other), "-o", str(d), "-q", "-n", "3"]) == 0
    assert sorted(p.name for p in d.glob("*.pvd")) == ["other.pvd"]
    assert not (d / "previous").exists()              # replaced by a finished run
    assert main(["render", str(d), "--size", "64", "48"]) == 0


def test_xdmf_time_series(tmp_path):
    """`--xdmf`: meshio reads the series back; reference points plus the
    displacement give the deformed positions of every increment."""
    import meshio

    d = tmp_path / "d"
    assert main(["run", str(CASE_III), "-o", str(d), "-q", "-n", "6", "--xdmf"]) == 0
    res = load_result(d)
    with meshio.xdmf.TimeSeriesReader(str(d / "peel.xdmf")) as rd:
        pts, cells = rd.read_points_cells()
        assert rd.num_steps == 7
        for k in range(rd.num_steps):
            t, pd, cd = rd.read_data(k)
            assert t == pytest.approx(res.t[k])
            x = pts + pd["displacement"]
            np.testing.assert_allclose(x[:res.model.nnodes], res.positions[k].T,
                                       atol=1e-12)
            np.testing.assert_allclose(cd["axial_force"][0][:res.model.nelems],
                                       res.axial_force[k], rtol=1e-14)
            # the element cells of each strip (its peeled elements included,
            # fixed topology: those not peeled yet wait at the front) tile it
            # from the apex to the current front
            lines = cells[0].data
            seg = np.linalg.norm(x[lines[:, 1]] - x[lines[:, 0]], axis=1)
            m = res.model
            for i, s in enumerate(m.peel_strip):
                sel = (cd["cell_kind"][0] == 0) & (cd["strip_id"][0] == s)
                full = np.linalg.norm(res.positions[k][:, m.front_node[i]]
                                      - res.positions[k][:, m.t[0, m.peel_elem[i]]])
                assert seg[sel].sum() == pytest.approx(full, rel=1e-12)
        assert (cd["peeled_segment"][0] >= 0).sum() > 0       # refined at the end
    assert json.loads((d / "status.json").read_text())["files"]["xdmf"] == "peel.xdmf"


def test_units_label_plots_renders_and_files(tmp_path):
    """[units] reaches status.json, the result file, the .vtu field data and
    the labels; without it no unit is printed."""
    from skfem_peel.units import label
    from skfem_peel.vtk import read_mesh

    text = CASE_III.read_text().replace("[substrate]", '[units]\nlength = "mm"\n'
                                        'force = "N"\n\n[substrate]')
    scene = tmp_path / "u.toml"
    scene.write_text(text)
    d = tmp_path / "d"
    assert main(["run", str(scene), "-o", str(d), "-q", "-n", "3"]) == 0
    assert json.loads((d / "status.json").read_text())["units"] == {"length": "mm",
                                                                    "force": "N"}
    assert load_result(d).model.scene.units == {"length": "mm", "force": "N"}
    f = read_mesh(d / "peel_0003.vtu").field_data
    assert "".join(map(chr, f["force_unit"].ravel())) == "N"
    from skfem_peel.render import _title
    assert _title("cauchy_stress", {k: np.ravel(v) for k, v in f.items()}) == \
        "Cauchy stress [N/mm^2]"
    assert _title("axial_force", {}) == "axial force"
    assert label("reaction force |R|", "force", {}) == "reaction force |R|"
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('force = "N"', 'force = ""'))
    assert main(["check", str(bad)]) == 2


@pytest.mark.filterwarnings("ignore:No artists with labels")     # the stubs draw nothing
def test_peel_length_plot_of_many_strips_is_a_spread(tmp_path, monkeypatch):
    """Above MAX_CURVES strips the plot draws their spread (two bands, median,
    mean), not a line per strip."""
    from matplotlib.axes import Axes

    from skfem_peel import plot

    n = plot.MAX_CURVES + 10
    lines, bands = [], []
    monkeypatch.setattr(Axes, "plot", lambda self, *a, **k: lines.append(k.get("label")))
    monkeypatch.setattr(Axes, "fill_between", lambda self, *a, **k: bands.append(
        k.get("label")))
    cols = ["increment", "t", "p_u_x", "p_u_y", "p_u_z", "p_R_x", "p_R_y", "p_R_z"] + [
        f"s{i}_l_p" for i in range(n)]
    rows = [[k, k / 4, 0, 0, k, 0, 0, 1] + [k * i / n for i in range(n)] for k in range(5)]
    csv = tmp_path / "history.csv"
    csv.write_text(",".join(cols) + "\n" + "\n".join(",".join(map(str, r)) for r in rows)
                   + "\n")
    plot.plot_history(csv)
    assert bands == [f"all {n} strips (min to max)", "10 % to 90 %"]
    assert lines[-2:] == ["median", "mean"]


def test_repeated_ctrl_c_still_writes_the_last_files(tmp_path):
    """Ctrl-C pressed four times 10 ms apart: the later presses are ignored
    while the last files are written — result file, status "interrupted"
    with ``t_reached`` the last converged t, one line on stderr, no
    traceback."""
    d = tmp_path / "d"
    p = _start(d, 200000, tmp_path)
    _wait_for_rows(d, 30, p)
    for _ in range(4):
        p.send_signal(signal.SIGINT)
        time.sleep(0.01)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err and err.strip().count("\n") == 0, err
    status = json.loads((d / "status.json").read_text())
    assert status["status"] == "interrupted"
    res = load_result(d)
    assert res.n_increments == status["completed_increments"] >= 29
    assert status["t_reached"] == pytest.approx(float(res.t[-1])) and res.t[-1] > 0


def test_a_directory_a_live_run_writes_is_refused(tmp_path, capsys):
    """A second run into the directory of a live one: exit 2, one line
    naming the process, nothing of the live run touched (it goes on)."""
    d = tmp_path / "d"
    p = _start(d, 200000, tmp_path)
    try:
        _wait_for_rows(d, 5, p)
        assert main(["run", str(CASE_III), "-o", str(d), "-q", "-n", "3"]) == 2
        err = capsys.readouterr().err
        assert f"a run (process {p.pid}) is writing it" in err and err.count("\n") == 1
        assert not (d / "previous").exists()
        assert json.loads((d / "status.json").read_text())["pid"] == p.pid
        assert p.poll() is None
    finally:
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=60)


def test_an_unfinished_run_does_not_push_out_a_finished_one(tmp_path):
    """A finished run A kept in previous/, then a run B killed (SIGKILL:
    its status.json still says "running", its process gone): the next run
    moves B to previous-unfinished/ and keeps A in previous/; once that run
    has finished, both go."""
    from skfem_peel.stream import RunDirectory
    d = tmp_path / "d"
    assert main(["run", str(CASE_III), "-o", str(d), "-q", "-n", "3"]) == 0   # A
    assert main(["run", str(CASE_III), "-o", str(d), "-q", "-n", "4"]) == 0   # replaces A
    finished = (d / "history.csv").read_text()
    p = _start(d, 200000, tmp_path)                                         # B
    t0 = time.time()
    while time.time() - t0 < 60 and p.poll() is None:       # (B's own rows, not A's)
        try:
            mine = json.loads((d / "status.json").read_text()).get("pid") == p.pid
        except (OSError, ValueError):
            mine = False
        if mine and (d / "history.csv").read_text().count("\n") > 5:
            break
        time.sleep(0.1)
    p.kill()
    p.communicate(timeout=60)
    assert json.loads((d / "status.json").read_text())["status"] == "running"
    assert (d / "previous" / "history.csv").read_text() == finished
    w = RunDirectory(d)
    w.start()                                                               # the next run
    assert (d / "previous" / "history.csv").read_text() == finished
    assert json.loads((d / "previous-unfinished" / "status.json").read_text())[
        "status"] == "running"
    assert json.loads((d / "status.json").read_text())["previous_run"] == \
        "previous-unfinished/"
    w._csv.close()
    assert main(["run", str(CASE_III), "-o", str(d), "-q", "-n", "3"]) == 0
    assert not (d / "previous").exists() and not (d / "previous-unfinished").exists()


def test_an_interrupted_command_called_from_python_puts_the_handlers_back(tmp_path,
                                                                          monkeypatch):
    """``cli.main()`` called in a Python session (its arguments from
    ``sys.argv``) and interrupted mid-run gives the session its Ctrl-C and
    SIGTERM handlers back; only the executable (``cli.console``, the whole
    process) keeps ignoring them to its end."""
    from skfem_peel import cli, stream

    real = stream.RunDirectory.__call__

    def cut(self, result, row):
        if row < 3:
            return real(self, result, row)
        raise KeyboardInterrupt
    monkeypatch.setattr(stream.RunDirectory, "__call__", cut)
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    d = tmp_path / "d"
    monkeypatch.setattr(sys, "argv", ["skfem-peel", "run", str(CASE_III), "-o", str(d), "-q",
                                      "-n", "20"])
    try:
        assert cli.main() == 130
        after = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    finally:
        signal.signal(signal.SIGINT, before[0])
        signal.signal(signal.SIGTERM, before[1])
    assert after == before
    assert json.loads((d / "status.json").read_text())["status"] == "interrupted"
