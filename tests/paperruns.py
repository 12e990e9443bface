"""The full-length runs of the shipped scenarios, for conftest.py's `paper_logs`: started in other
processes as soon as the FMUs are built, so that they go on while the tests that do not need them run.

Under pytest-xdist every worker wants the same runs. They share one folder: each run is claimed by
whichever worker's process gets to it first (an exclusively created ``<name>.claim``), which writes
the log and then ``<name>.summary`` (or ``<name>.failed``); the others wait for that file. Two
workers thus split the runs between them instead of each doing all of them."""

from __future__ import annotations

import multiprocessing
import os
import pickle
import time
import traceback
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path

from cosim.record.files import write_new
from cosim.run import RunOptions, RunSummary, run_scenario
from cosim.system.scenario import load_scenario, shipped_scenarios

WAIT_S = 1200   # longest wait for a run another worker claimed (the longest run takes ~20 s)


def run_shipped(name: str, fmu_dir: Path, out: Path) -> RunSummary | None:
    """Run shipped scenario `name` to its stop time, its log at `out` (in a worker process); None if
    another process claimed that run first."""
    try:
        os.close(os.open(out.with_suffix(".claim"), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return None
    try:
        summary = run_scenario(load_scenario(name, fmu_dir=fmu_dir), RunOptions(output=out))
    except BaseException:
        write_new(out.with_suffix(".failed"), traceback.format_exc().encode())
        raise
    write_new(out.with_suffix(".summary"), pickle.dumps(summary))
    return summary


def _claimed_elsewhere(name: str, out: Path) -> RunSummary:
    """The summary of a run another worker claimed, once it has written it."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        if out.with_suffix(".summary").exists():
            return pickle.loads(out.with_suffix(".summary").read_bytes())
        if out.with_suffix(".failed").exists():
            raise RuntimeError(f"the full-length run of {name} failed in another worker:\n"
                               + out.with_suffix(".failed").read_text())
        time.sleep(0.05)
    raise TimeoutError(f"the full-length run of {name}, claimed by another worker, did not finish in {WAIT_S} s")


class PaperRuns:
    """Every shipped scenario's run into folder `out`, submitted at once to `workers` processes,
    longest first; runs other sessions' workers sharing `out` claimed first are theirs."""

    def __init__(self, fmu_dir: Path, out: Path, workers: int = 2):
        self.out = out
        # spawn: a fresh interpreter, nothing inherited from the test session but sys.path
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
        names = list(shipped_scenarios())
        stop = {n: load_scenario(n, fmu_dir=fmu_dir).system.stop_ns for n in names}
        self.futures: dict[str, Future] = {}
        for name in sorted(names, key=lambda n: -stop[n]):
            self.futures[name] = self.pool.submit(run_shipped, name, fmu_dir, out / f"{name}.mcap")
        self.futures = {n: self.futures[n] for n in names}   # back in the shipped order

    def summaries(self) -> dict[str, RunSummary]:
        done = {name: f.result() for name, f in self.futures.items()}
        return {name: s if s is not None else _claimed_elsewhere(name, self.out / f"{name}.mcap")
                for name, s in done.items()}

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)
