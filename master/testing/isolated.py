"""Run a function in a fresh Python process and bring its result back.

Some FMI hosts (libcosim through libcosimpy, ecos through ecospy) load pythonfmu FMUs into the calling
interpreter and tear them down in C++ destructors after Python has started to finalise. That can crash the
process at exit ("corrupted double-linked list", SIGSEGV) after the work itself succeeded. A test that runs
such a host in its own process keeps the test session alive: the child pickles the result, then leaves with
``os._exit`` so no destructor runs after the result is safe.

>>> call_isolated("math", "hypot", 3.0, 4.0)
5.0
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

_CHILD = """
import importlib, importlib.util, os, pickle, sys, traceback
args_path, result_path = sys.argv[1], sys.argv[2]
with open(args_path, "rb") as f:
    module, function, args, kwargs = pickle.load(f)
try:
    if module.endswith(".py"):  # a file outside the package (e.g. a test helper), loaded by path
        spec = importlib.util.spec_from_file_location("isolated_module", module)
        loaded = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(loaded)
    else:
        loaded = importlib.import_module(module)
    value = (True, getattr(loaded, function)(*args, **kwargs))
except BaseException as exc:
    value = (False, f"{type(exc).__name__}: {exc}\\n{traceback.format_exc()}")
with open(result_path, "wb") as f:
    pickle.dump(value, f)
    f.flush()
    os.fsync(f.fileno())
sys.stdout.flush()
sys.stderr.flush()
os._exit(0)
"""


class IsolatedCallError(RuntimeError):
    """The function raised in the child process, or the child died before returning a result."""


def call_isolated(module: str, function: str, *args, timeout: float = 600.0, **kwargs):
    """Call ``module.function(*args, **kwargs)`` in a new interpreter and return its (picklable) result.

    ``module`` is a dotted module name, or the path of a ``.py`` file to load by path.

    Raises :class:`IsolatedCallError` with the child's traceback if the function raised, or with the
    exit status and stderr if the child died before it wrote a result.
    """
    with tempfile.TemporaryDirectory(prefix="rebcosim-isolated-") as tmp:
        args_path, result_path = Path(tmp) / "args.pkl", Path(tmp) / "result.pkl"
        args_path.write_bytes(pickle.dumps((module, function, args, kwargs)))
        proc = subprocess.run(
            [sys.executable, "-c", _CHILD, str(args_path), str(result_path)],
            capture_output=True,
            text=True,
            timeout=timeout,
            env=dict(os.environ),
        )
        if not result_path.exists():
            raise IsolatedCallError(
                f"{module}.{function} died before returning (exit status {proc.returncode}):\n{proc.stderr[-4000:]}"
            )
        ok, value = pickle.loads(result_path.read_bytes())
    if not ok:
        raise IsolatedCallError(f"{module}.{function} raised in the child process:\n{value}")
    return value
