"""The master's linear units: pythonfmu FMUs with exact stepping, the units the shipped scenarios/oscillator.toml
runs, and their analytic references.

- :func:`build_test_fmu` — builds (or takes from the on-disk cache) one of the kinds of
  :mod:`~rebcosim.master.oscillator_units.linear_slave`: ``"mass"``, ``"coupled"`` (the two units of the two-mass
  oscillator, docs/theory/coupling.md §1) and ``"algebraic"`` (the 1-DOF algebraic force, §2.4); a scenario
  names them ``build = "oscillator.<kind>"`` (:data:`OSCILLATOR`, registered under the entry-point group
  ``rebcosim.unit_kinds``);
- :mod:`~rebcosim.master.oscillator_units.analytic` — amplification matrices and the formulas of
  docs/theory/coupling.md §2;
- :mod:`~rebcosim.master.oscillator_units.oscillator` — the two-mass oscillator wired as a CoSimulation.

The build runs pythonfmu's ``FmuBuilder`` (the equivalent of ``pythonfmu build -f script.py --handle-state
--serialize-state``) on a copy of the template with the kind, the default parameters and a class name filled
in, then writes the ModelStructure pythonfmu leaves out (docs/theory/coupling.md §5.4): ``dependencies=""`` on state
outputs, the real dependencies of feedthrough outputs, and ``<InitialUnknowns>``. On linux64 the FMU's model binary
is the FMI wrapper registered under the entry-point group ``rebcosim.fmu_binaries`` (rebcosim's own,
``fmus/fmi2_python.c``), where one is installed and can be compiled; otherwise it keeps pythonfmu's. The FMU is
cached under a hash of the template, the kind, the parameters, the pythonfmu version and the wrapper's version.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
import zipfile
from importlib.metadata import entry_points
from pathlib import Path
from xml.etree import ElementTree

from ..errors import ConfigError

TEMPLATE = Path(__file__).resolve().parent / "linear_slave.py"
KINDS = ("mass", "coupled", "algebraic")
_BUILD_VERSION = "2"  # bump when the post-processing changes (2: rebcosim's linux64 binary)


def _spec(kind: str) -> dict:
    from . import linear_slave

    return {**linear_slave.SPECS[kind], "params": {**linear_slave.SPECS[kind]["params"], **linear_slave.COMMON}}


def build_test_fmu(name: str, out_dir: str | Path, *, input_hold: bool = True, **params: float) -> Path:
    """Build the test FMU ``name`` ∈ {"mass", "coupled", "algebraic"} into ``out_dir`` (cached) and return it.

    ``params`` override the default start values of the FMU's parameters (e.g. ``m=1.0, c=1.0, d=0.02``;
    SI units); the master can still set them per instance. ``input_hold=False`` leaves out the ``input_hold``
    parameter: a plain ZOH unit, like FMUs from other tools.
    """
    if name not in KINDS:
        raise ConfigError(f"test FMU {name!r}: must be one of {', '.join(KINDS)}")
    spec = _spec(name)
    unknown = set(params) - set(spec["params"])
    if unknown:
        raise ConfigError(f"test FMU {name!r}: unknown parameter(s) {sorted(unknown)}; has {sorted(spec['params'])}")
    defaults = {key: float(value) for key, value in sorted(params.items())}
    import pythonfmu

    source = TEMPLATE.read_text()
    binary = _linux64_binary()
    wrapper = binary.version if binary is not None else None  # the linux64 binary it carries
    key = json.dumps(
        [source, name, defaults, bool(input_hold), pythonfmu.__version__, _BUILD_VERSION, wrapper], sort_keys=True
    )
    digest = hashlib.sha256(key.encode()).hexdigest()[:12]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"rebcosim_{name}_{digest}.fmu"
    if target.is_file():
        return target
    module = f"rebcosim_test_{name}_{digest}"
    class_name = f"Rebcosim{name.capitalize()}"
    text = re.sub(r'^KIND = "mass".*$', f"KIND = {name!r}", source, count=1, flags=re.M)
    text = re.sub(r"^DEFAULTS = \{\}.*$", f"DEFAULTS = {defaults!r}", text, count=1, flags=re.M)
    text = re.sub(r"^HAS_INPUT_HOLD = True.*$", f"HAS_INPUT_HOLD = {bool(input_hold)!r}", text, count=1, flags=re.M)
    text = text.replace("class LinearTestUnit(Fmi2Slave):", f"class {class_name}(Fmi2Slave):")
    from pythonfmu.builder import FmuBuilder

    with tempfile.TemporaryDirectory(prefix="rebcosim_testfmu_") as tmp:
        script = Path(tmp) / f"{module}.py"
        script.write_text(text)
        built = Path(tmp) / "out" / target.name
        FmuBuilder.build_FMU(script, dest=built, canGetAndSetFMUstate=True, canSerializeFMUstate=True)
        _write_model_structure(built, spec)
        # rebcosim's linux64 binary (fmus/shim.py): pythonfmu's own has reference-counting faults that crash hosts
        if binary is not None:
            binary.install_if_possible(built, class_name)
        partial = target.with_suffix(f".{os.getpid()}.part")
        shutil.copyfile(built, partial)
        os.replace(partial, target)  # atomic: a concurrent build never sees half a file
    return target


def _linux64_binary():
    """The registered linux64 model binary for pythonfmu FMUs (entry-point group ``rebcosim.fmu_binaries``,
    name ``linux64``): an object with ``version`` (a text that changes with its source) and
    ``install_if_possible(fmu_path, model_identifier) -> bool``; None when none is installed."""
    for point in entry_points(group="rebcosim.fmu_binaries", name="linux64"):
        try:
            return point.load()
        except ImportError:
            return None
    return None


class OscillatorKind:
    """The unit kind ``oscillator.<name>`` of the master registry (:mod:`rebcosim.master.registry`)."""

    name = "oscillator"
    spelling = "`oscillator.<name>`"
    takes_variant = True
    takes_grid = False
    default_grid = None

    def check_grid(self, text: str) -> None:
        raise ValueError("the oscillator units take no grid")

    def build(self, variant: str, grid, options: dict, cache_dir: Path) -> Path:
        try:
            return Path(build_test_fmu(variant, cache_dir, **options))
        except (ValueError, TypeError, KeyError) as exc:
            raise ValueError(f"oscillator.{variant}: {exc}") from None


OSCILLATOR = OscillatorKind()


def _write_model_structure(fmu: Path, spec: dict) -> None:
    """Rewrite modelDescription.xml's ModelStructure: Outputs with dependencies, InitialUnknowns."""
    with zipfile.ZipFile(fmu) as z:
        members = {info.filename: z.read(info.filename) for info in z.infolist()}
    root = ElementTree.fromstring(members["modelDescription.xml"])
    variables = root.find("ModelVariables").findall("ScalarVariable")
    index = {v.get("name"): i + 1 for i, v in enumerate(variables)}  # 1-based (FMI 2.0 §2.2.8)
    inputs = " ".join(str(index[n]) for n in spec["inputs"])
    structure = root.find("ModelStructure")
    for child in list(structure):
        structure.remove(child)
    outputs = ElementTree.SubElement(structure, "Outputs")
    initial = ElementTree.SubElement(structure, "InitialUnknowns")
    for name in spec["outputs"]:
        deps = inputs if name in spec["feedthrough"] else ""
        ElementTree.SubElement(outputs, "Unknown", index=str(index[name]), dependencies=deps)
    for name in spec["outputs"]:  # calculated at initialisation; depends on every known (attribute absent)
        ElementTree.SubElement(initial, "Unknown", index=str(index[name]))
    members["modelDescription.xml"] = ElementTree.tostring(root, encoding="UTF-8", xml_declaration=True)
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        for filename, data in members.items():
            z.writestr(filename, data)
