"""The solver's options: one table of names, kinds, defaults and ranges.

:func:`skfem_peel.solve` checks its arguments with :func:`check`, and the
scene file's ``[solver]`` table is read against the same :data:`OPTIONS`, so a
default or a range is written down once.
"""
import numbers
from dataclasses import dataclass
from typing import Any, Optional, Tuple

from .errors import SceneError, show


@dataclass(frozen=True)
class Option:
    """One solver option: ``kind`` is "int", "float", "str" or "bool";
    ``low`` (with ``low_open``) and ``high`` (exclusive) bound numbers;
    ``choices`` lists the allowed strings; ``optional`` allows None."""
    kind: str
    default: Any
    doc: str
    low: Optional[float] = None
    low_open: bool = False
    high: Optional[float] = None
    choices: Tuple[str, ...] = ()
    optional: bool = False

    def describe(self) -> str:
        """What a valid value is, for an error message."""
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        what = {"int": "an integer", "float": "a number", "bool": "true or false",
                "str": "a string"}[self.kind]
        if self.low is not None:
            what += f" {'>' if self.low_open else '>='} {self.low:g}"
        if self.high is not None:
            what += f" and < {self.high:g}"
        return what


OPTIONS = {
    "increments": Option("int", 100, "equal increments of the load path (with rtol: the "
                         "fewest)", low=1),
    "formulation": Option("str", "paper", "peel criterion: eq. 15 or the energy-consistent "
                          "form", choices=("paper", "consistent")),
    "tol": Option("float", 1e-8, "absolute tolerance on ||R_free||_2 (the paper's 1e-8)",
                  low=0, low_open=True),
    "force_rtol": Option("float", 1e-6, "tolerance relative to the largest member force "
                         "(the smaller of the two applies; 0: absolute only)", low=0,
                         high=1),
    "max_iter": Option("int", 100, "Newton iterations per attempt of an increment", low=1),
    "max_cutbacks": Option("int", 8, "times an increment may be halved", low=0),
    "tension_only": Option("str", "stop", "a member going slack stops the run, or carries "
                           "nothing", choices=("stop", "slack")),
    "substrate": Option("str", "stop", "a free node reaching the rigid substrate stops the "
                        "run, or rests on it (frictionless unilateral contact)",
                        choices=("stop", "contact")),
    "regularization": Option("float", 1e-8, "tangent floor as a fraction of min(EA)/l",
                             low=0),
    "max_step": Option("float", None, "largest nodal move of one Newton correction "
                       "(default: the longest element)", low=0, low_open=True,
                       optional=True),
    "linear_solver": Option("str", "auto", "sparse direct solver",
                            choices=("auto", "qdldl", "superlu")),
    "store": Option("str", "full", "what a Result keeps", choices=("full", "history")),
    "rtol": Option("float", None, "adaptive increments to this error of the force curve",
                   low=0, low_open=True, high=1, optional=True),
}


def check(name: str, value: Any) -> Any:
    """``value`` checked against option ``name`` (ints as int, numbers as
    float); a bad one raises :class:`SceneError` naming the option."""
    opt = OPTIONS[name]
    if value is None:
        if opt.optional:
            return None
        raise SceneError(f"{name} = None: expected {opt.describe()}")
    if opt.kind == "bool":
        if not isinstance(value, bool):
            raise SceneError(f"{name} = {show(value)}: expected true or false")
        return value
    if opt.kind == "str":
        if not isinstance(value, str) or value not in opt.choices:
            raise SceneError(f"{name} = {show(value)}: expected {opt.describe()}")
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SceneError(f"{name} = {show(value)}: expected {opt.describe()}")
    if opt.kind == "int":
        if not isinstance(value, numbers.Integral):
            raise SceneError(f"{name} = {show(value)}: expected {opt.describe()}")
        value = int(value)
    else:
        try:
            value = float(value)
        except OverflowError:
            raise SceneError(f"{name} = {show(value)}: too large for a floating-point "
                             "number") from None
        if value != value or value in (float("inf"), float("-inf")):
            raise SceneError(f"{name} = {show(value)}: expected a finite number")
    if opt.low is not None and (value < opt.low or (opt.low_open and value == opt.low)):
        raise SceneError(f"{name} = {show(value)}: expected {opt.describe()}")
    if opt.high is not None and value >= opt.high:
        raise SceneError(f"{name} = {show(value)}: expected {opt.describe()}")
    return value
