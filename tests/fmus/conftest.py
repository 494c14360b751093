"""Session fixtures: each FMU is built once per test run (and cached on disk by its build parameters)."""

import subprocess
import sys

import pytest

from rebcosim.fmus.build import build_cached

#: a fast field history for tests: 0 → 0.5 T at 0.05 T/s, at the seed's 18° (docs/design.md §1)
PEEC_TEST_PARAMETERS = {"field_shape": "ramp", "field_peak": 0.5, "field_rate": 0.05}


@pytest.fixture(scope="session")
def peec_fmu_10x45():
    """Path of the PEEC FMU on the CI grid 10 × 45 (docs/design.md §3.1), default parameters."""
    return build_cached("peec", "10x45")


@pytest.fixture(scope="session")
def peec_parameters():
    return dict(PEEC_TEST_PARAMETERS)


@pytest.fixture(scope="session")
def sph_fmu_10x45():
    """Path of the SPH shell FMU on the grid 10 × 45 at the CI resolution dx = 250 µm (default parameters)."""
    return build_cached("sph", "10x45")


@pytest.fixture(scope="session")
def tiny_pair_fmus():
    """(PEEC, SPH) FMUs on a 4 × 9 grid, the shell at dx = 1 mm (4 particles across the width): the cheapest pair
    that still closes the loop, for host-equivalence tests (not physics; the shell is far too coarse)."""
    return build_cached("peec", "4x9"), build_cached("sph", "4x9", {"dx": 1e-3})


def _fmutool_check(path) -> str:
    run = "import sys; from fmu_manipulation_toolbox.cli.fmutool import fmutool; sys.exit(fmutool())"
    proc = subprocess.run(
        [sys.executable, "-c", run, "-input", str(path), "-check"], capture_output=True, text=True, check=False
    )
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log
    return log


@pytest.fixture(scope="session")
def fmutool_check():
    """``fmutool -input PATH -check`` (fmu-manipulation-toolbox: XSD + semantic checks) → its log."""
    return _fmutool_check
