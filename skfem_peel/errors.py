"""Exceptions raised by skfem-peel.

Every error names the offending item (node, strip, key) so that a user can find
it in the scene without reading a traceback.
"""


class SceneError(ValueError):
    """A scene is malformed: raised before any solving starts."""


class SolveError(RuntimeError):
    """Raised inside a solve; caught by :func:`skfem_peel.solve`, which stops and
    records it in the result's ``status``/``message``."""

    status = "failed"

    def __init__(self, message, status=None):
        super().__init__(message)
        if status is not None:
            self.status = status
