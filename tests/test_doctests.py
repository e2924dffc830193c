"""The examples in the package's docstrings run (doctests)."""
import doctest
import importlib

import pytest

MODULES = ["skfem_peel.errors", "skfem_peel.limits", "skfem_peel.scenefile"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    res = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert res.attempted > 0 and res.failed == 0, res
