"""Export a scenario's whole closed loop as one FMI 2.0 co-simulation FMU.

The FMU is an fmpy container (``fmpy.container_fmu``): a generic runtime that
loads FMUs from its ``resources/`` and, inside each ``doStep``, steps them all
at one fixed internal step, then copies the connections. Its variables:

* every parameter of every instance, named ``instance.parameter``, with the
  scenario's value as start value (so the scenario is baked in, yet tunable);
* every output and logged internal of every instance as an output named
  ``instance.variable`` (``plant.q[1]``, ``visual_controller.e[2]``,
  ``visual_controller.p_hat[3]``, ...).

Connections are copied sorted by the Gauss-Seidel exchange order, which makes
the container run exactly like the Gauss-Seidel master (see _exchange_rank).

A container has a single internal step, so a multi-rate scenario becomes nested
containers: the instances of the slowest rate plus one container holding all the
faster ones, recursively; the inner container steps its own internal step as
many times as fit in the outer one, and its inputs from slower instances are
held meanwhile. Every step must divide every slower one.

fmpy's writer leaves quirks to work around here: connection endpoints must carry
the type ``Float64`` (the runtime's name for FMI 2 Real), the model description
gets no ModelStructure (FMI 2 requires it for the outputs), the runtime reads
value reference 0 as the time (so a ``time`` variable comes first), and the
archive holds a stray partial copy of itself.
"""

from __future__ import annotations

import shutil
import tempfile
import uuid
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from fmpy import read_model_description
from fmpy.container_fmu.cli import create_container_fmu
from fmpy.container_fmu.config import Component as ContainerComponent
from fmpy.container_fmu.config import Configuration
from fmpy.container_fmu.config import Connection as ContainerConnection
from fmpy.model_description import CoSimulation, DefaultExperiment, ModelDescription, ModelVariable, Unknown

from .. import __version__
from ..errors import ConfigError
from ..fmu import build
from ..fmu.model_description import has_feedthrough
from ..system.scenario import Scenario
from ..system.system import NS_PER_S, data_flow_order
from .ssp import value_text

__all__ = ["write_closed_loop_fmu", "rate_levels", "EXPOSED_CAUSALITIES"]

EXPOSED_CAUSALITIES = ("output", "local")
"""What of each instance becomes a container output."""


@dataclass
class _Member:
    """One FMU inside a container: an instance, or a nested container of faster instances."""

    name: str                      # component name in the container
    fmu: Path
    md: ModelDescription
    prefix: str                    # "instance." for an instance; "" for a container (its names carry it)
    values: dict = field(default_factory=dict)   # parameter name -> value to bake in

    def variables(self) -> dict[str, ModelVariable]:
        """Its variables by the name the loop knows them by (``plant.q[1]``)."""
        return {self.prefix + v.name: v for v in self.md.modelVariables if v.name != "time" or self.prefix}


def rate_levels(scenario: Scenario) -> list[tuple[int, list[str]]]:
    """(step in ns, instance names) per distinct step, fastest first; raises ConfigError when a
    step does not divide every slower one (containers nest only that way)."""
    steps = {}
    for inst in scenario.system.instances:
        steps.setdefault(inst.step_ns, []).append(inst.name)
    levels = sorted(steps.items())
    for (fast, fast_names), (slow, slow_names) in zip(levels, levels[1:]):
        if slow % fast:
            raise ConfigError(
                f"scenario {scenario.name}: the closed-loop FMU nests containers by rate, but the step of "
                f"{', '.join(slow_names)} ({slow / NS_PER_S:g} s) is not a multiple of the step of "
                f"{', '.join(fast_names)} ({fast / NS_PER_S:g} s); export it with --ssp instead")
    return levels


def _typed_endpoint(v: ModelVariable) -> ModelVariable:
    """A copy of a connection endpoint with the container runtime's type name."""
    return ModelVariable(name=v.name, valueReference=v.valueReference, type="Float64", causality=v.causality)


def _model_description(scenario: Scenario, name: str, step_s: float, what: str) -> ModelDescription:
    system = scenario.system
    md = ModelDescription(
        fmiVersion="2.0", modelName=name,
        instantiationToken="{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"scara-cosim:{scenario.name}:{name}")) + "}",
        description=f"scara-cosim closed loop: {what}", generationTool=f"scara-cosim {__version__}",
        variableNamingConvention="structured",
        coSimulation=CoSimulation(modelIdentifier="container_fmu", fixedInternalStepSize=step_s,
                                  canHandleVariableCommunicationStepSize=True),
        defaultExperiment=DefaultExperiment(startTime=repr(system.start_ns / NS_PER_S),
                                            stopTime=repr(system.stop_ns / NS_PER_S), stepSize=repr(step_s)))
    # the runtime reserves value reference 0 for the time and maps reference k to its k-th
    # variable entry, so the model description must start with an (unmapped) time variable.
    # A local, not "independent": FMI Library (inside libcosim) rejects an independent one.
    time = ModelVariable(name="time", type="Real", causality="local", variability="continuous",
                         initial="calculated", description="simulation time")
    time.unit = "s"
    md.modelVariables.append(time)
    units = {}
    for inst_md in scenario.model_descriptions.values():
        for u in inst_md.unitDefinitions:
            units.setdefault(u.name, u)
    md.unitDefinitions = list(units.values())
    return md


def _exposed(member: _Member, name: str, v: ModelVariable, driven_inside: set[str]) -> ModelVariable | None:
    """The container variable standing for a member's variable, or None when it stays inside."""
    if v.causality == "parameter":
        cv = ModelVariable(name=name, type=v.type, causality="parameter", variability=v.variability,
                           initial="exact", description=v.description)
        cv.start = value_text(v.type, member.values.get(v.name, v.start))
    elif v.causality in EXPOSED_CAUSALITIES:
        cv = ModelVariable(name=name, type=v.type, causality="output",
                           variability="discrete" if v.variability == "fixed" else v.variability,
                           description=v.description)
    elif v.causality == "input" and name not in driven_inside:
        cv = ModelVariable(name=name, type=v.type, causality="input", variability=v.variability,
                           description=v.description)
        cv.start = value_text(v.type, v.start if v.start is not None else 0.0)
    else:
        return None
    cv.unit = v.unit
    return cv


def _exchange_rank(scenario: Scenario) -> dict[str, int]:
    """Each instance's place in the Gauss-Seidel exchange: feedthrough instances in data-flow
    order, then those without feedthrough (they take their inputs last).

    The runtime copies a container's connections one after the other after each internal
    step, and our FMUs compute outputs from their current inputs when read (also through
    a nested container, which passes reads and writes straight to its components). Copying
    the connections sorted by their target's rank therefore is the Gauss-Seidel exchange,
    at every level of nesting, whatever order the scenario lists them in.
    """
    names = [i.name for i in scenario.system.instances]
    feedthrough = [has_feedthrough(scenario.model_descriptions[n]) for n in names]
    order = data_flow_order(names, feedthrough, [(names.index(c.source), names.index(c.target))
                                                 for c in scenario.system.connections])
    rank = {names[i]: r for r, i in enumerate(order)}
    return {n: rank.get(n, len(order)) for n in names}


def _configuration(scenario: Scenario, name: str, members: list[_Member], step_s: float, what: str,
                   nested: bool) -> Configuration:
    """One container of `members`, wired by every scenario connection with both ends inside it.

    A `nested` container also offers every input of its instances as its own input, even
    those its internal connections drive: the level above copies those connections once
    more at its own communication points, after the slower instances' new values came
    in, so a fast instance never steps on a value computed before them.
    """
    rank = _exchange_rank(scenario)
    connections = sorted(scenario.system.connections, key=lambda c: rank[c.target])
    md = _model_description(scenario, name, step_s, what)
    where = {}
    for m in members:
        for loop_name, v in m.variables().items():
            where[loop_name] = (m, v)
    inside = [(where[f"{c.source}.{c.output}"], where[f"{c.target}.{c.input}"]) for c in connections
              if f"{c.source}.{c.output}" in where and f"{c.target}.{c.input}" in where]
    driven_inside = set() if nested else {dst[0].prefix + dst[1].name for _, dst in inside}
    components, mappings = {}, {}
    for m in members:
        components[m.name] = ContainerComponent(name=m.name, filename=m.fmu, modelDescription=m.md)
        for loop_name, v in m.variables().items():
            cv = _exposed(m, loop_name, v, driven_inside)
            if cv is not None:
                md.modelVariables.append(cv)
                mappings[cv] = [(components[m.name], v)]
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    md.outputs = [Unknown(index=md.modelVariables.index(v) + 1, variable=v, dependencies=[]) for v in outputs]
    md.initialUnknowns = [Unknown(index=md.modelVariables.index(v) + 1, variable=v, dependencies=None)
                          for v in outputs]
    links = [ContainerConnection(startElement=components[src.name], startConnectors=[_typed_endpoint(out)],
                                 endElement=components[dst.name], endConnectors=[_typed_endpoint(inp)])
             for (src, out), (dst, inp) in inside]
    # parallelDoStep=True aborts the process in fmpy 0.3.32's runtime
    return Configuration(parallelDoStep=False, modelDescription=md, components=list(components.values()),
                         connections=links, variableMappings=mappings)


def _write_container(config: Configuration, out: Path, work: Path) -> None:
    unzipped = work / f"{out.stem}-unzipped"
    unzipped.mkdir()   # the writer empties this folder first
    create_container_fmu(config, unzipped, work / f"{out.stem}-raw.fmu")
    with zipfile.ZipFile(work / f"{out.stem}-raw.fmu") as z:
        # fmpy zips the folder it builds the archive in, so the archive holds a stray
        # partial copy of itself, Container.zip: leave it out. The runtime's builds for
        # other platforms go too: the component FMUs inside carry linux64 binaries only.
        def kept(name: str) -> bool:
            return name != "Container.zip" and (not name.startswith("binaries/")
                                                or name.startswith(f"binaries/{build.PLATFORMS[2]}/"))
        entries = {i.filename: z.read(i) for i in z.infolist() if not i.is_dir() and kept(i.filename)}
    # repacked by the build's writer: fixed timestamps, so the same scenario gives the same bytes
    build.write_zip(out, entries)


def write_closed_loop_fmu(scenario: Scenario, out: Path) -> Path:
    """Write the closed loop of `scenario` as one co-simulation FMU at `out`; returns the path.

    Raises ConfigError for steps that cannot nest or a path that cannot be written.
    """
    out = Path(out)
    if out.is_dir():
        raise ConfigError(f"cannot write {out}: it is a folder (give a file name, e.g. {out / scenario.name}.fmu)")
    levels = rate_levels(scenario)
    system = scenario.system
    work = Path(tempfile.mkdtemp(prefix="scara-cosim-container-"))
    try:
        inner: _Member | None = None
        for depth, (step_ns, names) in enumerate(levels):
            members = [_Member(n, Path(scenario.fmu_paths[n]), scenario.model_descriptions[n], f"{n}.",
                               scenario.parameters[n]) for n in names]
            if inner is not None:
                members.append(inner)
            outermost = depth == len(levels) - 1
            name = scenario.name if outermost else f"{scenario.name}_{step_ns // 1000}us"
            what = (f"{scenario.data.get('description', scenario.name)}" if outermost else
                    f"the instances at {step_ns / NS_PER_S:g} s and faster")
            config = _configuration(scenario, name, members, step_ns / NS_PER_S, what, nested=not outermost)
            path = out if outermost else work / f"{name}.fmu"
            _write_container(config, path, work)
            inner = _Member(name, path, read_model_description(str(path)), "")
    except OSError as exc:
        raise ConfigError(f"cannot write {out}: {exc.strerror or exc}") from None
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return out
