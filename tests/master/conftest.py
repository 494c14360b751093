"""Fixtures of the master's tests: small pythonfmu units built once per test session.

``io_fmus`` builds the IO test units of ``tests/master/io_units/`` (vector ports ``theta[1..4]`` and
``F[1..4]``, parameters of every FMI type, state serialised as JSON), used by the scenario, recorder, checkpoint,
SSP and CLI tests.
"""

import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest

IO_UNITS = Path(__file__).resolve().parent / "io_units"


def set_dependencies(fmu: Path, dependencies: dict[str, list[str]]) -> None:
    """Write the FMI 2.0 ModelStructure pythonfmu leaves out (cosim_master.md §3): for each output, the inputs
    it depends on directly (none: a state output, ``initial="exact"``, start 0), and the InitialUnknowns."""
    with zipfile.ZipFile(fmu) as archive:
        entries = {info.filename: archive.read(info.filename) for info in archive.infolist()}
    root = ET.fromstring(entries["modelDescription.xml"])
    variables = root.find("ModelVariables").findall("ScalarVariable")
    index = {v.get("name"): str(i + 1) for i, v in enumerate(variables)}
    structure = root.find("ModelStructure")
    initial = ET.SubElement(structure, "InitialUnknowns")
    for unknown in structure.find("Outputs").findall("Unknown"):
        variable = variables[int(unknown.get("index")) - 1]
        deps = " ".join(index[name] for name in dependencies.get(variable.get("name"), []))
        unknown.set("dependencies", deps)
        if deps:
            ET.SubElement(initial, "Unknown", {"index": unknown.get("index"), "dependencies": deps})
        else:
            variable.set("initial", "exact")
            variable[0].set("start", "0")
    if not len(initial):
        structure.remove(initial)
    entries["modelDescription.xml"] = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    with zipfile.ZipFile(fmu, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, data in entries.items():
            archive.writestr(name, data)


def build_io_fmus(out_dir: Path) -> dict[str, Path]:
    """Build the IO test FMUs into ``out_dir``: {"source": IoVecSource.fmu, "sink": IoVecSink.fmu}.

    The source's outputs are states (no feedthrough); the sink's F[i] depends on theta[i] only.
    """
    from pythonfmu.builder import FmuBuilder

    from rebcosim.fmus.shim import install_shim_if_possible

    paths = {}
    for key, script in (("source", "io_vec_source.py"), ("sink", "io_vec_sink.py")):
        paths[key] = Path(
            FmuBuilder.build_FMU(IO_UNITS / script, dest=out_dir, canGetAndSetFMUstate=True, canSerializeFMUstate=True)
        )
    set_dependencies(paths["source"], {})
    set_dependencies(paths["sink"], {f"F[{i}]": [f"theta[{i}]"] for i in range(1, 5)})
    for key, identifier in (("source", "IoVecSource"), ("sink", "IoVecSink")):
        install_shim_if_possible(paths[key], identifier)  # rebcosim's linux64 binary, as our own FMUs
    return paths


@pytest.fixture(scope="session")
def io_fmus(tmp_path_factory) -> dict[str, Path]:
    return build_io_fmus(tmp_path_factory.mktemp("io_fmus"))


@pytest.fixture(scope="session")
def test_fmus(tmp_path_factory) -> dict[str, Path]:
    """CORE's linear test units (rebcosim.master.testing), built once per session: mass, coupled, algebraic."""
    from rebcosim.master.testing import KINDS, build_test_fmu

    out = tmp_path_factory.mktemp("core_fmus")
    return {kind: build_test_fmu(kind, out) for kind in KINDS}
