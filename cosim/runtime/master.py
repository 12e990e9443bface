"""The master: fixed-step, multi-rate co-simulation of a checked `System`.

Each instance steps at its own communication step, an integer multiple of the
base step; between its steps its inputs are held and its outputs stay as last
read. Time is integer nanoseconds. The master only decides what is called when:
components hide FMI (`runtime.slave.FMUSlave` is the real one; tests use fakes),
the exchange order is the algorithm object's (`runtime.algorithm`), and
observers (the MCAP log is one) receive values, they never reach back.

A tick at time t, over the instances due at t: exchange (the algorithm), then
the observers get the tick as a one-tick `protocols.Chunk` (every due instance's
variables), then the components' logger messages of the tick, then every due
instance steps from t to t + its step (if that is within the stop time).

Stopping early: `run(stop_requested=...)` is asked once per tick, before the
tick; when it answers (a reason, e.g. "interrupted by SIGTERM") the run ends
there as "interrupted", between two ticks, so no observer is ever cut off half
way through a message. The caller decides what asks for a stop (`cosim.run`
turns stop signals into such requests).

This class is the reference. `runtime.executor.CompiledMaster` runs the same plan
(`plan_ticks`) in C, a chunk of ticks at a time, for systems of FMUs, with the same
calls, observations and logs; it replaces only `_run_ticks`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ..errors import ComponentError, ConfigError
from ..system.system import NS_PER_S, System, data_flow_order
from .algorithm import ALGORITHMS
from .protocols import Chunk, Component, Observer, RunResult

__all__ = ["Master", "Feed", "TickPlan", "plan_ticks"]


@dataclass(frozen=True)
class Feed:
    """Inputs of one target set from one source's outputs, in one call."""

    source: int             # the source instance
    outputs: np.ndarray     # indices into the source's output_names
    inputs: np.ndarray      # indices into the target's input_names, element by element


@dataclass(frozen=True)
class TickPlan:
    """What is decided before the first tick: the Python master runs it, and so does the compiled
    executor (`runtime.executor`), which is why it is worked out in one place."""

    decimation: list[int]        # instance i is due at ticks k with k % decimation[i] == 0
    feeds: list[list[Feed]]      # per target instance, in the order they are set
    order: list[int]             # instances with feedthrough, in data-flow order
    no_feedthrough: list[int]    # the others, in declaration order


def plan_ticks(system: System, components: Sequence[Component]) -> TickPlan:
    """The plan of a checked `system` run on `components` (one per instance, in order); a
    ConfigError if they do not match or a connection names what a component lacks."""
    names = [c.name for c in components]
    if names != [i.name for i in system.instances]:
        raise ConfigError("components do not match the system's instances")
    index = {n: i for i, n in enumerate(names)}
    grouped: dict[tuple[int, int], tuple[list[int], list[int]]] = {}
    for c in system.connections:
        src, dst = index[c.source], index[c.target]
        outs, ins = components[src].output_names, components[dst].input_names
        if c.output not in outs:
            raise ConfigError(f"connection {c}: {c.source} has no output {c.output!r}")
        if c.input not in ins:
            raise ConfigError(f"connection {c}: {c.target} has no input {c.input!r}")
        o, i = grouped.setdefault((dst, src), ([], []))
        o.append(list(outs).index(c.output))
        i.append(list(ins).index(c.input))
    feeds: list[list[Feed]] = [[] for _ in components]
    for (dst, src), (o, i) in grouped.items():
        feeds[dst].append(Feed(src, np.array(o, dtype=np.intp), np.array(i, dtype=np.intp)))
    ft = [c.feedthrough for c in components]
    edges = [(index[c.source], index[c.target]) for c in system.connections]
    return TickPlan(decimation=[inst.step_ns // system.base_step_ns for inst in system.instances], feeds=feeds,
                    order=data_flow_order(names, ft, edges), no_feedthrough=[i for i, f in enumerate(ft) if not f])


class Master:
    """Runs a checked `System` of components and tells observers what happened."""

    engine = "python"

    def __init__(self, system: System, components: Sequence[Component],
                 observers: Sequence[Observer] = ()):
        system.check()
        self.system = system
        self.components = list(components)
        self.observers = list(observers)
        self.plan = plan_ticks(system, self.components)
        self.index = {c.name: i for i, c in enumerate(self.components)}
        self.decimation = self.plan.decimation
        self.order, self.no_feedthrough = self.plan.order, self.plan.no_feedthrough
        self.outputs: list[np.ndarray] = [np.zeros(len(c.output_names)) for c in self.components]
        # per target instance: list of (source, source output indices, input setter)
        self.feeds: list[list[tuple[int, np.ndarray, Callable]]] = [
            [(f.source, f.outputs, self.components[dst].input_setter(f.inputs)) for f in feeds]
            for dst, feeds in enumerate(self.plan.feeds)]
        # per instance: the observers that want its values (an ``instances`` attribute, or all)
        self.watchers = [[o for o in self.observers if i in getattr(o, "instances", range(len(self.components)))]
                         for i in range(len(self.components))]
        self.exception: Exception | None = None   # an unexpected error that ended the last run
        # what a chunk holds for an instance with no point in it
        self._no_times = [np.empty(0, dtype=np.int64) for _ in self.components]
        self._no_values = [np.empty((0, len(c.logged_names))) for c in self.components]

    # -- one tick ---------------------------------------------------------------------------

    def read(self, i: int) -> None:
        """Copy instance i's outputs (what its connections deliver until it is read again)."""
        self.outputs[i] = self.components[i].get_outputs()

    def write(self, i: int) -> None:
        """Set instance i's inputs from its sources' last read outputs."""
        for src, out_idx, setter in self.feeds[i]:
            setter(self.outputs[src][out_idx])

    def _relay_messages(self, i: int, t: int, messages=None) -> None:
        """Give instance i's logger messages (default: all it has) to every observer, at `t`."""
        for level, text in self.components[i].drain_messages() if messages is None else messages:
            for obs in self.observers:
                obs.on_status(t, level, f"{self.components[i].name}: {text}")

    # -- the run ------------------------------------------------------------------------------

    def run(self, progress: Callable[[int], None] | None = None, progress_every: int = 500,
            stop_requested: Callable[[], str | None] | None = None) -> RunResult:
        """Initialize, step to the stop time, close every component; never raises for a
        component failure or Ctrl-C: the result says how the run ended. Every observer is
        finished even if another one raises there; that error is raised afterwards.

        `stop_requested`, if given, is called once before each tick: None means go on; a
        string ends the run at that tick (not stepped, not observed) as "interrupted", with the
        string as its error. A KeyboardInterrupt raised anywhere in the loop ends it the same
        way, but wherever it struck (prefer `stop_requested`)."""
        start, stop = self.system.start_ns, self.system.stop_ns
        result = RunResult("complete", start, steps={c.name: 0 for c in self.components})
        try:
            for c in self.components:
                c.initialize(start / NS_PER_S, stop / NS_PER_S)
            self._run_ticks(result, progress, progress_every, stop_requested)
        except ComponentError as exc:
            result.outcome, result.error = "failed", str(exc)
            result.failed_instance, result.messages = exc.instance, exc.messages
        except KeyboardInterrupt:
            result.outcome, result.error = "interrupted", "interrupted by the user (Ctrl-C)"
        except Exception as exc:  # an observer or component bug: still close everything, finish the log
            result.outcome, result.error = "failed", f"{type(exc).__name__}: {exc}"
            self.exception = exc
        finally:
            for c in self.components:
                try:
                    c.close()
                except Exception as exc:  # closing must reach every instance
                    if result.outcome == "complete":
                        result.outcome, result.error = "failed", f"closing {c.name}: {exc}"
        finish_error = None
        for obs in self.observers:
            try:
                if result.outcome != "complete":
                    obs.on_status(result.end_ns, "error", result.error or result.outcome)
                obs.on_finish(result)
            except Exception as exc:  # one observer's bug must not keep the others (the log) from finishing
                finish_error = finish_error or exc
        if finish_error is not None:
            self.exception = self.exception or finish_error
            raise finish_error
        return result

    def _run_ticks(self, result: RunResult, progress, progress_every: int, stop_requested) -> None:
        """Every tick from the start time to the stop time, one at a time. `result.end_ns` is the
        tick under way (what a failure reports), `result.steps` counts each instance's steps."""
        sysm = self.system
        start, stop, base = sysm.start_ns, sysm.stop_ns, sysm.base_step_ns
        algorithm = ALGORITHMS[sysm.algorithm]
        n_ticks = (stop - start) // base
        for tick in range(n_ticks + 1):
            t = start + tick * base
            result.end_ns = t
            if stop_requested is not None:
                reason = stop_requested()
                if reason is not None:
                    result.outcome, result.error = "interrupted", reason
                    return
            due = [i for i, d in enumerate(self.decimation) if tick % d == 0]
            algorithm.exchange(self, due, tick == 0)
            times, values = list(self._no_times), list(self._no_values)
            for i in due:
                if self.watchers[i]:
                    times[i] = np.array([t], dtype=np.int64)
                    values[i] = self.components[i].get_logged()[np.newaxis, :]
            chunk = Chunk(t, t, times, values)
            for obs in self.observers:
                obs.on_chunk(chunk)
            for i in due:
                self._relay_messages(i, t)   # always drained: messages must not pile up
            for i in due:
                h = sysm.instances[i].step_ns
                if t + h <= stop:
                    self.components[i].do_step(t / NS_PER_S, h / NS_PER_S)
                    result.steps[self.components[i].name] += 1
            if progress and tick % progress_every == 0:
                progress(t)
