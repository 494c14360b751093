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
    """Write the FMI 2.0 ModelStructure pythonfmu leaves out (docs/theory/coupling.md §5.4): for each output, the inputs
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
    """CORE's linear test units (rebcosim.master.oscillator_units), built once per session: mass, coupled, algebraic."""
    from rebcosim.master.oscillator_units import KINDS, build_test_fmu

    out = tmp_path_factory.mktemp("core_fmus")
    return {kind: build_test_fmu(kind, out) for kind in KINDS}


NATIVE = Path(__file__).resolve().parent / "native"
PROBE_GUID = "{rebcosim-probe-1}"
#: the Probe FMU's variables (tests/master/native/probe_fmu.c): name, type, valueReference, causality, attributes
PROBE_VARIABLES = (
    ("x", "Real", 0, "output", {"start": "0"}),
    ("u", "Real", 1, "input", {"start": "0"}),
    ("y", "Real", 2, "output", {"start": "0"}),
    ("t_end", "Real", 3, "parameter", {"start": "1e300", "unit": "s"}),
    ("g", "Real", 4, "parameter", {"start": "9.81", "unit": "m/s2", "min": "0", "max": "100"}),
    ("discard_at", "Real", 5, "parameter", {"start": "1e300", "unit": "s"}),
    ("T_cold", "Real", 6, "parameter", {"start": "0", "unit": "degC"}),
    ("fatal_at", "Real", 7, "parameter", {"start": "1e300", "unit": "s"}),
    ("n", "Integer", 0, "output", {"start": "0"}),
    ("k", "Integer", 1, "input", {"start": "0"}),
    ("k_out", "Integer", 2, "output", {"start": "0"}),
    ("fail_init", "Integer", 3, "parameter", {"start": "0", "min": "0", "max": "2"}),
    ("mode", "Enumeration", 10, "output", {"start": "1", "declaredType": "Mode"}),
    ("mode_in", "Enumeration", 11, "input", {"start": "1", "declaredType": "Mode"}),
    ("mode_out", "Enumeration", 12, "output", {"start": "1", "declaredType": "Mode"}),
    ("b", "Boolean", 0, "output", {"start": "false"}),
    ("b_in", "Boolean", 1, "input", {"start": "false"}),
    ("b_out", "Boolean", 2, "output", {"start": "false"}),
    ("b_not", "Boolean", 3, "output", {"start": "true"}),
    ("label", "String", 0, "output", {"start": "step 0"}),
    ("s_in", "String", 1, "input", {"start": "a"}),
    ("s_out", "String", 2, "output", {"start": "a"}),
)


def probe_model_description(guid: str = PROBE_GUID, identifier: str = "Probe", rollback: bool = True) -> str:
    """modelDescription.xml of the Probe FMU; every output is a state (no direct feedthrough). ``rollback``:
    whether it declares canGetAndSetFMUstate (and canSerializeFMUstate)."""
    can = "true" if rollback else "false"
    variables, outputs = [], []
    for index, (name, kind, vr, causality, attributes) in enumerate(PROBE_VARIABLES, start=1):
        extra = {"parameter": ' variability="fixed"', "output": ' initial="exact"'}.get(causality, "")
        if kind != "Real" and causality != "parameter":
            extra += ' variability="discrete"'
        type_attrs = " ".join(f'{k}="{v}"' for k, v in attributes.items())
        variables.append(
            f'<ScalarVariable name="{name}" valueReference="{vr}" causality="{causality}"{extra}>'
            f"<{kind} {type_attrs}/></ScalarVariable>"
        )
        if causality == "output":
            outputs.append(f'<Unknown index="{index}" dependencies=""/>')
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<fmiModelDescription fmiVersion="2.0" modelName="Probe" guid="{guid}" '
        'variableNamingConvention="structured" generationTool="rebcosim tests">'
        f'<CoSimulation modelIdentifier="{identifier}" canHandleVariableCommunicationStepSize="true" '
        f'canGetAndSetFMUstate="{can}" canSerializeFMUstate="{can}"/>'
        '<UnitDefinitions><Unit name="s"><BaseUnit s="1"/></Unit>'
        '<Unit name="m/s2"><BaseUnit m="1" s="-2"/></Unit>'
        '<Unit name="degC"><BaseUnit K="1" offset="273.15"/></Unit></UnitDefinitions>'
        '<TypeDefinitions><SimpleType name="Mode"><Enumeration><Item name="off" value="1"/>'
        '<Item name="slow" value="2"/><Item name="fast" value="3"/></Enumeration></SimpleType></TypeDefinitions>'
        '<LogCategories><Category name="logStatusError"/><Category name="logStatusWarning"/>'
        '<Category name="logEvents"/></LogCategories>'
        f"<ModelVariables>{''.join(variables)}</ModelVariables>"
        f"<ModelStructure><Outputs>{''.join(outputs)}</Outputs></ModelStructure>"
        "</fmiModelDescription>"
    )


def compile_probe(out_dir: Path, guid: str = PROBE_GUID) -> Path:
    """Compile tests/master/native/probe_fmu.c into a shared library with ``cc`` (skips the test without it);
    ``guid``: the GUID it accepts in fmi2Instantiate."""
    import shutil
    import subprocess

    import fmpy

    if shutil.which("cc") is None:
        from system_requirements import skip_or_require

        skip_or_require("no C compiler (cc) on PATH, so the native Probe FMU cannot be built: `apt-get install gcc`")
    out_dir.mkdir(parents=True, exist_ok=True)
    lib = out_dir / "Probe.so"
    include = Path(fmpy.__file__).parent / "c-code"
    define = f'-DPROBE_GUID="{guid}"'
    subprocess.run(
        ["cc", "-O1", "-shared", "-fPIC", define, f"-I{include}", str(NATIVE / "probe_fmu.c"), "-o", str(lib)],
        check=True,
        capture_output=True,
    )
    return lib


@pytest.fixture(scope="session")
def probe_fmu(tmp_path_factory):
    """Build a Probe FMU: ``probe_fmu(name, guid=…, identifier=…, binary=…, members={…})`` → path.

    ``binary``: the compiled library (default), ``None`` (no linux64 binary), bytes written in its place, or
    ``"own"``: a library compiled to accept ``guid`` (another FMU than the default Probe, by its GUID);
    ``identifier``: the modelIdentifier the description declares (the binary stays ``Probe.so``);
    ``members``: extra zip members, name → bytes; ``rollback``: whether it declares canGetAndSetFMUstate.
    ``probe_fmu.library`` is the compiled library.
    """
    out = tmp_path_factory.mktemp("probe")
    lib = compile_probe(out)

    def build(name="Probe", guid=PROBE_GUID, identifier="Probe", binary=lib, members=None, rollback=True) -> Path:
        path = out / f"{name}.fmu"
        if binary == "own":
            binary = compile_probe(out / f"lib-{name}", guid)
        with zipfile.ZipFile(path, "w") as archive:
            archive.writestr("modelDescription.xml", probe_model_description(guid, identifier, rollback))
            if isinstance(binary, Path):
                archive.write(binary, "binaries/linux64/Probe.so")
            elif binary is not None:
                archive.writestr("binaries/linux64/Probe.so", binary)
            for member, data in (members or {}).items():
                archive.writestr(member, data)
        return path

    build.library = lib
    return build
