"""What the master steps and who watches it: the component and observer protocols, the run's result.

The master depends only on these: `runtime.slave.FMUSlave` is the real component,
the tests use fakes; the MCAP log and the Foxglove view are observers.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol, Sequence

import numpy as np

__all__ = ["Component", "Observer", "BlockObserver", "RunResult"]


class Component(Protocol):
    """What the master needs of an instance (an FMU, or a fake in tests)."""

    name: str
    input_names: Sequence[str]    # scalar inputs that connections may drive
    output_names: Sequence[str]   # scalar outputs
    logged_names: Sequence[str]   # what observers receive: inputs, outputs, locals
    feedthrough: bool             # some output depends directly on some input

    def initialize(self, start: float, stop: float) -> None:
        """Set up the instance for a run from `start` to `stop` (s)."""
    def input_setter(self, index: np.ndarray) -> Callable[[np.ndarray], None]:
        """A function that sets the inputs at `index` (into input_names) to its argument."""
    def get_outputs(self) -> np.ndarray:
        """The current value of every output, in output_names order."""
    def get_logged(self) -> np.ndarray:
        """The current value of every logged variable, in logged_names order."""
    def do_step(self, t: float, h: float) -> None:
        """Advance from `t` to `t + h` (s)."""
    def drain_messages(self) -> list[tuple[str, str]]:
        """Logger messages (level, text) since the last call."""
    def close(self) -> None:
        """Free the instance; called once, whatever happened."""


class Observer(Protocol):
    """Receives what happens; never changes it.

    An observer may have an attribute ``instances`` (a set of instance indices):
    then it only receives those instances' values, and instances no observer
    wants are not read at all. It may also have `BlockObserver.on_values_block`,
    a faster way to take many communication points at once.
    """

    def on_values(self, instance: int, t_ns: int, values: np.ndarray) -> None:
        """Instance `instance`'s logged values at its communication point `t_ns` (ns)."""
    def on_status(self, t_ns: int, level: str, message: str) -> None:
        """A message from a component or from the master (level: info, warning, error)."""
    def on_finish(self, result: "RunResult") -> None:
        """The run ended (completed or not); called once."""


class BlockObserver(Observer, Protocol):
    """An observer that also takes values a block at a time (optional; `Observer` is enough).

    The compiled executor (`runtime.executor`) runs ticks in chunks and then hands each observer
    with this method one block per instance it watches, in instance order, after the chunk's
    row-by-row `on_values` calls to the observers without it, and then calls `on_blocks_end` (if
    the observer has it) once the chunk's blocks are all given. A chunk in which a component message
    is relayed, or holding a value that is not finite, comes to every observer row by row instead,
    so that `on_status` keeps its place among the values and a refusal of the value ends the run
    where it would under the Python master. The Python master always calls `on_values`. If the run ends inside a chunk
    (a stop request, another observer's error) the blocks hold the points the Python master would
    have delivered by then. An error raised here ends the run at the block's first point.
    """

    def on_values_block(self, instance: int, t_ns: np.ndarray, values: np.ndarray) -> None:
        """Instance `instance`'s logged values at its communication points `t_ns` (int64 ns, rising):
        ``values[k]`` is what `on_values` would get for ``t_ns[k]``. Both arrays are only valid
        during the call (the executor reuses them): copy what you keep."""

    def on_blocks_end(self) -> None:
        """Optional: every block of the chunk has been given (also when giving them failed), so an
        observer that merges several instances' blocks (the log) can do so now."""


@dataclass
class RunResult:
    outcome: str                      # "complete" | "failed" | "interrupted"
    end_ns: int                       # last communication point reached
    error: str | None = None
    failed_instance: str | None = None
    messages: list[str] = field(default_factory=list)
    steps: dict[str, int] = field(default_factory=dict)
