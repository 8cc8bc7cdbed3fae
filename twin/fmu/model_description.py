"""``modelDescription.xml`` for FMI 2.0 Co-Simulation, from the variable table."""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

from twin_cosim.twin.fmu.locations import C_SOURCES, MODEL_IDENTIFIER
from twin_cosim.twin.fmu.variables import UNITS, Variable


def _xml_value(type_: str, value: float | int | bool) -> str:
    if type_ == "Boolean":
        return "true" if value else "false"
    if type_ == "Integer":
        return str(int(value))
    return repr(float(value))


def model_description(variables: list[Variable], guid: str, description: str = "") -> str:
    """modelDescription.xml for FMI 2.0 Co-Simulation."""
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<fmiModelDescription",
        '  fmiVersion="2.0"',
        f'  modelName="{MODEL_IDENTIFIER}"',
        f'  guid="{guid}"',
        f"  description={quoteattr(description)}",
        '  generationTool="twin-cosim twin/fmu/model_description.py"',
        '  variableNamingConvention="structured"',
        '  numberOfEventIndicators="0">',
        f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}"',
        '    canHandleVariableCommunicationStepSize="true"',
        '    canGetAndSetFMUstate="true"',
        '    canSerializeFMUstate="true"',
        '    canInterpolateInputs="false"',
        '    providesDirectionalDerivative="false">',
        "    <SourceFiles>",
        *[f'      <File name="{s}"/>' for s in C_SOURCES],
        "    </SourceFiles>",
        "  </CoSimulation>",
        "  <UnitDefinitions>",
        *[f'    <Unit name="{u}"/>' for u in UNITS],
        "  </UnitDefinitions>",
        "  <LogCategories>",
        '    <Category name="logStatusWarning"/>',
        '    <Category name="logStatusError"/>',
        '    <Category name="logAll"/>',
        "  </LogCategories>",
        '  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.002"/>',
        "  <ModelVariables>",
    ]
    outputs = []
    for vr, v in enumerate(variables):
        index = vr + 1
        attrs = [
            f'name="{v.name}"',
            f'valueReference="{vr}"',
            f"description={quoteattr(v.description)}",
        ]
        attrs.append(f'causality="{v.causality}"')
        if v.causality == "parameter":
            attrs.append('variability="fixed"')
        elif v.type == "Real":
            attrs.append('variability="continuous"')
        else:
            attrs.append('variability="discrete"')
        if v.causality == "output":
            attrs.append('initial="calculated"')
            outputs.append(index)
        elif v.causality == "parameter":
            attrs.append('initial="exact"')
        type_attrs = []
        if v.unit:
            type_attrs.append(f'unit="{v.unit}"')
        if v.min is not None:
            type_attrs.append(f'min="{_xml_value(v.type, v.min)}"')
        if v.max is not None:
            type_attrs.append(f'max="{_xml_value(v.type, v.max)}"')
        if v.start is not None and v.causality != "output":
            type_attrs.append(f'start="{_xml_value(v.type, v.start)}"')
        out.append(f"    <ScalarVariable {' '.join(attrs)}>")
        out.append(f"      <{v.type} {' '.join(type_attrs)}/>".replace(" />", "/>"))
        out.append("    </ScalarVariable>")
    out += [
        "  </ModelVariables>",
        "  <ModelStructure>",
        "    <Outputs>",
        # No direct feedthrough: outputs change only in doStep.
        *[f'      <Unknown index="{i}" dependencies=""/>' for i in outputs],
        "    </Outputs>",
        "    <InitialUnknowns>",
        *[f'      <Unknown index="{i}"/>' for i in outputs],
        "    </InitialUnknowns>",
        "  </ModelStructure>",
        "</fmiModelDescription>",
        "",
    ]
    return "\n".join(out)
