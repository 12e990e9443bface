"""The master algorithm: fixed-step, multi-rate, Gauss-Seidel or Jacobi.

Each instance steps at its own communication step, an integer multiple of the
base step; between its steps its inputs are held and its outputs stay as last
read. Time is integer nanoseconds. The master only decides what is called when:
components hide FMI (`slave.FMUSlave` is the real one; tests use fakes) and
observers (the MCAP log is one) receive values, they never reach back.

Gauss-Seidel tick at time t (spec section 6), over the instances due at t:
  1. read the outputs of instances without direct feedthrough;
  2. visit instances with feedthrough in data-flow order: set inputs from the
     sources' current outputs, read outputs;
  3. set the inputs of instances without feedthrough;
  4. observers see each due instance's variables;
  5. step every due instance from t to t + its step (if that is within the stop time).

Jacobi tick: read every due instance's outputs, then set every due instance's
inputs from them, then observe, then step: each connection sees the values of
the previous communication point.

The first tick (the start time) exchanges in data-flow order under both
algorithms, so no instance takes its first step on inputs that were never set:
the consistent initial values that libcosim and ecos establish in initialization
mode. Without it a Jacobi run's first step would use the outputs that
feedthrough instances compute from their inputs' start values (zeros).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol, Sequence

import numpy as np

from .system import NS_PER_S, ConfigError, System

__all__ = ["Component", "ComponentError", "Observer", "RunResult", "Master", "data_flow_order"]


class ComponentError(RuntimeError):
    """An instance returned a status worse than warning; carries its logger messages."""

    def __init__(self, instance: str, call: str, status: str, messages: Sequence[str] = ()):
        self.instance, self.call, self.status = instance, call, status
        self.messages = list(messages)
        detail = f": {self.messages[-1]}" if self.messages else ""
        super().__init__(f"instance {instance}: {call} returned {status}{detail}")


class Component(Protocol):
    """What the master needs of an instance (an FMU, or a fake in tests)."""

    name: str
    input_names: Sequence[str]    # scalar inputs that connections may drive
    output_names: Sequence[str]   # scalar outputs
    logged_names: Sequence[str]   # what observers receive: inputs, outputs, locals
    feedthrough: bool             # some output depends directly on some input

    def initialize(self, start: float, stop: float) -> None: ...
    def input_setter(self, index: np.ndarray) -> Callable[[np.ndarray], None]:
        """A function that sets the inputs at `index` (into input_names) to its argument."""
    def get_outputs(self) -> np.ndarray: ...
    def get_logged(self) -> np.ndarray: ...
    def do_step(self, t: float, h: float) -> None: ...
    def drain_messages(self) -> list[tuple[str, str]]:
        """Logger messages (level, text) since the last call."""
    def close(self) -> None: ...


class Observer(Protocol):
    """Receives what happens; never changes it.

    An observer may have an attribute ``instances`` (a set of instance indices):
    then it only receives those instances' values, and instances no observer
    wants are not read at all.
    """

    def on_values(self, instance: int, t_ns: int, values: np.ndarray) -> None: ...
    def on_status(self, t_ns: int, level: str, message: str) -> None: ...
    def on_finish(self, result: "RunResult") -> None: ...


@dataclass
class RunResult:
    outcome: str                      # "complete" | "failed" | "interrupted"
    end_ns: int                       # last communication point reached
    error: str | None = None
    failed_instance: str | None = None
    messages: list[str] = field(default_factory=list)
    steps: dict[str, int] = field(default_factory=dict)


def data_flow_order(names: Sequence[str], feedthrough: Sequence[bool],
                    edges: Sequence[tuple[int, int]]) -> list[int]:
    """Topological order of the instances with feedthrough (stable in declaration order).

    `edges` are (source, target) instance indices of connections. Only edges into
    a feedthrough instance constrain the order; a cycle among them is an
    algebraic loop and raises ConfigError naming it.
    """
    deps = {i: set() for i, ft in enumerate(feedthrough) if ft}
    for src, dst in edges:
        if dst in deps and src in deps and src != dst:
            deps[dst].add(src)
        elif dst in deps and src == dst:
            raise ConfigError(f"algebraic loop: {names[dst]} feeds itself through direct feedthrough")
    order, done = [], set()
    while len(order) < len(deps):
        ready = [i for i in sorted(deps) if i not in done and deps[i] <= done]
        if not ready:
            loop = [names[i] for i in sorted(deps) if i not in done]
            raise ConfigError("algebraic loop of direct-feedthrough connections among: " + ", ".join(loop))
        order.append(ready[0])
        done.add(ready[0])
    return order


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

    def _read(self, i: int) -> None:
        self.outputs[i] = self.components[i].get_outputs()

    def _write(self, i: int) -> None:
        for src, out_idx, setter in self.feeds[i]:
            setter(self.outputs[src][out_idx])

    def _exchange(self, due: list[int], initial: bool = False) -> None:
        """Set the inputs of the due instances; `initial`: the start time, always in data-flow order."""
        if self.system.algorithm == "jacobi" and not initial:
            for i in due:
                self._read(i)
            for i in due:
                self._write(i)
            return
        due_set = set(due)
        for i in self.no_feedthrough:
            if i in due_set:
                self._read(i)
        for i in self.order:
            if i in due_set:
                self._write(i)
                self._read(i)
        for i in self.no_feedthrough:
            if i in due_set:
                self._write(i)

    def _relay_messages(self, i: int, t: int) -> None:
        for level, text in self.components[i].drain_messages():
            for obs in self.observers:
                obs.on_status(t, level, f"{self.components[i].name}: {text}")

    # -- the run ------------------------------------------------------------------------------

    def run(self, progress: Callable[[int], None] | None = None, progress_every: int = 500) -> RunResult:
        """Initialize, step to the stop time, close every component; never raises for a
        component failure or Ctrl-C: the result says how the run ended. Every observer is
        finished even if another one raises there; that error is raised afterwards."""
        sysm = self.system
        start, stop, base = sysm.start_ns, sysm.stop_ns, sysm.base_step_ns
        steps = {c.name: 0 for c in self.components}
        watchers = [[o for o in self.observers if i in getattr(o, "instances", range(len(self.components)))]
                    for i in range(len(self.components))]
        result = RunResult("complete", start, steps=steps)
        t = start
        try:
            for c in self.components:
                c.initialize(start / NS_PER_S, stop / NS_PER_S)
            n_ticks = (stop - start) // base
            for tick in range(n_ticks + 1):
                t = start + tick * base
                due = [i for i, d in enumerate(self.decimation) if tick % d == 0]
                self._exchange(due, initial=tick == 0)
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
