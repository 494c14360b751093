"""Shared pytest configuration: numba compiles into a persistent cache, plots never open a window, tests that need a
system library skip where it is missing (unless ``REBCOSIM_REQUIRE_SYSTEM_LIBS`` is set, as .ci/run does), and the
test process leaves without the interpreter's teardown (see ``_leave_without_teardown``)."""

import atexit
import importlib
import os
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # tests/system_requirements.py for every conftest

from system_requirements import skip_or_require  # noqa: E402

os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
os.environ.setdefault("MPLBACKEND", "Agg")


def _needs_system_library(module: str, library: str, install: str) -> None:
    """Import ``module``; skip the test, saying how to install ``library``, where the module or its library is
    missing, or fail where ``REBCOSIM_REQUIRE_SYSTEM_LIBS`` requires them."""
    try:
        importlib.import_module(module)
        return
    except ImportError as exc:
        reason = f'{module} is not installed ({exc}); `pip install -e ".[test]"` installs it'
    except OSError as exc:  # the module is there, a shared library it loads is not
        reason = f"{module} cannot load the system library {library} ({exc}); install it: `{install}`"
    skip_or_require(reason)


@pytest.fixture(scope="session")  # session: checked before the module fixtures that build FMUs
def ecospy_loads():
    """For tests that run ecos: ecospy's library needs Debian's libtbb12, which pip cannot install."""
    _needs_system_library("ecospy", "libtbb.so.12", "apt-get install libtbb12")


_SESSION: list = []


def pytest_sessionfinish(session, exitstatus):
    _SESSION[:] = [session]


def _leave_without_teardown() -> None:
    """Exit with pytest's status once its report is written, skipping module clean-up, the final garbage collection
    and the C libraries' exit handlers. The process loads FMUs with pythonfmu's own binary (the baselines of
    tests/fmus/test_shim.py and test_rollback.py), whose library destructor corrupts the heap at exit
    (rebcosim.master.cli.console says how), turning a green run into exit 134. Registered at import,
    before pytest's own handlers, so it runs after them. ``REBCOSIM_FULL_TEARDOWN=1`` keeps the normal exit."""
    if _SESSION and not os.environ.get("REBCOSIM_FULL_TEARDOWN"):  # set it to investigate the teardown crashes
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(int(_SESSION[0].exitstatus))


atexit.register(_leave_without_teardown)
