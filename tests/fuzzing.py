"""Strategies and the contract of the fuzzing suite (tests/test_fuzz.py).

The contract of every entry point, for any input: a result, or one clear
error line (a :class:`~skfem_peel.errors.SceneError`; exit status 2 on the
command line) — never another exception, a traceback, a hang (a per-case
deadline), a NaN in a "completed" result or a lost earlier output.
"""
import json
import math
import os
import re
import signal
from collections import Counter
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from skfem_peel.errors import SceneError

#: SKFEM_PEEL_FUZZ=k runs k times the CI number of cases (random seeds).
SCALE = max(1, int(os.environ.get("SKFEM_PEEL_FUZZ", "1") or 1))
#: Cases run, by kind (reported at the end of the session by conftest).
COUNT = Counter()
#: How the solves that ran ended, by status.
STATUS = Counter()
#: SKFEM_PEEL_FUZZ_KEEP=DIR keeps the scene files whose solve diverged
#: (status "diverged", "singular", "nan"), for study; CURRENT is the file of
#: the case being solved.
KEEP = os.environ.get("SKFEM_PEEL_FUZZ_KEEP")
CURRENT = [None]
#: Seconds one case may take before it counts as a hang.
DEADLINE = 60.0

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))


def cases(n: int):
    """Hypothesis settings for ``n`` CI cases (times :data:`SCALE`):
    deterministic in CI, random seeds in a long run; no example database."""
    return settings(max_examples=n * SCALE, deadline=None, database=None,
                    derandomize=SCALE == 1, print_blob=True,
                    suppress_health_check=list(HealthCheck))


class Hang(Exception):
    pass


@contextmanager
def deadline(seconds: float = DEADLINE):
    def alarm(*_):
        raise Hang(f"still running after {seconds} s")
    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def clear_line(msg: str) -> None:
    """One short line that says something."""
    assert msg.strip(), "empty error message"
    assert "\n" not in msg, f"multi-line message: {msg!r}"
    assert "Traceback" not in msg and len(msg) < 600, msg
    assert "np.float64(" not in msg and "np.int64(" not in msg, msg


def contract(kind: str, fn, *args, **kwargs):
    """Call ``fn``: its value, or None after a clear :class:`SceneError`;
    anything else (another exception, a hang) fails the case."""
    COUNT[kind] += 1
    with deadline():
        try:
            out = fn(*args, **kwargs)
        except SceneError as exc:
            clear_line(str(exc))
            return None
    if hasattr(out, "status") and hasattr(out, "n_increments"):
        check_result(out)
    return out


STATUSES = ("completed", "diverged", "singular", "nan", "slack", "substrate", "failed")


def check_result(res) -> None:
    """A result is finite where it is "completed", and says why it is not."""
    assert res.status in STATUSES, res.status
    STATUS[res.status] += 1
    if KEEP and CURRENT[0] is not None and res.status in ("diverged", "singular", "nan"):
        import shutil
        Path(KEEP).mkdir(parents=True, exist_ok=True)
        src = Path(CURRENT[0])
        shutil.copyfile(src, Path(KEEP) / f"{res.status}-{STATUS[res.status]}{src.suffix}")
    if res.status != "completed":
        clear_line(res.message)
        return
    assert res.message == ""
    arrays = [res.peel_length, res.reactions, res.t]
    if res.store == "full":
        arrays.append(res.positions)
    for a in arrays:
        assert np.all(np.isfinite(a)), "a completed result holds a NaN"
    m = res.model
    if res.store == "full":
        h = np.einsum("i,kij->kj", m.scene.substrate_normal,
                      res.positions - m.scene.substrate_point[None, :, None])
        assert h.min() > -1e-6 * max(1.0, float(np.abs(m.X).max())), "below the substrate"


# -- TOML text from a dict (the subset scene files use) ----------------------------
def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v == math.inf else
                                     "-inf" if v == -math.inf else repr(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(type(v))


def _is_tables(v):
    return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)


def to_toml(d: dict, prefix: str = "") -> str:
    out = []
    for k, v in d.items():
        if not isinstance(v, dict) and not _is_tables(v):
            out.append(f"{json.dumps(k)} = {toml_value(v)}")
    for k, v in d.items():
        name = f"{prefix}{json.dumps(k)}"
        if isinstance(v, dict):
            out.append(f"\n[{name}]")
            out.append(to_toml(v, name + "."))
        elif _is_tables(v):
            for entry in v:
                out.append(f"\n[[{name}]]")
                out.append(to_toml(entry, name + "."))
    return "\n".join(x for x in out if x)


# -- valid networks ------------------------------------------------------------------
def log_uniform(lo, hi):
    return st.floats(math.log10(lo), math.log10(hi)).map(lambda e: float(10 ** e))


@st.composite
def networks(draw) -> dict:
    """A random scene-file dict: 1-3 junctions above the substrate, each with
    1-4 peeling strips to fronts on it, strips between junctions, one node
    pulled (and maybe one fixed), random materials and solver settings."""
    nj = draw(st.integers(1, 3))
    coord = st.floats(-8, 8)
    nodes = {f"j{i}": [draw(coord), draw(coord), draw(st.floats(0.5, 8))]
             for i in range(nj)}
    mat = dict(E=draw(log_uniform(1e-2, 1e4)), A=draw(log_uniform(0.1, 10)),
               b=draw(log_uniform(0.1, 10)), J=draw(log_uniform(1e-4, 1.0)))
    peeling = []
    for i in range(nj):
        X = nodes[f"j{i}"]
        for k in range(draw(st.integers(1, 4))):
            ang = draw(st.floats(0, 2 * math.pi))
            r = draw(st.floats(1.0, 10.0))
            turn = draw(st.floats(-1.2, 1.2))
            e = dict(node=f"j{i}", front=[X[0] + r * math.cos(ang),
                                          X[1] + r * math.sin(ang), 0.0],
                     n_p=[math.cos(ang + turn), math.sin(ang + turn), 0.0],
                     material="m")
            if draw(st.booleans()):
                e["segments"] = draw(st.integers(1, 3))
            if draw(st.integers(0, 4)) == 0:
                e["J"] = draw(log_uniform(1e-4, 1.0))
            if draw(st.integers(0, 5)) == 0:
                e["bonded_length"] = draw(st.floats(0.5, 20))
            peeling.append(e)
    strips = []
    for i in range(1, nj):
        if draw(st.booleans()):
            strips.append(dict(**{"from": f"j{draw(st.integers(0, i - 1))}",
                                  "to": f"j{i}"}, material="m",
                               segments=draw(st.integers(1, 3))))
    pulled = draw(st.integers(0, nj - 1))
    u = [draw(st.floats(-4, 4)), draw(st.floats(-4, 4)), draw(st.floats(0, 12))]
    d = dict(title="fuzz", materials=dict(m=mat), nodes=nodes, peeling_strip=peeling,
             prescribe=[dict(node=f"j{pulled}", u=u)])
    if strips:
        d["strip"] = strips
    if nj > 1 and draw(st.booleans()):
        d["fix"] = [dict(node=f"j{(pulled + 1) % nj}")]
    d["solver"] = dict(increments=draw(st.integers(1, 6)),
                       formulation=draw(st.sampled_from(["paper", "consistent"])),
                       tension_only=draw(st.sampled_from(["stop", "slack"])),
                       substrate=draw(st.sampled_from(["stop", "contact"])))
    d["output"] = dict(vtk=True, plot=False)
    return d


# -- corruptions ----------------------------------------------------------------------
EXTREMES = ["nan", "inf", "-inf", "1e308", "1e309", "-1e308", "0", "-0.0", "5e-324",
            "1" + "0" * 400, "-1", '"x"', "[]", "{}", "true", "[1, 2]", '""',
            "99999999999999999999", "1e-300", "0.5", "2147483648", "[[1,2],[3]]",
            '"' + "y" * 5000 + '"', "[" * 200 + "]" * 200, "{a = 1}"]
_NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")


@st.composite
def corrupted(draw, text: str) -> str:
    """``text`` with 1-3 random edits: an extreme value in place of a number,
    a line deleted, doubled or moved, a cut, random characters, a renamed
    key."""
    for _ in range(draw(st.integers(1, 3))):
        lines = text.split("\n")
        op = draw(st.integers(0, 7))
        if op == 0:
            nums = list(_NUMBER.finditer(text))
            if nums:
                m = nums[draw(st.integers(0, len(nums) - 1))]
                text = text[:m.start()] + draw(st.sampled_from(EXTREMES)) + text[m.end():]
        elif op == 1 and len(lines) > 1:
            del lines[draw(st.integers(0, len(lines) - 1))]
            text = "\n".join(lines)
        elif op == 2:
            i = draw(st.integers(0, len(lines) - 1))
            lines.insert(i, lines[i])
            text = "\n".join(lines)
        elif op == 3 and len(lines) > 1:
            i, j = draw(st.integers(0, len(lines) - 1)), draw(st.integers(0, len(lines) - 1))
            lines.insert(j, lines.pop(i))
            text = "\n".join(lines)
        elif op == 4:
            text = text[:draw(st.integers(0, len(text)))]
        elif op == 5:
            i = draw(st.integers(0, len(text)))
            text = text[:i] + draw(st.text(max_size=20)) + text[i:]
        elif op == 6:
            keys = list(re.finditer(r"^(\w+)\s*=", text, flags=re.M))
            if keys:
                m = keys[draw(st.integers(0, len(keys) - 1))]
                new = draw(st.sampled_from(["E", "segments", "front", "n_p", "node",
                                            "increments", "zzz", "tol", "u", "J"]))
                text = text[:m.start(1)] + new + text[m.end(1):]
        else:
            i = draw(st.integers(0, len(text)))
            text = text[:i] + draw(st.sampled_from(["[", "]", "{", "}", '"', "=", "\n",
                                                    "[[strip]]\n", "\x00", "#"])) + text[i:]
    return text


# -- Python API values -------------------------------------------------------------------
GARBAGE = st.one_of(
    st.none(), st.booleans(), st.integers(-10**30, 10**30),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
    st.sampled_from([np.float64(0.5), np.int64(3), np.nan, -np.inf, [], [1, 2],
                     np.zeros((2, 2)), {"a": 1}, object(), 10**400, "1e-8", b"x"]))


def vectors():
    finite = st.floats(-20, 20)
    return st.one_of(st.lists(finite, min_size=3, max_size=3),
                     st.lists(st.one_of(finite, GARBAGE), min_size=0, max_size=4),
                     GARBAGE)


def positive():
    return st.one_of(log_uniform(1e-3, 1e3), GARBAGE)
