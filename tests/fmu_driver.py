"""Minimal FMI 2.0 co-simulation driver for the unit tests (fmpy 0.3.32 underneath).

Units are whatever the FMU declares (SI inside components: m, rad, s; image
quantities in px): the driver passes numbers through unchanged. Time is in s.
fmpy raises ``fmpy.fmi1.FMICallException`` (not in ``fmpy.fmi2``) when a call
returns a status worse than fmi2Warning; ``exc.status`` is the returned status.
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

__all__ = ["FMUInstance", "LogMessage", "FMICallException",
           "OK", "WARNING", "DISCARD", "ERROR", "FATAL"]

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class LogMessage:
    """One call of the FMU's logger callback."""

    instance: str
    status: int      # fmi2Status of the message (OK=0 ... Fatal=4)
    category: str
    text: str


class FMUInstance:
    """One instantiated, initialized co-simulation slave.

    path:          the .fmu file
    instance_name: the FMI instance name
    params:        start values set by FMI name ('l1', 'q0[2]') or array name ('q0' -> sequence),
                   in the FMU's units (see its modelDescription), before initialization mode
    initialize:    False stops after fmi2Instantiate so a test can call ``initialize`` itself
    start_time:    fmi2SetupExperiment start time, s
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
        # The logger gets the FMU's already formatted text: no fmpy logger proxy (which would
        # re-run vsnprintf on it). Callbacks are kept on self so ctypes does not collect them.
        self._logger = fmi2CallbackLoggerTYPE(self._log)
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = self._logger
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=instance_name)
        self._alive = False
        try:
            self.fmu.instantiate(callbacks=self._callbacks)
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

    # ---- logging
    def _log(self, env, instance, status, category, message):
        dec = lambda b: b.decode("utf-8", "replace") if b else ""  # noqa: E731
        self.messages.append(LogMessage(dec(instance), int(status), dec(category), dec(message)))

    def texts(self, status: int | None = None) -> list[str]:
        """Logged message texts, optionally only those logged with `status`."""
        return [m.text for m in self.messages if status is None or m.status == status]

    # ---- life cycle
    def initialize(self, params: dict | None = None, start_time: float = 0.0) -> None:
        """setupExperiment(start_time s), set `params`, enter and exit initialization mode."""
        self.time = start_time
        self.fmu.setupExperiment(startTime=start_time)
        for name, value in (params or {}).items():
            self.set(name, value)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def step(self, t: float | None, h: float) -> None:
        """fmi2DoStep from t (s; None = the driver's current time) over h s."""
        self._check_alive()
        t = self.time if t is None else t
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        self.time = t + h

    def terminate(self) -> None:
        """fmi2Terminate; afterwards the final values can still be read with get."""
        self._check_alive()
        self.fmu.terminate()
        self.terminated = True

    def free(self) -> None:
        """fmi2FreeInstance (idempotent), unload the library, remove a private extraction."""
        if self._alive:
            self._alive = False
            self.fmu.freeInstance()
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
        for vtype, (vrs, vals) in by_type.items():
            if vtype == "Real":
                self.fmu.setReal(vrs, [float(v) for v in vals])
            elif vtype == "Integer":
                self.fmu.setInteger(vrs, [int(v) for v in vals])
            elif vtype == "Boolean":
                self.fmu.setBoolean(vrs, [bool(v) for v in vals])
            else:
                raise TypeError(f"{name}: type {vtype} is not supported")

    def get(self, name: str):
        """Array name -> np.array of its elements (float); scalar name -> float, int or bool."""
        self._check_alive()
        getters = {"Real": (self.fmu.getReal, float), "Integer": (self.fmu.getInteger, int),
                   "Boolean": (self.fmu.getBoolean, bool)}
        out = {}
        by_type: dict[str, list] = {}
        for n in self.names(name):
            by_type.setdefault(self.variables[n].type, []).append(n)
        for vtype, names in by_type.items():
            getter, cast = getters[vtype]
            values = getter([self.variables[n].valueReference for n in names])
            out.update({n: cast(v) for n, v in zip(names, values)})
        if name in self._arrays:
            return np.array([out[n] for n in self._arrays[name]])
        return out[name]

    def raw_status(self, function: str, *args) -> int:
        """Call fmi2<function>(component, *args) and return its status instead of raising."""
        self._check_alive()
        try:
            return int(self.fmu._call("fmi2" + function, self.fmu.component, *args))
        except FMICallException as exc:
            return int(exc.status)
