"""Property-based fuzzing of every entry point (issue 14).

Generated scene files (random valid networks in TOML and JSON, random
corruptions of valid files), Python API calls with random and hostile
arguments, and command lines.  The contract (tests/fuzzing.py): a result, or
one clear error line (exit status 2) — never a traceback, a hang, a NaN in a
"completed" result or a lost earlier output.

CI runs a few hundred cases with fixed seeds; ``SKFEM_PEEL_FUZZ=40 python -m
pytest -q tests/test_fuzz.py`` runs forty times as many with random seeds
(docs/robustness.md records the last such run).
"""
import json
import os

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import skfem_peel as sp
from skfem_peel.cli import main
from skfem_peel.options import OPTIONS
from skfem_peel.scenefile import load_scene

from fuzzing import (EXAMPLES, GARBAGE, cases, contract, corrupted, deadline, networks,
                     positive, to_toml, vectors)
import fuzzing

#: Increments a fuzz case solves at most (the contract is about the input).
MAX_INCREMENTS = 6


@pytest.fixture(autouse=True)
def _small_machine(monkeypatch):
    """A 512 MiB memory cap: a corruption that asks for 10^7 segments is
    refused by the estimate instead of swapping the machine."""
    monkeypatch.setenv("SKFEM_PEEL_MAX_MEMORY", "512M")


def _load_and_solve(path):
    out = contract("scene file", load_scene, path)
    if out is None:
        return None
    scene, settings = out
    solver = dict(settings["solver"])
    solver["increments"] = min(solver.get("increments", 100), MAX_INCREMENTS)
    solver.pop("rtol", None)
    fuzzing.CURRENT[0] = path
    try:
        return contract("solve", sp.solve, scene, **solver)
    finally:
        fuzzing.CURRENT[0] = None


@cases(60)
@given(d=networks(), fmt=st.sampled_from(["toml", "json"]))
def test_valid_networks(tmp_path_factory, d, fmt):
    p = tmp_path_factory.mktemp("net") / f"scene.{fmt}"
    p.write_text(to_toml(d) if fmt == "toml" else json.dumps(d))
    out = contract("scene file", load_scene, p)     # a mechanism: a clear error
    if out is not None:
        fuzzing.CURRENT[0] = p
        try:
            contract("solve", sp.solve, out[0], **out[1]["solver"])
        finally:
            fuzzing.CURRENT[0] = None


def _texts():
    texts = [p.read_text() for p in EXAMPLES]
    return st.one_of(st.sampled_from(texts), networks().map(to_toml))


@cases(150)
@given(data=st.data())
def test_corrupted_toml(tmp_path_factory, data):
    text = data.draw(_texts().flatmap(corrupted))
    p = tmp_path_factory.mktemp("bad") / "scene.toml"
    p.write_text(text, encoding="utf-8", errors="surrogatepass")
    _load_and_solve(p)


@cases(60)
@given(data=st.data())
def test_corrupted_json(tmp_path_factory, data):
    d = data.draw(networks())
    text = data.draw(corrupted(json.dumps(d, indent=1)))
    p = tmp_path_factory.mktemp("bad") / "scene.json"
    p.write_text(text, encoding="utf-8", errors="surrogatepass")
    _load_and_solve(p)


@cases(20)
@given(blob=st.binary(max_size=300), suffix=st.sampled_from([".toml", ".json", "", ".x"]))
def test_binary_files(tmp_path_factory, blob, suffix):
    p = tmp_path_factory.mktemp("bin") / f"scene{suffix}"
    p.write_bytes(blob)
    contract("scene file", load_scene, p)


# -- the Python API -------------------------------------------------------------------
CALLS = st.one_of(
    st.tuples(st.just("add_node"), st.fixed_dictionaries({"X": vectors()})),
    st.tuples(st.just("add_strip"), st.fixed_dictionaries(
        {"a": st.one_of(st.integers(-2, 4), GARBAGE), "b": st.one_of(st.integers(-2, 4),
                                                                     GARBAGE),
         "E": positive(), "A": positive(),
         "segments": st.one_of(st.integers(1, 3), GARBAGE)})),
    st.tuples(st.just("add_peeling_strip"), st.fixed_dictionaries(
        {"node": st.one_of(st.integers(-1, 3), GARBAGE), "front": vectors(),
         "n_p": vectors(), "E": positive(), "A": positive(), "b": positive(),
         "J": st.one_of(positive(), st.just([[0, 0.01], [1, 0.02]]))})),
    st.tuples(st.just("prescribe"), st.fixed_dictionaries(
        {"node": st.one_of(st.integers(-1, 3), GARBAGE), "u": vectors()})),
    st.tuples(st.just("fix"), st.fixed_dictionaries(
        {"node": st.one_of(st.integers(-1, 3), GARBAGE)})),
)


def _option_values(name):
    o = OPTIONS[name]
    valid = (st.sampled_from(o.choices) if o.choices else
             st.integers(1, MAX_INCREMENTS) if o.kind == "int" else
             st.floats(1e-10, 0.5))
    return st.one_of(valid, GARBAGE)


SOLVE_KW = st.fixed_dictionaries({}, optional={
    name: _option_values(name) for name in OPTIONS if name != "increments"})


@cases(150)
@given(calls=st.lists(CALLS, max_size=10), kw=SOLVE_KW,
       increments=st.one_of(st.integers(1, MAX_INCREMENTS), GARBAGE))
def test_scene_api(calls, kw, increments):
    """Random builder calls (mostly valid, some hostile), then a solve with
    random options: each call works or raises one clear SceneError."""
    s = sp.Scene()
    # a valid core most of the time, so that solves are reached
    j = s.add_node([0.0, 0.0, 5.0])
    for d in ([1, 0, 0], [-1, 0, 0], [0, 1, 0]):
        s.add_peeling_strip(j, np.array(d) * 3.0, d, E=3, A=1, b=1, J=0.01)
    for name, args in calls:
        contract("api call", getattr(s, name), **args)
    if not s.prescribed:
        s.prescribe(j, [0, 0, 2.0])
    if isinstance(increments, int) and not isinstance(increments, bool):
        increments = min(increments, MAX_INCREMENTS) if increments > 0 else increments
    contract("solve", sp.solve, s, increments=increments, **kw)


@cases(40)
@given(E=st.floats(allow_nan=True, allow_infinity=True), J=st.floats(
    allow_nan=True, allow_infinity=True), A=st.floats(allow_nan=True, allow_infinity=True),
    h=st.floats(-10, 1e12), u=st.floats(-1e12, 1e12))
def test_numerical_extremes(E, J, A, h, u):
    """Every float for the material, the height and the pull."""
    s = sp.Scene()
    j = contract("api call", s.add_node, [0.0, 0.0, h])
    if j is None:
        return
    for d in ([1, 0, 0], [-1, 0, 0], [0, 1, 0]):
        if contract("api call", s.add_peeling_strip, j, np.array(d) * 3.0, d, E=E, A=A,
                    b=1.0, J=J) is None:
            return
    s.prescribe(j, [0.0, 0.0, u])
    contract("solve", sp.solve, s, increments=3, tension_only="slack",
             substrate="contact")


@cases(10)
@given(n=st.sampled_from([0, 1, 10**4]), kind=st.sampled_from(["nodes", "strips"]))
def test_empty_and_large_collections(tmp_path_factory, n, kind):
    d = json.loads(json.dumps(dict(
        nodes={"a": [0, 0, 5.0]},
        peeling_strip=[dict(node="a", front=[3, 0, 0], n_p=[1, 0, 0], E=3, A=1, b=1,
                            J=0.01)] * 3,
        prescribe=[dict(node="a", u=[0, 0, 1])], solver=dict(increments=2))))
    if kind == "nodes":
        d["nodes"].update({f"n{i}": [i, 0, 1.0] for i in range(n)}) if n else \
            d.update(nodes={})
    else:
        d["peeling_strip"] = d["peeling_strip"] * (n // 3) if n else []
    p = tmp_path_factory.mktemp("big") / "scene.json"
    p.write_text(json.dumps(d))
    _load_and_solve(p)


# -- the command line ------------------------------------------------------------------
@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("run") / "d"
    assert main(["run", str(EXAMPLES[0]), "-o", str(d), "-q", "-n", "3"]) == 0
    return d


def _cli(argv, capsys):
    fuzzing.COUNT["command line"] += 1
    with deadline():
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as exc:       # argparse: usage + one error line, exit 2
            rc = exc.code
            capsys.readouterr()
            assert rc in (0, 2)
            return rc
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc in (0, 1, 2), (rc, err)
    assert not any("Traceback" in ln or "internal error" in ln for ln in err), err
    if rc == 2:
        assert len(err) == 1 and err[0].startswith("skfem-peel: error:"), err
    return rc


ARG = st.one_of(st.sampled_from(["-1", "0", "2", "0,-1", "x", "", "1e9", "99999999999",
                                 "3,3,3", "--", "-5 10", "nan"]), st.text(max_size=6))


@cases(40)
@given(data=st.data())
def test_command_line(finished_run, tmp_path_factory, capsys, data):
    """Random arguments to every command; a refused run leaves the earlier
    run's files as they were."""
    d = finished_run
    cmd = data.draw(st.sampled_from(["render", "plot", "check", "run"]))
    tmp = tmp_path_factory.mktemp("cli")
    if cmd == "render":
        argv = ["render", data.draw(st.sampled_from([d, tmp / "none", d / "peel.pvd",
                                                     d / "history.csv"]))]
        argv += data.draw(st.sampled_from([["-i"], ["--size"], ["--scalar"], ["-o"]]))
        argv += [data.draw(ARG)] + (["16"] if argv[-1] == "--size" else [])
        if "--size" not in argv:
            argv += ["--size", "16", "16"]       # a real render stays fast
    elif cmd == "plot":
        argv = ["plot", data.draw(st.sampled_from([d, tmp / "none", d / "peel.pvd"]))]
    else:
        text = data.draw(st.sampled_from([p.read_text() for p in EXAMPLES]).flatmap(
            corrupted))
        p = tmp / "scene.toml"
        p.write_text(text, encoding="utf-8", errors="surrogatepass")
        argv = [cmd, p]
        if cmd == "run":
            argv += ["-o", d, "-q", "-n", data.draw(st.sampled_from(["2", "0", "-3", "x"]))]
    before = {f.name: f.read_bytes() for f in d.iterdir() if f.is_file()}
    cwd = os.getcwd()
    os.chdir(tmp)                  # relative output paths land in the case's folder
    try:
        rc = _cli(argv, capsys)
    finally:
        os.chdir(cwd)
    if cmd == "run" and rc == 2:
        after = {f.name: f.read_bytes() for f in d.iterdir() if f.is_file()}
        lost = [n for n in before if n not in ("status.json",) and after.get(n) != before[n]]
        assert not lost, f"a refused run changed {lost}"
