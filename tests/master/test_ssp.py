"""SSP 1.0 export (master/ssp.py): the archive validates against the SSP XSD, fmpy's SSD reader gets the
system back, and libcosim (libcosimpy) and ecos (ecospy) load it and run the same system to the same
numbers as our master.

The cross-tool run uses Jacobi with zero-order hold and outputs without direct feedthrough (the IO units'
theta and x are states), where every fixed-step master computes the same sequence (docs/theory/coupling.md §6,
cross-tool): any difference beyond rounding means the export lost a connection or a parameter.
"""

import zipfile

import numpy as np
import pytest
import tomli_w
from fmpy.ssp.ssd import read_ssd

from rebcosim.master.prepare import prepare
from rebcosim.master.recorder import read_results
from rebcosim.master.runner import run_scenario
from rebcosim.master.scenario import load_scenario
from rebcosim.master.ssp import export_ssp
from rebcosim.master.testing.isolated import call_isolated


@pytest.fixture
def resolved(tmp_path, io_fmus):
    doc = {
        "name": "io_ssp",
        "description": "IO units, state outputs only",
        "experiment": {"start": 0.0, "stop": 1.0, "step": 0.1},
        "units": {
            "src": {"fmu": str(io_fmus["source"]), "parameters": {"gain": 0.5, "count": 3, "label": "exported"}},
            "snk": {"fmu": str(io_fmus["sink"]), "parameters": {"tau": 0.25}},
        },
        "connections": ["src.theta[*] -> snk.theta[*]", "snk.x[*] -> src.F[*]"],
        "scheme": {"kind": "jacobi"},
    }
    path = tmp_path / "io_ssp.toml"
    path.write_text(tomli_w.dumps(doc))
    return prepare(load_scenario(path))


def test_export_round_trips_through_fmpys_ssd_reader(tmp_path, resolved):
    archive = export_ssp(resolved, tmp_path / "out" / "io.ssp")
    with zipfile.ZipFile(archive) as z:
        assert sorted(z.namelist()) == ["SystemStructure.ssd", "resources/snk.fmu", "resources/src.fmu"]
    ssd = read_ssd(str(archive), validate=True)  # raises unless the SSD validates against the SSP 1.0 XSD
    assert ssd.version == "1.0" and ssd.system.name == "io_ssp"
    components = {c.name: c for c in ssd.system.elements}
    assert {n: c.source for n, c in components.items()} == {"src": "resources/src.fmu", "snk": "resources/snk.fmu"}
    kinds = {c.name: c.kind for c in components["src"].connectors}
    assert kinds["theta[1]"] == "output" and kinds["F[4]"] == "input" and kinds["gain"] == "parameter"
    # SSP 1.0 has no array connectors: theta[*] -> theta[*] is 4 scalar connections, x[*] -> F[*] 4 more
    pairs = {(c.startElement, c.startConnector, c.endElement, c.endConnector) for c in ssd.system.connections}
    assert len(pairs) == 8
    assert ("src", "theta[3]", "snk", "theta[3]") in pairs and ("snk", "x[2]", "src", "F[2]") in pairs
    (binding,) = components["src"].parameterBindings
    values = {p.name: (p.type, p.value) for p in binding.parameterValues[0].parameters}
    assert values == {"gain": ("Real", "0.5"), "count": ("Integer", "3"), "label": ("String", "exported")}


def test_libcosim_runs_the_export_to_our_numbers(tmp_path, resolved):
    pytest.importorskip("libcosimpy.CosimExecution", reason="libcosimpy is not installed")
    archive = export_ssp(resolved, tmp_path / "io.ssp")
    ours = read_results(run_scenario(resolved, out_dir=tmp_path / "run", quiet=True).results)

    # libcosim runs in its own process: its C++ teardown of pythonfmu slaves can crash at interpreter exit
    # after the run itself succeeded (master/testing/isolated.py), which must not take the test session down
    names = {"src": [f"theta[{i}]" for i in range(1, 5)], "snk": [f"x[{i}]" for i in range(1, 5)]}
    experiment = resolved.model.experiment
    last = call_isolated(
        "rebcosim.master.testing.hosts", "libcosim_last_values", str(archive), experiment.step, experiment.stop, names
    )

    # the sequences are the same arithmetic; libcosim's step (1e8 ns → s) may differ from 0.1 by an ulp,
    # so allow a few ulps of the O(1) values over 10 contractive steps
    np.testing.assert_allclose(last["src"], ours["outputs"]["src.theta"][-1], rtol=1e-13, atol=0)
    np.testing.assert_allclose(last["snk"], ours["outputs"]["snk.x"][-1], rtol=1e-13, atol=0)
    # the comparison can tell a lost parameter: with the FMU's default gain (1.0) our theta differs at O(1e-3)
    default_gain = load_scenario(resolved.path, ["units.src.parameters.gain=1.0"])
    other = read_results(run_scenario(default_gain, out_dir=tmp_path / "run1", quiet=True).results)
    assert np.abs(np.array(last["src"]) - other["outputs"]["src.theta"][-1]).max() > 1e-3


def test_ecos_runs_the_export_to_our_numbers(ecospy_loads, tmp_path, resolved):
    from rebcosim.master.ssp import PARAMETER_SET

    archive = export_ssp(resolved, tmp_path / "io.ssp")
    ours = read_results(run_scenario(resolved, out_dir=tmp_path / "run", quiet=True).results)
    names = {"src": [f"theta[{i}]" for i in range(1, 5)], "snk": [f"x[{i}]" for i in range(1, 5)]}
    experiment = resolved.model.experiment
    # in its own process, like libcosim above; ecos applies a named parameter set only when asked
    got = call_isolated(
        "rebcosim.master.testing.hosts",
        "ecos_values",
        str(archive),
        experiment.step,
        experiment.stop,
        names,
        parameter_set=PARAMETER_SET,
    )
    # ecos accumulates t += H in floating point like our driver; same arithmetic to a few ulps (see above)
    np.testing.assert_allclose(got["src"], ours["outputs"]["src.theta"][-1], rtol=1e-13, atol=0)
    np.testing.assert_allclose(got["snk"], ours["outputs"]["snk.x"][-1], rtol=1e-13, atol=0)


def test_cli_export(tmp_path, resolved):
    from rebcosim.master.cli import main

    scenario = resolved.path
    assert main(["export-ssp", str(scenario), "-o", str(tmp_path / "cli.ssp")]) == 0
    assert read_ssd(str(tmp_path / "cli.ssp")).system.name == "io_ssp"
