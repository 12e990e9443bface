"""A co-simulation system: named instances, their rates and their connections.

Plain data, checked once before anything runs. The master steps it; the scenario
loader builds it from a TOML file. Time is integer nanoseconds throughout.
"""

from __future__ import annotations

import math

from dataclasses import dataclass, field
from typing import Sequence

from ..errors import ConfigError
from ..roles import Roles, find_roles

__all__ = ["Instance", "Connection", "System", "NS_PER_S", "seconds_to_ns", "data_flow_order"]

NS_PER_S = 1_000_000_000
MAX_SECONDS = 1e9   # about 31 years: any time in ns fits an int64 (and MCAP's u64 log times)


def seconds_to_ns(seconds: float, what: str) -> int:
    """Convert a time in s to integer ns; reject values that are not whole nanoseconds."""
    if not math.isfinite(seconds * NS_PER_S) or abs(seconds) > MAX_SECONDS:
        raise ConfigError(f"{what} = {seconds!r} s is out of range (at most {MAX_SECONDS:g} s)")
    ns = round(seconds * NS_PER_S)
    # 0.01 ns is far above float round-off for any run shorter than a day
    if abs(ns - seconds * NS_PER_S) > 0.01:
        raise ConfigError(f"{what} = {seconds!r} s is not a whole number of nanoseconds")
    return ns


@dataclass
class Instance:
    """One FMU instance: which FMU, its parameters and its communication step (ns)."""

    name: str
    fmu: str                                 # model name, e.g. "Camera"
    step_ns: int
    parameters: dict[str, float | int | bool] = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    """``source.output -> target.input`` between scalar variables."""

    source: str
    output: str
    target: str
    input: str

    def __str__(self) -> str:
        return f"{self.source}.{self.output} -> {self.target}.{self.input}"


@dataclass
class System:
    instances: list[Instance]
    connections: list[Connection]
    base_step_ns: int
    stop_ns: int
    start_ns: int = 0
    algorithm: str = "gauss-seidel"          # or "jacobi"

    @property
    def roles(self) -> Roles:
        """Which instance is the plant, the camera, the controller, ... (see `cosim.roles`)."""
        return find_roles([(i.name, i.fmu) for i in self.instances],
                          [(c.source, c.output, c.target, c.input) for c in self.connections])

    def instance(self, name: str) -> Instance:
        for inst in self.instances:
            if inst.name == name:
                return inst
        raise ConfigError(f"no instance named {name!r}")

    def check(self) -> None:
        """Rates and algorithm; variable-level checks need the model descriptions (master)."""
        if self.algorithm not in ("gauss-seidel", "jacobi"):
            raise ConfigError(f"algorithm {self.algorithm!r} is not 'gauss-seidel' or 'jacobi'")
        if self.base_step_ns <= 0:
            raise ConfigError(f"base step {self.base_step_ns} ns must be positive")
        if self.stop_ns <= self.start_ns:
            raise ConfigError("stop time must be after the start time")
        names = [i.name for i in self.instances]
        if len(set(names)) != len(names):
            raise ConfigError(f"instance names are not unique: {names}")
        for inst in self.instances:
            if inst.step_ns <= 0 or inst.step_ns % self.base_step_ns:
                raise ConfigError(
                    f"instance {inst.name}: step {inst.step_ns / NS_PER_S!r} s is not a positive "
                    f"multiple of the base step {self.base_step_ns / NS_PER_S!r} s")
        for c in self.connections:
            if c.source not in names:
                raise ConfigError(f"connection {c}: no instance named {c.source!r}")
            if c.target not in names:
                raise ConfigError(f"connection {c}: no instance named {c.target!r}")
        seen = {}
        for c in self.connections:
            key = (c.target, c.input)
            if key in seen:
                raise ConfigError(f"input {c.target}.{c.input} is driven twice: by {seen[key]} and by {c}")
            seen[key] = c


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
