"""Write docs/api.md, the API reference, from the package's own docstrings.

    python docs/make_api.py            # rewrite docs/api.md
    python docs/make_api.py --check    # exit 1 if docs/api.md is out of date

The test suite runs the check, so the page cannot drift from the code; the
doctests in these docstrings run in the suite too (tests/test_doctests.py).
"""
import argparse
import importlib
import inspect
import sys
from pathlib import Path

PAGE = Path(__file__).resolve().parent / "api.md"

#: (module, [names]): what a user imports, in reading order.
SECTIONS = [
    ("Scenes", "skfem_peel.scene", ["Scene", "Strip"]),
    ("Scene files", "skfem_peel.scenefile", ["load_scene"]),
    ("Solving", "skfem_peel.solver", ["solve"]),
    ("Results", "skfem_peel.result", ["Result"]),
    ("Results on disk", "skfem_peel.resultfile", ["load_result"]),
    ("Builders", "skfem_peel.build", ["double_peel", "stalk", "staple_pin", "hierarchy"]),
    ("The compiled model", "skfem_peel.model", ["Model", "compile_scene"]),
    ("Meshes", "skfem_peel.mesh", ["MeshLine3D"]),
    ("scikit-fem forms", "skfem_peel.forms",
     ["basis", "internal_force", "tangent", "return_map", "PeelState", "data", "peel_tangent"]),
    ("Truss kernel", "skfem_peel.truss",
     ["member_state", "MemberState", "internal_forces", "tangent_blocks",
      "peel_tangent_correction"]),
    ("Peel criterion and return map", "skfem_peel.peel",
     ["phi_paper", "phi_consistent", "return_map", "front_kinematics"]),
    ("ParaView and XDMF output", "skfem_peel.vtk",
     ["write_vtk", "write_xdmf", "peel_subdivisions", "read_mesh"]),
    ("Compiled kernels (the fast extra)", "skfem_peel.fast", ["enabled", "mode", "available"]),
    ("Errors", "skfem_peel.errors", ["SceneError", "SolveError"]),
]


def _signature(obj, name):
    """``name(a: T = d, ...) -> R`` with the annotations as written."""
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return name

    def ann(a):
        return a if isinstance(a, str) else inspect.formatannotation(a)
    parts = []
    for p in sig.parameters.values():
        if p.name == "self":
            continue
        s = ("*" if p.kind == p.VAR_POSITIONAL else "**" if p.kind == p.VAR_KEYWORD
             else "") + p.name
        if p.annotation is not p.empty:
            s += f": {ann(p.annotation)}"
        if p.default is not p.empty:
            s += f" = {p.default!r}" if p.annotation is not p.empty else f"={p.default!r}"
        parts.append(s)
    out = f"{name}({', '.join(parts)})"
    if sig.return_annotation is not sig.empty:
        out += f" -> {ann(sig.return_annotation)}"
    return out


def _doc(obj):
    if hasattr(obj, "assemble") and hasattr(obj, "form"):    # a scikit-fem form
        obj = obj.form                                        # the decorated function
    doc = inspect.getdoc(obj) or "(no docstring)"
    return "```\n" + doc.replace("```", "'''") + "\n```\n"


def _members(cls):
    """Public methods and properties defined on the class itself."""
    out = []
    for name, val in cls.__dict__.items():
        if name.startswith("_"):
            continue
        if isinstance(val, property) or inspect.isfunction(val) or isinstance(
                val, (classmethod, staticmethod)):
            out.append(name)
    return out


def render() -> str:
    lines = ["# API reference", "",
             "Generated from the docstrings by `python docs/make_api.py` (the test suite "
             "checks that this page is current).  Equation numbers refer to Özdemir "
             "(2017); see [formulation.md](formulation.md).", ""]
    for title, modname, names in SECTIONS:
        mod = importlib.import_module(modname)
        lines += [f"## {title}: `{modname}`", ""]
        head = (inspect.getdoc(mod) or "").split("\n\n")[0]
        if head:
            lines += [head.replace("\n", " "), ""]
        for name in names:
            obj = getattr(mod, name)
            kind = "class" if inspect.isclass(obj) else (
                "function" if callable(obj) and not hasattr(obj, "assemble") else "form")
            lines += [f"### `{modname}.{name}` ({kind})", "",
                      f"`{_signature(obj, name)}`" if kind != "form" else "", "", _doc(obj)]
            if inspect.isclass(obj):
                for member in _members(obj):
                    val = inspect.getattr_static(obj, member)
                    fn = val.fget if isinstance(val, property) else getattr(obj, member)
                    sig = member if isinstance(val, property) else _signature(fn, member)
                    lines += [f"#### `{name}.{sig}`", "", _doc(fn)]
    text = "\n".join(lines)
    while "\n\n\n" in text:
        text = text.replace("\n\n\n", "\n\n")
    return text.rstrip() + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="only compare with docs/api.md")
    a = p.parse_args(argv)
    text = render()
    if a.check:
        if not PAGE.exists() or PAGE.read_text() != text:
            print(f"{PAGE} is out of date: run python docs/make_api.py", file=sys.stderr)
            return 1
        return 0
    PAGE.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
