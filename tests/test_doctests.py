"""The examples in the package's docstrings run (doctests), in every module;
the public API's modules each carry some."""
import doctest
import importlib
import pkgutil

import pytest

import skfem_peel

MODULES = sorted(m.name for m in pkgutil.iter_modules(skfem_peel.__path__, "skfem_peel."))
#: Modules of the public API: each documents itself with examples.
API = {"skfem_peel.scene", "skfem_peel.solver", "skfem_peel.result", "skfem_peel.build",
       "skfem_peel.mesh", "skfem_peel.forms", "skfem_peel.truss", "skfem_peel.scenefile",
       "skfem_peel.errors", "skfem_peel.limits", "skfem_peel.vtk", "skfem_peel.history"}


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    if name.endswith(("render", "cli")):
        pytest.importorskip("pyvista")
    res = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert res.failed == 0, res
    if name in API:
        assert res.attempted > 0, f"{name}: no examples in its docstrings"
