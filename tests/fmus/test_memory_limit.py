"""A grid or particle spacing whose model would not fit in memory is refused before anything is built."""

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rebcosim.fmus.peec_fmu import PeecFmu
from rebcosim.fmus.slave import MEMORY_LIMIT_VARIABLE, memory_limit
from rebcosim.fmus.sph_fmu import SphFmu
from rebcosim.models.common import TapeGeometry
from rebcosim.models.peec.model import memory_estimate as peec_estimate
from rebcosim.models.sph.shell.model import memory_estimate as shell_estimate

QUICK = Path(__file__).resolve().parents[2] / "scenarios" / "quick.toml"


def _slave(cls, **values):
    slave = cls(instance_name="check", resources=None, grid_shape=(10, 45))
    return slave, {**slave.parameter_values(), **values}


def test_the_limit_is_the_physical_memory_unless_the_variable_sets_it(monkeypatch):
    monkeypatch.delenv(MEMORY_LIMIT_VARIABLE, raising=False)
    assert memory_limit() == (os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "the machine's physical memory")
    monkeypatch.setenv(MEMORY_LIMIT_VARIABLE, "2e9")
    assert memory_limit() == (2_000_000_000, MEMORY_LIMIT_VARIABLE)
    for bad in ("-1", "lots", "inf"):
        monkeypatch.setenv(MEMORY_LIMIT_VARIABLE, bad)
        with pytest.raises(ValueError, match=f"{MEMORY_LIMIT_VARIABLE} = '{bad}': expected a positive number of bytes"):
            memory_limit()


def test_a_400x1800_peec_grid_is_refused_with_the_estimate(monkeypatch):
    monkeypatch.delenv(MEMORY_LIMIT_VARIABLE, raising=False)
    gb = re.escape(f"{peec_estimate(400, 1800) / 1e9:.3g}")  # 31 TB: beyond any machine this runs on
    # check_build is validate's check before the slave (720 000 cells of ports) is instantiated
    with pytest.raises(ValueError, match=rf"^grid = 400x1800: .* would need about {gb} GB, more than the"):
        PeecFmu.check_build(400, 1800, {})


def test_a_1_um_particle_spacing_is_refused_with_the_estimate(monkeypatch):
    monkeypatch.delenv(MEMORY_LIMIT_VARIABLE, raising=False)
    gb = re.escape(f"{shell_estimate(TapeGeometry(), 1e-6) / 1e9:.3g}")  # 233 TB
    pattern = rf"^parameter dx = 1e-06 m: the shell's 45000 × 4000 particles would need about {gb} GB"
    with pytest.raises(ValueError, match=pattern):
        SphFmu.check_build(10, 45, {"dx": 1e-6})
    slave, values = _slave(SphFmu, dx=1e-6)
    with pytest.raises(ValueError, match=pattern):
        slave.validate(values)


@pytest.mark.parametrize(
    "cls, estimate", [(PeecFmu, peec_estimate(10, 45)), (SphFmu, shell_estimate(TapeGeometry(), 250e-6))]
)
def test_the_variable_moves_the_limit(monkeypatch, cls, estimate):
    slave, values = _slave(cls)
    monkeypatch.setenv(MEMORY_LIMIT_VARIABLE, str(estimate - 1))  # one byte short of the estimate: refused
    with pytest.raises(
        ValueError, match=rf"more than the {(estimate - 1) / 1e9:.3g} GB memory limit \({MEMORY_LIMIT_VARIABLE};"
    ):
        slave.validate(values)
    monkeypatch.setenv(MEMORY_LIMIT_VARIABLE, str(estimate))  # exactly the estimate fits
    slave.validate(values)


@pytest.mark.parametrize(
    "override, message",
    [
        ("units.peec.grid=400x1800", "units.peec.grid = 400x1800: the PEEC model's dense 720000 × 720000 matrices"),
        ("units.sph.parameters.dx=1 um", "units.sph.parameters.dx = 1e-06 m: the shell's 45000 × 4000 particles"),
    ],
)
def test_the_cli_refuses_in_seconds_without_building(tmp_path, override, message):
    cache = tmp_path / "fmus"
    env = dict(os.environ, REBCOSIM_FMU_CACHE=str(cache), REBCOSIM_DEBUG="")
    env.pop(MEMORY_LIMIT_VARIABLE, None)
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "rebcosim.master.cli", "run", str(QUICK), "--set", override],
        capture_output=True, text=True, env=env, cwd=tmp_path,
    )  # fmt: skip
    elapsed = time.perf_counter() - start
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and "GB memory limit" in proc.stderr and "Traceback" not in proc.stderr
    assert not cache.exists() or not any(cache.iterdir())  # no FMU was built (or its build started)
    # the interpreter and the imports take ~2 s on an idle machine; building the FMUs takes minutes (235 s for the
    # grid before it ran out of memory), so 30 s separates the two even on a loaded machine
    assert elapsed < 30


def test_a_limit_that_is_not_a_number_is_a_scenario_error(tmp_path, monkeypatch):
    from rebcosim.master.scenario import ScenarioError, load_scenario

    monkeypatch.setenv(MEMORY_LIMIT_VARIABLE, "16 GB")
    monkeypatch.setenv("REBCOSIM_FMU_CACHE", str(tmp_path))
    with pytest.raises(ScenarioError) as info:
        load_scenario(QUICK)
    assert info.value.problems == [f"{QUICK}: {MEMORY_LIMIT_VARIABLE} = '16 GB': expected a positive number of bytes"]
    assert not any(tmp_path.iterdir())  # nothing built
