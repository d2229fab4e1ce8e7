"""Every ``>>>`` example in the library runs."""

import doctest
import importlib
import pkgutil

import pytest

import fem
import sampling
import surrogate

MODULES = sorted(
    m.name for pkg in (fem, sampling, surrogate) for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")
)


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name):
    module = importlib.import_module(name)
    failures, _ = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert failures == 0
