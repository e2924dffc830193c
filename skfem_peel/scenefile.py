"""Scene files (TOML, or JSON with the same structure): ``load_scene(path)``.

The format is documented in ``docs/scene-format.md``.  Every error is a
:class:`SceneFileError` naming the file, the line (TOML, where it can be
found) and the key, e.g.::

    case.toml:14: peeling_strip[1].front: expected 3 numbers, got 2
"""
import difflib
import inspect
import json
import re
import sys
from pathlib import Path

import numpy as np

from .errors import SceneError, show
from .options import OPTIONS, check

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

TOP_KEYS = ("title", "description", "units", "substrate", "materials", "nodes", "strip",
            "peeling_strip", "prescribe", "fix", "solver", "output")
UNITS_KEYS = ("length", "force")
SUBSTRATE_KEYS = ("point", "normal", "tol")
MATERIAL_KEYS = ("E", "A", "b", "J")
STRIP_KEYS = ("name", "from", "to", "material", "E", "A", "segments")
PEELING_KEYS = ("name", "node", "front", "n_p", "material", "E", "A", "b", "J",
                "segments", "bonded_length")
PRESCRIBE_KEYS = ("node", "u", "history")
FIX_KEYS = ("node",)
#: Solver settings: name -> (kind, default), from :data:`skfem_peel.options.OPTIONS`
#: (the one table of the solver's names, defaults and ranges).
SOLVER_KEYS = {name: ({"int": "int>=0" if o.low == 0 else "int>0",
                       "float": "float>0" if o.low_open else "float>=0"}.get(o.kind, o.kind),
                      o.default) for name, o in OPTIONS.items()}
#: Output choices of ``skfem-peel run``: name -> (kind, default).
OUTPUT_KEYS = {"vtk": ("bool", True), "xdmf": ("bool", False), "prefix": ("str", "peel"),
               "every": ("int>0", 1), "plot": ("bool", True),
               "render": ("intlist", []), "render_scalar": ("str", "axial_force")}
FREE = "free"
#: Largest scene file read (bytes): larger networks are built in Python.
MAX_FILE_BYTES = 64 * 2**20
#: Peak bytes of parsing per byte of a scene file, before the scene is built
#: (Python objects of every key and number; measured 31-47 for TOML tables
#: of many nodes, 11 for JSON), checked against the memory available or the
#: cap ``SKFEM_PEEL_MAX_MEMORY`` before the file is parsed.
PARSE_BYTES_PER_BYTE = {".json": 16, ".toml": 48}
#: Largest ``segments`` of one strip (the memory estimate of the whole scene
#: is checked as well, see :mod:`skfem_peel.limits`).
MAX_SEGMENTS = 10**8


class SceneFileError(SceneError):
    """A scene file is malformed; ``str()`` is ``file:line: key: what``."""

    def __init__(self, path, what, key=None, line=None):
        self.path, self.what, self.key, self.line = str(path), what, key, line
        where = self.path + (f":{line}" if line else "")
        super().__init__(f"{where}: " + (f"{key}: " if key else "") + what)


# -- locating keys in TOML text ------------------------------------------------
# Linear-time patterns (no two adjacent repeats that can match the same
# characters), applied to lines with their leading blanks stripped: a locator
# that backtracks would make a long line a hang.
_PART = r'(?:"[^"]*"|\'[^\']*\'|[A-Za-z0-9_\-]+)'
_KEY = re.compile(rf'({_PART}(?:[ \t]*\.[ \t]*{_PART})*)[ \t]*=')
_HEADER = re.compile(r'(\[\[?)([^\[\]]*)\]')
_STRING = re.compile(r'"(?:\\.|[^"\\])*"|\'[^\']*\'')


def _split_key(s):
    parts = re.findall(r'"[^"]*"|\'[^\']*\'|[^.\s]+', s)
    return tuple(p.strip("\"'") for p in parts)


def _depth(s):
    """Net bracket depth of a TOML value fragment (strings and comments skipped)."""
    s = _STRING.sub("", s)
    s = s.split("#", 1)[0]
    return s.count("[") + s.count("{") - s.count("]") - s.count("}")


def toml_lines(text: str) -> dict:
    r"""Map key paths (tuples, array-of-table entries as ints) to line numbers
    (best effort: enough to point at the offending line), in time linear in
    the length of ``text``.

    >>> toml_lines('title = "x"\n[[strip]]\nE = 1\n[[strip]]\nE = 2\n')
    {('title',): 1, ('strip', 0): 2, ('strip', 0, 'E'): 3, ('strip', 1): 4, ('strip', 1, 'E'): 5}
    """
    lines: dict = {}
    counts: dict = {}
    table: tuple = ()
    depth = 0                                 # inside a multi-line array
    for no, raw in enumerate(text.splitlines(), start=1):
        if depth > 0:
            depth += _depth(raw)
            continue
        line = raw.lstrip()
        k = _KEY.match(line)
        if k:
            lines.setdefault(table + _split_key(k.group(1)), no)
            depth = max(0, _depth(line[k.end():]))
            continue
        h = _HEADER.match(line)
        if h:
            name = _split_key(h.group(2).strip())
            if h.group(1) == "[[":
                idx = counts.get(name, 0)
                counts[name] = idx + 1
                table = name + (idx,)
            else:
                table = name
            lines.setdefault(table, no)
    return lines


def _fmt_key(path):
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


class _Loader:
    """Turns parsed data into a Scene, naming the key of every error."""

    def __init__(self, path, text=None, toml=False):
        self.path = path
        self.lines = toml_lines(text) if (toml and text is not None) else {}

    def fail(self, key, what):
        line = None
        for n in range(len(key), 0, -1):       # the key, else its enclosing table
            line = self.lines.get(tuple(key[:n]))
            if line:
                break
        raise SceneFileError(self.path, what, _fmt_key(key) if key else None, line)

    # -- typed getters -------------------------------------------------------
    def table(self, value, key):
        if not isinstance(value, dict):
            self.fail(key, f"expected a table, got {_typename(value)}")
        return value

    def entries(self, data, name):
        value = data.get(name, [])
        if isinstance(value, dict):            # a single [name] table
            value = [value]
        if not isinstance(value, list):
            self.fail((name,), f"expected an array of tables ([[{name}]]), "
                      f"got {_typename(value)}")
        return [(i, self.table(v, (name, i))) for i, v in enumerate(value)]

    def keys(self, tbl, allowed, key):
        for k in tbl:
            if k not in allowed:
                near = difflib.get_close_matches(k, allowed, n=1)
                self.fail(key + (k,), "unknown key" + (f" (did you mean '{near[0]}'?)"
                                                      if near else "")
                          + f"; allowed: {', '.join(allowed)}")

    def number(self, v, key):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(key, f"expected a number, got {_typename(v)} {show(v)}")
        try:
            return float(v)
        except OverflowError:                  # a JSON integer beyond 1.8e308
            self.fail(key, f"{show(v)} is too large for a floating-point number")

    def integer(self, v, key, minimum, maximum=None):
        if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
            self.fail(key, f"expected an integer >= {minimum}, got {show(v)}")
        if maximum is not None and v > maximum:
            self.fail(key, f"{show(v)} is more than the limit {maximum:,}")
        return v

    def string(self, v, key):
        if not isinstance(v, str):
            self.fail(key, f"expected a string, got {_typename(v)} {show(v)}")
        return v

    def vector(self, v, key, free=False):
        if not isinstance(v, list):
            self.fail(key, f"expected a list of 3 numbers, got {_typename(v)} {show(v)}")
        if len(v) != 3:
            self.fail(key, f"expected 3 numbers [x, y, z], got {len(v)}")
        out = []
        for i, c in enumerate(v):
            if free and (c is None or c == FREE):
                out.append(None)
            elif isinstance(c, bool) or not isinstance(c, (int, float)):
                self.fail(key, f"component {i} is {show(c)}: expected a number"
                          + (f" or \"{FREE}\"" if free else ""))
            else:
                c = self.number(c, key)
                if not np.isfinite(c):
                    self.fail(key, f"component {i} is {c!r}: it must be finite")
                out.append(c)
        return out

    def node(self, v, key):
        if not isinstance(v, str):
            self.fail(key, f"expected a node name (a string), got {_typename(v)} {show(v)}")
        if v not in self.node_ids:
            near = difflib.get_close_matches(v, list(self.node_ids), n=1)
            self.fail(key, f"unknown node name '{v}'" + (
                f" (did you mean '{near[0]}'?)" if near else "")
                + f"; nodes are: {', '.join(self.node_ids) or '(none)'}")
        return self.node_ids[v]

    def node_list(self, v, key):
        if isinstance(v, list):
            if not v:
                self.fail(key, "empty list of nodes")
            return [self.node(n, key + (i,)) for i, n in enumerate(v)]
        return [self.node(v, key)]

    # -- the scene -----------------------------------------------------------
    def build(self, data):
        from .scene import Scene

        self.table(data, ())
        self.keys(data, TOP_KEYS, ())
        for k in ("title", "description"):
            if k in data:
                self.string(data[k], (k,))
        sub = self.table(data.get("substrate", {}), ("substrate",))
        self.keys(sub, SUBSTRATE_KEYS, ("substrate",))
        kw = {}
        if "point" in sub:
            kw["substrate_point"] = self.vector(sub["point"], ("substrate", "point"))
        if "normal" in sub:
            kw["substrate_normal"] = self.vector(sub["normal"], ("substrate", "normal"))
        if "tol" in sub:
            kw["tol"] = self.number(sub["tol"], ("substrate", "tol"))
        scene = self.call(Scene, ("substrate",), **kw)
        units = self.table(data.get("units", {}), ("units",))
        self.keys(units, UNITS_KEYS, ("units",))
        for k, v in units.items():
            v = self.string(v, ("units", k))
            if not re.fullmatch(r"[^\x00-\x1f\x7f]{1,20}", v) or not v.strip():
                self.fail(("units", k), f"{show(v)}: expected a unit name of 1 to 20 "
                          "printable characters, e.g. \"mm\" or \"N\"")
        scene.units = dict(units)

        materials = self.table(data.get("materials", {}), ("materials",))
        for name, mat in materials.items():
            self.table(mat, ("materials", name))
            self.keys(mat, MATERIAL_KEYS, ("materials", name))
        self.materials = materials

        nodes = self.table(data.get("nodes", {}), ("nodes",))
        if not nodes:
            self.fail(("nodes",), "the scene has no nodes: add a [nodes] table "
                      "with name = [x, y, z] lines")
        self.node_ids = {}
        for name, X in nodes.items():
            if not name.strip():
                self.fail(("nodes", name), "empty node name")
            self.node_ids[name] = len(self.node_ids)
            nodes[name] = self.vector(X, ("nodes", name))
        self.call(scene.add_nodes, ("nodes",), np.array(list(nodes.values())).T,
                  list(nodes))

        ordinary = [self.strip_entry(i, s, "strip")
                    for i, s in self.entries(data, "strip")]
        peeling = [self.strip_entry(i, s, "peeling_strip")
                   for i, s in self.entries(data, "peeling_strip")]
        seen = set()
        for e in ordinary + peeling:
            if e["name"] is not None:
                if e["name"] in seen:
                    self.fail(e["key"] + ("name",), f"duplicate strip name '{e['name']}'")
                seen.add(e["name"])
        if not ordinary and not peeling:
            self.fail((), "the scene has no strips: add [[strip]] or "
                      "[[peeling_strip]] tables")
        # bulk adds (one Scene call per run of alike entries)
        if ordinary:
            self.bulk(scene, scene.add_strips, ordinary, [e["from"] for e in ordinary],
                      [e["to"] for e in ordinary], **self.columns(ordinary, ("E", "A")))
        for run in _runs(peeling):
            kw = self.columns(run, ("E", "A", "b"))
            kw["J"] = run[0]["J"] if isinstance(run[0]["J"], list) else \
                np.array([e["J"] for e in run])
            if "bonded_length" in run[0]:
                kw["bonded_length"] = np.array([e["bonded_length"] for e in run])
            self.bulk(scene, scene.add_peeling_strips, run, [e["node"] for e in run],
                      np.array([e["front"] for e in run]).T,
                      np.array([e["n_p"] for e in run]).T, **kw)

        for i, p in self.entries(data, "prescribe"):
            key = ("prescribe", i)
            self.keys(p, PRESCRIBE_KEYS, key)
            for req in ("node", "u"):
                if req not in p:
                    self.fail(key, f"missing key '{req}'")
            u = self.vector(p["u"], key + ("u",), free=True)
            hist = p.get("history")
            if hist is not None:
                hist = self.pairs(hist, key + ("history",))
            for n in self.node_list(p["node"], key + ("node",)):
                self.call(scene.prescribe, key, n, u, history=hist)
        for i, p in self.entries(data, "fix"):
            key = ("fix", i)
            self.keys(p, FIX_KEYS, key)
            if "node" not in p:
                self.fail(key, "missing key 'node'")
            for n in self.node_list(p["node"], key + ("node",)):
                self.call(scene.fix, key, n)
        return scene

    def strip_entry(self, i, s, kind):
        """Validate one [[strip]] / [[peeling_strip]] table into plain values."""
        key = (kind, i)
        self.keys(s, STRIP_KEYS if kind == "strip" else PEELING_KEYS, key)
        e = dict(key=key, name=self.string(s["name"], key + ("name",))
                 if "name" in s else None,
                 segments=self.integer(s.get("segments", 1), key + ("segments",), 1,
                                       MAX_SEGMENTS))
        e.update(self.material(s, key, ("E", "A") if kind == "strip"
                               else ("E", "A", "b", "J")))
        ends = ("from", "to") if kind == "strip" else ("node", "front", "n_p")
        for req in ends:
            if req not in s:
                self.fail(key, f"missing key '{req}'" + (
                    " (a node name)" if req in ("from", "to", "node") else ""))
        if kind == "strip":
            e["from"] = self.node(s["from"], key + ("from",))
            e["to"] = self.node(s["to"], key + ("to",))
            return e
        e["node"] = self.node(s["node"], key + ("node",))
        e["front"] = self.vector(s["front"], key + ("front",))
        e["n_p"] = self.vector(s["n_p"], key + ("n_p",))
        if "bonded_length" in s:
            from .scene import Scene
            params = inspect.signature(Scene.add_peeling_strips).parameters
            if "bonded_length" not in params and not any(
                    p.kind == p.VAR_KEYWORD for p in params.values()):
                self.fail(key + ("bonded_length",), "this version of skfem-peel has "
                          "no finite bonded length")
            e["bonded_length"] = self.number(s["bonded_length"], key + ("bonded_length",))
        return e

    def columns(self, entries, props):
        out = {k: np.array([e[k] for e in entries]) for k in props}
        out["segments"] = np.array([e["segments"] for e in entries], dtype=np.int64)
        out["names"] = [e["name"] for e in entries]
        return out

    def bulk(self, scene, fn, entries, *args, **kwargs):
        """A vectorized Scene add; its errors name the entry they are about."""
        first = scene.n_strips
        try:
            fn(*args, **kwargs)
        except SceneError as exc:
            m = re.search(r"strip (\d+)", str(exc))
            i = int(m.group(1)) - first if m else 0
            self.fail(entries[i if 0 <= i < len(entries) else 0]["key"], str(exc))

    def material(self, s, key, needs):
        """E, A (and b, J) from ``material = NAME`` overridden by inline keys."""
        base = {}
        if "material" in s:
            mname = self.string(s["material"], key + ("material",))
            if mname not in self.materials:
                near = difflib.get_close_matches(mname, list(self.materials), n=1)
                self.fail(key + ("material",), f"unknown material '{mname}'" + (
                    f" (did you mean '{near[0]}'?)" if near else "")
                    + f"; materials are: {', '.join(self.materials) or '(none)'}")
            base = {k: (v, ("materials", mname, k))
                    for k, v in self.materials[mname].items() if k in needs}
        base.update({k: (s[k], key + (k,)) for k in needs if k in s})
        out = {}
        for k in needs:
            if k not in base:
                self.fail(key, f"missing material property {k}: give "
                          f"material = \"NAME\" (a [materials.NAME] table) or {k} = value")
            v, vkey = base[k]
            if k == "J" and isinstance(v, list):     # an adhesion profile
                out[k] = self.pairs(v, vkey)
            else:
                out[k] = self.number(v, vkey)
        return out

    def pairs(self, v, key):
        if not isinstance(v, list) or not all(
                isinstance(p, list) and len(p) == 2 for p in v):
            self.fail(key, "expected a list of [a, b] pairs, e.g. [[0, 0], [1, 1]]")
        return [[self.number(a, key), self.number(b, key)] for a, b in v]

    def call(self, fn, key, *args, **kwargs):
        """Call a Scene method, re-raising its SceneError with the file key."""
        try:
            return fn(*args, **kwargs)
        except SceneError as exc:
            self.fail(key, str(exc))

    # -- settings ------------------------------------------------------------
    def settings(self, data):

        out = {}
        for section, spec in (("solver", SOLVER_KEYS), ("output", OUTPUT_KEYS)):
            tbl = self.table(data.get(section, {}), (section,))
            self.keys(tbl, tuple(spec), (section,))
            vals = {}
            for name, (kind, default) in spec.items():
                key = (section, name)
                v = tbl.get(name, default)
                if name in tbl:
                    v = self.typed(v, kind, key)
                vals[name] = v
            out[section] = vals
        sv = out["solver"]
        for name in list(sv):
            try:
                sv[name] = check(name, sv[name])
            except SceneError as exc:
                self.fail(("solver", name), str(exc).split(" = ", 1)[-1])
            if sv[name] is None:
                del sv[name]
        ov = out["output"]
        if sv["store"] == "history" and (ov["vtk"] or ov["render"] or ov["xdmf"]):
            self.fail(("solver", "store"), "store = \"history\" keeps no member "
                      "fields: set output.vtk = false, output.xdmf = false and "
                      "output.render = [] too")
        if not re.fullmatch(r"[A-Za-z0-9_.\-]+", ov["prefix"]):
            self.fail(("output", "prefix"), f"'{ov['prefix']}' must be a plain file "
                      "name (letters, digits, _ . -)")
        out["units"] = dict(data.get("units", {}))
        out["title"] = data.get("title", "")
        out["description"] = data.get("description", "")
        out["source"] = str(self.path)
        return out

    def typed(self, v, kind, key):
        if kind == "bool":
            if not isinstance(v, bool):
                self.fail(key, f"expected true or false, got {show(v)}")
            return v
        if kind == "str":
            return self.string(v, key)
        if kind.startswith("int>"):
            return self.integer(v, key, 0 if kind == "int>=0" else 1)
        if kind == "intlist":
            if not isinstance(v, list) or any(
                    isinstance(i, bool) or not isinstance(i, int) for i in v):
                self.fail(key, f"expected a list of increment numbers, got {show(v)}")
            return v
        x = self.number(v, key)
        if not (x > 0 or (kind == "float>=0" and x == 0)) or x != x or x == float("inf"):
            self.fail(key, f"{x:g}: expected a finite number "
                      + (">= 0" if kind == "float>=0" else "> 0"))
        return x


def _runs(entries):
    """Split peeling entries into runs that one bulk call can take: the same
    kind of J (number vs profile: profiles go alone) and of bonded length."""
    runs = []
    for e in entries:
        kind = (isinstance(e["J"], list), "bonded_length" in e)
        if runs and not kind[0] and runs[-1][0] == kind:
            runs[-1][1].append(e)
        else:
            runs.append((kind, [e]))
    return [r for _, r in runs]


def _typename(v):
    return {dict: "a table", list: "a list", str: "a string", bool: "a boolean",
            int: "an integer", float: "a number"}.get(type(v), type(v).__name__)


def _no_duplicates(pairs):
    out = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate key '{k}'")
        out[k] = v
    return out


def parse(path):
    """Read and parse a scene file; returns ``(data, text, is_toml)``."""
    import stat as st_

    from .limits import Estimate, require

    path = Path(path)
    suffix = path.suffix.lower()
    try:
        info = path.stat()
        if not st_.S_ISREG(info.st_mode):
            raise SceneFileError(path, "not a regular file (a directory, device, pipe or "
                                 "socket): give the path of a scene file")
        size = info.st_size
        if size > MAX_FILE_BYTES:
            raise SceneFileError(path, f"the file is {size / 2**20:,.0f} MiB; scene files "
                                 f"are limited to {MAX_FILE_BYTES / 2**20:,.0f} MiB "
                                 "(build larger networks in Python)")
        try:
            require(Estimate({"parse": size * PARSE_BYTES_PER_BYTE.get(suffix, 48)}),
                    "reading the file", "build large networks in Python")
        except SceneError as exc:
            raise SceneFileError(path, str(exc)) from None
        with open(path, "rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)         # (it may have grown since)
        if len(raw) > MAX_FILE_BYTES:
            raise SceneFileError(path, f"the file is over {MAX_FILE_BYTES / 2**20:,.0f} "
                                 "MiB; scene files are limited to that (build larger "
                                 "networks in Python)")
        text = raw.decode("utf-8")
        del raw
    except FileNotFoundError:
        raise SceneFileError(path, "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneFileError(path, f"cannot read: {exc}") from None
    if suffix == ".json":
        try:
            return json.loads(text, object_pairs_hook=_no_duplicates), text, False
        except json.JSONDecodeError as exc:
            raise SceneFileError(path, f"invalid JSON: {exc.msg} (column {exc.colno})",
                                 line=exc.lineno) from None
        except RecursionError:
            raise SceneFileError(path, "invalid JSON: nested too deeply") from None
        except ValueError as exc:
            if "integer string conversion" in str(exc):        # (Python's own advice: not ours)
                raise SceneFileError(path, "invalid JSON: an integer of more than "
                                     f"{sys.get_int_max_str_digits()} digits") from None
            raise SceneFileError(path, f"invalid JSON: {exc}") from None
    if suffix not in (".toml", ""):
        raise SceneFileError(path, f"unknown scene file type '{suffix}': use .toml or .json")
    try:
        return tomllib.loads(text), text, True
    except RecursionError:
        raise SceneFileError(path, "invalid TOML: nested too deeply") from None
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"\(at line (\d+), column (\d+)\)", msg)
        line = int(m.group(1)) if m else None
        raise SceneFileError(path, "invalid TOML: " + re.sub(r"\s*\(at line.*\)$", "", msg)
                             + (f" (column {m.group(2)})" if m else ""), line=line) from None


def scene_from_dict(data, source="<scene>", text=None, toml=False, check=True):
    """Build ``(Scene, settings)`` from already parsed scene-file data."""
    loader = _Loader(source, text, toml)
    scene = loader.build(data)
    settings = loader.settings(data)
    if check:
        try:
            scene.compile()
        except SceneError as exc:
            # point at the first named node the message mentions, if any
            named = [n for n in re.findall(r"node \d+ '([^']*)'", str(exc))
                     if n in loader.node_ids]
            loader.fail(("nodes", named[0]) if named else (), str(exc))
    return scene, settings


def load_scene(path, check=True):
    """Load a TOML (or JSON) scene file.

    Returns ``(scene, settings)``: a :class:`~skfem_peel.Scene` and a dict with
    ``solver`` (keyword arguments for :func:`skfem_peel.solve`), ``output``
    (choices for ``skfem-peel run``), ``title``, ``description`` and ``source``.
    With ``check`` the scene is also compiled, so every error (mechanisms,
    nodes below the substrate, ...) surfaces here.  Raises
    :class:`SceneFileError`.
    """
    data, text, toml = parse(path)
    return scene_from_dict(data, source=str(path), text=text, toml=toml, check=check)
