"""Generate a component's C variable table and its modelDescription.xml.

Both come from the same `fmu_spec.ComponentSpec`, so the value references, types,
bounds and start values in the binary and in the XML always agree.

Generated files (written into the FMU's sources/ by `build`):

- ``variables.h``: ``MODEL_VARIABLES``, the struct fields that the component's
  hand-written ``config.h`` places in its ``ModelData``, and one ``VR_*`` define
  per scalar.
- ``variables.c``: the table the shared FMI layer uses for get/set and range
  checks, and ``model_set_start_values``.
"""

from __future__ import annotations

import hashlib
import uuid
from xml.sax.saxutils import quoteattr

from . import __version__
from .fmu_spec import ComponentSpec

__all__ = ["instantiation_token", "variables_header", "variables_source", "model_description",
           "UNITS"]

# Units used by the components: name -> (SI base-unit exponents, display units).
UNITS = {
    "1": ({}, ()),
    "m": ({"m": 1}, ()),
    "s": ({"s": 1}, ()),
    "rad": ({"rad": 1}, (("deg", 57.29577951308232),)),
    "m/s": ({"m": 1, "s": -1}, ()),
    "rad/s": ({"rad": 1, "s": -1}, (("deg/s", 57.29577951308232),)),
    "m/s2": ({"m": 1, "s": -2}, ()),
    "rad/s2": ({"rad": 1, "s": -2}, ()),
    "1/s": ({"s": -1}, ()),
    "1/m": ({"m": -1}, ()),
    "1/m3": ({"m": -3}, ()),
    "px": ({}, ()),
    "px/s": ({"s": -1}, ()),
    "1/px": ({}, ()),
}

C_TYPES = {"Real": "double", "Integer": "int", "Boolean": "int"}
TYPE_TAGS = {"Real": "VAR_REAL", "Integer": "VAR_INTEGER", "Boolean": "VAR_BOOLEAN"}
CAUSALITY_TAGS = {"parameter": "CAUSALITY_PARAMETER", "input": "CAUSALITY_INPUT",
                  "output": "CAUSALITY_OUTPUT", "local": "CAUSALITY_LOCAL"}


def instantiation_token(spec: ComponentSpec) -> str:
    """A GUID that changes whenever the variable table changes."""
    text = "\n".join(f"{s.value_reference} {s.name} {s.type} {s.causality} {s.start} {s.unit}"
                     for s in spec.scalars)
    digest = hashlib.sha1(f"{spec.name}\n{text}".encode()).digest()
    return "{" + str(uuid.UUID(bytes=digest[:16])) + "}"


def _c_number(value) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int):
        return str(value)
    return repr(float(value))


def variables_header(spec: ComponentSpec) -> str:
    lines = [f"/* Generated from {spec.folder.name}/variables.toml by scara-cosim: do not edit. */",
             "#ifndef VARIABLES_H", "#define VARIABLES_H", "",
             f"#define MODEL_IDENTIFIER {spec.name}",
             f'#define INSTANTIATION_TOKEN "{instantiation_token(spec)}"', "",
             "/* FMI variables, as struct fields of ModelData (see config.h) */",
             "#define MODEL_VARIABLES \\"]
    for v in spec.variables:
        dims = "" if v.size is None else f"[{v.size}]"
        units = "" if v.units is None else " [" + ", ".join(dict.fromkeys(v.units)) + "]"
        comment = f"{v.causality}{units}: {v.description}".replace("*/", "* /")
        lines.append(f"    {C_TYPES[v.type]} {v.name}{dims}; /* {comment} */ \\")
    lines += ["", ""]
    for s in spec.scalars:
        tag = s.name.replace("[", "_").replace("]", "")
        lines.append(f"#define VR_{tag} {s.value_reference}")
    lines += ["", "#endif", ""]
    return "\n".join(lines)


def variables_source(spec: ComponentSpec) -> str:
    lines = [f"/* Generated from {spec.folder.name}/variables.toml by scara-cosim: do not edit. */",
             "#include <stddef.h>", '#include "config.h"', '#include "fmi_model.h"', "",
             "const VariableInfo MODEL_VARIABLE_TABLE[] = {"]
    for s in spec.scalars:
        offset = f"offsetof(ModelData, {s.field})"
        if s.index is not None:
            offset += f" + {s.index} * sizeof({C_TYPES[s.type]})"
        bounds = []
        for bound, kind in ((s.min, "BOUND_INCLUSIVE"), (s.above, "BOUND_EXCLUSIVE")):
            if bound is not None:
                bounds = [kind, _c_number(float(bound))]
                break
        lo = bounds or ["BOUND_NONE", "0.0"]
        hi = ["BOUND_INCLUSIVE", _c_number(float(s.max))] if s.max is not None else ["BOUND_NONE", "0.0"]
        lines.append(f'    {{{s.value_reference}, "{s.name}", {TYPE_TAGS[s.type]}, '
                     f"{CAUSALITY_TAGS[s.causality]}, {offset}, {lo[0]}, {lo[1]}, {hi[0]}, {hi[1]}}},")
    lines += ["};", "", "const size_t MODEL_N_VARIABLES = sizeof(MODEL_VARIABLE_TABLE) / sizeof(MODEL_VARIABLE_TABLE[0]);",
              "", "void model_set_start_values(ModelData *m)", "{"]
    for s in spec.scalars:
        if s.start is not None:
            target = s.field if s.index is None else f"{s.field}[{s.index}]"
            lines.append(f"    m->{target} = {_c_number(s.start)};")
    lines += ["}", ""]
    return "\n".join(lines)


def _xml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    return repr(float(value))


def _unit_definitions(spec: ComponentSpec) -> list[str]:
    used = sorted({s.unit for s in spec.scalars if s.unit is not None})
    unknown = [u for u in used if u not in UNITS]
    if unknown:
        raise ValueError(f"{spec.name}: units {unknown} are not defined in codegen.UNITS")
    lines = ["  <UnitDefinitions>"]
    for name in used:
        base, displays = UNITS[name]
        lines.append(f"    <Unit name={quoteattr(name)}>")
        if base:
            attrs = " ".join(f'{k}="{v}"' for k, v in base.items())
            lines.append(f"      <BaseUnit {attrs}/>")
        for dname, factor in displays:
            lines.append(f'      <DisplayUnit name="{dname}" factor="{factor!r}"/>')
        lines.append("    </Unit>")
    lines.append("  </UnitDefinitions>")
    return lines


def model_description(spec: ComponentSpec, source_files: list[str], step_size: float = 1e-3) -> str:
    """modelDescription.xml (FMI 2.0 co-simulation) for `spec`."""
    token = instantiation_token(spec)
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<fmiModelDescription fmiVersion="2.0" modelName="{spec.name}" guid="{token}"',
           f"  description={quoteattr(spec.description)}",
           f'  generationTool="scara-cosim {__version__}" variableNamingConvention="structured"',
           '  numberOfEventIndicators="0">',
           f'  <CoSimulation modelIdentifier="{spec.name}" canHandleVariableCommunicationStepSize="true"',
           '    canGetAndSetFMUstate="true" canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="true">',
           "    <SourceFiles>"]
    out += [f'      <File name="{f}"/>' for f in source_files]
    out += ["    </SourceFiles>", "  </CoSimulation>"]
    out += _unit_definitions(spec)
    out += ["  <LogCategories>",
            '    <Category name="logStatusError" description="errors: bad input, bad parameter, failed step"/>',
            '    <Category name="logStatusWarning" description="warnings, e.g. the damped solve near a singularity"/>',
            '    <Category name="logEvents" description="informational messages (only with debug logging on)"/>',
            "  </LogCategories>",
            f'  <DefaultExperiment startTime="0.0" stepSize="{step_size!r}"/>',
            "  <ModelVariables>"]
    index = {}
    for i, s in enumerate(spec.scalars, start=1):
        index[s.name] = i
        attrs = [f'name="{s.name}"', f'valueReference="{s.value_reference}"',
                 f"description={quoteattr(s.description)}", f'causality="{s.causality}"',
                 f'variability="{s.variability}"']
        if s.initial:
            attrs.append(f'initial="{s.initial}"')
        type_attrs = []
        if s.start is not None:
            type_attrs.append(f'start="{_xml_value(s.start)}"')
        if s.unit is not None and s.type == "Real":
            type_attrs.append(f'unit="{s.unit}"')
            if s.display_unit:
                type_attrs.append(f'displayUnit="{s.display_unit}"')
        if s.type != "Boolean":
            low = s.min if s.min is not None else s.above
            if low is not None:
                type_attrs.append(f'min="{_xml_value(int(low) if s.type == "Integer" else low)}"')
            if s.max is not None:
                type_attrs.append(f'max="{_xml_value(int(s.max) if s.type == "Integer" else s.max)}"')
        out.append(f"    <!-- {i} --><ScalarVariable {' '.join(attrs)}>")
        out.append(f"      <{s.type} {' '.join(type_attrs)}/>".replace(" />", "/>"))
        out.append("    </ScalarVariable>")
    out += ["  </ModelVariables>", "  <ModelStructure>"]
    outputs = spec.by_causality("output")
    inputs = spec.by_causality("input")
    if outputs:
        out.append("    <Outputs>")
        for s in outputs:
            deps = [str(index[i.name]) for i in inputs if i.field in s.depends_on]
            out.append(f'      <Unknown index="{index[s.name]}" dependencies="{" ".join(deps)}"/>')
        out.append("    </Outputs>")
        out.append("    <InitialUnknowns>")
        for s in outputs:
            out.append(f'      <Unknown index="{index[s.name]}"/>')
        out.append("    </InitialUnknowns>")
    out += ["  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(out)
