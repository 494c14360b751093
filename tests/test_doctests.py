"""Every docstring example in the package runs and gives what it says (docs/contributing.md §2)."""

import doctest
import importlib
import pkgutil

import pytest

import rebcosim


def _modules():
    for info in pkgutil.walk_packages(rebcosim.__path__, prefix="rebcosim."):
        if ".tests" in info.name or info.name in ("rebcosim.setup", "rebcosim.conftest"):
            continue
        yield info.name


@pytest.mark.parametrize("name", sorted(_modules()))
def test_docstring_examples(name):
    try:
        module = importlib.import_module(name)
    except ImportError as exc:  # optional dependency of a plotting or benchmark module
        pytest.skip(f"{name}: {exc}")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{result.failed} doctest(s) failed in {name}"
