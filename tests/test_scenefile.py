"""Scene files: the examples are the paper's scenes, the documented example
loads and solves, every key reaches the Scene, and bad files get one message
naming the file, the line and the key."""
import json
import re
from pathlib import Path

import numpy as np
import pytest

import skfem_peel as sp
from scenes import double_peel
from skfem_peel.scenefile import (SceneFileError, load_scene, scene_from_dict,
                                  tomllib)

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "scene-format.md").read_text()


def _doc_block(lang, k=0):
    return re.findall(rf"```{lang}\n(.*?)```", DOC, re.S)[k]


@pytest.mark.parametrize("case", ["I", "II", "III"])
def test_examples_are_the_paper_double_peel(case):
    scene, settings = load_scene(ROOT / "examples" / f"double_peel_case_{case}.toml")
    ref, apex, arms, U = double_peel(case)
    a, b = scene.compile(), ref.compile()
    for key in ("X", "t", "l0", "E", "A", "X_e", "n_p", "b", "J", "presc_dofs"):
        np.testing.assert_allclose(getattr(a, key), getattr(b, key), rtol=0,
                                   atol=1e-12, err_msg=key)
    np.testing.assert_allclose(a.presc_u, b.presc_u, atol=1e-12)
    assert settings["solver"]["increments"] == 100
    assert settings["solver"]["formulation"] == "paper"
    ra, rb = sp.solve(scene, increments=5), sp.solve(ref, increments=5)
    np.testing.assert_allclose(ra.peel_length, rb.peel_length, rtol=1e-12)
    np.testing.assert_allclose(ra.reaction(0), rb.reaction(apex), rtol=1e-12, atol=1e-15)


def test_documented_example_has_every_key_and_solves():
    text = _doc_block("toml")
    data = tomllib.loads(text)
    scene, st = scene_from_dict(data, "doc.toml", text, toml=True)
    # the example really uses every key the loader knows
    from skfem_peel import scenefile as f
    used = set(data) | {k for v in data.values() if isinstance(v, dict) for k in v}
    used |= {k for kind in ("strip", "peeling_strip", "prescribe", "fix")
             for e in data[kind] for k in e}
    used |= {k for m in data["materials"].values() for k in m}
    allowed = (set(f.TOP_KEYS) | set(f.SUBSTRATE_KEYS) | set(f.MATERIAL_KEYS)
               | set(f.STRIP_KEYS) | set(f.PEELING_KEYS) | set(f.PRESCRIBE_KEYS)
               | set(f.SOLVER_KEYS) | set(f.OUTPUT_KEYS))
    assert allowed <= used | set(data["materials"]) | set(data["nodes"])
    # values reach the scene
    strips = scene.strips
    assert [s.name for s in strips] == ["stalk", "guy", "arm0", "arm1", "arm2"]
    assert strips[0].E == 30.0 and strips[0].segments == 2
    assert strips[1].E == 3.0 and strips[1].A == 0.5
    assert strips[3].E == 4.0 and strips[3].segments == 3 and strips[3].b == 1.0
    np.testing.assert_allclose(np.linalg.norm(strips[3].n_p), 1.0)
    assert strips[2].J == 0.01 and not isinstance(strips[3].J, float)
    assert st["solver"] == dict(increments=40, formulation="paper", tol=1e-8,
                                force_rtol=1e-6, max_iter=50, max_cutbacks=8,
                                tension_only="stop", substrate="stop",
                                regularization=1e-8, max_step=5.0,
                                linear_solver="auto", store="full", rtol=0.01)
    assert st["output"]["prefix"] == "peel" and st["title"].startswith("Stalk")
    np.testing.assert_allclose(scene.prescribed[0][0], [10.0, 5.0, 40.0])
    np.testing.assert_allclose(scene.prescribed[2][0], [0.0, 0.0, 0.0])   # fixed anchor
    res = sp.solve(scene, **dict(st["solver"], increments=10))
    assert res.ok and np.all(res.peel_length[-1] > 0)
    # the JSON block of the docs loads too
    s2, st2 = scene_from_dict(json.loads(_doc_block("json")), "doc.json")
    assert st2["solver"]["increments"] == 50 and len(s2.strips) == 1


def test_json_equals_toml(tmp_path):
    toml_path = ROOT / "examples" / "double_peel_case_III.toml"
    data = tomllib.loads(toml_path.read_text())
    data["prescribe"][0]["u"] = [50.0, None, 50.0]           # null = free in JSON
    (tmp_path / "c.json").write_text(json.dumps(data))
    s_json, _ = load_scene(tmp_path / "c.json", check=False)
    assert np.isnan(s_json.prescribed[0][0][1])
    data["prescribe"][0]["u"] = [50.0, "free", 50.0]
    s_free, _ = scene_from_dict(data, check=False)
    np.testing.assert_array_equal(s_free.prescribed[0][0], s_json.prescribed[0][0])
    s_toml, _ = load_scene(toml_path)
    np.testing.assert_array_equal(s_json.X, s_toml.X)


def test_unknown_keys_pass_through_to_scene(monkeypatch):
    """bonded_length and a J profile reach Scene.add_peeling_strips verbatim."""
    seen = []
    real = sp.Scene.add_peeling_strips

    def spy(self, *args, **kw):
        seen.append(kw)
        return real(self, *args, **kw)
    monkeypatch.setattr(sp.Scene, "add_peeling_strips", spy)
    data = tomllib.loads((ROOT / "examples" / "double_peel_case_I.toml").read_text())
    data["peeling_strip"][0]["bonded_length"] = 12.5
    data["peeling_strip"][1]["J"] = [[0, 0.01], [3, 0.02]]
    scene, _ = scene_from_dict(data)
    assert seen[0]["bonded_length"].tolist() == [12.5]
    assert seen[1]["J"] == [[0.0, 0.01], [3.0, 0.02]]
    assert "bonded_length" not in seen[1]
    assert scene.strips[0].bonded_length == 12.5


BASE = """\
[materials.m]
E = 3.0
A = 1.0
b = 1.0
J = 0.01

[nodes]
apex = [0.0, 0.0, 10.0]

[[peeling_strip]]
node = "apex"
front = [0.0, 0.0, 0.0]
n_p = [1.0, 0.0, 0.0]
material = "m"

[[prescribe]]
node = "apex"
u = [0.0, 0.0, 5.0]
"""


@pytest.mark.parametrize("old, new, line, pattern", [
    ('node = "apex"\nfront', 'node = "apx"\nfront', 11,
     r"peeling_strip\[0\]\.node: unknown node name 'apx' \(did you mean 'apex'\?\)"),
    ('material = "m"', 'material = "steel"', 14,
     r"peeling_strip\[0\]\.material: unknown material 'steel'; materials are: m"),
    ('b = 1.0\n', '', 9, r"peeling_strip\[0\]: missing material property b"),
    ('front = [0.0, 0.0, 0.0]', 'front = [0.0, 0.0]', 12,
     r"peeling_strip\[0\]\.front: expected 3 numbers \[x, y, z\], got 2"),
    ('u = [0.0, 0.0, 5.0]', 'u = [0.0, "up", 5.0]', 18,
     r"prescribe\[0\]\.u: component 1 is 'up': expected a number or \"free\""),
    ('n_p = [1.0, 0.0, 0.0]', 'n_p = [1.0, 0.0, 0.0]\nsegmnts = 2', 14,
     r"peeling_strip\[0\]\.segmnts: unknown key \(did you mean 'segments'\?\)"),
    ('apex = [0.0, 0.0, 10.0]', 'apex = [0.0, 0.0, -10.0]', 8,
     r"nodes\.apex: node 0 'apex' is below the substrate"),
    ('front = [0.0, 0.0, 0.0]', 'front = [0.0, 0.0, 1.0]', 10,
     r"peeling_strip\[0\]: strip 0: front \[0.0, 0.0, 1.0\] is not on the substrate"),
    ('[[prescribe]]', '[[prescribe]', 16, r"invalid TOML: Expected ']]'"),
    ('J = 0.01', 'J = 0.01\nJ = 0.02', 6, r"invalid TOML: "),
    ('u = [0.0, 0.0, 5.0]', 'u = [0.0, 0.0, 5.0]\n[solver]\nincrements = 0', 20,
     r"solver\.increments: expected an integer >= 1, got 0"),
    ('u = [0.0, 0.0, 5.0]', 'u = [0.0, 0.0, 5.0]\n[solver]\nformulation = "kendall"', 20,
     r"solver\.formulation: 'kendall': expected one of 'paper', 'consistent'"),
    ('u = [0.0, 0.0, 5.0]', 'u = [0.0, 0.0, 5.0]\n[solver]\nrtol = 2.0', 20,
     r"solver\.rtol: 2\.0: expected a number > 0 and < 1"),
])
def test_bad_files_name_file_line_and_key(tmp_path, old, new, line, pattern):
    assert old in BASE
    path = tmp_path / "case.toml"
    path.write_text(BASE.replace(old, new, 1))
    with pytest.raises(SceneFileError) as err:
        load_scene(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}:{line}: "), msg
    assert re.search(pattern, msg), msg
    assert "\n" not in msg
    assert err.value.line == line


def test_bad_json_and_missing_file(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text('{"nodes": {"a": [0, 0, 1]},\n "strip": [}')
    with pytest.raises(SceneFileError, match=rf"^{re.escape(str(p))}:2: invalid JSON"):
        load_scene(p)
    p.write_text('{"nodes": {"a": [0, 0, 1], "a": [0, 0, 2]}}')
    with pytest.raises(SceneFileError, match="duplicate key 'a'"):
        load_scene(p)
    with pytest.raises(SceneFileError, match="no such file"):
        load_scene(tmp_path / "nope.toml")
    q = tmp_path / "scene.yaml"
    q.write_text("a: 1")
    with pytest.raises(SceneFileError, match="unknown scene file type '.yaml'"):
        load_scene(q)


def test_mechanism_and_duplicate_names(tmp_path):
    text = BASE.replace(
        'apex = [0.0, 0.0, 10.0]', 'apex = [0.0, 0.0, 10.0]\nlonely = [5.0, 0.0, 3.0]')
    p = tmp_path / "m.toml"
    p.write_text(text)
    with pytest.raises(SceneFileError, match=r"m.toml:9: nodes\.lonely: node 1 'lonely' "
                                             r"is connected to no strip"):
        load_scene(p)
    p.write_text(BASE.replace('material = "m"', 'material = "m"\nname = "arm"')
                 + '\n[[peeling_strip]]\nname = "arm"\nnode = "apex"\n'
                   'front = [1.0, 0.0, 0.0]\nn_p = [1.0, 0.0, 0.0]\nmaterial = "m"\n')
    with pytest.raises(SceneFileError, match=r"m.toml:22: peeling_strip\[1\]\.name: "
                                             "duplicate strip name 'arm'"):
        load_scene(p)
