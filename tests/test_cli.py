"""The skfem-peel command, run as a subprocess: success, a run that stops
mid-path, bad scene files, plots and a rendered PNG that is not blank."""
import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import skfem_peel as sp
from skfem_peel.cli import main
from skfem_peel.history import read_history, read_status
from skfem_peel.scenefile import load_scene

ROOT = Path(__file__).resolve().parents[1]
CASE_III = ROOT / "examples" / "double_peel_case_III.toml"

SLACK = """\
title = "stalk pushed back down"
[materials.arm]
E = 3.0
A = 1.0
b = 1.0
J = 0.01
[nodes]
top = [0.0, 0.0, 10.0]
junction = [0.0, 0.0, 5.0]
[[strip]]
name = "stalk"
from = "top"
to = "junction"
E = 30.0
A = 1.0
[[peeling_strip]]
name = "a"
node = "junction"
front = [3.0, 0.0, 0.0]
n_p = [1.0, 0.0, 0.0]
material = "arm"
[[peeling_strip]]
name = "b"
node = "junction"
front = [-3.0, 0.0, 0.0]
n_p = [-1.0, 0.0, 0.0]
material = "arm"
[[peeling_strip]]
name = "c"
node = "junction"
front = [0.0, 3.0, 0.0]
n_p = [0.0, 1.0, 0.0]
material = "arm"
[[prescribe]]
node = "top"
u = [0.0, 0.0, 4.0]
history = [[0, 0], [1, 1], [2, -0.5]]
[solver]
increments = 20
"""


def cli(*args, cwd=None):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("DISPLAY", None)
    return subprocess.run([sys.executable, "-m", "skfem_peel.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd or ROOT, env=env,
                          timeout=120)


@pytest.fixture(scope="module")
def case_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "case_III"
    p = cli("run", CASE_III, "-o", out, "-n", 4, "--render", "-1")
    return p, out


def test_run_writes_series_history_and_plots(case_run):
    p, out = case_run
    assert p.returncode == 0, p.stderr
    assert "completed 4 increments" in p.stderr
    # the progress bar: increments, reaction and peeling fronts
    assert "4/4" in p.stderr and "load-point reaction" in p.stderr
    assert "fronts peeling 2/2" in p.stderr and "solving (increments)" in p.stderr
    scene, st = load_scene(CASE_III)
    res = sp.solve(scene, **dict(st["solver"], increments=4))
    h = read_history(out)
    assert list(h)[:8] == ["increment", "t", "apex_u_x", "apex_u_y", "apex_u_z",
                           "apex_R_x", "apex_R_y", "apex_R_z"]
    np.testing.assert_array_equal(h["t"], res.t)
    np.testing.assert_array_equal(h["increment"], np.arange(5))
    for c, comp in enumerate("xyz"):
        np.testing.assert_allclose(h[f"apex_u_{comp}"], res.displacement(0)[:, c], atol=1e-13)
        np.testing.assert_allclose(h[f"apex_R_{comp}"], res.reaction(0)[:, c],
                                   rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(h["left_l_p"], res.peel_length[:, 0])
    np.testing.assert_array_equal(h["right_l_p"], res.peel_length[:, 1])
    np.testing.assert_array_equal(h["newton_iterations"], res.newton_iterations)
    np.testing.assert_array_equal(h["factorizations"], res.factorizations)
    np.testing.assert_array_equal(h["n_contact_nodes"], [len(c) for c in res.contact_nodes])
    np.testing.assert_array_equal(h["n_peeling"], res.peeling.sum(axis=1))
    # the series
    entries = ET.parse(out / "peel.pvd").getroot().findall("./Collection/DataSet")
    assert [float(e.attrib["timestep"]) for e in entries] == res.t.tolist()
    assert all((out / e.attrib["file"]).stat().st_size > 1000 for e in entries)
    status = read_status(out)
    assert status["status"] == "completed" and status["completed_increments"] == 4
    assert status["files"]["series"] == "peel.pvd"
    for png in ("force-displacement.png", "peel-lengths.png"):
        assert (out / png).stat().st_size > 10_000
    assert (out / "scene.toml").read_text() == CASE_III.read_text()


def _png_checks(path):
    from matplotlib.image import imread

    img = imread(path)[..., :3]
    assert img.shape[0] > 100 and img.shape[1] > 100
    assert img.std() > 0.05                                   # not one colour
    background = np.all(img > 0.97, axis=2)                  # white
    assert 0.01 < 1 - background.mean() < 0.995
    red = (img[..., 0] > 0.6) & (img[..., 1] < 0.35) & (img[..., 2] < 0.35)
    assert red.sum() > 50                                     # peeled parts marked
    colours = np.unique((img * 15).astype(int).reshape(-1, 3), axis=0)
    assert len(colours) > 20


def test_render_writes_non_blank_png(case_run, tmp_path, capsys):
    p, out = case_run
    # rendered by run --render
    assert read_status(out)["files"]["render"] == ["render/peel_0004.png"]
    _png_checks(out / "render" / "peel_0004.png")
    # and by the render command (in-process here), into another folder
    assert main(["render", str(out), "-i", "0,-1", "-o", str(tmp_path / "pngs"),
                 "--size", "640", "480", "-q"]) == 0
    made = sorted(p.name for p in (tmp_path / "pngs").iterdir())
    assert made == ["peel_0000.png", "peel_0004.png"]
    _png_checks(tmp_path / "pngs" / "peel_0004.png")
    assert main(["render", str(out), "-i", "7"]) == 2
    assert "increment 7 is not in the series" in capsys.readouterr().err


def test_plot_redraws_from_history(case_run, tmp_path):
    p, out = case_run
    import shutil
    d = tmp_path / "copy"
    d.mkdir()
    shutil.copy(out / "history.csv", d)
    assert main(["plot", str(d), "-q"]) == 0
    assert (d / "force-displacement.png").stat().st_size > 10_000
    assert (d / "peel-lengths.png").stat().st_size > 10_000
    assert main(["plot", str(tmp_path / "nothing")]) == 2


def test_run_that_stops_keeps_completed_increments(tmp_path):
    scene = tmp_path / "slack.toml"
    scene.write_text(SLACK)
    out = tmp_path / "o"
    p = cli("run", scene, "-o", out, "--quiet")
    assert p.returncode == 1
    assert "run stopped (slack)" in p.stderr and "went into compression" in p.stderr
    status = read_status(out)
    assert status["status"] == "slack"
    n = status["completed_increments"]
    assert 10 <= n < 20 and status["failed_increment"] == n + 1
    assert "went into compression" in status["message"]
    h = read_history(out)
    assert h["increment"].tolist() == list(range(n + 1))
    entries = ET.parse(out / "peel.pvd").getroot().findall("./Collection/DataSet")
    assert len(entries) == n + 1 == len(list(out.glob("peel_*.vtu")))
    assert (out / "force-displacement.png").exists()


def test_bad_scene_exits_2_without_output(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SLACK.replace('node = "junction"\nfront = [0.0, 3.0',
                                 'node = "junctoin"\nfront = [0.0, 3.0'))
    out = tmp_path / "never"
    p = cli("run", bad, "-o", out)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0] == (f"skfem-peel: error: {bad}:30: peeling_strip[2].node: unknown "
                        "node name 'junctoin' (did you mean 'junction'?); nodes are: "
                        "top, junction")
    assert not out.exists()


@pytest.mark.parametrize("text, needle", [
    ("[nodes\na = [0, 0, 1]\n", ":1: invalid TOML"),
    (SLACK.replace("front = [0.0, 3.0, 0.0]", "front = [0.0, 3.0]"),
     "peeling_strip[2].front: expected 3 numbers"),
    (SLACK.replace('material = "arm"\n[[prescribe]]', '[[prescribe]]'),
     "peeling_strip[2]: missing material property E"),
    (SLACK.replace("[solver]", "[solver]\nformulation = 'kendall'"), "solver.formulation"),
])
def test_bad_scene_messages_in_process(tmp_path, capsys, text, needle):
    path = tmp_path / "s.toml"
    path.write_text(text)
    assert main(["run", str(path), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and needle in err, err
    assert not (tmp_path / "out").exists()


def test_check_and_json_scene(tmp_path, capsys):
    from skfem_peel.scenefile import tomllib
    data = tomllib.loads(SLACK)
    (tmp_path / "s.json").write_text(json.dumps(data))
    assert main(["check", str(tmp_path / "s.json")]) == 0
    assert "4 strips (3 peeling)" in capsys.readouterr().out


def test_import_stays_light():
    code = ("import sys, skfem_peel, skfem_peel.cli, skfem_peel.scenefile, "
            "skfem_peel.history, skfem_peel.vtk, skfem_peel.plot, skfem_peel.render; "
            "print(sorted(m for m in ('meshio', 'pyvista', 'vtk', 'matplotlib', 'tqdm') "
            "if m in sys.modules))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "[]"


def test_render_series_shares_one_view_and_animates(case_run, tmp_path):
    """Frames of one call share bounds, camera and colour scale (fitted to all
    of them); --gif writes every frame into one animated GIF."""
    import imageio

    from skfem_peel.render import _clim, _frame, _view, read_series, select

    p, out = case_run
    series = read_series(out / "peel.pvd")
    frames = [_frame(f) for _, _, f in select(series, [0, -1])]
    v_all, v_last = _view(frames), _view(frames[1:])
    pts = np.vstack([f["points"] for f in frames])
    assert np.all(v_all["lo"] <= pts.min(axis=0)) and np.all(v_all["hi"] >= pts.max(axis=0))
    assert v_all["diag"] >= v_last["diag"]
    forces = np.concatenate([f["line_data"]["axial_force"][f["line_data"]["cell_kind"] == 0]
                             for f in frames])
    assert _clim(frames, "axial_force") == [forces.min(), forces.max()]
    gif = tmp_path / "peel.gif"
    assert main(["render", str(out), "-i", "0,2,-1", "-o", str(tmp_path / "g"),
                 "--size", "160", "120", "--gif", str(gif), "-q"]) == 0
    assert len(imageio.mimread(gif)) == 3
    assert main(["render", str(out), "--fps", "0", "-q"]) == 2


def test_run_renders_increments_between_the_stored_vtus(tmp_path):
    """``output.every = 30`` keeps every 30th ``.vtu``; ``run --render
    0,50,-1`` renders increment 50 all the same, from the result."""
    pytest.importorskip("pyvista")
    scene = tmp_path / "every.toml"
    scene.write_text(CASE_III.read_text().replace("[output]", "[output]\nevery = 30"))
    assert "every = 30" in scene.read_text()
    out = tmp_path / "run"
    p = cli("run", scene, "-o", out, "-n", 100, "-q", "--render", "0,50,-1")
    assert p.returncode == 0, p.stderr
    assert sorted(f.name for f in (out / "render").iterdir()) == [
        "peel_0000.png", "peel_0050.png", "peel_0100.png"]
    assert not (out / "peel_0050.vtu").exists()
    _png_checks(out / "render" / "peel_0050.png")


def test_names_without_ascii_letters_get_strip_and_node_columns(tmp_path):
    """Strips named in Greek only: columns ``strip0_l_p``, ``strip1_l_p``
    (their names would both be ``_``), the legend of the peel-length plot
    not empty, no warning on stderr."""
    text = CASE_III.read_text()
    scene = tmp_path / "greek.toml"
    scene.write_text(text.replace('name = "left"', 'name = "α"').replace(
        'name = "right"', 'name = "β"'))
    assert "α" in scene.read_text() and "β" in scene.read_text()
    out = tmp_path / "run"
    p = cli("run", scene, "-o", out, "-n", 5, "-q")
    assert p.returncode == 0 and p.stderr == "", p.stderr
    names = (out / "history.csv").read_text().splitlines()[0].split(",")
    assert "strip0_l_p" in names and "strip1_l_p" in names
