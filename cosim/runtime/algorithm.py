"""Exchange algorithms: in which order a tick reads outputs and sets inputs.

The master picks one object per run (`ALGORITHMS[system.algorithm]`), so the
tick itself has no branch on the algorithm. Both work on a `Tick` view of the
master: `read(i)` copies instance i's outputs, `write(i)` sets its inputs from
its sources' last read outputs.

Gauss-Seidel, over the instances due at a tick (docs/model.md section 6):
  1. read the outputs of instances without direct feedthrough;
  2. visit instances with feedthrough in data-flow order: set inputs from the
     sources' current outputs, read outputs;
  3. set the inputs of instances without feedthrough.

Jacobi: read every due instance's outputs, then set every due instance's inputs
from them: each connection sees the values of the previous communication point.

The first tick (the start time) exchanges in data-flow order under both, so no
instance takes its first step on inputs that were never set: the consistent
initial values that libcosim and ecos establish in initialization mode. Without
it a Jacobi run's first step would use the outputs that feedthrough instances
compute from their inputs' start values (zeros).
"""

from __future__ import annotations

from typing import Protocol, Sequence

__all__ = ["Tick", "GaussSeidel", "Jacobi", "ALGORITHMS"]


class Tick(Protocol):
    order: Sequence[int]            # instances with feedthrough, in data-flow order
    no_feedthrough: Sequence[int]   # the others, in declaration order

    def read(self, i: int) -> None: ...
    def write(self, i: int) -> None: ...


class GaussSeidel:
    name = "gauss-seidel"

    def exchange(self, m: Tick, due: Sequence[int], initial: bool) -> None:
        due_set = set(due)
        for i in m.no_feedthrough:
            if i in due_set:
                m.read(i)
        for i in m.order:
            if i in due_set:
                m.write(i)
                m.read(i)
        for i in m.no_feedthrough:
            if i in due_set:
                m.write(i)


class Jacobi:
    name = "jacobi"

    def exchange(self, m: Tick, due: Sequence[int], initial: bool) -> None:
        if initial:
            GaussSeidel.exchange(self, m, due, initial)
            return
        for i in due:
            m.read(i)
        for i in due:
            m.write(i)


ALGORITHMS = {a.name: a() for a in (GaussSeidel, Jacobi)}
"""The algorithm objects by the name a scenario's ``algorithm`` key gives."""
