"""What the master steps and who watches it: the component and observer protocols, the run's result.

The master depends only on these: `runtime.slave.FMUSlave` is the real component,
the tests use fakes; the MCAP log and the Foxglove view are observers.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol, Sequence

import numpy as np

__all__ = ["Component", "Chunk", "Observer", "RunResult"]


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


@dataclass(frozen=True)
class Chunk:
    """Consecutive ticks of a run as the observers see them: per instance, its communication points
    in those ticks and its logged values there. Both masters deliver chunks: the Python master one
    tick each, the compiled executor up to `executor.CHUNK_TICKS` (fewer where a component logged a
    message, a value is not finite, or an observer asks for shorter ones with ``chunk_ns``). A
    one-tick chunk is still a chunk: an observer cannot tell how the ticks were cut, and must not
    depend on it (the log's file is the same either way)."""

    first_ns: int                   # the first tick's time (ns)
    last_ns: int                    # the last tick's time (ns)
    times: Sequence[np.ndarray]     # per instance: int64 ns of its points in the chunk, rising (may be empty)
    values: Sequence[np.ndarray]    # per instance: float64 (len(times[i]), len(logged_names)); an instance no
    #                                 observer watches has none. Valid during the call only: copy what you keep


class Observer(Protocol):
    """Receives what happens; never changes it.

    An observer may have an attribute ``instances`` (a set of instance indices): then only those
    instances' values are read for it (instances no observer wants are not read at all; the others
    may still appear in its chunks), and ``chunk_ns``: the longest stretch of simulated time it
    accepts in one chunk (the pacer: so that a live view moves smoothly).
    """

    def on_chunk(self, chunk: Chunk) -> None:
        """The values of a chunk of ticks. An error raised here ends the run at the chunk's first tick."""
    def on_status(self, t_ns: int, level: str, message: str) -> None:
        """A message from a component (after the chunk holding its tick) or from the master (level:
        info, warning, error)."""
    def on_finish(self, result: "RunResult") -> None:
        """The run ended (completed or not); called once."""


@dataclass
class RunResult:
    outcome: str                      # "complete" | "failed" | "interrupted"
    end_ns: int                       # last communication point reached
    error: str | None = None
    failed_instance: str | None = None
    messages: list[str] = field(default_factory=list)
    steps: dict[str, int] = field(default_factory=dict)
