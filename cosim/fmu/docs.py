"""Generate one documentation page per component FMU from its variables.toml.

The page (``components/<folder>/README.md``) comes from the same `ComponentSpec`
as the C variable table and both model descriptions, so what it says about a
variable (value references, units, causality, variability, defaults, ranges,
direct dependencies, the source of each default) cannot differ from the FMUs.
`scara-cosim docs` writes the pages; ``--check`` only reports stale ones.
"""

from __future__ import annotations

import math
from pathlib import Path

from . import codegen
from .spec import COMPONENT_FOLDERS, COMPONENTS_DIR, ComponentSpec, Variable, c_prefix, load_component

__all__ = ["component_page", "page_path", "write_pages", "stale_pages"]

SECTIONS = (("parameter", "Parameters", "set before initialization; fixed afterwards"),
            ("input", "Inputs", "set by the master before each step; held over the step"),
            ("output", "Outputs", "computed by the FMU; connect them to other instances"),
            ("local", "Logged internals", "computed by the FMU; readable, for logs and plots"))


def page_path(folder: str) -> Path:
    return COMPONENTS_DIR / folder / "README.md"


def _cell(text: str) -> str:
    """Markdown table cell: '|' would end the cell (e.g. in |det J|)."""
    return str(text).replace("|", "\\|")


def _number(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    text = repr(float(value))   # the shortest text that reads back as the same double
    return text[:-2] if text.endswith(".0") else text


def _default(v: Variable) -> str:
    if v.start is None:
        return ""
    text = ", ".join(_number(x) for x in v.start)
    text = f"[{text}]" if v.size is not None else text
    if v.display_unit == "deg":
        degrees = ", ".join(_number(round(math.degrees(x), 9)) for x in v.start)
        text += f" ({degrees} deg)"
    return text


INTEGER_UNIT_NOTE = "\\* FMI declares units for real variables only: this integer's unit is documentation."


def _unit(v: Variable) -> str:
    if v.units is None:
        return ""
    distinct = list(dict.fromkeys(v.units))
    text = distinct[0] if len(distinct) == 1 else "[" + ", ".join(v.units) + "]"
    return text if v.type == "Real" else text + "\\*"


def _range(v: Variable) -> str:
    parts = []
    if v.min is not None:
        parts.append(f">= {_number(v.min)}")
    if v.above is not None:
        parts.append(f"> {_number(v.above)}")
    if v.max is not None:
        parts.append(f"<= {_number(v.max)}")
    return ", ".join(parts)


def _references(spec: ComponentSpec, v: Variable) -> tuple[str, str]:
    """FMI names and value references of `v`'s scalars, e.g. ('q[1..3]', '14-16')."""
    scalars = [s for s in spec.scalars if s.field == v.name]
    vrs = [s.value_reference for s in scalars]
    if v.size is None:
        return v.name, str(vrs[0])
    return f"{v.name}[1..{v.size}]", f"{vrs[0]}-{vrs[-1]}"


def _variability(spec: ComponentSpec, v: Variable) -> str:
    return next(s.variability for s in spec.scalars if s.field == v.name)


def _table(spec: ComponentSpec, causality: str) -> list[str]:
    variables = [v for v in spec.variables if v.causality == causality]
    columns = ["name", "value refs", "type", "variability", "unit"]
    columns += {"parameter": ["default", "range", "description", "source"],
                "input": ["start", "range", "description"],
                "output": ["depends directly on", "description"],
                "local": ["description"]}[causality]
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for v in variables:
        name, vrs = _references(spec, v)
        types = f"{v.type} / {codegen.FMI3_TYPES[v.type]}" if v.type != "Boolean" else "Boolean"
        row = [f"`{name}`", vrs, types, _variability(spec, v), _unit(v)]
        if causality == "parameter":
            row += [_default(v), _range(v), v.description, v.source or ""]
        elif causality == "input":
            row += [_default(v), _range(v), v.description]
        elif causality == "output":
            row += [", ".join(f"`{d}`" for d in v.depends_on) or "none (state only)", v.description]
        else:
            row += [v.description]
        lines.append("| " + " | ".join(_cell(c) for c in row) + " |")
    return lines


def _named_values(spec: ComponentSpec) -> list[str]:
    """The section listing each enumerated parameter's values with their C and Python names."""
    enumerated = [v for v in spec.variables if v.values]
    if not enumerated:
        return []
    out = ["## Named values", "",
           "Enumerated parameters: the integer the FMU takes, its name, the constant model.c uses",
           "(generated into `variables.h`) and the Python name (`cosim.fmu_spec.parameter_enum"
           f'("{spec.folder.name}", name)`, an `enum.IntEnum`).', "",
           "| parameter | value | name | C constant | Python |", "|---|---|---|---|---|"]
    for v in enumerated:
        python = spec.enum(v.name).__name__
        for i, name in enumerate(v.values):
            out.append(f"| `{v.name}` | {i} | {name} | `{c_prefix(spec.name)}_{v.name.upper()}_{name.upper()}` "
                       f"| `{python}.{name.upper()}` |")
    return out + [""]


def component_page(spec: ComponentSpec) -> str:
    """The Markdown page of one component."""
    folder = spec.folder.name
    out = [f"# {spec.name} FMU", "",
           "<!-- Generated from variables.toml by `scara-cosim docs`: do not edit. -->", "",
           spec.description, "",
           "| | FMI 2.0 | FMI 3.0 |", "|---|---|---|",
           f"| file (`scara-cosim build`) | `fmus/{spec.name}.fmu` | `fmus/fmi3/{spec.name}.fmu` |",
           f"| binary | `binaries/linux64/{spec.name}.so` | `binaries/x86_64-linux/{spec.name}.so` |",
           f"| guid / instantiationToken | `{codegen.instantiation_token(spec)}` | the same |",
           "| interface | co-simulation | co-simulation, no event mode |",
           "| types | Real, Integer, Boolean | Float64, Int32, Boolean |", "",
           "Every variable is a scalar with the same value reference in both versions (arrays are",
           "indexed scalars `x[1]`, `x[2]`, ...); FMI 3.0 adds the independent variable `time`",
           "at value reference 0. Setting a value outside its range, or a non-finite one, is",
           "refused with an error naming the variable; outputs are checked to be finite.",
           f"Source: `components/{folder}/variables.toml` (declaration), `model.c` (equations),",
           "`config.h` (model data). Sources of defaults: *paper* = the paper's value;",
           "*inferred* = not in the paper, fixed by the spec; *spec* = fixed by the spec's rules;",
           "*option* = a feature switch whose default reproduces the paper.", "",
           "The model's initialization (`model_initialize`) may run more than once: whenever outputs",
           "are read in initialization mode after a change, on leaving initialization, and again after",
           "a reset. It derives the initial state from the parameters alone, so repeating it changes",
           "nothing. With debug logging on (`loggingOn`, or `fmi2SetDebugLogging` / `fmi3SetDebugLogging`",
           "with no categories or with `logEvents`) the FMU reports notable events, such as a reset,",
           "in category `logEvents`; errors and warnings are reported whatever the setting.", ""]
    for causality, title, note in SECTIONS:
        variables = [v for v in spec.variables if v.causality == causality]
        if variables:
            out += [f"## {title}", "", f"{note[0].upper()}{note[1:]}.", ""] + _table(spec, causality) + [""]
            if any(v.type != "Real" and v.units for v in variables):
                out += [INTEGER_UNIT_NOTE, ""]
            if causality == "parameter":
                out += _named_values(spec)
    return "\n".join(out)


def _pages() -> dict[Path, str]:
    return {page_path(f): component_page(load_component(COMPONENTS_DIR / f)) for f in COMPONENT_FOLDERS}


def stale_pages() -> list[Path]:
    """Pages whose committed text differs from what variables.toml generates now."""
    return [p for p, text in _pages().items() if not p.is_file() or p.read_text() != text]


def write_pages() -> list[Path]:
    """(Re)write every component page; returns the pages that changed."""
    changed = []
    for path, text in _pages().items():
        if not path.is_file() or path.read_text() != text:
            path.write_text(text)
            changed.append(path)
    return changed
