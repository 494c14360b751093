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
    and the C libraries' exit handlers. The process loads FMUs with pythonfmu's own binary (the baselines of
    tests/fmus/test_shim.py and test_rollback.py), whose library destructor corrupts the heap at exit
    (rebcosim.master.cli.console says how), turning a green run into exit 134. Registered at import,
    before pytest's own handlers, so it runs after them. ``REBCOSIM_FULL_TEARDOWN=1`` keeps the normal exit."""
    if _SESSION and not os.environ.get("REBCOSIM_FULL_TEARDOWN"):  # set it to investigate the teardown crashes
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(int(_SESSION[0].exitstatus))


atexit.register(_leave_without_teardown)
