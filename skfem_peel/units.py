"""Unit labels of a scene's quantities, from its optional ``[units]`` table.

The solver is unit-free (any consistent set works); units only label plots,
colour bars, ``status.json``, the result file and the ``.vtu`` field data.
No unit is printed where the scene gives none.

>>> label("axial force", "force", {"length": "mm", "force": "N"})
'axial force [N]'
>>> label("Cauchy stress", "stress", {"length": "mm", "force": "N"})
'Cauchy stress [N/mm^2]'
>>> label("peel length", "length", {})
'peel length'
"""
from typing import Dict, Optional

#: What each quantity is made of: (force power, length power).
DIMENSIONS = {"length": (0, 1), "force": (1, 0), "stress": (1, -2),
              "adhesion": (1, -1), "energy": (1, 1)}


def unit(quantity: Optional[str], units: Dict[str, str]) -> str:
    """The unit of ``quantity`` ("length", "force", "stress", "adhesion",
    "energy") from ``units``; "" when a needed unit is not given."""
    if quantity not in DIMENSIONS:
        return ""
    f, l = DIMENSIONS[quantity]
    F, L = units.get("force"), units.get("length")
    if (f and not F) or (l and not L):
        return ""
    num = " ".join(x for x in (F if f else "", L if l > 0 else "") if x)
    if l < 0:
        return f"{num}/{L}" + (f"^{-l}" if l < -1 else "")
    return num


def label(text: str, quantity: Optional[str], units: Dict[str, str]) -> str:
    """``text [unit]``, or ``text`` when the unit is unknown."""
    u = unit(quantity, units or {})
    return f"{text} [{u}]" if u else text


def to_codes(text: str) -> list:
    """A unit name as character codes (VTK field data holds numbers only)."""
    return [ord(c) for c in text]


def from_codes(codes) -> str:
    return "".join(chr(int(c)) for c in codes)
