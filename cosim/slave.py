"""One FMU instance as the master sees it, on fmpy.

fmpy parses the model description, extracts the FMU and loads the library; the
hot loop then calls the raw FMI functions with value-reference and value arrays
allocated once (about half the cost of fmpy's convenience wrappers, see
benchmarks/). FMI 2.0 and FMI 3.0 FMUs are both supported: the FMU's
modelDescription selects a binding (`_Fmi2` or `_Fmi3`) once, when the slave is
made, so the loop itself has no version branches. Any status worse than Warning
becomes a ComponentError that carries the FMU's logger messages.
"""

from __future__ import annotations

from ctypes import POINTER, byref, c_bool, c_double, c_int, c_uint
from typing import Callable

import numpy as np
from fmpy import fmi2, fmi3
from fmpy.fmi1 import FMICallException
from fmpy.model_description import ModelDescription

from .master import ComponentError

__all__ = ["FMUSlave", "STATUS_NAMES", "has_feedthrough"]

STATUS_NAMES = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]
LEVELS = {0: "info", 1: "warning", 2: "warning", 3: "error", 4: "error", 5: "info"}


def has_feedthrough(md: ModelDescription) -> bool:
    """Does some output depend directly on some input (ModelStructure; no list means it may)?"""
    return any(u.dependencies is None or len(u.dependencies) > 0 for u in md.outputs)


class _Binding:
    """What differs between FMI versions for one instance: fmpy's slave object (`fmu`), the raw
    calls of the loop in FMI 2.0's argument shape (`set_real`, `get[type]`, `do_step`), the typed
    parameter setters, the C value types and the call names for error messages."""

    version: int
    names: dict[str, str]
    value_ctypes: dict[str, type]

    def free(self, instantiated: bool) -> None:
        """Terminate and free the instance (if it was made), then unload the library."""
        f = self.fmu._functions
        if instantiated:
            f[f"fmi{self.version}Terminate"](self.fmu.component)
            f[f"fmi{self.version}FreeInstance"](self.fmu.component)
        self.fmu.freeLibrary()


class _Fmi2(_Binding):
    """FMI 2.0: fmpy's FMU2Slave, and the raw calls of the loop with their C signatures."""

    version = 2
    names = {"Real": "fmi2GetReal", "Integer": "fmi2GetInteger", "Boolean": "fmi2GetBoolean",
             "set": "fmi2SetReal", "step": "fmi2DoStep", "instantiate": "fmi2Instantiate"}
    value_ctypes = {"Real": c_double, "Integer": c_int, "Boolean": c_int}

    def __init__(self, md: ModelDescription, unzip_dir: str, name: str):
        self.fmu = fmi2.FMU2Slave(guid=md.guid, unzipDirectory=unzip_dir,
                                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        f = self.fmu._functions
        self.set_real = f["fmi2SetReal"]
        self.get = {"Real": f["fmi2GetReal"], "Integer": f["fmi2GetInteger"], "Boolean": f["fmi2GetBoolean"]}
        do_step = f["fmi2DoStep"]
        self.do_step = lambda comp, t, h: do_step(comp, t, h, 1)
        self.setters = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger, "Boolean": self.fmu.setBoolean}

    def instantiate(self, on_log: Callable[[int, str], None], logging_on: bool) -> None:
        def logger(env, instance_name, status, category, message):
            # the message is a printf format (FMI 2.0): our FMUs escape '%' as '%%'
            on_log(status, message.decode("utf-8", "replace").replace("%%", "%") if message else "")

        callbacks = fmi2.fmi2CallbackFunctions()
        self._logger = fmi2.fmi2CallbackLoggerTYPE(logger)  # kept alive with self
        callbacks.logger = self._logger
        callbacks.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmi2.calloc)
        callbacks.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmi2.free)
        # No fmpy.logging.addLoggerProxy: it keeps one global logger, so with several
        # instances every message would reach the last one's list. Messages arrive
        # unformatted from FMUs that pass printf arguments (ours never do).
        self._callbacks = callbacks
        self.fmu.instantiate(callbacks=callbacks, loggingOn=logging_on)

    def initialization_steps(self, start: float, stop: float):
        """(FMI call name, callable) before parameters are set, then the two around initialization."""
        before = [("fmi2SetupExperiment", lambda: self.fmu.setupExperiment(startTime=start, stopTime=stop))]
        return before, [("fmi2EnterInitializationMode", self.fmu.enterInitializationMode),
                        ("fmi2ExitInitializationMode", self.fmu.exitInitializationMode)]


class _Fmi3(_Binding):
    """FMI 3.0: fmpy's FMU3Slave; the raw calls are wrapped to FMI 2.0's argument shape
    (fmi3's extra nValues and doStep's output flags), which costs a Python call each."""

    version = 3
    names = {"Real": "fmi3GetFloat64", "Integer": "fmi3GetInt32", "Boolean": "fmi3GetBoolean",
             "set": "fmi3SetFloat64", "step": "fmi3DoStep", "instantiate": "fmi3InstantiateCoSimulation"}
    value_ctypes = {"Real": c_double, "Integer": c_int, "Boolean": c_bool}

    def __init__(self, md: ModelDescription, unzip_dir: str, name: str):
        self.fmu = fmi3.FMU3Slave(guid=md.guid, unzipDirectory=unzip_dir,
                                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        f = self.fmu._functions
        set_float64 = f["fmi3SetFloat64"]
        self.set_real = lambda comp, vrs, n, values: set_float64(comp, vrs, n, values, n)
        self.get = {t: self._counted(f[self.names[t]]) for t in ("Real", "Integer", "Boolean")}
        flags = [fmi3.fmi3Boolean() for _ in range(3)]
        last = fmi3.fmi3Float64()
        out = [byref(b) for b in flags] + [byref(last)]
        do_step = f["fmi3DoStep"]
        self.do_step = lambda comp, t, h: do_step(comp, t, h, True, *out)
        self.setters = {"Real": self.fmu.setFloat64, "Integer": self.fmu.setInt32, "Boolean": self.fmu.setBoolean}

    @staticmethod
    def _counted(fn):
        return lambda comp, vrs, n, values: fn(comp, vrs, n, values, n)

    def instantiate(self, on_log: Callable[[int, str], None], logging_on: bool) -> None:
        def log_message(env, status, category, message):
            on_log(status, message.decode("utf-8", "replace") if message else "")  # plain text in FMI 3.0

        self.fmu.instantiate(loggingOn=logging_on, logMessage=log_message)  # fmpy keeps the callback alive

    def initialization_steps(self, start: float, stop: float):
        return [], [("fmi3EnterInitializationMode",
                     lambda: self.fmu.enterInitializationMode(startTime=start, stopTime=stop)),
                    ("fmi3ExitInitializationMode", self.fmu.exitInitializationMode)]


BINDINGS = {"2.0": _Fmi2, "3.0": _Fmi3}


class FMUSlave:
    """A `master.Component` backed by an FMI 2.0 or 3.0 co-simulation FMU.

    `md` comes from `model_description.read` (FMI 2.0 type names for either version);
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
        self._binding_type = BINDINGS[md.fmiVersion]
        self._messages: list[tuple[int, str]] = []
        self._fmi: _Fmi2 | _Fmi3 | None = None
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

    @property
    def fmi_version(self) -> int:
        return self._binding_type.version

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
            buf = (self._binding_type.value_ctypes[vtype] * len(vrs))()
            plan.append((vtype, (c_uint * len(vrs))(*vrs), len(vrs), buf, np.ctypeslib.as_array(buf),
                         np.array(pos, dtype=np.intp)))
        return plan, np.zeros(len(variables))

    def _check(self, status: int, call: str) -> None:
        if status > 1:   # worse than Warning, numbered alike in FMI 2.0 and 3.0
            raise ComponentError(self.name, call, STATUS_NAMES[status] if status < 6 else str(status),
                                 [m for _, m in self._messages])

    def _on_log(self, status: int, text: str) -> None:
        self._messages.append((status, text))

    def drain_messages(self) -> list[tuple[str, str]]:
        out = [(LEVELS.get(s, "info"), m) for s, m in self._messages]
        self._messages.clear()
        return out

    # -- Component interface ----------------------------------------------------------------

    def initialize(self, start: float, stop: float) -> None:
        binding = self._binding_type
        try:
            self._fmi = binding(self.md, self.unzip_dir, self.name)
        except Exception as exc:
            raise ComponentError(self.name, "loading the shared library", "Error", [str(exc)]) from exc
        fmi = self._fmi
        try:
            fmi.instantiate(self._on_log, self.debug_logging)
        except Exception as exc:
            raise ComponentError(self.name, binding.names["instantiate"], "Error",
                                 [m for _, m in self._messages] or [str(exc)]) from exc
        self._instantiated = True
        before, around = fmi.initialization_steps(start, stop)
        for call, fn in before:
            self._guarded(call, fn)
        for name, value in self.parameters.items():
            var = self._params[name]
            self._guarded(f"setting parameter {name} = {value!r}", fmi.setters[var.type], [var.valueReference],
                          [value])
        for call, fn in around:
            self._guarded(call, fn)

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
        call = self._binding_type.names["set"]

        def set_inputs(values: np.ndarray) -> None:
            buf[:] = values
            status = self._fmi.set_real(self._fmi.fmu.component, vrs, n, ptr)
            if status > 1:
                self._check(status, f"{call}({', '.join(self.inputs[k].name for k in index)})")

        set_inputs.__qualname__ = f"{name}.set_inputs"
        return set_inputs

    def _read(self, reader) -> np.ndarray:
        plan, out = reader
        comp = self._fmi.fmu.component
        get = self._fmi.get
        for vtype, vrs, n, buf, view, pos in plan:
            status = get[vtype](comp, vrs, n, buf)
            if status > 1:
                self._check(status, self._binding_type.names[vtype])
            out[pos] = view
        return out

    def get_outputs(self) -> np.ndarray:
        return self._read(self._out)

    def get_logged(self) -> np.ndarray:
        return self._read(self._log)

    def do_step(self, t: float, h: float) -> None:
        status = self._fmi.do_step(self._fmi.fmu.component, t, h)
        if status > 1:
            self._check(status, f"{self._binding_type.names['step']}(t = {t:.9g} s, h = {h:.9g} s)")

    def close(self) -> None:
        """Terminate and free, whatever state the instance is in; safe to call twice."""
        fmi, self._fmi = self._fmi, None
        if fmi is None:
            return
        fmi.free(self._instantiated)
        self._instantiated = False
