"""Exceptions raised by skfem-peel.

Every error names the offending item (node, strip, key) so that a user can find
it in the scene without reading a traceback.
"""
from typing import Any


class SceneError(ValueError):
    """A scene is malformed: raised before any solving starts.  The message is
    always one line (line breaks of embedded values are folded)."""

    def __init__(self, message="", *args):
        super().__init__(one_line(message), *args)


class SolveError(RuntimeError):
    """Raised inside a solve; caught by :func:`skfem_peel.solve`, which stops and
    records it in the result's ``status``/``message``."""

    status = "failed"
    stats: Any = None      # the costs of the failed attempt (iterate.Stats), if known

    def __init__(self, message, status=None):
        super().__init__(message)
        if status is not None:
            self.status = status

    def kept(self) -> "SolveError":
        """This error without its traceback, to be kept while the solve goes
        on: the traceback holds the frames of the failed iteration and with
        them its whole working set (iterates, trial steps, the tangent)."""
        self.__traceback__ = None
        self.__context__ = None
        return self


def one_line(message) -> str:
    r"""``message`` as one printable line: line breaks folded into spaces,
    other control characters escaped.

    >>> one_line("a\nb\x1ec")
    'a b\\x1ec'
    """
    text = str(message)
    if text.isprintable():
        return text
    text = " ".join(text.split("\n"))
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def show(value, limit: int = 60) -> str:
    """``repr`` of a value for a one-line message: NumPy scalars and arrays
    as plain Python values (``0.5``, not ``np.float64(0.5)``), cut to
    ``limit`` characters.

    >>> import numpy as np
    >>> show(np.float64(0.5)), show(np.arange(3)), show("x" * 100, 12)
    ('0.5', '[0, 1, 2]', "'xxxxxx[...]")
    """
    if hasattr(value, "tolist") and type(value).__module__ == "numpy":
        try:
            value = value.tolist()
        except Exception:          # pragma: no cover - exotic dtypes
            pass
    r = repr(value)
    return r if len(r) <= limit else r[:limit - 5] + "[...]"
