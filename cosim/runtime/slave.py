"""One FMU instance as the master sees it: a `runtime.protocols.Component` on an FMI binding.

The binding (`runtime.fmpy_binding`, chosen once per instance from the model
description's FMI version) loads the library and gives the raw calls; this class
holds the value-reference and value arrays, allocated once, that the hot loop
passes to them (about half the cost of fmpy's convenience wrappers, see
benchmarks/), and turns any status worse than Warning into a ComponentError that
carries the FMU's logger messages.
"""

from __future__ import annotations

import threading
from ctypes import POINTER, c_double, c_uint
from dataclasses import dataclass
from typing import Callable

import numpy as np
from fmpy.model_description import ModelDescription

from ..errors import ComponentError
from ..fmu.model_description import has_feedthrough
from .fmpy_binding import BINDINGS, STATUS_NAMES, FmiCallFailed

__all__ = ["FMUSlave", "DirectCalls"]

LEVELS = {0: "info", 1: "warning", 2: "warning", 3: "error", 4: "error", 5: "info"}


@dataclass(frozen=True)
class DirectCalls:
    """What a compiled loop (`runtime.executor`) needs to call an initialized instance's FMU itself.

    Value groups are (type, value references, positions): one get call of that FMI type whose
    values go to those positions of the output_names (`outputs`) or logged_names (`logged`) row,
    in the order the instance's own reads make them."""

    fmi_version: int
    component: int                    # the FMI instance handle (an address)
    functions: dict[str, int]         # "Real", "Integer", "Boolean" (gets), "set", "step" -> address
    outputs: list[tuple[str, list[int], list[int]]]
    logged: list[tuple[str, list[int], list[int]]]
    input_vrs: list[int]              # value reference of each input, in input_names order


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
        self._messages: list[tuple[int, str, int | None]] = []   # (FMI status, text, relay stamp)
        # the compiled master steps the FMUs in a thread of its own while it serves the observers
        # the chunk before: the logger appends there, the master drains here
        self._messages_lock = threading.Lock()
        self.clock: Callable[[], int] | None = None   # stamps messages while a compiled loop runs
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
        self.logged_descriptions = [v.description or "" for v in self.logged]
        self.model_name = md.modelName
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

    def failure(self, status: int, call: str) -> ComponentError:
        """The error for FMI `status` (worse than Warning) returned by `call` (as the call_* methods
        name it), with the logger messages not yet drained."""
        return ComponentError(self.name, call, STATUS_NAMES[status] if 0 <= status < 6 else str(status),
                              [m for _, m, _ in self._messages])

    def _check(self, status: int, call: str) -> None:
        if status > 1:   # worse than Warning, numbered alike in FMI 2.0 and 3.0
            raise self.failure(status, call)

    def _on_log(self, status: int, text: str) -> None:
        with self._messages_lock:
            self._messages.append((status, text, self.clock() if self.clock is not None else None))

    def drain_messages(self, until: int | None = None) -> list[tuple[str, str]]:
        """Logger messages (level, text) since the last call; with `until`, only those whose stamp
        (what `clock` said when they came; None: no clock) is None or at most `until`."""
        with self._messages_lock:
            if until is None:
                taken, self._messages = self._messages, []
            else:
                taken = [m for m in self._messages if m[2] is None or m[2] <= until]
                self._messages = [m for m in self._messages if not (m[2] is None or m[2] <= until)]
        return [(LEVELS.get(s, "info"), m) for s, m, _ in taken]

    def message_ticks(self) -> set[int]:
        """The ticks (`clock` stamps) of the messages not yet drained; -1 for one that came outside the
        compiled loop (relayed at the next tick)."""
        with self._messages_lock:
            return {-1 if m[2] is None else m[2] for m in self._messages}

    @property
    def has_messages(self) -> bool:
        return bool(self._messages)

    # -- what each call is called in error messages ---------------------------------------------

    def call_get(self, vtype: str) -> str:
        return self._binding_type.names[vtype]

    def call_set(self, index) -> str:
        return f"{self._binding_type.names['set']}({', '.join(self.inputs[k].name for k in index)})"

    def call_step(self, t: float, h: float) -> str:
        return f"{self._binding_type.names['step']}(t = {t:.9g} s, h = {h:.9g} s)"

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
                                 [m for _, m, _ in self._messages] or [str(exc)]) from exc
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
            raise self.failure(exc.status, call) from exc

    def input_setter(self, index: np.ndarray) -> Callable[[np.ndarray], None]:
        vrs = (c_uint * len(index))(*[self.inputs[k].valueReference for k in index])
        n = len(index)
        buf = np.zeros(n)
        ptr = buf.ctypes.data_as(POINTER(c_double))

        def set_inputs(values: np.ndarray) -> None:
            buf[:] = values
            status = self._fmi.set_real(self._fmi.component, vrs, n, ptr)
            if status > 1:
                self._check(status, self.call_set(index))

        set_inputs.__qualname__ = f"{self.name}.set_inputs"
        return set_inputs

    def _read(self, reader) -> np.ndarray:
        plan, out = reader
        comp = self._fmi.component
        get = self._fmi.get
        for vtype, vrs, n, buf, view, pos in plan:
            status = get[vtype](comp, vrs, n, buf)
            if status > 1:
                self._check(status, self.call_get(vtype))
            out[pos] = view
        return out

    def get_outputs(self) -> np.ndarray:
        return self._read(self._out)

    def get_logged(self) -> np.ndarray:
        return self._read(self._log)

    def do_step(self, t: float, h: float) -> None:
        status = self._fmi.do_step(self._fmi.component, t, h)
        if status > 1:
            self._check(status, self.call_step(t, h))

    def direct_calls(self) -> DirectCalls:
        """The FMU's functions and this instance's value references, for a compiled loop; only
        between initialize() and close()."""
        fmi = self._fmi

        def groups(reader):
            return [(vtype, list(vrs), pos.tolist()) for vtype, vrs, _, _, _, pos in reader[0]]
        return DirectCalls(self.fmi_version, fmi.component,
                           {c: fmi.address(c) for c in ("Real", "Integer", "Boolean", "set", "step")},
                           groups(self._out), groups(self._log), [v.valueReference for v in self.inputs])

    def close(self) -> None:
        """Terminate and free, whatever state the instance is in; safe to call twice."""
        fmi, self._fmi = self._fmi, None
        if fmi is None:
            return
        fmi.free(self._instantiated)
        self._instantiated = False
