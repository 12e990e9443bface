"""FMI bindings on fmpy: the only module that touches fmpy's internals.

fmpy parses the model description, extracts the FMU and loads the library; a
binding takes the raw FMI functions from fmpy's slave object and gives them to
`runtime.slave` in one shape for both FMI versions, so the loop itself has no
version branches.
"""

from __future__ import annotations

from ctypes import byref, c_bool, c_double, c_int, c_void_p, cast
from typing import Callable

from fmpy import fmi2, fmi3
from fmpy.fmi1 import FMICallException as FmiCallFailed
from fmpy.model_description import ModelDescription

__all__ = ["Binding", "Fmi2", "Fmi3", "BINDINGS", "STATUS_NAMES", "FmiCallFailed", "FMU2SlaveOnce",
           "FMU3SlaveOnce"]

STATUS_NAMES = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]
"""FMI status names by value, numbered alike in FMI 2.0 and 3.0."""

_SIGNATURES: dict[type, list[tuple]] = {}
"""Per slave class: (FMI function name, argnames, argtypes, restype) of every function fmpy loads."""


class _SignaturesOnce:
    """fmpy's slave, with the C signatures of its FMI functions worked out once per process.

    fmpy's `_loadFunctions` reads them from its methods' annotations (`inspect.signature` of some
    60 methods) at every instance: 1.3 ms, a tenth of a short study row. They depend on the class
    only, so the first instance of a class lets fmpy do it and keeps the result, and later ones
    give each function of their own library the same argnames, argtypes and restype."""

    def _loadFunctions(self) -> None:
        table = _SIGNATURES.get(type(self))
        if table is None:
            super()._loadFunctions()
            _SIGNATURES[type(self)] = [(name, f.argnames, f.argtypes, f.restype)
                                       for name, f in self._functions.items()]
            return
        for name, argnames, argtypes, restype in table:
            c_fun = getattr(self.dll, name)
            c_fun.argnames, c_fun.argtypes, c_fun.restype = argnames, argtypes, restype
            self._functions[name] = c_fun


# fmpy picks the FMI version's name prefix from the class name: these must start with FMU2 / FMU3
class FMU2SlaveOnce(_SignaturesOnce, fmi2.FMU2Slave):
    """`fmpy.fmi2.FMU2Slave`, its function signatures worked out once per process."""


class FMU3SlaveOnce(_SignaturesOnce, fmi3.FMU3Slave):
    """`fmpy.fmi3.FMU3Slave`, its function signatures worked out once per process."""


class Binding:
    """What differs between FMI versions for one instance: fmpy's slave object (`fmu`), the raw
    calls of the loop in FMI 2.0's argument shape (`set_real`, `get[type]`, `do_step`), the typed
    parameter setters, the C value types and the call names for error messages."""

    version: int
    names: dict[str, str]
    value_ctypes: dict[str, type]
    component = None              # the FMI instance handle, once instantiated

    def address(self, call: str) -> int:
        """The address of the FMI function `names[call]` as fmpy loaded it, for a compiled caller
        (`runtime.executor`); `call` is a value type (a get), "set" or "step"."""
        return cast(self.fmu._functions[self.names[call]], c_void_p).value

    def free(self, instantiated: bool) -> None:
        """Terminate and free the instance (if it was made), then unload the library."""
        f = self.fmu._functions
        if instantiated:
            f[f"fmi{self.version}Terminate"](self.fmu.component)
            f[f"fmi{self.version}FreeInstance"](self.fmu.component)
        self.fmu.freeLibrary()


class Fmi2(Binding):
    """FMI 2.0: fmpy's FMU2Slave, and the raw calls of the loop with their C signatures."""

    version = 2
    names = {"Real": "fmi2GetReal", "Integer": "fmi2GetInteger", "Boolean": "fmi2GetBoolean",
             "set": "fmi2SetReal", "step": "fmi2DoStep", "instantiate": "fmi2Instantiate"}
    value_ctypes = {"Real": c_double, "Integer": c_int, "Boolean": c_int}

    def __init__(self, md: ModelDescription, unzip_dir: str, name: str):
        self.fmu = FMU2SlaveOnce(guid=md.guid, unzipDirectory=unzip_dir,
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
        self.component = self.fmu.component

    def initialization_steps(self, start: float, stop: float):
        """(FMI call name, callable) before parameters are set, then the two around initialization."""
        before = [("fmi2SetupExperiment", lambda: self.fmu.setupExperiment(startTime=start, stopTime=stop))]
        return before, [("fmi2EnterInitializationMode", self.fmu.enterInitializationMode),
                        ("fmi2ExitInitializationMode", self.fmu.exitInitializationMode)]


class Fmi3(Binding):
    """FMI 3.0: fmpy's FMU3Slave; the raw calls are wrapped to FMI 2.0's argument shape
    (fmi3's extra nValues and doStep's output flags), which costs a Python call each."""

    version = 3
    names = {"Real": "fmi3GetFloat64", "Integer": "fmi3GetInt32", "Boolean": "fmi3GetBoolean",
             "set": "fmi3SetFloat64", "step": "fmi3DoStep", "instantiate": "fmi3InstantiateCoSimulation"}
    value_ctypes = {"Real": c_double, "Integer": c_int, "Boolean": c_bool}

    def __init__(self, md: ModelDescription, unzip_dir: str, name: str):
        self.fmu = FMU3SlaveOnce(guid=md.guid, unzipDirectory=unzip_dir,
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
        self.component = self.fmu.component

    def initialization_steps(self, start: float, stop: float):
        return [], [("fmi3EnterInitializationMode",
                     lambda: self.fmu.enterInitializationMode(startTime=start, stopTime=stop)),
                    ("fmi3ExitInitializationMode", self.fmu.exitInitializationMode)]


BINDINGS = {"2.0": Fmi2, "3.0": Fmi3}
