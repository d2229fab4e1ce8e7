"""Every ``>>>`` example in the library runs."""

import doctest
import importlib
import pkgutil
from pathlib import Path

import pytest

import elastography
import fem
import planner
import sampling
import surrogate
import validation

PACKAGES = (fem, sampling, surrogate, planner, elastography, validation)
MODULES = sorted(
    [p.__name__ for p in PACKAGES]
    + [m.name for pkg in PACKAGES for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")]
)
ROOT = Path(__file__).resolve().parents[1]
DOCS = ["README.md"] + sorted(f"docs/{p.name}" for p in (ROOT / "docs").glob("*.md"))


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name):
    module = importlib.import_module(name)
    failures, _ = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert failures == 0


@pytest.mark.parametrize("name", DOCS)
def test_docs_examples(name, tmp_path, monkeypatch):
    """The ``>>>`` examples of the README and docs/ (the Python quick start above all) run as written, from an
    empty directory."""
    monkeypatch.chdir(tmp_path)
    path = ROOT / name
    failures, _ = doctest.testfile(str(path), module_relative=False, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert failures == 0
