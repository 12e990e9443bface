"""Pacing: an observer that holds the run back to wall-clock time, so that a person can watch it live.

The master knows nothing of wall time; this observer sleeps in `on_chunk` until
the wall clock has caught up with the simulated time of the chunk's last tick (divided by `factor`: 1 is
real time, 0.5 half speed, 2 twice as fast). It never speeds anything up: a run
slower than the factor asks for just runs as fast as it can. The clock starts at
the first communication point, so extracting and instantiating the FMUs is not
counted. It asks for chunks of at most `CHUNK_NS` (one display step), so that a live
view moves in steps a person does not see.
"""

from __future__ import annotations

import time

__all__ = ["Pacer", "CHUNK_NS"]

CHUNK_NS = 20_000_000


class Pacer:
    """Observer pacing the run to `factor` times real time, at the end of every chunk (`steps`: each
    instance's step in ns; it watches the one with the smallest, and reads nothing of it)."""

    chunk_ns = CHUNK_NS

    def __init__(self, factor: float, steps: list[int]):
        if not factor > 0:
            raise ValueError(f"the real-time factor must be positive, not {factor}")
        self.factor = factor
        self.instances = {min(range(len(steps)), key=lambda i: steps[i])} if steps else set()
        self._origin: tuple[int, float] | None = None   # (simulated ns, wall s) at the first point

    def on_chunk(self, chunk) -> None:
        t_ns = chunk.last_ns
        now = time.perf_counter()
        if self._origin is None:
            self._origin = (t_ns, now)
            return
        t0, w0 = self._origin
        ahead = w0 + (t_ns - t0) / 1e9 / self.factor - now
        if ahead > 0:
            time.sleep(ahead)

    def on_status(self, t_ns, level, message) -> None:
        pass

    def on_finish(self, result) -> None:
        pass
