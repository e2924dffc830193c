"""Hostile and careless input (issue 14): every case reproduces a reported
failure — a hang, a memory blow-up, a traceback, a misleading message — and
checks the contract: one clear line naming the item, exit status 2, nothing
written or deleted.  The command line runs in-process (``cli.main``)."""
import json
import os
from pathlib import Path

import numpy as np
import pytest

import skfem_peel as sp
from skfem_peel import limits
from skfem_peel.cli import main
from skfem_peel.errors import SceneError, show
from skfem_peel.history import read_history
from skfem_peel.options import OPTIONS
from skfem_peel.scenefile import SOLVER_KEYS, SceneFileError, load_scene, toml_lines

from fuzzing import deadline

ROOT = Path(__file__).resolve().parents[1]
CASE_III = (ROOT / "examples" / "double_peel_case_III.toml").read_text()


def cli(capsys, *argv):
    """``(exit status, stderr lines)`` of ``skfem-peel argv``."""
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:             # argparse
        rc = exc.code
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    return rc, err


def one_error(capsys, *argv, match=None):
    rc, err = cli(capsys, *argv)
    assert rc == 2, (rc, err)
    assert len(err) == 1 and err[0].startswith("skfem-peel: error: "), err
    assert "Traceback" not in err[0] and len(err[0]) < 400, err
    if match:
        assert match in err[0], err
    return err[0]


def scene_file(tmp_path, text, name="scene.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def case_json(**edit):
    import tomllib
    d = tomllib.loads(CASE_III)
    for path, value in edit.items():
        *head, last = path.split(".")
        t = d
        for h in head:
            t = t[int(h)] if h.isdigit() else t[h]
        t[last] = value
    return d


# -- hangs ---------------------------------------------------------------------
@pytest.mark.parametrize("text", [
    " " * 200_000 + "\n",
    "a" + " " * 200_000 + "= 1\n",
    "[" + " " * 200_000 + "\n",
    "a." * 50_000 + "b = 1\n",
    'x = "' + '\\"' * 50_000 + '"\n',
])
def test_toml_line_locator_is_linear(text):
    """The key locator was cubic (4,000 spaces: 60 s); 200,000 now take ms."""
    with deadline(10):
        toml_lines(text)


def test_a_long_description_line_checks_at_once(tmp_path, capsys):
    p = scene_file(tmp_path, CASE_III.replace(
        "title =", 'description = "' + "x" * 20_000 + '"\ntitle =', 1))
    with deadline(30):
        rc, err = cli(capsys, "check", p)
    assert rc == 0, err


# -- limits that protect the machine ---------------------------------------------
def test_huge_segments_are_refused_before_allocating(tmp_path, capsys):
    p = scene_file(tmp_path, CASE_III.replace('material = "strip"\n',
                                              'material = "strip"\nsegments = 100000000\n',
                                              1))
    with deadline(30):
        msg = one_error(capsys, "check", p, match="would need about")
    assert "100,000,001 elements" in msg and "use fewer segments" in msg


def test_memory_cap_from_the_environment(tmp_path, capsys, monkeypatch):
    p = scene_file(tmp_path, CASE_III.replace('material = "strip"\n',
                                              'material = "strip"\nsegments = 2000\n', 1))
    rc, err = cli(capsys, "check", p)
    assert rc == 0
    monkeypatch.setenv(limits.ENV, "1M")
    one_error(capsys, "check", p, match=f"the cap {limits.ENV}=1M is 1 MiB")
    monkeypatch.setenv(limits.ENV, "lots")
    one_error(capsys, "check", p, match=f"{limits.ENV} = 'lots'")


def test_check_reports_the_estimate(tmp_path, capsys):
    main(["check", str(scene_file(tmp_path, CASE_III))])
    out = capsys.readouterr().out
    assert "memory about" in out and "results" in out


def _good_run(tmp_path, capsys):
    d = tmp_path / "d"
    rc, err = cli(capsys, "run", scene_file(tmp_path, CASE_III, "good.toml"), "-o", d,
                  "-q", "-n", "4")
    assert rc == 0, err
    return d, {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()}


def _unchanged(d, before):
    after = {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()}
    for name, data in before.items():
        if name not in ("status.json", "scene.toml"):
            assert after.get(name) == data, name


def test_trillion_increments_refused_and_earlier_run_kept(tmp_path, capsys):
    """Used to pass check, delete the old outputs, then die with a 7.28 TiB
    allocation traceback, leaving status.json at "running"."""
    d, before = _good_run(tmp_path, capsys)
    p = scene_file(tmp_path, CASE_III.replace("increments = 100",
                                              "increments = 1000000000000"))
    one_error(capsys, "check", p, match="would need about")
    one_error(capsys, "run", p, "-o", d, "-q", match="use fewer increments")
    _unchanged(d, before)
    assert json.loads((d / "status.json").read_text())["status"] == "completed"


def test_solve_refuses_what_cannot_fit():
    scene = sp.load_scene(ROOT / "examples" / "double_peel_case_III.toml")[0]
    with pytest.raises(SceneError, match=r"10,000,000,000,000 increments .*PiB"):
        sp.solve(scene, increments=10**13)


# -- tracebacks -------------------------------------------------------------------
@pytest.mark.parametrize("data, match", [
    (case_json(**{"materials.strip.E": 10**400}), "too large for a floating-point"),
    (case_json(**{"peeling_strip.0.segments": 10**30}), "more than the limit"),
    (case_json(**{"nodes.apex": [0, 0, 10**400]}), "too large"),
])
def test_json_numbers_beyond_float(tmp_path, capsys, data, match):
    p = tmp_path / "s.json"
    p.write_text(json.dumps(data))
    one_error(capsys, "check", p, match=match)


def test_deeply_nested_files(tmp_path, capsys):
    one_error(capsys, "check", scene_file(tmp_path, "[" * 100_000, "s.json"),
              match="nested too deeply")
    one_error(capsys, "check", scene_file(tmp_path, "a = " + "[" * 100_000),
              match="invalid TOML")


def test_enormous_scene_file(tmp_path, capsys, monkeypatch):
    from skfem_peel import scenefile
    monkeypatch.setattr(scenefile, "MAX_FILE_BYTES", 1000)
    one_error(capsys, "check", scene_file(tmp_path, CASE_III + "#" * 2000),
              match="scene files are limited to")


@pytest.fixture
def run_dir(tmp_path, capsys):
    return _good_run(tmp_path, capsys)[0]


def test_render_output_is_a_file(run_dir, tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    one_error(capsys, "render", run_dir, "-o", f, match="cannot create")
    one_error(capsys, "render", run_dir, "-o", f / "sub", match="cannot create")


@pytest.mark.parametrize("size", [("-5", "10"), ("0", "0"), ("100000", "10")])
def test_render_size(run_dir, capsys, size):
    """--size -5 10 aborted inside VTK (rc 134); 0 0 silently gave 300x300."""
    one_error(capsys, "render", run_dir, "--size", *size, match="16 to 8192 pixels")


def test_series_with_a_missing_vtu(run_dir, capsys):
    (run_dir / "peel_0003.vtu").unlink()
    one_error(capsys, "render", run_dir, "-i", "3", match="peel_0003.vtu: listed in "
              "the series but missing")


def test_truncated_and_garbled_series(run_dir, capsys):
    pvd = run_dir / "peel.pvd"
    text = pvd.read_text()
    pvd.write_text(text[: len(text) // 2])
    one_error(capsys, "render", run_dir, match="not a readable .pvd")
    pvd.write_text(text)
    (run_dir / "peel_0004.vtu").write_bytes(b"\x00garbage" * 10)
    one_error(capsys, "render", run_dir, match="not a readable .vtu")


# -- the Python API ------------------------------------------------------------------
@pytest.mark.parametrize("kw, msg", [
    (dict(tol=-1.0), r"tol = -1\.0: expected a number > 0"),
    (dict(max_iter=-1), r"max_iter = -1: expected an integer >= 1"),
    (dict(max_iter=1.5), r"max_iter = 1\.5: expected an integer"),
    (dict(max_step=0.0), r"max_step = 0\.0: expected a number > 0"),
    (dict(max_step=float("nan")), r"max_step = nan: expected a finite number"),
    (dict(regularization=float("nan")), r"regularization = nan: expected a finite"),
    (dict(max_cutbacks=1.5), r"max_cutbacks = 1\.5: expected an integer"),
    (dict(increments=np.float64(2.5)), r"increments = 2\.5: expected an integer"),
    (dict(store=None), r"store = None: expected one of 'full', 'history'"),
])
def test_bad_solver_arguments(kw, msg):
    scene = sp.load_scene(ROOT / "examples" / "double_peel_case_III.toml")[0]
    with pytest.raises(SceneError, match=msg) as exc:
        sp.solve(scene, **kw)
    assert "np." not in str(exc.value)


def test_removed_option_is_an_unknown_keyword():
    """``damping="no"`` used to mean damping on; the option is gone."""
    scene = sp.load_scene(ROOT / "examples" / "double_peel_case_III.toml")[0]
    with pytest.raises(TypeError, match="damping"):
        sp.solve(scene, damping="no")


def test_solver_keys_are_the_options():
    """One source of truth: the scene file's solver table is the options table."""
    assert set(SOLVER_KEYS) == set(OPTIONS)
    assert all(SOLVER_KEYS[k][1] == OPTIONS[k].default for k in OPTIONS)


# -- misleading messages -------------------------------------------------------------
def test_stiffness_beyond_double_precision():
    """E = 1e300 used to stop with "went into compression (lambda_e = 1)"."""
    s = sp.Scene()
    j = s.add_node([0, 0, 5.0])
    s.add_peeling_strip(j, [-3, 0, 0], [-1, 0, 0], E=1e300, A=1, b=1, J=0.01,
                        name="left")
    s.prescribe(j, [0, 0, 1.0])
    with pytest.raises(SceneError, match=r"strip 0 'left': E A = 1e\+300 is outside"):
        s.compile()
    s = sp.Scene()
    j = s.add_node([0, 0, 5.0])
    s.add_peeling_strip(j, [-3, 0, 0], [-1, 0, 0], E=1e20, A=1, b=1, J=1e-3)
    s.prescribe(j, [0, 0, 1.0])
    with pytest.raises(SceneError, match=r"strip 0: J b / \(E A\) = 1e-23.*double "
                       "precision"):
        s.compile()


def test_substrate_tolerance_is_checked_and_labelled(tmp_path, capsys):
    """substrate.tol = 1e6 was reported as a zero-length strip; Scene(tol)
    errors were labelled "scene 0"."""
    p = scene_file(tmp_path, CASE_III.replace("normal = [0.0, 0.0, 1.0]",
                                              "normal = [0.0, 0.0, 1.0]\ntol = 1e6"))
    msg = one_error(capsys, "check", p, match="substrate: Scene tol = 1000000.0")
    assert "zero length" not in msg
    for bad in (-1.0, 0.0, float("nan"), "x", 1e6):
        with pytest.raises(SceneError, match=r"^Scene tol = ") as exc:
            sp.Scene(tol=bad)
        assert "scene 0" not in str(exc.value)


def test_messages_show_plain_numbers():
    s = sp.Scene()
    a, b = s.add_node([0, 0, 1.0]), s.add_node([1, 0, 1.0])
    with pytest.raises(SceneError) as exc:
        s.add_strip(a, b, E=1, A=1, segments=np.float64(0.5))
    assert "0.5" in str(exc.value) and "np.float64" not in str(exc.value)
    with pytest.raises(SceneError) as exc:
        s.add_node([0, np.float64("nan"), 1.0])
    assert "np.float64" not in str(exc.value)
    assert show(np.float64(0.5)) == "0.5" and show(np.int64(3)) == "3"


def test_empty_output_directory(tmp_path, capsys):
    one_error(capsys, "run", scene_file(tmp_path, CASE_III), "-o", "", match="-o/--output")


def test_history_cut_mid_line_keeps_the_complete_rows(run_dir, capsys):
    h = run_dir / "history.csv"
    text = h.read_text()
    full = read_history(h)
    h.write_text(text[:-30])                   # the last row cut mid-line
    part = read_history(h)
    assert len(part["t"]) == len(full["t"]) - 1
    np.testing.assert_array_equal(part["t"], full["t"][:-1])
    rc, err = cli(capsys, "plot", run_dir)
    assert rc == 0, err
    h.write_text(text.replace("\n", "\nrubbish\n", 2))   # a bad row inside: refused
    one_error(capsys, "plot", run_dir, match="row 2 does not match")


def test_scene_file_inside_its_own_output_directory(run_dir, capsys):
    """Used to delete the old outputs, then crash with shutil.SameFileError."""
    rc, err = cli(capsys, "run", run_dir / "scene.toml", "-o", run_dir, "-q", "-n", "3")
    assert rc == 0, err
    assert len(read_history(run_dir)["t"]) == 4


def test_a_refused_scene_deletes_nothing(run_dir, tmp_path, capsys):
    before = {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file()}
    bad = scene_file(tmp_path, CASE_III.replace("E = 3.0", "E = -3.0"), "bad.toml")
    one_error(capsys, "run", bad, "-o", run_dir, "-q", match="E = -3")
    assert {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file()} == before


def test_scene_file_errors_are_scene_errors(tmp_path):
    p = tmp_path / "s.json"
    p.write_text(json.dumps(case_json(**{"materials.strip.E": 10**400})))
    with pytest.raises(SceneFileError):
        load_scene(p)


def test_an_internal_error_is_one_line_and_recorded(tmp_path, capsys, monkeypatch):
    """A bug inside the solve: one line (exit 1), status.json says "error"
    instead of "running" forever; SKFEM_PEEL_DEBUG=1 shows the traceback."""
    import skfem_peel

    def broken(*a, **k):
        raise ZeroDivisionError("boom")
    monkeypatch.setattr(skfem_peel, "solve", broken)
    d = tmp_path / "d"
    rc, err = cli(capsys, "run", scene_file(tmp_path, CASE_III), "-o", d, "-q")
    assert rc == 1 and len(err) == 1 and "internal error: ZeroDivisionError: boom" in err[0]
    assert json.loads((d / "status.json").read_text())["status"] == "error"
    monkeypatch.setenv("SKFEM_PEEL_DEBUG", "1")
    with pytest.raises(ZeroDivisionError):
        main(["run", str(tmp_path / "scene.toml"), "-o", str(d), "-q"])


def test_argument_errors_are_one_line(capsys):
    """argparse's own errors (a bad type, an unknown command) are the one
    line of every input error, exit 2."""
    from skfem_peel.cli import main
    for argv, needle in ((["run", "x.toml", "-n", "abc"], "invalid int value: 'abc'"),
                         (["run", "x.toml", "--render", "abc"], "expected increment numbers"),
                         (["bogus"], "invalid choice: 'bogus'")):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert err.startswith("skfem-peel: error: ") and err.count("\n") == 1, err
        assert needle in err


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_a_device_or_a_pipe_is_not_read(tmp_path, capsys):
    """/dev/zero behind a scene file's name, or a FIFO nobody writes: one
    line, exit 2, at once (no endless read, no hang)."""
    from skfem_peel.cli import main
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    zero = tmp_path / "zero.toml"
    zero.symlink_to("/dev/zero")
    for path in (fifo, zero, tmp_path):
        assert main(["check", str(path)]) == 2
        err = capsys.readouterr().err
        assert "not a regular file" in err and err.count("\n") == 1


def test_parsing_a_file_is_held_to_the_memory_cap(tmp_path, capsys, monkeypatch):
    """The memory of parsing a scene file is estimated from its size and
    checked against the cap before the file is parsed."""
    from skfem_peel.cli import main
    f = tmp_path / "nodes.toml"
    f.write_text("[nodes]\n" + "".join(f"n{i} = [{i}.0, 0.0, 1.0]\n" for i in range(20000)))
    monkeypatch.setenv("SKFEM_PEEL_MAX_MEMORY", "1M")
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err
    assert "reading the file would need about" in err and "SKFEM_PEEL_MAX_MEMORY=1M" in err
    monkeypatch.setenv("SKFEM_PEEL_MAX_MEMORY", "4G")
    assert main(["check", str(f)]) == 2
    assert "no strips" in capsys.readouterr().err


def test_tiny_directions_normalize_and_huge_json_integers_are_named(tmp_path, capsys):
    """An ``n_p`` of ``[1e-300, 0, 0]`` is a direction (its norm, summed
    unscaled, underflows to 0); a JSON integer of 5 000 digits is refused in
    one line without Python's advice on ``sys.set_int_max_str_digits``."""
    s = sp.Scene()
    a = s.add_node([0.0, 0.0, 1.0])
    s.add_peeling_strip(a, [1.0, 0.0, 0.0], [1e-300, 0.0, 0.0], E=3.0, A=1.0, b=1.0, J=0.01)
    np.testing.assert_array_equal(s.columns()["n_p"][:, 0], [1.0, 0.0, 0.0])
    s.set_substrate([0.0, 0.0, 0.0], [0.0, 0.0, 1e-300])
    np.testing.assert_array_equal(s.substrate_normal, [0.0, 0.0, 1.0])
    f = tmp_path / "big.json"
    f.write_text('{"nodes": {"a": [0, 0, ' + "1" * 5000 + "]}}")
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err
    assert "an integer of more than" in err and "set_int_max_str_digits" not in err


@pytest.mark.parametrize("E", [None, "3", True])
def test_a_material_value_that_is_no_number_is_named(E):
    """``E=None``, a string, a boolean: refused as "not a number", not
    turned into NaN, 3.0 or 1.0 by NumPy."""
    s = sp.Scene()
    a = s.add_node([0.0, 0.0, 1.0])
    with pytest.raises(SceneError, match=r"strip 0: E: not a number: "):
        s.add_peeling_strip(a, [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], E=E, A=1.0, b=1.0, J=0.01)
