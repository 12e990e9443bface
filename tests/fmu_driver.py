"""Minimal FMI 2.0 / FMI 3.0 co-simulation driver for the unit tests (fmpy 0.3.32 underneath).

The FMU's modelDescription picks the version; the driver's methods are the same
for both, so a test written against it runs unchanged on either build. Units are
whatever the FMU declares (SI inside components: m, rad, s; image quantities in
px): the driver passes numbers through unchanged. Time is in s. fmpy raises
``fmpy.fmi1.FMICallException`` (not in ``fmpy.fmi2``/``fmi3``) when a call
returns a status worse than Warning; ``exc.status`` is the returned status
(numbered alike in FMI 2.0 and 3.0).
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.fmi3 import FMU3Slave

__all__ = ["FMUInstance", "LogMessage", "FMICallException",
           "OK", "WARNING", "DISCARD", "ERROR", "FATAL"]

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class LogMessage:
    """One call of the FMU's logger callback."""

    instance: str
    status: int      # status of the message (OK=0 ... Fatal=4)
    category: str
    text: str


class FMUInstance:
    """One instantiated, initialized co-simulation slave.

    path:          the .fmu file
    instance_name: the FMI instance name
    params:        start values set by FMI name ('l1', 'q0[2]') or array name ('q0' -> sequence),
                   in the FMU's units (see its modelDescription), before initialization mode
    initialize:    False stops after instantiation so a test can call ``initialize`` itself
    start_time:    start time of the experiment, s
    unzipdir:      an already extracted FMU folder to load from (shared between instances);
                   None extracts the FMU into a private temp folder that ``free`` removes
    """

    def __init__(self, path, instance_name: str = "instance", params: dict | None = None, *,
                 initialize: bool = True, start_time: float = 0.0, unzipdir=None):
        self.path = Path(path)
        self.md = read_model_description(str(self.path))
        self.variables = {v.name: v for v in self.md.modelVariables}
        self._arrays: dict[str, list[str]] = {}
        for v in self.md.modelVariables:
            if v.name.endswith("]"):
                self._arrays.setdefault(v.name.split("[")[0], []).append(v.name)
        self._own_dir = unzipdir is None
        self.unzipdir = extract(str(self.path)) if unzipdir is None else str(unzipdir)
        self.messages: list[LogMessage] = []
        self.time = start_time
        self.terminated = False
        self.version = int(self.md.fmiVersion[0])
        self.prefix = f"fmi{self.version}"
        self.instance_name = instance_name
        slave = FMU2Slave if self.version == 2 else FMU3Slave
        self.fmu = slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                         modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=instance_name)
        fmu = self.fmu
        if self.version == 2:
            self._setters = {"Real": fmu.setReal, "Integer": fmu.setInteger, "Boolean": fmu.setBoolean}
            self._getters = {"Real": fmu.getReal, "Integer": fmu.getInteger, "Boolean": fmu.getBoolean}
        else:
            self._setters = {"Float64": fmu.setFloat64, "Int32": fmu.setInt32, "Boolean": fmu.setBoolean}
            self._getters = {"Float64": fmu.getFloat64, "Int32": fmu.getInt32, "Boolean": fmu.getBoolean}
        self._alive = False
        try:
            self._instantiate()
            self._alive = True
            if initialize:
                self.initialize(params or {}, start_time)
        except BaseException:
            if self._alive:
                self.free()
            else:
                self.fmu.freeLibrary()
                self.free()
            raise

    def _instantiate(self) -> None:
        # The logger gets the FMU's already formatted text: no fmpy logger proxy (which would
        # re-run vsnprintf on it). Callbacks are kept on self so ctypes does not collect them.
        if self.version == 2:
            self._logger = fmi2CallbackLoggerTYPE(self._log)
            self._callbacks = fmi2CallbackFunctions()
            self._callbacks.logger = self._logger
            self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            self.fmu.instantiate(callbacks=self._callbacks)
        else:  # FMI 3.0's callback has no instance name: it is this instance's
            self.fmu.instantiate(logMessage=lambda env, status, category, message:
                                 self._log(env, self.instance_name.encode(), status, category, message))

    # ---- logging
    def _log(self, env, instance, status, category, message):
        dec = lambda b: b.decode("utf-8", "replace") if b else ""  # noqa: E731
        self.messages.append(LogMessage(dec(instance), int(status), dec(category), dec(message)))

    def texts(self, status: int | None = None) -> list[str]:
        """Logged message texts, optionally only those logged with `status`."""
        return [m.text for m in self.messages if status is None or m.status == status]

    # ---- life cycle
    def initialize(self, params: dict | None = None, start_time: float = 0.0) -> None:
        """Set the start time (s) and `params`, enter and exit initialization mode (FMI 2.0:
        setupExperiment first; FMI 3.0: the start time goes with enterInitializationMode)."""
        self.time = start_time
        if self.version == 2:
            self.fmu.setupExperiment(startTime=start_time)
        for name, value in (params or {}).items():
            self.set(name, value)
        if self.version == 2:
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=start_time)
        self.fmu.exitInitializationMode()

    def step(self, t: float | None, h: float) -> None:
        """doStep from t (s; None = the driver's current time) over h s."""
        self._check_alive()
        t = self.time if t is None else t
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        self.time = t + h

    def terminate(self) -> None:
        """terminate; afterwards the final values can still be read with get."""
        self._check_alive()
        self.fmu.terminate()
        self.terminated = True

    def free(self) -> None:
        """freeInstance (idempotent), unload the library, remove a private extraction."""
        if self._alive:
            self._alive = False
            self.fmu.freeInstance()  # fmpy's FMI 3.0 slave also unloads the library here
        if self._own_dir and self.unzipdir:
            shutil.rmtree(self.unzipdir, ignore_errors=True)
            self.unzipdir = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.free()
        return False

    # ---- values
    def _check_alive(self):
        if not self._alive:
            raise RuntimeError(f"{self.md.modelName} instance was freed")  # its library is unloaded

    def names(self, name: str) -> list[str]:
        """FMI names behind `name`: the elements of array 'q' (q[1..n]) or the scalar itself."""
        if name in self._arrays:
            return self._arrays[name]
        if name in self.variables:
            return [name]
        raise KeyError(f"{self.md.modelName} has no variable {name!r}")

    def set(self, name: str, values) -> None:
        """Set a scalar ('l1', 'q0[2]') to a number, or an array ('q') to a sequence of numbers."""
        self._check_alive()
        names = self.names(name)
        values = list(np.atleast_1d(np.asarray(values, dtype=object)))
        if len(values) != len(names):
            raise ValueError(f"{name}: {len(values)} values for {len(names)} variables")
        by_type: dict[str, tuple[list, list]] = {}
        for n, v in zip(names, values):
            var = self.variables[n]
            vrs, vals = by_type.setdefault(var.type, ([], []))
            vrs.append(var.valueReference)
            vals.append(v)
        casts = {"Real": float, "Float64": float, "Integer": int, "Int32": int, "Boolean": bool}
        for vtype, (vrs, vals) in by_type.items():
            if vtype not in self._setters:
                raise TypeError(f"{name}: type {vtype} is not supported")
            self._setters[vtype](vrs, [casts[vtype](v) for v in vals])

    def get(self, name: str):
        """Array name -> np.array of its elements (float); scalar name -> float, int or bool."""
        self._check_alive()
        casts = {"Real": float, "Float64": float, "Integer": int, "Int32": int, "Boolean": bool}
        out = {}
        by_type: dict[str, list] = {}
        for n in self.names(name):
            by_type.setdefault(self.variables[n].type, []).append(n)
        for vtype, names in by_type.items():
            values = self._getters[vtype]([self.variables[n].valueReference for n in names])
            out.update({n: casts[vtype](v) for n, v in zip(names, values)})
        if name in self._arrays:
            return np.array([out[n] for n in self._arrays[name]])
        return out[name]

    def raw_status(self, function: str, *args) -> int:
        """Call fmi2<function> or fmi3<function> (component, *args) and return its status instead of raising."""
        self._check_alive()
        try:
            return int(self.fmu._call(self.prefix + function, self.fmu.component, *args))
        except FMICallException as exc:
            return int(exc.status)
