"""Export a scenario's whole closed loop as one FMI 2.0 co-simulation FMU.

The FMU is an fmpy container (``fmpy.container_fmu``): a generic runtime that
loads the component FMUs from its ``resources/`` and, inside each ``doStep``,
steps them all at one fixed internal step, Jacobi style: every component
steps, then every connection copies the outputs to the inputs. Its variables:

* every parameter of every instance, named ``instance.parameter``, with the
  scenario's value as start value (so the scenario is baked in, yet tunable);
* every output and logged internal of every instance as an output named
  ``instance.variable`` (``plant.q[1]``, ``visual_controller.e[2]``,
  ``visual_controller.p_hat[3]``, ...).

The container has one internal step, so every instance must step at the base
step; a multi-rate scenario is refused with an error naming the instances.
fmpy's writer leaves quirks to work around here: connection endpoints must
carry the type ``Float64`` (the runtime's name for FMI 2 Real), and the model
description gets no ModelStructure, which FMI 2 requires for the outputs; and the
runtime reads value reference 0 as the time, so a ``time`` variable comes first.
"""

from __future__ import annotations

import shutil
import tempfile
import uuid
import zipfile
from pathlib import Path

from fmpy.container_fmu.config import Component as ContainerComponent
from fmpy.container_fmu.config import Configuration
from fmpy.container_fmu.config import Connection as ContainerConnection
from fmpy.container_fmu.cli import create_container_fmu
from fmpy.model_description import CoSimulation, DefaultExperiment, ModelDescription, ModelVariable, Unknown

from . import __version__, build
from .master import data_flow_order
from .scenario import Scenario
from .slave import has_feedthrough
from .system import NS_PER_S, ConfigError

__all__ = ["write_closed_loop_fmu", "container_configuration", "EXPOSED_CAUSALITIES"]

EXPOSED_CAUSALITIES = ("output", "local")
"""What of each instance becomes a container output (inputs are all driven by connections)."""


def _check_single_rate(scenario: Scenario) -> None:
    system = scenario.system
    slow = [f"{i.name} ({i.step_ns / NS_PER_S:g} s)" for i in system.instances if i.step_ns != system.base_step_ns]
    if slow:
        raise ConfigError(
            f"scenario {scenario.name}: the closed-loop FMU steps every component at one internal step "
            f"({system.base_step_ns / NS_PER_S:g} s), but these instances step slower: {', '.join(slow)}; "
            "export it with --ssp (libcosim and ecos honour per-component steps) or give every instance "
            "the same step")


def _start_text(v: ModelVariable, value) -> str:
    """A start value as model-description text (fmpy writes str(start))."""
    if v.type == "Boolean":
        return "true" if (str(value).lower() in ("true", "1") if isinstance(value, str) else value) else "false"
    if v.type == "Integer":
        return str(int(value))
    return repr(float(value))


def _typed_endpoint(v: ModelVariable) -> ModelVariable:
    """A copy of a connection endpoint with the container runtime's type name."""
    return ModelVariable(name=v.name, valueReference=v.valueReference, type="Float64", causality=v.causality)


def container_configuration(scenario: Scenario, fmu_files: dict[str, Path]) -> Configuration:
    """The container's model description and wiring for `scenario`.

    `fmu_files` maps instance -> the component FMU file to embed (one folder per file
    in the container's resources/, named after the file's stem).
    """
    _check_single_rate(scenario)
    system = scenario.system
    h = system.base_step_ns / NS_PER_S
    md = ModelDescription(
        fmiVersion="2.0", modelName=scenario.name, instantiationToken="{" + str(uuid.uuid5(uuid.NAMESPACE_URL,
                                                                         f"scara-cosim:{scenario.name}")) + "}",
        description=f"scara-cosim closed loop: {scenario.data.get('description', scenario.name)} "
                    f"(all components at {h:g} s, Jacobi)",
        generationTool=f"scara-cosim {__version__}", variableNamingConvention="structured",
        coSimulation=CoSimulation(modelIdentifier="container_fmu", fixedInternalStepSize=h,
                                  canHandleVariableCommunicationStepSize=True),
        defaultExperiment=DefaultExperiment(startTime=repr(system.start_ns / NS_PER_S),
                                            stopTime=repr(system.stop_ns / NS_PER_S), stepSize=repr(h)))
    # the runtime reserves value reference 0 for the time and maps reference k to its k-th
    # variable entry, so the model description must start with an (unmapped) time variable.
    # A local, not "independent": FMI Library (inside libcosim) rejects an independent one.
    md.modelVariables.append(ModelVariable(name="time", type="Real", causality="local", variability="continuous",
                                           initial="calculated", description="simulation time"))
    md.modelVariables[0].unit = "s"
    components, mappings, by_name = [], {}, {}
    for inst in system.instances:
        inst_md = scenario.model_descriptions[inst.name]
        comp = ContainerComponent(name=inst.name, filename=Path(fmu_files[inst.name]), modelDescription=inst_md)
        components.append(comp)
        by_name[inst.name] = (comp, {v.name: v for v in inst_md.modelVariables})
        values = scenario.parameters[inst.name]
        for v in inst_md.modelVariables:
            if v.causality == "parameter":
                start = values.get(v.name, v.start)
                cv = ModelVariable(name=f"{inst.name}.{v.name}", type=v.type, causality="parameter",
                                   variability=v.variability, initial="exact", description=v.description)
                cv.start, cv.unit = _start_text(v, start), v.unit
            elif v.causality in EXPOSED_CAUSALITIES:
                cv = ModelVariable(name=f"{inst.name}.{v.name}", type=v.type, causality="output",
                                   variability=v.variability if v.variability != "fixed" else "discrete",
                                   description=v.description)
                cv.unit = v.unit
            else:
                continue
            md.modelVariables.append(cv)
            mappings[cv] = [(comp, v)]
    md.unitDefinitions = _merged_units(scenario)
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    md.outputs = [Unknown(index=md.modelVariables.index(v) + 1, variable=v, dependencies=[]) for v in outputs]
    md.initialUnknowns = [Unknown(index=md.modelVariables.index(v) + 1, variable=v, dependencies=None)
                          for v in outputs]
    connections = []
    for c in _in_data_flow_order(scenario):
        src, src_vars = by_name[c.source]
        dst, dst_vars = by_name[c.target]
        connections.append(ContainerConnection(startElement=src, startConnectors=[_typed_endpoint(src_vars[c.output])],
                                               endElement=dst, endConnectors=[_typed_endpoint(dst_vars[c.input])]))
    # parallelDoStep=True aborts the process in fmpy 0.3.32's runtime
    return Configuration(parallelDoStep=False, modelDescription=md, components=components,
                         connections=connections, variableMappings=mappings)


def _in_data_flow_order(scenario: Scenario) -> list:
    """The connections sorted by their target's place in the data flow.

    The runtime copies connections one after the other after each internal step, and
    our FMUs compute outputs from their current inputs when read; copying in data-flow
    order therefore propagates a value through a chain of feedthrough instances within
    one pass: the same exchange as the Gauss-Seidel master, whatever order the
    scenario lists its connections in.
    """
    system = scenario.system
    names = [i.name for i in system.instances]
    feedthrough = [has_feedthrough(scenario.model_descriptions[n]) for n in names]
    order = data_flow_order(names, feedthrough,
                            [(names.index(c.source), names.index(c.target)) for c in system.connections])
    rank = {names[i]: r for r, i in enumerate(order)}
    last = len(order)   # instances without feedthrough take their inputs after all others
    return sorted(system.connections, key=lambda c: rank.get(c.target, last))


def _merged_units(scenario: Scenario) -> list:
    units = {}
    for md in scenario.model_descriptions.values():
        for u in md.unitDefinitions:
            units.setdefault(u.name, u)
    return list(units.values())


def write_closed_loop_fmu(scenario: Scenario, out: Path) -> Path:
    """Write the closed loop of `scenario` as one co-simulation FMU at `out`; returns the path.

    Raises ConfigError for a multi-rate scenario or a path that cannot be written.
    """
    out = Path(out)
    if out.is_dir():
        raise ConfigError(f"cannot write {out}: it is a folder (give a file name, e.g. {out / scenario.name}.fmu)")
    config = container_configuration(scenario, scenario.fmu_paths)
    work = Path(tempfile.mkdtemp(prefix="scara-cosim-container-"))
    try:
        (work / "unzipped").mkdir()   # the writer empties this folder first
        create_container_fmu(config, work / "unzipped", work / "closed_loop.fmu")
        with zipfile.ZipFile(work / "closed_loop.fmu") as z:
            # fmpy zips the folder it builds the archive in, so the archive holds a stray
            # partial copy of itself, Container.zip: leave it out
            entries = {i.filename: z.read(i) for i in z.infolist()
                       if not i.is_dir() and i.filename != "Container.zip"}
        # repacked by the build's writer: fixed timestamps, so the same scenario gives the same bytes
        build._write_zip(out, entries)
    except OSError as exc:
        raise ConfigError(f"cannot write {out}: {exc.strerror or exc}") from None
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return out
