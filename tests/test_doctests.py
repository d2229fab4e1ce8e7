"""Every ``>>>`` example in the library runs."""

import doctest
import importlib
import pkgutil

import pytest

import fem

MODULES = sorted(m.name for m in pkgutil.walk_packages(fem.__path__, "fem."))


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name):
    module = importlib.import_module(name)
    failures, _ = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert failures == 0
