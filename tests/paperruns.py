"""The full-length runs of the shipped scenarios, for conftest.py's `paper_logs`: started in other
processes as soon as the FMUs are built, so that they go on while the tests that do not need them run."""

from __future__ import annotations

import multiprocessing
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path

from cosim.run import RunOptions, RunSummary, run_scenario
from cosim.system.scenario import load_scenario, shipped_scenarios


def run_shipped(name: str, fmu_dir: Path, out: Path) -> RunSummary:
    """Run shipped scenario `name` to its stop time, its log at `out` (in a worker process)."""
    return run_scenario(load_scenario(name, fmu_dir=fmu_dir), RunOptions(output=out))


class PaperRuns:
    """Every shipped scenario's run, submitted at once to `workers` processes, longest first."""

    def __init__(self, fmu_dir: Path, out: Path, workers: int = 2):
        # spawn: a fresh interpreter, nothing inherited from the test session but sys.path
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
        names = list(shipped_scenarios())
        stop = {n: load_scenario(n, fmu_dir=fmu_dir).system.stop_ns for n in names}
        self.futures: dict[str, Future] = {}
        for name in sorted(names, key=lambda n: -stop[n]):
            self.futures[name] = self.pool.submit(run_shipped, name, fmu_dir, out / f"{name}.mcap")
        self.futures = {n: self.futures[n] for n in names}   # back in the shipped order

    def summaries(self) -> dict[str, RunSummary]:
        return {name: f.result() for name, f in self.futures.items()}

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)
