"""One FMU instance as the master sees it: a `runtime.protocols.Component` on an FMI binding.

The binding (`runtime.fmpy_binding`, chosen once per instance from the model
description's FMI version) loads the library and gives the raw calls; this class
holds the value-reference and value arrays, allocated once, that the hot loop
passes to them (about half the cost of fmpy's convenience wrappers, see
benchmarks/), and turns any status worse than Warning into a ComponentError that
carries the FMU's logger messages.
"""

from __future__ import annotations

from ctypes import POINTER, c_double, c_uint
from typing import Callable

import numpy as np
from fmpy.model_description import ModelDescription

from ..errors import ComponentError
from ..fmu.model_description import has_feedthrough
from .fmpy_binding import BINDINGS, STATUS_NAMES, FmiCallFailed

__all__ = ["FMUSlave"]

LEVELS = {0: "info", 1: "warning", 2: "warning", 3: "error", 4: "error", 5: "info"}


class FMUSlave:
    """A `Component` backed by an FMI 2.0 or 3.0 co-simulation FMU.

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
        self._fmi = None   # the binding, once initialize() loaded the library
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
        except FmiCallFailed as exc:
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
            status = self._fmi.set_real(self._fmi.component, vrs, n, ptr)
            if status > 1:
                self._check(status, f"{call}({', '.join(self.inputs[k].name for k in index)})")

        set_inputs.__qualname__ = f"{name}.set_inputs"
        return set_inputs

    def _read(self, reader) -> np.ndarray:
        plan, out = reader
        comp = self._fmi.component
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
        status = self._fmi.do_step(self._fmi.component, t, h)
        if status > 1:
            self._check(status, f"{self._binding_type.names['step']}(t = {t:.9g} s, h = {h:.9g} s)")

    def close(self) -> None:
        """Terminate and free, whatever state the instance is in; safe to call twice."""
        fmi, self._fmi = self._fmi, None
        if fmi is None:
            return
        fmi.free(self._instantiated)
        self._instantiated = False
