"""The house rules the code keeps: no import circles, read-only member
states, and a type-checked public API (mypy, configured in pyproject.toml)."""
import ast
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "skfem_peel"


def _module_imports():
    """Package modules each module imports at import time (not inside
    functions, not under ``if TYPE_CHECKING``)."""
    graph = {}
    for f in PKG.glob("*.py"):
        deps = set()
        for node in ast.parse(f.read_text()).body:
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                if node.module:
                    deps.add(node.module.split(".")[0])
                else:
                    deps.update(a.name for a in node.names)
        graph[f.stem] = deps
    return graph


def test_no_import_circle():
    graph = _module_imports()
    state = {}

    def visit(n, path):
        state[n] = "open"
        for d in sorted(graph.get(n, ())):
            if state.get(d) == "open":
                pytest.fail("import circle: " + " -> ".join(path + [d]))
            if d not in state:
                visit(d, path + [d])
        state[n] = "done"

    for n in sorted(graph):
        if n not in state:
            visit(n, [n])
    assert "scene" not in graph["adhesion"] and "validate" in graph["adhesion"]


def test_member_state_is_read_only():
    from skfem_peel.truss import member_state

    x = np.array([[0.0, 0.5, 2.5], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    t = np.array([[0, 1], [1, 2]])
    ms = member_state(x, t, np.array([1.0, 1.0]), np.array([2.0, 2.0]), np.zeros(2))
    # the first member is compressed: slack, carrying nothing; the second taut
    assert ms.slack.tolist() == [True, False]
    assert ms.N[0] == 0.0 and ms.N[1] == pytest.approx(2.0 * np.log(2.0) / 2.0)
    with pytest.raises(ValueError):
        ms.N[0] = 1.0
    taut = ms.taut([0], np.array([2.0 / 1.0]), np.array([0.3]))          # k = EA / l*
    assert taut.N[0] == 0.3 and taut.dN_dl[0] == pytest.approx(2.0 / 1.0)
    assert ms.N[0] == 0.0                      # the original state is unchanged


@pytest.mark.skipif(shutil.which("mypy") is None and
                    subprocess.run([sys.executable, "-c", "import mypy"]).returncode != 0,
                    reason="mypy is in the test extra: pip install '.[test]'")
def test_package_type_checks():
    """The annotated public API (Scene, solve, Result, builders, MeshLine3D)
    and everything it calls type-check with mypy."""
    out = subprocess.run([sys.executable, "-m", "mypy", "--no-error-summary"],
                         cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
