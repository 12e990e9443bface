"""One FMU instance as the master sees it, on fmpy.

fmpy parses the model description, extracts the FMU and loads the library; the
hot loop then calls the raw FMI 2.0 functions with value-reference and value
arrays allocated once (about half the cost of fmpy's convenience wrappers, see
benchmarks/). Any status worse than fmi2Warning becomes a ComponentError that
carries the FMU's logger messages.
"""

from __future__ import annotations

from ctypes import POINTER, byref, c_double, c_int, c_uint
from typing import Callable

import numpy as np
from fmpy import fmi2
from fmpy.fmi1 import FMICallException
from fmpy.model_description import ModelDescription

from .master import ComponentError

__all__ = ["FMUSlave", "STATUS_NAMES", "has_feedthrough"]

STATUS_NAMES = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]
LEVELS = {0: "info", 1: "warning", 2: "warning", 3: "error", 4: "error", 5: "info"}


def has_feedthrough(md: ModelDescription) -> bool:
    """Does some output depend directly on some input (ModelStructure; no list means it may)?"""
    return any(u.dependencies is None or len(u.dependencies) > 0 for u in md.outputs)


class _Calls:
    """The raw FMI functions of one loaded library, with their C signatures."""

    def __init__(self, slave: fmi2.FMU2Slave):
        f = slave._functions
        self.set_real = f["fmi2SetReal"]
        self.get_real = f["fmi2GetReal"]
        self.get_integer = f["fmi2GetInteger"]
        self.get_boolean = f["fmi2GetBoolean"]
        self.do_step = f["fmi2DoStep"]


class FMUSlave:
    """A `master.Component` backed by an FMI 2.0 co-simulation FMU.

    `unzip_dir` is the extracted FMU (several instances may share one);
    `parameters` maps scalar parameter names to values (see expand_parameters).
    """

    def __init__(self, name: str, md: ModelDescription, unzip_dir: str,
                 parameters: dict[str, float | int | bool], debug_logging: bool = False):
        self.name = name
        self.md = md
        self.unzip_dir = unzip_dir
        self.parameters = dict(parameters)
        self.debug_logging = debug_logging
        self._messages: list[tuple[int, str]] = []
        self._slave: fmi2.FMU2Slave | None = None
        self._instantiated = False
        by_causality = {c: [v for v in md.modelVariables if v.causality == c]
                        for c in ("input", "output", "local", "parameter")}
        self.inputs = [v for v in by_causality["input"] if v.type == "Real"]
        self.outputs = by_causality["output"]
        self.logged = by_causality["input"] + self.outputs + by_causality["local"]
        self.input_names = [v.name for v in self.inputs]
        self.output_names = [v.name for v in self.outputs]
        self.logged_names = [v.name for v in self.logged]
        self.logged_types = [v.type for v in self.logged]
        self.logged_units = [v.unit or v.declaredType and v.declaredType.unit or "" for v in self.logged]
        self.feedthrough = has_feedthrough(md)
        self._params = {v.name: v for v in by_causality["parameter"]}
        self._out = self._reader(self.outputs)
        self._log = self._reader(self.logged)

    # -- plumbing -----------------------------------------------------------------------------

    def _reader(self, variables):
        """Preallocated arrays to read `variables` (any mix of types) into one float array."""
        groups = {}
        for pos, v in enumerate(variables):
            groups.setdefault(v.type, ([], []))
            groups[v.type][0].append(v.valueReference)
            groups[v.type][1].append(pos)
        plan = []
        for vtype, (vrs, pos) in groups.items():
            ctype = c_double if vtype == "Real" else c_int
            buf = (ctype * len(vrs))()
            plan.append((vtype, (c_uint * len(vrs))(*vrs), len(vrs), buf, np.ctypeslib.as_array(buf),
                         np.array(pos, dtype=np.intp)))
        return plan, np.zeros(len(variables))

    def _check(self, status: int, call: str) -> None:
        if status > fmi2.fmi2Warning:
            raise ComponentError(self.name, call, STATUS_NAMES[status] if status < 6 else str(status),
                                 [m for _, m in self._messages])

    def _on_log(self, env, instance_name, status, category, message):
        # the message is a printf format (FMI): our FMUs escape '%' as '%%'
        text = message.decode("utf-8", "replace").replace("%%", "%") if message else ""
        self._messages.append((status, text))

    def drain_messages(self) -> list[tuple[str, str]]:
        out = [(LEVELS.get(s, "info"), m) for s, m in self._messages]
        self._messages.clear()
        return out

    # -- Component interface ----------------------------------------------------------------

    def initialize(self, start: float, stop: float) -> None:
        md = self.md
        try:
            self._slave = fmi2.FMU2Slave(guid=md.guid, unzipDirectory=self.unzip_dir,
                                         modelIdentifier=md.coSimulation.modelIdentifier,
                                         instanceName=self.name)
        except Exception as exc:
            raise ComponentError(self.name, "loading the shared library", "Error", [str(exc)]) from exc
        self._calls = _Calls(self._slave)
        callbacks = fmi2.fmi2CallbackFunctions()
        self._logger = fmi2.fmi2CallbackLoggerTYPE(self._on_log)  # kept alive with self
        callbacks.logger = self._logger
        callbacks.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmi2.calloc)
        callbacks.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmi2.free)
        # No fmpy.logging.addLoggerProxy: it keeps one global logger, so with several
        # instances every message would reach the last one's list. Messages arrive
        # unformatted from FMUs that pass printf arguments (ours never do).
        self._callbacks = callbacks
        try:
            self._slave.instantiate(callbacks=callbacks, loggingOn=self.debug_logging)
        except Exception as exc:
            raise ComponentError(self.name, "fmi2Instantiate", "Error",
                                 [m for _, m in self._messages] or [str(exc)]) from exc
        self._instantiated = True
        self._guarded("fmi2SetupExperiment", self._slave.setupExperiment, startTime=start, stopTime=stop)
        for name, value in self.parameters.items():
            var = self._params[name]
            setter = {"Real": self._slave.setReal, "Integer": self._slave.setInteger,
                      "Boolean": self._slave.setBoolean}[var.type]
            self._guarded(f"setting parameter {name} = {value!r}", setter, [var.valueReference], [value])
        self._guarded("fmi2EnterInitializationMode", self._slave.enterInitializationMode)
        self._guarded("fmi2ExitInitializationMode", self._slave.exitInitializationMode)

    def _guarded(self, call: str, fn, *args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except FMICallException as exc:
            raise ComponentError(self.name, call, STATUS_NAMES[exc.status] if exc.status < 6 else str(exc.status),
                                 [m for _, m in self._messages]) from exc

    def input_setter(self, index: np.ndarray) -> Callable[[np.ndarray], None]:
        vrs = (c_uint * len(index))(*[self.inputs[k].valueReference for k in index])
        n = len(index)
        buf = np.zeros(n)
        ptr = buf.ctypes.data_as(POINTER(c_double))
        name = self.name

        def set_inputs(values: np.ndarray) -> None:
            buf[:] = values
            status = self._calls.set_real(self._slave.component, vrs, n, ptr)
            if status > 1:
                self._check(status, f"fmi2SetReal({', '.join(self.inputs[k].name for k in index)})")

        set_inputs.__qualname__ = f"{name}.set_inputs"
        return set_inputs

    def _read(self, reader) -> np.ndarray:
        plan, out = reader
        comp = self._slave.component
        for vtype, vrs, n, buf, view, pos in plan:
            fn = self._calls.get_real if vtype == "Real" else (
                self._calls.get_integer if vtype == "Integer" else self._calls.get_boolean)
            status = fn(comp, vrs, n, buf)
            if status > 1:
                self._check(status, f"fmi2Get{vtype}")
            out[pos] = view
        return out

    def get_outputs(self) -> np.ndarray:
        return self._read(self._out)

    def get_logged(self) -> np.ndarray:
        return self._read(self._log)

    def do_step(self, t: float, h: float) -> None:
        status = self._calls.do_step(self._slave.component, t, h, 1)
        if status > 1:
            self._check(status, f"fmi2DoStep(t = {t:.9g} s, h = {h:.9g} s)")

    def close(self) -> None:
        """Terminate and free, whatever state the instance is in; safe to call twice."""
        slave, self._slave = self._slave, None
        if slave is None:
            return
        if self._instantiated:
            f = slave._functions
            f["fmi2Terminate"](slave.component)
            f["fmi2FreeInstance"](slave.component)
            self._instantiated = False
        slave.freeLibrary()
