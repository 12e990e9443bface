"""Load a component's variable table (components/<name>/variables.toml).

The table is the single declaration of an FMU's variables. `codegen` turns it
into the C struct fields, the C variable table and modelDescription.xml, so the
three can never drift apart. Arrays are declared once (``size = 3``) and become
indexed scalars ``q[1]``, ``q[2]``, ``q[3]`` in FMI, ``double q[3]`` in C.
"""

from __future__ import annotations

import enum
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from ..errors import SpecError

__all__ = ["ScalarVariable", "Variable", "ComponentSpec", "load_component", "parameter_enum", "c_prefix",
           "COMPONENTS_DIR", "IN_CHECKOUT", "COMPONENT_FOLDERS", "SOURCE_KINDS"]

_INSTALLED = Path(__file__).resolve().parents[1] / "components"     # package data of an installed wheel
_CHECKOUT = Path(__file__).resolve().parents[2] / "components"      # the repository's folder
COMPONENTS_DIR = _INSTALLED if _INSTALLED.is_dir() else _CHECKOUT
"""Where the component sources live: the repository's components/ folder in a source checkout (or
an editable install), the copy shipped inside the package by a wheel."""
IN_CHECKOUT = COMPONENTS_DIR == _CHECKOUT
"""True when running from a source checkout, where built FMUs go to the repository's fmus/."""

COMPONENT_FOLDERS = ("plant", "camera", "target", "visual_controller", "compensator")
"""Every component, in the data-flow order of the paper's loop."""

CAUSALITIES = ("parameter", "input", "output", "local")
TYPES = ("Real", "Integer", "Boolean")
ALLOWED_KEYS = {"name", "causality", "type", "size", "start", "unit", "display_unit",
                "description", "source", "min", "max", "above", "depends_on", "values"}
SOURCE_KINDS = ("paper", "inferred", "spec", "option")
"""Where a parameter's default comes from: the paper; a value the spec marks inferred (not in the
paper); a value the spec fixes otherwise (semantics, scenario rules); or an option whose default
reproduces the paper. A `source` is "<kind>: <reason and docs/model.md section>"."""
IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
VALUE_NAME = re.compile(r"^[a-z][a-z0-9_]*$")



@dataclass(frozen=True)
class ScalarVariable:
    """One FMI scalar variable (an element of an array variable, or a scalar)."""

    name: str                 # FMI name, e.g. "q[2]"
    value_reference: int
    field: str                # C struct field, e.g. "q"
    index: int | None         # 0-based element index in the C array, None for a scalar
    type: str                 # Real | Integer | Boolean
    causality: str
    variability: str
    initial: str | None
    start: float | int | bool | None
    unit: str | None
    display_unit: str | None
    description: str
    min: float | None
    max: float | None
    above: float | None       # exclusive lower bound, checked by the FMU on set
    depends_on: tuple[str, ...]


@dataclass(frozen=True)
class Variable:
    """One declared variable: a scalar or an array of `size` elements."""

    name: str
    causality: str
    type: str
    size: int | None
    start: tuple | None
    units: tuple | None
    display_unit: str | None
    description: str
    min: float | None
    max: float | None
    above: float | None
    depends_on: tuple[str, ...]
    source: str | None = None   # parameters only: where the default comes from (SOURCE_KINDS)
    values: tuple[str, ...] | None = None   # enumerated Integer parameters: the name of 0, 1, ...

    @property
    def length(self) -> int:
        return 1 if self.size is None else self.size


@dataclass
class ComponentSpec:
    """A component: its model name, description, folder and variables."""

    name: str
    description: str
    folder: Path
    variables: list[Variable]
    scalars: list[ScalarVariable] = field(default_factory=list)

    def by_causality(self, causality: str) -> list[ScalarVariable]:
        return [s for s in self.scalars if s.causality == causality]

    def variable(self, name: str) -> Variable:
        for v in self.variables:
            if v.name == name:
                return v
        raise KeyError(name)

    def scalar(self, name: str) -> ScalarVariable:
        for s in self.scalars:
            if s.name == name:
                return s
        raise KeyError(name)

    def enum(self, name: str) -> type[enum.IntEnum]:
        """The named values of enumerated parameter `name` as an IntEnum, e.g. Plant's ``mode``
        gives ``PlantMode`` with ``KINEMATIC = 0`` and ``DYNAMIC = 1`` (the C constants are
        ``PLANT_MODE_KINEMATIC`` and ``PLANT_MODE_DYNAMIC``)."""
        v = self.variable(name)
        if v.values is None:
            raise KeyError(f"{self.name}.{name} has no named values")
        title = "".join(part.capitalize() for part in name.split("_"))
        return enum.IntEnum(f"{self.name}{title}", [(n.upper(), i) for i, n in enumerate(v.values)])


def c_prefix(model_name: str) -> str:
    """The prefix of a model's generated C constants: VisualController -> VISUAL_CONTROLLER."""
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", model_name).upper()


def parameter_enum(folder: str, name: str) -> type[enum.IntEnum]:
    """The named values of parameter `name` of component `folder` (a COMPONENT_FOLDERS entry),
    e.g. ``parameter_enum("plant", "mode").DYNAMIC == 1``."""
    return load_component(COMPONENTS_DIR / folder).enum(name)


def _per_element(value, length: int, what: str, where: str) -> tuple:
    if isinstance(value, list):
        if len(value) != length:
            raise SpecError(f"{where}: {what} has {len(value)} entries, size is {length}")
        return tuple(value)
    return (value,) * length


def _variable(raw: dict, where: str) -> Variable:
    unknown = set(raw) - ALLOWED_KEYS
    if unknown:
        raise SpecError(f"{where}: unknown key(s) {sorted(unknown)}")
    name = raw.get("name")
    if not isinstance(name, str) or not IDENTIFIER.match(name):
        raise SpecError(f"{where}: name {name!r} is not a C identifier")
    where = f"{where} ({name})"
    causality = raw.get("causality")
    if causality not in CAUSALITIES:
        raise SpecError(f"{where}: causality {causality!r} is not one of {CAUSALITIES}")
    vtype = raw.get("type", "Real")
    if vtype not in TYPES:
        raise SpecError(f"{where}: type {vtype!r} is not one of {TYPES}")
    size = raw.get("size")
    if size is not None and (not isinstance(size, int) or size < 1):
        raise SpecError(f"{where}: size must be a positive integer")
    length = 1 if size is None else size
    start = raw.get("start")
    if causality in ("parameter", "input"):
        if start is None:
            raise SpecError(f"{where}: a {causality} needs a start value")
        start = _per_element(start, length, "start", where)
        for v in start:
            if vtype == "Real" and not (isinstance(v, (int, float)) and not isinstance(v, bool)
                                        and math.isfinite(v)):
                raise SpecError(f"{where}: start {v!r} is not a finite number")
            if vtype == "Integer" and (not isinstance(v, int) or isinstance(v, bool)):
                raise SpecError(f"{where}: start {v!r} is not an integer")
            if vtype == "Boolean" and not isinstance(v, bool):
                raise SpecError(f"{where}: start {v!r} is not a boolean")
    elif start is not None:
        raise SpecError(f"{where}: an {causality} is calculated and takes no start value")
    units = raw.get("unit")
    units = None if units is None else _per_element(units, length, "unit", where)
    depends_on = tuple(raw.get("depends_on", ()))
    if depends_on and causality != "output":
        raise SpecError(f"{where}: only outputs declare depends_on")
    source = raw.get("source")
    if causality == "parameter":
        kind = source.split(":", 1)[0] if isinstance(source, str) and ": " in source else None
        if kind not in SOURCE_KINDS:
            raise SpecError(f"{where}: a parameter needs source = \"<kind>: <reason>\" with kind one of "
                            f"{SOURCE_KINDS}, got {source!r}")
    elif source is not None:
        raise SpecError(f"{where}: only parameters declare a source (an {causality} has no default)")
    low, high, values = raw.get("min"), raw.get("max"), raw.get("values")
    if values is not None:
        if causality != "parameter" or vtype != "Integer" or size is not None:
            raise SpecError(f"{where}: only scalar Integer parameters declare named values")
        if (not isinstance(values, list) or len(values) < 2
                or not all(isinstance(n, str) and VALUE_NAME.match(n) for n in values)
                or len(set(values)) != len(values) or {"min", "max"} & set(values)):
            raise SpecError(f"{where}: values must list two or more distinct lower-case names "
                            f"(not min or max) for 0, 1, ...; got {values!r}")
        low = 0 if low is None else low
        high = len(values) - 1 if high is None else high
        if low != 0 or high != len(values) - 1 or raw.get("above") is not None:
            raise SpecError(f"{where}: {len(values)} named values need min = 0 and max = {len(values) - 1}")
        if not 0 <= start[0] < len(values):
            raise SpecError(f"{where}: start {start[0]} is not one of the named values 0..{len(values) - 1}")
        values = tuple(values)
    return Variable(name=name, causality=causality, type=vtype, size=size, start=start,
                    units=units, display_unit=raw.get("display_unit"),
                    description=raw.get("description", ""), min=low,
                    max=high, above=raw.get("above"), depends_on=depends_on, source=source, values=values)


def _expand(variables: list[Variable]) -> list[ScalarVariable]:
    scalars = []
    vr = 1
    for v in variables:
        if v.causality == "parameter":
            variability, initial = "fixed", "exact"
        else:
            variability = "continuous" if v.type == "Real" else "discrete"
            initial = "calculated" if v.causality in ("output", "local") else None
        for i in range(v.length):
            scalars.append(ScalarVariable(
                name=v.name if v.size is None else f"{v.name}[{i + 1}]",
                value_reference=vr, field=v.name, index=None if v.size is None else i,
                type=v.type, causality=v.causality, variability=variability, initial=initial,
                start=None if v.start is None else v.start[i],
                unit=None if v.units is None else v.units[i], display_unit=v.display_unit,
                description=v.description, min=v.min, max=v.max, above=v.above,
                depends_on=v.depends_on))
            vr += 1
    return scalars


def load_component(folder: str | Path) -> ComponentSpec:
    """Read and check ``<folder>/variables.toml``; raise SpecError naming the problem."""
    folder = Path(folder)
    path = folder / "variables.toml"
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SpecError(f"{path}: {exc}") from exc
    unknown = set(raw) - {"name", "description", "variables"}
    if unknown:
        raise SpecError(f"{path}: unknown top-level key(s) {sorted(unknown)}")
    name = raw.get("name")
    if not isinstance(name, str) or not IDENTIFIER.match(name):
        raise SpecError(f"{path}: model name {name!r} is not a C identifier")
    variables = [_variable(v, f"{path}: variables[{i}]") for i, v in enumerate(raw.get("variables", []))]
    names = [v.name for v in variables]
    if len(set(names)) != len(names):
        raise SpecError(f"{path}: duplicate variable names")
    inputs = {v.name for v in variables if v.causality == "input"}
    for v in variables:
        for d in v.depends_on:
            if d not in inputs:
                raise SpecError(f"{path}: {v.name} depends on {d!r}, which is not an input")
    spec = ComponentSpec(name=name, description=raw.get("description", ""), folder=folder,
                         variables=variables)
    spec.scalars = _expand(variables)
    return spec
