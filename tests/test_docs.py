"""Every code block of README.md and docs/*.md runs as written.

* ```python blocks run in a fresh namespace, in a scratch folder that sees the
  repository's ``examples/`` (output paths such as ``out/v`` land there);
* ```bash blocks run line by line in a shell there; a ``pip install ... &&``
  prefix is dropped (the test environment is the installed one) and a line
  that runs the test suite (or a file of it) is not run again;
* ```toml and ```json blocks are scene files: they load and compile;
* blocks without a language are output listings and are not run;
* a block preceded by ``<!-- docs-test: skip: REASON -->`` is not run (the
  reasons are listed by ``test_skipped_blocks_say_why``).
"""
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# docs/api.md is generated from the docstrings, whose examples run as doctests
FILES = [ROOT / "README.md"] + sorted(f for f in (ROOT / "docs").glob("*.md")
                                      if f.name != "api.md")
_BLOCK = re.compile(r"(<!-- docs-test: skip: (?P<why>[^>]*?) -->\s*\n)?"
                    r"^```(?P<lang>[a-z]*)[ \t]*\n(?P<code>.*?)^```[ \t]*$",
                    re.M | re.S)


def blocks():
    out = []
    for f in FILES:
        text = f.read_text()
        for m in _BLOCK.finditer(text):
            line = text[:m.start("code")].count("\n")
            out.append(pytest.param(m.group("lang"), m.group("code"), m.group("why"),
                                    id=f"{f.relative_to(ROOT)}:{line}"))
    return out


@pytest.fixture
def scratch(tmp_path, monkeypatch):
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    (tmp_path / "benchmarks").symlink_to(ROOT / "benchmarks")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _shell_lines(code):
    for line in code.splitlines():
        line = line.split("  #")[0].strip()
        if not line or line.startswith("#"):
            continue
        line = re.sub(r"^pip install \S+ && ", "", line)
        if re.search(r"python -m pytest\b", line) or line.startswith("pip install"):
            continue                           # the suite itself / the installation
        yield line


@pytest.mark.parametrize("lang, code, why", blocks())
def test_block_runs(lang, code, why, scratch):
    if why is not None or lang not in ("python", "bash", "toml", "json"):
        pytest.skip(why or "an output listing")
    if lang == "python":
        exec(compile(code, "<docs block>", "exec"), {"__name__": "__docs__"})
    elif lang in ("toml", "json"):
        from skfem_peel.scenefile import load_scene
        p = scratch / f"block.{lang}"
        p.write_text(code)
        load_scene(p)
    else:
        env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
        for line in _shell_lines(code):
            cmd = re.sub(r"^python\b", shlex.quote(sys.executable), line)
            p = subprocess.run(cmd, shell=True, capture_output=True, text=True, env=env,
                               timeout=600)
            assert p.returncode == 0, f"{line}\n{p.stderr[-2000:]}"


def test_skipped_blocks_say_why():
    skipped = [p.values[2] for p in blocks() if p.values[2] is not None]
    assert all(len(why) > 10 for why in skipped), skipped
    assert len(skipped) <= 3                   # the exception, not the rule


def test_api_page_is_current():
    """docs/api.md is generated from the docstrings (python docs/make_api.py)."""
    p = subprocess.run([sys.executable, str(ROOT / "docs" / "make_api.py"), "--check"],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
