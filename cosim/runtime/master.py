"""The master: fixed-step, multi-rate co-simulation of a checked `System`.

Each instance steps at its own communication step, an integer multiple of the
base step; between its steps its inputs are held and its outputs stay as last
read. Time is integer nanoseconds. The master only decides what is called when:
components hide FMI (`runtime.slave.FMUSlave` is the real one; tests use fakes),
the exchange order is the algorithm object's (`runtime.algorithm`), and
observers (the MCAP log is one) receive values, they never reach back.

A tick at time t, over the instances due at t: exchange (the algorithm), then
observers see each due instance's variables, then every due instance steps from
t to t + its step (if that is within the stop time).

Stopping early: `run(stop_requested=...)` is asked once per tick, before the
tick; when it answers (a reason, e.g. "interrupted by SIGTERM") the run ends
there as "interrupted", between two ticks, so no observer is ever cut off half
way through a message. The caller decides what asks for a stop (`cosim.run`
turns stop signals into such requests).
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from ..errors import ComponentError, ConfigError
from ..system.system import NS_PER_S, System, data_flow_order
from .algorithm import ALGORITHMS
from .protocols import Component, Observer, RunResult

__all__ = ["Master"]


class Master:
    """Runs a checked `System` of components and tells observers what happened."""

    def __init__(self, system: System, components: Sequence[Component],
                 observers: Sequence[Observer] = ()):
        system.check()
        self.system = system
        self.components = list(components)
        self.observers = list(observers)
        names = [c.name for c in self.components]
        if names != [i.name for i in system.instances]:
            raise ConfigError("components do not match the system's instances")
        self.index = {n: i for i, n in enumerate(names)}
        self.decimation = [inst.step_ns // system.base_step_ns for inst in system.instances]
        self.outputs: list[np.ndarray] = [np.zeros(len(c.output_names)) for c in self.components]
        # per target instance: list of (source, source output indices, input setter)
        self.feeds: list[list[tuple[int, np.ndarray, Callable]]] = [[] for _ in self.components]
        self._plan_connections()
        ft = [c.feedthrough for c in self.components]
        edges = [(self.index[c.source], self.index[c.target]) for c in system.connections]
        self.order = data_flow_order(names, ft, edges)
        self.no_feedthrough = [i for i, f in enumerate(ft) if not f]
        self.exception: Exception | None = None   # an unexpected error that ended the last run

    def _plan_connections(self) -> None:
        grouped: dict[tuple[int, int], tuple[list[int], list[int]]] = {}
        for c in self.system.connections:
            src, dst = self.index[c.source], self.index[c.target]
            outs, ins = self.components[src].output_names, self.components[dst].input_names
            if c.output not in outs:
                raise ConfigError(f"connection {c}: {c.source} has no output {c.output!r}")
            if c.input not in ins:
                raise ConfigError(f"connection {c}: {c.target} has no input {c.input!r}")
            o, i = grouped.setdefault((dst, src), ([], []))
            o.append(list(outs).index(c.output))
            i.append(list(ins).index(c.input))
        for (dst, src), (o, i) in grouped.items():
            setter = self.components[dst].input_setter(np.array(i, dtype=np.intp))
            self.feeds[dst].append((src, np.array(o, dtype=np.intp), setter))

    # -- one tick ---------------------------------------------------------------------------

    def read(self, i: int) -> None:
        """Copy instance i's outputs (what its connections deliver until it is read again)."""
        self.outputs[i] = self.components[i].get_outputs()

    def write(self, i: int) -> None:
        """Set instance i's inputs from its sources' last read outputs."""
        for src, out_idx, setter in self.feeds[i]:
            setter(self.outputs[src][out_idx])

    def _relay_messages(self, i: int, t: int) -> None:
        for level, text in self.components[i].drain_messages():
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
        sysm = self.system
        start, stop, base = sysm.start_ns, sysm.stop_ns, sysm.base_step_ns
        steps = {c.name: 0 for c in self.components}
        watchers = [[o for o in self.observers if i in getattr(o, "instances", range(len(self.components)))]
                    for i in range(len(self.components))]
        result = RunResult("complete", start, steps=steps)
        algorithm = ALGORITHMS[sysm.algorithm]
        t = start
        try:
            for c in self.components:
                c.initialize(start / NS_PER_S, stop / NS_PER_S)
            n_ticks = (stop - start) // base
            for tick in range(n_ticks + 1):
                t = start + tick * base
                if stop_requested is not None:
                    reason = stop_requested()
                    if reason is not None:
                        result.outcome, result.error, result.end_ns = "interrupted", reason, t
                        break
                due = [i for i, d in enumerate(self.decimation) if tick % d == 0]
                algorithm.exchange(self, due, tick == 0)
                for i in due:
                    if watchers[i]:
                        values = self.components[i].get_logged()
                        for obs in watchers[i]:
                            obs.on_values(i, t, values)
                    self._relay_messages(i, t)   # always drained: messages must not pile up
                for i in due:
                    h = sysm.instances[i].step_ns
                    if t + h <= stop:
                        self.components[i].do_step(t / NS_PER_S, h / NS_PER_S)
                        steps[self.components[i].name] += 1
                result.end_ns = t
                if progress and tick % progress_every == 0:
                    progress(t)
        except ComponentError as exc:
            result.outcome, result.error = "failed", str(exc)
            result.failed_instance, result.messages = exc.instance, exc.messages
            result.end_ns = t
        except KeyboardInterrupt:
            result.outcome, result.error = "interrupted", "interrupted by the user (Ctrl-C)"
            result.end_ns = t
        except Exception as exc:  # an observer or component bug: still close everything, finish the log
            result.outcome, result.error = "failed", f"{type(exc).__name__}: {exc}"
            result.end_ns = t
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
