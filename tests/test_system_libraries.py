"""The README's test command passes on a machine without the system libraries some tests need: they skip, saying
how to install the library, unless REBCOSIM_REQUIRE_SYSTEM_LIBS (set by .ci/run) makes them fail instead.

The missing library is simulated with a stand-in ``ecospy`` package whose import raises the OSError ecospy raises
where Debian's libtbb12 is absent, so this holds on machines with and without it.
"""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ECOS_TEST = "tests/master/test_ssp.py::test_ecos_runs_the_export_to_our_numbers"
MISSING = "libtbb.so.12: cannot open shared object file: No such file or directory"


def _pytest_without_libtbb(tmp_path, **env) -> subprocess.CompletedProcess:
    fake = tmp_path / "fake" / "ecospy"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text(f"raise OSError({MISSING!r})\n")
    environ = {k: v for k, v in os.environ.items() if k != "REBCOSIM_REQUIRE_SYSTEM_LIBS"}
    environ.update(env, PYTHONPATH=str(fake.parent))
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", ECOS_TEST],
        cwd=ROOT, env=environ, capture_output=True, text=True, timeout=600,
    )  # fmt: skip


def test_a_missing_system_library_skips_with_how_to_install_it(tmp_path):
    proc = _pytest_without_libtbb(tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 skipped" in proc.stdout, proc.stdout
    reason = f"ecospy cannot load the system library libtbb.so.12 ({MISSING}); install it: `apt-get install libtbb12`"
    assert reason in proc.stdout, proc.stdout


def test_ci_requires_the_system_library(tmp_path):
    proc = _pytest_without_libtbb(tmp_path, REBCOSIM_REQUIRE_SYSTEM_LIBS="1")
    assert proc.returncode == 1, proc.stdout + proc.stderr  # a failure in the fixture: pytest reports an error
    assert "1 error" in proc.stdout and "skipped" not in proc.stdout, proc.stdout
    assert "(REBCOSIM_REQUIRE_SYSTEM_LIBS is set: this test must run here)" in proc.stdout, proc.stdout


def test_ci_sets_the_requirement():
    assert "export REBCOSIM_REQUIRE_SYSTEM_LIBS=1" in (ROOT / ".ci" / "run").read_text()
