"""Post-build ModelStructure for pythonfmu FMUs (docs/design.md §6, docs/theory/coupling.md §5.4).

pythonfmu 0.7 writes ``<Outputs>`` without ``dependencies`` and no ``<InitialUnknowns>``. fmpy's validation then
rejects calculated outputs, and OMSimulator reads a missing ``dependencies`` as "depends on every input", which
makes the PEEC ↔ SPH pair look like an algebraic loop. This module rewrites ``<ModelStructure>``:

- every output gets ``dependencies`` (indices of the inputs it depends on; ``""`` for state outputs);
- every output with ``initial`` calculated (the FMI default for outputs) is listed in ``<InitialUnknowns>``
  with the same dependencies (FMI 2.0 spec §2.2.8).

State outputs are registered with ``initial="exact"`` and a start value by the slaves themselves.

>>> xml = (b'<fmiModelDescription fmiVersion="2.0"><ModelVariables>'
...        b'<ScalarVariable name="u" valueReference="0" causality="input"><Real start="0"/></ScalarVariable>'
...        b'<ScalarVariable name="y" valueReference="1" causality="output"><Real/></ScalarVariable>'
...        b'</ModelVariables><ModelStructure/></fmiModelDescription>')
>>> out = rewrite_model_structure(xml, {"y": ["u"]}).decode()
>>> '<Unknown index="2" dependencies="1" dependenciesKind="dependent"' in out, '<InitialUnknowns>' in out
(True, True)
"""

from __future__ import annotations

import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET


def rewrite_model_structure(xml: bytes, dependencies: dict[str, list[str]]) -> bytes:
    """Return ``modelDescription.xml`` with a complete ``<ModelStructure>``.

    xml : bytes — the model description
    dependencies : dict[str, list[str]] — output variable name → names of the inputs it depends on
        (outputs not listed depend on no input)
    """
    root = ET.fromstring(xml)
    variables = root.find("ModelVariables")
    if variables is None:
        raise ValueError("modelDescription.xml has no <ModelVariables>")
    index_of: dict[str, int] = {}
    outputs: list[tuple[int, ET.Element]] = []
    for index, var in enumerate(variables.findall("ScalarVariable"), start=1):
        index_of[var.get("name")] = index
        if var.get("causality") == "output":
            outputs.append((index, var))
    unknown_names = set(dependencies) - {v.get("name") for _, v in outputs}
    if unknown_names:
        raise ValueError(f"dependencies given for non-outputs: {sorted(unknown_names)[:5]}")

    for old in root.findall("ModelStructure"):
        root.remove(old)
    structure = ET.SubElement(root, "ModelStructure")
    outputs_node = ET.SubElement(structure, "Outputs")
    initial_node = ET.Element("InitialUnknowns")
    for index, var in outputs:
        inputs = dependencies.get(var.get("name"), [])
        try:
            deps = sorted(index_of[name] for name in inputs)
        except KeyError as exc:
            raise ValueError(f"output {var.get('name')} depends on unknown variable {exc.args[0]!r}") from None
        attrib = {
            "index": str(index),
            "dependencies": " ".join(map(str, deps)),
            "dependenciesKind": " ".join(["dependent"] * len(deps)),
        }
        ET.SubElement(outputs_node, "Unknown", attrib)
        if var.get("initial", "calculated") in ("calculated", "approx"):
            ET.SubElement(initial_node, "Unknown", dict(attrib))
    if len(initial_node):
        structure.append(initial_node)
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def rewrite_fmu(fmu_path: str | Path, dependencies: dict[str, list[str]]) -> None:
    """Rewrite the ModelStructure of the ``.fmu`` at ``fmu_path`` in place (see :func:`rewrite_model_structure`)."""
    fmu_path = Path(fmu_path)
    with tempfile.TemporaryDirectory(dir=fmu_path.parent) as tmp:
        rewritten = Path(tmp) / fmu_path.name
        with zipfile.ZipFile(fmu_path) as src, zipfile.ZipFile(rewritten, "w", zipfile.ZIP_DEFLATED) as dst:
            for item in src.infolist():
                data = src.read(item.filename)
                if item.filename == "modelDescription.xml":
                    data = rewrite_model_structure(data, dependencies)
                dst.writestr(item, data)
        shutil.move(str(rewritten), fmu_path)
