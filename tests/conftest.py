"""Shared pytest configuration: numba compiles into a persistent cache, plots never open a window, and the test
process leaves without the interpreter's teardown (see ``_leave_without_teardown``)."""

import atexit
import os
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]

os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
os.environ.setdefault("MPLBACKEND", "Agg")


_SESSION: list = []


def pytest_sessionfinish(session, exitstatus):
    _SESSION[:] = [session]


def _leave_without_teardown() -> None:
    """Exit with pytest's status once its report is written, skipping module clean-up, the final garbage collection
    and the C libraries' exit handlers. The process has run pythonfmu FMUs in this interpreter, and that teardown
    has crashed after passing suites (rebcosim.master.cli.console says how), turning a green run into exit 134/139.
    Registered at import, before pytest's own handlers, so it runs after them."""
    if _SESSION:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(int(_SESSION[0].exitstatus))


atexit.register(_leave_without_teardown)
