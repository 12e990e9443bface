"""The compiled tick executor: the Python master's plan, run in C a chunk of ticks at a time.

`CompiledMaster` is a `Master` whose tick loop is ``tick_executor.c``. Python still builds the
plan (`master.plan_ticks`: decimation, feeds, exchange order; which instances observers want),
initializes and closes the components and serves the observers. The C loop calls the FMUs' FMI
functions (the addresses fmpy loaded) for up to `chunk_ticks` ticks, copying connections and
writing every observed instance's logged values into preallocated rows, and returns. Python then
hands the rows to the observers in the Python master's order (or as blocks, to observers with
`protocols.BlockObserver.on_values_block`), relays the FMUs' logger messages where the Python
master would have, reports progress and asks whether to stop: before each chunk, and before each
tick it delivers row by row. A run therefore ends as the Python master's would, at the same
tick and with the same log (tests/test_executor.py); the FMUs may have stepped up to one chunk
further, which nothing observes.

`make_master` picks the engine: this one when every component is an `FMUSlave` and the
executor compiles, else the Python master (docs/engines.md, "Two masters").
"""

from __future__ import annotations

import functools
from ctypes import (CDLL, POINTER, Structure, addressof, byref, c_double, c_int32, c_int64, c_size_t, c_uint32,
                    c_void_p, create_string_buffer, sizeof)
from typing import Sequence

import numpy as np

from ..errors import BuildError, ConfigError
from ..fmu.build import build_executor
from ..system.system import NS_PER_S, System
from .master import Master
from .protocols import Component, Observer, RunResult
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
        # per instance: (position among the observers, observer) of all that want its values, of
        # those served row by row and of those served in blocks
        n = len(self.components)
        self.placed = [[(k, o) for k, o in enumerate(self.observers) if i in getattr(o, "instances", range(n))]
                       for i in range(n)]
        in_blocks = [[callable(getattr(o, "on_values_block", None)) for _, o in w] for w in self.placed]
        self.row_watchers = [[w for w, b in zip(ws, bs) if not b] for ws, bs in zip(self.placed, in_blocks)]
        self.block_watchers = [[w for w, b in zip(ws, bs) if b] for ws, bs in zip(self.placed, in_blocks)]
        # the block observers told when a chunk's blocks are all given, in observer order
        self.block_enders = [o for o in self.observers if callable(getattr(o, "on_values_block", None))
                             and callable(getattr(o, "on_blocks_end", None))]
        self.observed = [bool(w) for w in self.placed]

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

    def _run_ticks(self, result: RunResult, progress, progress_every: int, stop_requested) -> None:
        bound = _Bound(self)
        plan = bound.plan

        def clock() -> int:
            return plan.relay_tick
        for c in self.components:
            c.clock = clock
        try:
            total = (self.system.stop_ns - self.system.start_ns) // self.system.base_step_ns + 1
            tick = 0
            while tick < total:
                result.end_ns = self._time(tick)
                if stop_requested is not None:
                    reason = stop_requested()
                    if reason is not None:
                        result.outcome, result.error = "interrupted", reason
                        return
                failed = self.library.executor_run(byref(plan), min(self.chunk_ticks, total - tick))
                reached = plan.tick
                for i, c in enumerate(self.components):
                    result.steps[c.name] = bound.instances[i].steps
                limit = self._observed_at_failure(plan) if failed else None
                if not self._deliver(bound, tick, reached, limit, result, progress, progress_every, stop_requested):
                    return
                if failed:
                    result.end_ns = self._time(reached)
                    raise self._failure(bound)
                tick = reached
        finally:
            for c in self.components:
                c.clock = None

    # -- after a chunk ----------------------------------------------------------------------------

    def _observed_at_failure(self, plan: _Plan) -> int:
        """At the failing tick, the Python master had observed (and relayed) the due instances
        below this index: none if the exchange failed, all if a step did."""
        return {_GET_OUTPUTS: 0, _SET_INPUTS: 0, _GET_LOGGED: plan.failed_instance, _PLAN: plan.failed_instance,
                _DO_STEP: len(self.components)}[plan.failed_call]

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

    def _deliver(self, bound: _Bound, first: int, reached: int, limit: int | None, result: RunResult,
                 progress, progress_every: int, stop_requested) -> bool:
        """Give the observers ticks first .. reached - 1 and, after a failure at tick `reached`, the
        instances below `limit` there. False if a stop request ended the run on the way."""
        messages = any(c.has_messages for c in self.components)
        # a value that is not finite comes row by row too: an observer refusing it (the log: NaN is not
        # JSON) then ends the run at that point, as under the Python master (looked for only when some
        # observer takes blocks: the others get rows anyway)
        rowwise = messages or (any(self.block_watchers) and not all(
            np.isfinite(rows[:inst.n_rows]).all() for rows, inst, seen in zip(bound.rows, bound.instances,
                                                                              self.observed) if seen))
        if not rowwise and not any(self.row_watchers):
            self._give_blocks(bound, first, None, result)
            result.end_ns = self._time(reached - 1)   # as after the Python master's last tick of these
            if progress:
                for tick in range(first + (-first % progress_every), reached, progress_every):
                    progress(self._time(tick))
            return True
        # row by row, as the Python master: every observer so if a message is to be relayed
        watchers = self.placed if rowwise else self.row_watchers
        n = len(self.components)
        delivered = [0] * n
        cut = None   # (tick, instance, observer position) where delivery stopped
        tick = first
        try:
            for tick in range(first, reached if limit is None else reached + 1):
                t = self._time(tick)
                result.end_ns = t
                if stop_requested is not None:
                    reason = stop_requested()
                    if reason is not None:
                        result.outcome, result.error = "interrupted", reason
                        cut = (tick, 0, 0)
                        break
                for i in range(n if tick < reached else limit):
                    if tick % self.decimation[i]:
                        continue
                    if self.observed[i]:
                        values = bound.rows[i][delivered[i]]
                        for position, obs in watchers[i]:
                            cut = (tick, i, position)
                            obs.on_values(i, t, values)
                        delivered[i] += 1
                    if messages:
                        self._relay_messages(i, t, self.components[i].drain_messages(tick))
                cut = None
                if tick < reached and progress and tick % progress_every == 0:
                    progress(t)
        except BaseException:
            result.steps = self._steps_before(tick)
            if not rowwise:
                self._give_blocks(bound, first, cut, result)
            raise
        if cut is not None:
            result.steps = self._steps_before(cut[0])
        if not rowwise:
            self._give_blocks(bound, first, cut, result)
        return cut is None

    def _give_blocks(self, bound: _Bound, first: int, cut, result: RunResult) -> None:
        """Each block observer's rows of the chunk from tick `first`: all of them, or those the
        Python master would have delivered before `cut` (tick, instance, observer position); then
        `on_blocks_end` to those that have it, whatever happened."""
        try:
            self._give_each_block(bound, first, cut, result)
        finally:
            for obs in self.block_enders:
                obs.on_blocks_end()

    def _give_each_block(self, bound: _Bound, first: int, cut, result: RunResult) -> None:
        for i, watchers in enumerate(self.block_watchers):
            if not watchers:
                continue
            d = self.decimation[i]
            first_due = first + (-first % d)
            n_rows = bound.instances[i].n_rows
            for position, obs in watchers:
                n = n_rows
                if cut is not None:
                    tick, instance, at = cut
                    n = min(n_rows, max(0, -(-(tick - first_due) // d)))
                    if tick % d == 0 and (i < instance or (i == instance and position < at)):
                        n = min(n_rows, n + 1)
                if n == 0:
                    continue
                ticks = first_due + d * np.arange(n, dtype=np.int64)
                t_ns = self.system.start_ns + ticks * self.system.base_step_ns
                try:
                    obs.on_values_block(i, t_ns, bound.rows[i][:n])
                except BaseException:
                    result.end_ns = int(t_ns[0])
                    result.steps = self._steps_before(int(ticks[0]))
                    raise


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
