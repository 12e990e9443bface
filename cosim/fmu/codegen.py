"""Generate a component's C variable table and its modelDescription.xml.

Both come from the same `fmu_spec.ComponentSpec`, so the value references, types,
bounds and start values in the binary and in the XML always agree.

Generated files (written into the FMU's sources/ by `build`):

- ``variables.h``: ``MODEL_VARIABLES``, the struct fields that the component's
  hand-written ``config.h`` places in its ``ModelData``, and one ``VR_*`` define
  per scalar; the named values of enumerated parameters (``PLANT_MODE_KINEMATIC``, from
  ``values``) and the bounds of Integer variables (``CAMERA_DELAY_FRAMES_MAX``), so C code names
  modes and sizes arrays from the table instead of repeating literals.
- ``variables.c``: the table the shared FMI layer uses for get/set and range
  checks, and ``model_set_start_values``.
"""

from __future__ import annotations

import hashlib
import uuid
from xml.sax.saxutils import quoteattr

from .. import __version__
from .spec import ComponentSpec, c_prefix

__all__ = ["instantiation_token", "variables_header", "variables_source", "model_description",
           "c_constants", "values_text", "UNITS", "FMI3_TYPES"]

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


def c_constants(spec: ComponentSpec) -> list[tuple[str, int, str]]:
    """(name, value, comment) of the generated C constants: each named value of an enumerated
    parameter, then the min and max of each Integer variable (bounds of the table, not literals)."""
    prefix = c_prefix(spec.name)
    out = []
    for v in spec.variables:
        for i, value in enumerate(v.values or ()):
            out.append((f"{prefix}_{v.name.upper()}_{value.upper()}", i, f"{v.name} = {i}: {value}"))
    for v in spec.variables:
        if v.type == "Integer" and v.values is None:
            for bound, tag in ((v.min, "MIN"), (v.max, "MAX")):
                if bound is not None:
                    out.append((f"{prefix}_{v.name.upper()}_{tag}", int(bound), f"{tag.lower()} of {v.name}"))
    return out


def values_text(values: tuple[str, ...]) -> str:
    """The named values as the model description and the pages list them: '0 = a, 1 = b'."""
    return ", ".join(f"{i} = {name}" for i, name in enumerate(values))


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
    constants = c_constants(spec)
    if constants:
        lines += ["", "/* named values of enumerated parameters and bounds of Integer variables */"]
        width = max(len(name) for name, _, _ in constants)
        lines += [f"#define {name:<{width}} {value} /* {comment} */" for name, value, comment in constants]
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


def _unit_definitions(spec: ComponentSpec, extra: tuple[str, ...] = ()) -> list[str]:
    used = sorted({s.unit for s in spec.scalars if s.unit is not None} | set(extra))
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


LOG_CATEGORIES = [
    '  <LogCategories>',
    '    <Category name="logStatusError" description="errors: bad input, bad parameter, failed step"/>',
    '    <Category name="logStatusWarning" description="warnings, e.g. the damped solve near a singularity"/>',
    '    <Category name="logEvents" description="informational messages (only with debug logging on)"/>',
    "  </LogCategories>"]

FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}


def _description(spec: ComponentSpec, s) -> str:
    """A scalar's description; an enumerated parameter's ends with its named values."""
    v = spec.variable(s.field)
    return s.description if v.values is None else f"{s.description} [values: {values_text(v.values)}]"


def _variable_attrs(spec: ComponentSpec, s) -> list[str]:
    """Name, value reference, description, causality, variability, initial: the same in FMI 2 and 3."""
    attrs = [f'name="{s.name}"', f'valueReference="{s.value_reference}"',
             f"description={quoteattr(_description(spec, s))}", f'causality="{s.causality}"',
             f'variability="{s.variability}"']
    if s.initial:
        attrs.append(f'initial="{s.initial}"')
    return attrs


def _type_attrs(s) -> list[str]:
    """start, unit, displayUnit, min, max of a scalar (FMI 2's type element, FMI 3's variable element)."""
    attrs = []
    if s.start is not None:
        attrs.append(f'start="{_xml_value(s.start)}"')
    if s.unit is not None and s.type == "Real":
        attrs.append(f'unit="{s.unit}"')
        if s.display_unit:
            attrs.append(f'displayUnit="{s.display_unit}"')
    if s.type != "Boolean":
        low = s.min if s.min is not None else s.above
        if low is not None:
            attrs.append(f'min="{_xml_value(int(low) if s.type == "Integer" else low)}"')
        if s.max is not None:
            attrs.append(f'max="{_xml_value(int(s.max) if s.type == "Integer" else s.max)}"')
    return attrs


def _output_dependencies(spec: ComponentSpec) -> list[tuple[object, list[object]]]:
    """Each output scalar with the input scalars it depends on directly (depends_on)."""
    inputs = spec.by_causality("input")
    return [(s, [i for i in inputs if i.field in s.depends_on]) for s in spec.by_causality("output")]


def model_description(spec: ComponentSpec, source_files: list[str], step_size: float = 1e-3,
                      fmi_version: int = 2) -> str:
    """modelDescription.xml (FMI 2.0 or 3.0 co-simulation) for `spec`."""
    if fmi_version == 2:
        return _fmi2_model_description(spec, source_files, step_size)
    if fmi_version == 3:
        return _fmi3_model_description(spec, step_size)
    raise ValueError(f"FMI version {fmi_version!r} is not 2 or 3")


def _fmi2_model_description(spec: ComponentSpec, source_files: list[str], step_size: float) -> str:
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
    out += LOG_CATEGORIES
    out += [f'  <DefaultExperiment startTime="0.0" stepSize="{step_size!r}"/>', "  <ModelVariables>"]
    index = {}
    for i, s in enumerate(spec.scalars, start=1):
        index[s.name] = i
        out.append(f"    <!-- {i} --><ScalarVariable {' '.join(_variable_attrs(spec, s))}>")
        out.append(f"      <{s.type} {' '.join(_type_attrs(s))}/>".replace(" />", "/>"))
        out.append("    </ScalarVariable>")
    out += ["  </ModelVariables>", "  <ModelStructure>"]
    outputs = _output_dependencies(spec)
    if outputs:
        out.append("    <Outputs>")
        for s, deps in outputs:
            out.append(f'      <Unknown index="{index[s.name]}" dependencies="{" ".join(str(index[d.name]) for d in deps)}"/>')
        out.append("    </Outputs>")
        out.append("    <InitialUnknowns>")
        for s, _ in outputs:
            out.append(f'      <Unknown index="{index[s.name]}"/>')
        out.append("    </InitialUnknowns>")
    out += ["  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(out)


def _fmi3_model_description(spec: ComponentSpec, step_size: float) -> str:
    """FMI 3.0: the same scalars and value references as FMI 2.0 plus the independent variable
    `time` at value reference 0; dependencies are listed by value reference."""
    token = instantiation_token(spec)
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<fmiModelDescription fmiVersion="3.0" modelName="{spec.name}" instantiationToken="{token}"',
           f"  description={quoteattr(spec.description)}",
           f'  generationTool="scara-cosim {__version__}" variableNamingConvention="structured">',
           f'  <CoSimulation modelIdentifier="{spec.name}" canHandleVariableCommunicationStepSize="true"',
           '    canGetAndSetFMUState="true" canSerializeFMUState="true" hasEventMode="false"',
           '    providesIntermediateUpdate="false" mightReturnEarlyFromDoStep="false"/>']
    out += _unit_definitions(spec, extra=("s",))
    out += LOG_CATEGORIES
    out += [f'  <DefaultExperiment startTime="0.0" stepSize="{step_size!r}"/>', "  <ModelVariables>",
            '    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"'
            ' description="simulation time" unit="s"/>']
    for s in spec.scalars:
        attrs = _variable_attrs(spec, s) + _type_attrs(s)
        out.append(f"    <{FMI3_TYPES[s.type]} {' '.join(attrs)}/>")
    out += ["  </ModelVariables>", "  <ModelStructure>"]
    outputs = _output_dependencies(spec)
    for s, deps in outputs:
        refs = " ".join(str(d.value_reference) for d in deps)
        out.append(f'    <Output valueReference="{s.value_reference}" dependencies="{refs}"/>')
    for s, _ in outputs:
        out.append(f'    <InitialUnknown valueReference="{s.value_reference}"/>')
    out += ["  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(out)
