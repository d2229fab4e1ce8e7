"""Every ``>>>`` example in the library runs."""

import doctest
import importlib
import pkgutil

import pytest

import elastography
import fem
import planner
import sampling
import surrogate
import validation

MODULES = sorted(
    m.name for pkg in (fem, sampling, surrogate, planner, elastography, validation) for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")
)


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name):
    module = importlib.import_module(name)
    failures, _ = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert failures == 0
