"""Export a scenario to an SSP 1.0 archive (System Structure and Parameterization, MAP-SSP 1.0, 2019).

The archive holds ``SystemStructure.ssd`` and the units' FMUs under ``resources/``, so other FMI masters
(libcosim / libcosimpy, ecos, OMSimulator, fmpy's ``simulate_ssp``) run the same system:

- one ``ssd:Component`` per unit (``type="application/x-fmu-sharedlibrary"``, ``source="resources/<unit>.fmu"``)
  with a ``ssd:Connector`` for every connected variable and every bound parameter;
- the unit's scenario parameters as an inline ``ssd:ParameterBinding`` / ``ssv:ParameterSet`` named
  :data:`PARAMETER_SET` (SI values, already converted by the scenario loader); libcosim applies it as it is,
  ecos when asked (``EcosSimulation.init(parameter_set="initialValues")``);
- one ``ssd:Connection`` per scalar: SSP 1.0 has no array connectors, so ``theta[*] → theta[*]`` becomes N
  connections (docs/theory/coupling.md §5.1);
- ``ssd:DefaultExperiment`` with the start and stop time. The macro-step is not part of SSP 1.0 itself; it is
  written as an annotation (``type="org.rebcosim.experiment"``, ``stepSize``) and given to libcosim explicitly.

Only what SSP 1.0 can express is exported: the coupling scheme (Gauss–Seidel, iteration, acceleration) is
this master's and has no SSP counterpart; other tools run the system with their own (Jacobi) algorithm.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
ET.register_namespace("ssd", SSD)
ET.register_namespace("ssc", SSC)
ET.register_namespace("ssv", SSV)

#: name of every unit's inline parameter set; ecos applies a named set only when asked for it
#: (``EcosSimulation.init(parameter_set="initialValues")``); libcosim applies inline sets as they are
PARAMETER_SET = "initialValues"
_SSC_TYPE = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean", "String": "String"}


def _q(ns: str, tag: str) -> str:
    return f"{{{ns}}}{tag}"


def _value_text(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)  # shortest round-trip form: the SSP reader gets the exact double
    return str(value)


def _component(parent, name: str, md, connectors: dict[str, str], parameters: dict) -> None:
    component = ET.SubElement(
        parent,
        _q(SSD, "Component"),
        {"name": name, "type": "application/x-fmu-sharedlibrary", "source": f"resources/{name}.fmu"},
    )
    variables = {v.name: v for v in md.modelVariables}
    element = ET.SubElement(component, _q(SSD, "Connectors"))
    for var_name, kind in connectors.items():
        connector = ET.SubElement(element, _q(SSD, "Connector"), {"name": var_name, "kind": kind})
        ET.SubElement(connector, _q(SSC, _SSC_TYPE[variables[var_name].type]))
    if not parameters:
        return
    bindings = ET.SubElement(component, _q(SSD, "ParameterBindings"))
    binding = ET.SubElement(bindings, _q(SSD, "ParameterBinding"))
    values = ET.SubElement(binding, _q(SSD, "ParameterValues"))
    parameter_set = ET.SubElement(values, _q(SSV, "ParameterSet"), {"version": "1.0", "name": PARAMETER_SET})
    entries = ET.SubElement(parameter_set, _q(SSV, "Parameters"))
    for var_name, value in parameters.items():
        entry = ET.SubElement(entries, _q(SSV, "Parameter"), {"name": var_name})
        ET.SubElement(entry, _q(SSV, _SSC_TYPE[variables[var_name].type]), {"value": _value_text(value)})


def system_structure(resolved) -> bytes:
    """The ``SystemStructure.ssd`` of a :class:`~rebcosim.master.prepare.Prepared` scenario, as UTF-8 XML."""
    model = resolved.model
    root = ET.Element(_q(SSD, "SystemStructureDescription"), {"version": "1.0", "name": resolved.name})
    system = ET.SubElement(root, _q(SSD, "System"), {"name": resolved.name})
    if model.description:
        system.set("description", model.description)
    connectors: dict[str, dict[str, str]] = {name: {} for name in model.units}
    for c in resolved.connections:
        for var in c.source_vars:
            connectors[c.source_unit][var] = "output"
        for var in c.target_vars:
            connectors[c.target_unit][var] = "input"
    elements = ET.SubElement(system, _q(SSD, "Elements"))
    for name in model.units:
        params = resolved.parameters.get(name, {})
        md = resolved.model_descriptions[name]
        causality = {v.name: v.causality for v in md.modelVariables}
        for var in params:
            connectors[name].setdefault(var, "parameter" if causality[var] == "parameter" else "input")
        _component(elements, name, md, connectors[name], params)
    connections = ET.SubElement(system, _q(SSD, "Connections"))
    for c in resolved.connections:
        for s, t in zip(c.source_vars, c.target_vars, strict=True):
            attrs = {"startElement": c.source_unit, "startConnector": s, "endElement": c.target_unit}
            attrs["endConnector"] = t
            ET.SubElement(connections, _q(SSD, "Connection"), attrs)
    if not len(connections):
        system.remove(connections)
    experiment = model.experiment
    default = ET.SubElement(
        root, _q(SSD, "DefaultExperiment"), {"startTime": repr(experiment.start), "stopTime": repr(experiment.stop)}
    )
    annotations = ET.SubElement(default, _q(SSD, "Annotations"))
    annotation = ET.SubElement(annotations, _q(SSC, "Annotation"), {"type": "org.rebcosim.experiment"})
    ET.SubElement(annotation, "experiment", {"stepSize": repr(experiment.step), "scheme": model.scheme.kind})
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def export_ssp(resolved, path: str | Path) -> Path:
    """Write the SSP 1.0 archive of a resolved scenario to ``path`` (``.ssp``); returns the path.

    Parameters
    ----------
    resolved : ResolvedScenario | Prepared — a validated scenario (:func:`rebcosim.master.scenario.load_scenario`),
        prepared here (:func:`rebcosim.master.prepare.prepare`) unless it is already
    path : str | Path — the archive to write; its folder is created
    """
    from .prepare import prepare

    resolved = prepare(resolved)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("SystemStructure.ssd", system_structure(resolved))
        for name, fmu in resolved.fmu_paths.items():
            archive.write(fmu, f"resources/{name}.fmu")
    return path
