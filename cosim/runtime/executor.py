"""The compiled tick executor: the Python master's plan, run in C a chunk of ticks at a time.

`CompiledMaster` is a `Master` whose tick loop is ``tick_executor.c``. Python still builds the
plan (`master.plan_ticks`: decimation, feeds, exchange order; which instances observers want),
initializes and closes the components and serves the observers. The C loop calls the FMUs' FMI
functions (the addresses fmpy loaded) for up to `chunk_ticks` ticks, copying connections and
writing every observed instance's logged values into preallocated rows, and returns. Python then
gives the observers those rows as `protocols.Chunk` objects, the same shape the Python master
gives one tick at a time: the run's ticks are cut differently, never delivered differently. A
chunk ends after a tick at which an FMU logged a message (relayed there, where the Python master
relays it) and around a tick holding a value that is not finite (so that an observer refusing
it ends the run at that tick, as under the Python master). While the observers get one chunk,
the next is stepped in a thread (the C call lets go of the GIL). A stop request is asked before
each C call and before each delivery. A run therefore ends as the Python master's would, with
the same log (tests/test_executor.py); the FMUs may have stepped a chunk or two further, which
nothing observes, and a stop request waits for the chunk under way.

`make_master` picks the engine: this one when every component is an `FMUSlave` and the
executor compiles, else the Python master (docs/engines.md, "Two masters").
"""

from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor, wait
from ctypes import (CDLL, POINTER, Structure, addressof, byref, c_double, c_int32, c_int64, c_size_t, c_uint32,
                    c_void_p, create_string_buffer, sizeof)
from typing import NamedTuple, Sequence

import numpy as np

from ..errors import BuildError, ConfigError
from ..fmu.build import build_executor
from ..system.system import NS_PER_S, System
from .master import Master
from .protocols import Chunk, Component, Observer, RunResult
from .slave import FMUSlave

__all__ = ["CompiledMaster", "engine_for", "make_master", "load_library", "ENGINES", "CHUNK_TICKS"]

ENGINES = ("auto", "python", "compiled")
"""`make_master`'s choices: auto (compiled when it can run the components), or either one."""
CHUNK_TICKS = 500
"""Ticks per C call: enough that Python's share per tick is small, few enough that the rows of a
chunk stay in cache and a stop request waits little."""

_TYPES = {"Real": 0, "Integer": 1, "Boolean": 2}                         # VALUE_* in tick_executor.c
_GET_OUTPUTS, _GET_LOGGED, _SET_INPUTS, _DO_STEP, _PLAN = 1, 2, 3, 4, 5   # CALL_*
_CALLS = ("Real", "Integer", "Boolean", "set", "step")                  # DirectCalls.functions keys
_FMI_FIELDS = {2: ("fmi2_get_real", "fmi2_get_integer", "fmi2_get_boolean", "fmi2_set_real", "fmi2_do_step"),
               3: ("fmi3_get_float64", "fmi3_get_int32", "fmi3_get_boolean", "fmi3_set_float64", "fmi3_do_step")}


# -- the C structures (tick_executor.c; load_library checks their sizes against it) ----------------

class _ValueGroup(Structure):
    _fields_ = [("type", c_int32), ("n", c_int32), ("vrs", POINTER(c_uint32)), ("positions", POINTER(c_int64)),
                ("scratch", c_void_p)]


class _Feed(Structure):
    _fields_ = [("source", c_int32), ("n", c_int32), ("outputs", POINTER(c_int64)), ("vrs", POINTER(c_uint32)),
                ("values", POINTER(c_double))]


class _Instance(Structure):
    _fields_ = ([("component", c_void_p)] + [(f, c_void_p) for v in (2, 3) for f in _FMI_FIELDS[v]]
                + [("calls", c_void_p), ("output_groups", POINTER(_ValueGroup)), ("outputs", POINTER(c_double)),
                   ("logged_groups", POINTER(_ValueGroup)), ("rows", POINTER(c_double)), ("feeds", POINTER(_Feed))]
                + [(f, c_int64) for f in ("decimation", "step_ns", "row_capacity", "n_rows", "steps")]
                + [(f, c_int32) for f in ("fmi_version", "observed", "n_output_groups", "n_logged_groups",
                                          "n_logged", "n_feeds")])


class _Plan(Structure):
    _fields_ = ([("instances", POINTER(_Instance)), ("order", POINTER(c_int32)), ("no_feedthrough", POINTER(c_int32))]
                + [(f, c_int64) for f in ("start_ns", "stop_ns", "base_step_ns", "tick", "relay_tick")]
                + [(f, c_int32) for f in ("n_instances", "n_order", "n_no_feedthrough", "jacobi", "failed_instance",
                                          "failed_call", "failed_detail", "failed_status")])


@functools.lru_cache(maxsize=None)
def _open(path: str) -> CDLL:
    lib = CDLL(path)
    lib.executor_run.argtypes, lib.executor_run.restype = [POINTER(_Plan), c_int64], c_int32
    lib.executor_prepare.argtypes, lib.executor_prepare.restype = [POINTER(_Plan)], c_int32
    lib.executor_sizeof.argtypes, lib.executor_sizeof.restype = [c_int32], c_size_t
    lib.executor_seconds.argtypes, lib.executor_seconds.restype = [c_int64], c_double
    for what, struct in enumerate((_Plan, _Instance, _ValueGroup, _Feed)):
        if lib.executor_sizeof(what) != sizeof(struct):
            raise BuildError(f"{path}: {struct.__name__[1:]} is {lib.executor_sizeof(what)} bytes in C, "
                             f"{sizeof(struct)} in executor.py: the two have drifted apart")
    return lib


def load_library(fmu_dir=None) -> CDLL:
    """The tick executor, compiled first if needed (`fmu.build.build_executor`); BuildError if it
    cannot be."""
    return _open(str(build_executor(fmu_dir).path))


class _Ran(NamedTuple):
    """What one C call did: from tick `first` to `reached` (the first tick not stepped), `failed`
    (non-zero: the plan says where), each instance's rows (copied out) and steps so far."""

    first: int
    reached: int
    failed: int
    rows: list
    steps: list


class _Bound:
    """One run's C plan and every buffer it points to (all kept alive here), made after initialize."""

    def __init__(self, master: "CompiledMaster"):
        system, plan = master.system, master.plan
        self._keep: list = []
        self.calls = [c.direct_calls() for c in master.components]
        self.rows: list[np.ndarray] = []     # per instance: the chunk's rows of logged values
        self.instances = self._new(_Instance, len(self.calls))
        for i, (calls, c, inst) in enumerate(zip(self.calls, master.components, system.instances)):
            d = plan.decimation[i]
            rows = np.zeros((-(-master.chunk_ticks // d), len(c.logged_names)))
            self.rows.append(rows)
            feeds = self._new(_Feed, len(plan.feeds[i]))
            for k, f in enumerate(plan.feeds[i]):
                feeds[k] = _Feed(f.source, len(f.inputs), self._new(c_int64, f.outputs.tolist()),
                                 self._new(c_uint32, [calls.input_vrs[j] for j in f.inputs]),
                                 self._new(c_double, [0.0] * len(f.inputs)))
            ci = self.instances[i]
            ci.component = calls.component
            for name, call in zip(_FMI_FIELDS[calls.fmi_version], _CALLS):
                setattr(ci, name, calls.functions[call])
            ci.output_groups, ci.n_output_groups = self._groups(calls.outputs), len(calls.outputs)
            ci.outputs = self._new(c_double, [0.0] * len(c.output_names))   # zeros until read, as the master's
            ci.logged_groups, ci.n_logged_groups = self._groups(calls.logged), len(calls.logged)
            ci.n_logged = len(c.logged_names)
            ci.rows = rows.ctypes.data_as(POINTER(c_double))
            ci.feeds, ci.n_feeds = feeds, len(plan.feeds[i])
            ci.decimation, ci.step_ns, ci.row_capacity = d, inst.step_ns, rows.shape[0]
            ci.fmi_version, ci.observed = calls.fmi_version, master.observed[i]
        self.plan = _Plan(self.instances, self._new(c_int32, plan.order), self._new(c_int32, plan.no_feedthrough),
                          system.start_ns, system.stop_ns, system.base_step_ns, 0, 0, len(self.calls),
                          len(plan.order), len(plan.no_feedthrough), system.algorithm == "jacobi")
        bad = master.library.executor_prepare(byref(self.plan))
        if bad >= 0:
            raise RuntimeError(f"tick executor: instance {master.components[bad].name} cannot be planned "
                               f"(FMI {self.calls[bad].fmi_version}: a function missing?)")

    def _new(self, ctype, values):
        """A C array of `values` (or of that many zeroed elements), kept alive with the plan."""
        array = (ctype * max(1, values if isinstance(values, int) else len(values)))()
        if not isinstance(values, int):
            array[:len(values)] = values
        self._keep.append(array)
        return array

    def _groups(self, groups):
        out = self._new(_ValueGroup, len(groups))
        for k, (vtype, vrs, positions) in enumerate(groups):
            scratch = create_string_buffer(8 * max(1, len(vrs)))   # 8 bytes: any FMI value type
            self._keep.append(scratch)
            out[k] = _ValueGroup(_TYPES[vtype], len(vrs), self._new(c_uint32, vrs), self._new(c_int64, positions),
                                 addressof(scratch))
        return out


class CompiledMaster(Master):
    """A `Master` of `FMUSlave` components whose ticks run in the compiled executor."""

    engine = "compiled"

    def __init__(self, system: System, components: Sequence[Component], observers: Sequence[Observer] = (),
                 library: CDLL | None = None, chunk_ticks: int | None = None):
        super().__init__(system, components, observers)
        for c in self.components:
            if not isinstance(c, FMUSlave):
                raise ConfigError(f"the compiled executor runs FMUs only: instance {c.name} is not one")
        if chunk_ticks is not None and chunk_ticks < 1:
            raise ValueError(f"chunk_ticks must be at least 1, not {chunk_ticks}")
        self.library = library or load_library()
        self.chunk_ticks = chunk_ticks or CHUNK_TICKS
        # the longest chunk every observer accepts (`protocols.Observer`: ``chunk_ns``)
        limits = [o.chunk_ns // system.base_step_ns for o in self.observers if getattr(o, "chunk_ns", None)]
        self.chunk_ticks = max(1, min([self.chunk_ticks] + limits))
        n = len(self.components)
        self.observed = [any(i in getattr(o, "instances", range(n)) for o in self.observers) for i in range(n)]

    def _time(self, tick: int) -> int:
        return self.system.start_ns + tick * self.system.base_step_ns

    def _steps_before(self, tick: int) -> dict[str, int]:
        """Each instance's steps in the ticks before `tick`, as the Python master counts them."""
        sysm = self.system
        steps = {}
        for c, inst, d in zip(self.components, sysm.instances, self.decimation):
            last = min(tick - 1, (sysm.stop_ns - sysm.start_ns - inst.step_ns) // sysm.base_step_ns)
            steps[c.name] = last // d + 1 if last >= 0 else 0
        return steps

    def _call(self, bound: _Bound, tick: int, total: int) -> _Ran:
        """One C call from `tick`, and copies of what it wrote (the next call writes over the rows)."""
        failed = self.library.executor_run(byref(bound.plan), min(self.chunk_ticks, total - tick))
        return _Ran(tick, bound.plan.tick, failed,
                    [r[:ci.n_rows].copy() for r, ci in zip(bound.rows, bound.instances)],
                    [ci.steps for ci in bound.instances])

    def _run_ticks(self, result: RunResult, progress, progress_every: int, stop_requested) -> None:
        """Run the ticks a chunk per C call; while the observers are given one chunk, the next one
        is stepped in a thread of the executor's (ctypes lets go of the GIL in the C call), so the
        FMUs' time and the observers' overlap on two cores. A stop request is asked before each
        chunk is stepped and again before it is delivered: a chunk stepped ahead of a stop, a
        failure or an observer's error is never delivered (the FMUs may have stepped up to two
        chunks past the run's end, which nothing observes)."""
        bound = _Bound(self)
        plan = bound.plan

        def clock() -> int:
            return plan.relay_tick
        for c in self.components:
            c.clock = clock

        def stopped() -> bool:
            reason = stop_requested() if stop_requested is not None else None
            if reason is not None:
                result.outcome, result.error = "interrupted", reason
            return reason is not None
        total = (self.system.stop_ns - self.system.start_ns) // self.system.base_step_ns + 1
        ahead = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tick-executor")
        try:
            ran = None       # a chunk stepped and not yet delivered
            tick = 0
            while tick < total:
                result.end_ns = self._time(tick)
                if stopped():
                    return
                if ran is None:
                    ran = self._call(bound, tick, total)
                later = (ahead.submit(self._call, bound, ran.reached, total)
                         if not ran.failed and ran.reached < total and not stopped() else None)
                for i, c in enumerate(self.components):
                    result.steps[c.name] = ran.steps[i]
                # a failed step comes after the observers saw its tick; a failed exchange or read before
                seen = ran.reached + 1 if ran.failed and plan.failed_call == _DO_STEP else ran.reached
                try:
                    self._deliver(ran, seen, result, progress, progress_every)
                finally:
                    if later is not None:    # the FMUs are idle again before anyone terminates them
                        wait([later])
                if ran.failed:
                    result.end_ns = self._time(ran.reached)
                    raise self._failure(bound)
                if result.outcome == "interrupted":     # asked for while this chunk was delivered
                    result.end_ns = self._time(ran.reached)
                    return
                tick, ran = ran.reached, later.result() if later is not None else None
        finally:
            ahead.shutdown(wait=True)
            for c in self.components:
                c.clock = None

    # -- after a chunk ----------------------------------------------------------------------------

    def _failure(self, bound: _Bound):
        plan = bound.plan
        i, detail = plan.failed_instance, plan.failed_detail
        slave, calls = self.components[i], bound.calls[i]
        if plan.failed_call == _GET_OUTPUTS:
            call = slave.call_get(calls.outputs[detail][0])
        elif plan.failed_call == _GET_LOGGED:
            call = slave.call_get(calls.logged[detail][0])
        elif plan.failed_call == _SET_INPUTS:
            call = slave.call_set(self.plan.feeds[i][detail].inputs)
        elif plan.failed_call == _DO_STEP:
            call = slave.call_step(self._time(plan.tick) / NS_PER_S, self.system.instances[i].step_ns / NS_PER_S)
        else:
            return RuntimeError(f"tick executor: the row buffer of {slave.name} is full (a planning bug)")
        return slave.failure(plan.failed_status, call)

    def _deliver(self, ran: _Ran, end: int, result: RunResult, progress, progress_every: int) -> None:
        """Give the observers the ticks of `ran` from its first to `end` - 1 as chunks, as the Python
        master would have:
        a chunk ends after every tick whose FMU messages are then relayed, and a tick holding a value
        that is not finite is a chunk of its own (an observer refusing it ends the run there)."""
        first = ran.first
        if end <= first:
            return
        n, base = len(self.components), self.system.base_step_ns
        ticks, rows = [], []        # per instance: the ticks of its rows, and the rows
        for i in range(n):
            d = self.decimation[i]
            first_due = first + (-first % d)
            count = min(max(0, -(-(end - first_due) // d)), len(ran.rows[i])) if self.observed[i] else 0
            ticks.append(first_due + d * np.arange(count, dtype=np.int64))
            rows.append(ran.rows[i][:count])
        cuts = {end - 1}            # ticks a chunk ends with
        for c in self.components:
            cuts.update(max(t, first) for t in c.message_ticks() if t < end)
        for tk, r in zip(ticks, rows):
            bad = ~np.isfinite(r).all(axis=1) if r.size else ()
            if len(bad) and bad.any():
                k = int(tk[int(np.argmax(bad))])
                cuts.update((k - 1, k))
        start = first
        for cut in sorted(t for t in cuts if first <= t < end):
            t0 = self._time(start)
            result.end_ns = t0
            parts = [(tk.searchsorted(start), tk.searchsorted(cut, side="right")) for tk in ticks]
            chunk = Chunk(t0, self._time(cut),
                          [self.system.start_ns + tk[a:b] * base for tk, (a, b) in zip(ticks, parts)],
                          [r[a:b] for r, (a, b) in zip(rows, parts)])
            try:
                for obs in self.observers:
                    obs.on_chunk(chunk)
            except BaseException:
                result.steps = self._steps_before(start)
                raise
            for i, c in enumerate(self.components):
                if cut % self.decimation[i] == 0 and c.has_messages:
                    self._relay_messages(i, self._time(cut), c.drain_messages(cut))
            if progress:
                for tick in range(start + (-start % progress_every), cut + 1, progress_every):
                    progress(self._time(tick))
            start = cut + 1
        result.end_ns = self._time(end - 1)


def engine_for(engine: str, components: Sequence[Component], fmu_dir=None) -> str:
    """The engine that will run `components` for the choice `engine` (one of ENGINES): "compiled"
    when every component is an `FMUSlave` and the executor compiles (into `fmu_dir`/lib, None: the
    default folder), "python" otherwise, unless "compiled" was asked for: then a ConfigError naming
    why it cannot be had."""
    if engine not in ENGINES:
        raise ConfigError(f"engine {engine!r}: choose one of {', '.join(ENGINES)}")
    if engine == "python":
        return engine
    others = [c.name for c in components if not isinstance(c, FMUSlave)]
    reason = f"instance {others[0]} is not an FMU" if others else None
    if reason is None:
        try:
            load_library(fmu_dir)
        except (BuildError, OSError) as exc:
            reason = f"the tick executor is not available: {exc}"
    if reason is None:
        return "compiled"
    if engine == "compiled":
        raise ConfigError(f"engine compiled: {reason}")
    return "python"


def make_master(engine: str, system: System, components: Sequence[Component],
                observers: Sequence[Observer] = (), fmu_dir=None) -> Master:
    """The master `engine_for(engine, components, fmu_dir)` names, on `system` with `observers`."""
    if engine_for(engine, components, fmu_dir) == "compiled":
        return CompiledMaster(system, components, observers, library=load_library(fmu_dir))
    return Master(system, components, observers)
