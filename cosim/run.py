"""Run a scenario: FMU instances, observers and the master, then a summary.

This is the execution layer: it decides nothing about stepping (the master
does) and formats nothing into the log (the observers do). It owns the
lifetimes: FMUs are unpacked once per file into a temporary folder that is
removed afterwards, whatever happened, or (studies) into the process's folders
that its next run reuses (`fmu.unpack`).

Stop signals: while a run is under way (in the main thread), SIGINT (Ctrl-C),
SIGTERM and SIGHUP do not raise anything; they only ask the master to stop,
and it does so between two ticks (`StopSignals`). So no observer, and no MCAP
writer in the middle of a chunk, is ever cut off: the log is finished with
every message it was given, marked "interrupted" with the signal's name.
"""

from __future__ import annotations

import datetime as _dt
import gc
import json
import math
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from .analysis.validate import check_scenario_rules
from .fmu.unpack import unpacked_for_run
from .record.foxglove_view import FoxgloveView
from .record.instance_schema import rows_per_block
from .record.mcap_log import FLUSH_EVERY_NS, McapLog
from .record.metadata import run_metadata
from .runtime.executor import engine_for, make_master
from .runtime.pacing import Pacer
from .runtime.protocols import RunResult
from .runtime.slave import FMUSlave
from .errors import ScenarioError
from .system.scenario import (DEFAULT_DISPLAY_STEP_NS, Scenario, check_log_relative, check_output_template,
                              load_scenario)
from .system.system import NS_PER_S

__all__ = ["RunOptions", "RunSummary", "ImageErrorStats", "StopSignals", "STOP_SIGNALS", "run_scenario",
           "prepare_scenario", "default_log_path"]

# the signals that stop a run cleanly (SIGHUP does not exist on Windows)
STOP_SIGNALS = tuple(s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP")) if s is not None)


@dataclass
class RunOptions:
    output: Path | None = None        # None: the scenario's output template
    log: bool = True                  # False: no MCAP file (benchmarks)
    progress: bool = False
    debug_logging: bool = False
    flush_every_ns: int = FLUSH_EVERY_NS   # the log's file chunks: windows of this much simulated time
    observers: tuple = ()             # extra observers: callables (components, system) -> Observer
    force: bool = False               # replace an existing log at the output path
    logs_dir: Path = Path("logs")     # the folder a scenario's output template is relative to
    live: object = None               # a started `record.live.LiveServer` the log tees into (the caller closes it)
    realtime: float | None = None     # pace the run to this many times real time (`runtime.pacing.Pacer`)
    engine: str = "auto"              # "auto", "python" or "compiled" (`runtime.executor.make_master`)
    keep_unpacked: bool = False       # leave the FMUs unpacked for this process's next run (`fmu.unpack`;
                                      # a study's rows): else the run removes its own copy when it ends


@dataclass
class RunSummary:
    scenario: str
    outcome: str
    sim_time_s: float
    wall_time_s: float
    final_error_px: float | None
    rms_error_px: float | None
    max_error_px: float | None
    log_path: Path | None
    result: RunResult
    counts: dict[str, int] = field(default_factory=dict)
    stop_signal: int | None = None    # the first stop signal received during the run, if any
    engine: str = "python"            # the master that ran it: "python" or "compiled"

    @property
    def real_time_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else math.inf

    def lines(self) -> list[str]:
        def px(v):
            return "n/a" if v is None else f"{v:.4g} px"
        out = [f"scenario          {self.scenario}",
               f"outcome           {self.outcome}" + (f" ({self.result.error})" if self.result.error else ""),
               f"engine            {self.engine}",
               f"simulated time    {self.sim_time_s:.6g} s",
               f"wall time         {self.wall_time_s:.3f} s",
               f"real-time factor  {self.real_time_factor:.2f}",
               f"final |e|         {px(self.final_error_px)}",
               f"RMS |e|           {px(self.rms_error_px)}",
               f"max |e|           {px(self.max_error_px)}"]
        if self.log_path:
            out.append(f"log               {self.log_path}")
        return out


class ImageErrorStats:
    """Observer: the norm of the visual controller's image error e, for the summary."""

    def __init__(self, components, controller: str | None):
        """`controller`: the visual controller's instance name (None: nothing to measure)."""
        self.instance, self.index = None, None
        for i, c in enumerate(components):
            if c.name == controller:
                names = list(c.logged_names)
                self.instance = i
                self.index = np.array([names.index(f"e[{k}]") for k in (1, 2, 3)])
        self.instances = set() if self.instance is None else {self.instance}
        self.sum_sq, self.n, self.last, self.max = 0.0, 0, None, 0.0

    def on_chunk(self, chunk):
        """The norms of a chunk's rows; the running sum of squares one row at a time, so that it is the
        same bits however the ticks were cut into chunks."""
        values = chunk.values[self.instance] if self.instance is not None else ()
        if len(values):
            e = values[:, self.index]
            squares = e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1] + e[:, 2] * e[:, 2]
            for sq in squares.tolist():
                self.sum_sq += sq
            norms = np.sqrt(squares)
            self.n += len(norms)
            self.last = float(norms[-1])
            compared = norms[~np.isnan(norms)]   # as max() row by row: a NaN is never larger
            if compared.size:
                self.max = max(self.max, float(compared.max()))

    def on_status(self, t_ns, level, message):
        pass

    def on_finish(self, result):
        pass

    @property
    def rms(self):
        return math.sqrt(self.sum_sq / self.n) if self.n else None


class StopSignals:
    """A context in which stop signals only ask for a stop, to be acted on between ticks.

    Inside ``with StopSignals() as stop:`` (in the main thread; elsewhere nothing is installed
    and `stop()` stays None) each of `signals` whose handler was not SIG_IGN gets a handler
    that records the first signal and does nothing else; `stop()` is then the reason to give
    the master ("interrupted by SIGTERM"), `signum` the signal. Later signals (a second Ctrl-C
    while the log is being finished) are ignored. On leaving, the previous handlers are back.
    """

    def __init__(self, signals: Sequence[int] = STOP_SIGNALS):
        self.signals = tuple(signals)
        self.signum: int | None = None
        self._previous: dict[int, object] = {}

    def __enter__(self) -> "StopSignals":
        if threading.current_thread() is threading.main_thread():
            for s in self.signals:
                previous = signal.getsignal(s)
                if previous is not signal.SIG_IGN:   # e.g. SIGHUP under nohup stays ignored
                    self._previous[s] = previous
                    signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc_info) -> None:
        for s, previous in self._previous.items():
            # None: a handler not installed from Python; the default is the best we can restore
            signal.signal(s, signal.SIG_DFL if previous is None else previous)
        self._previous.clear()

    def _handle(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum

    def __call__(self) -> str | None:
        if self.signum is None:
            return None
        name = signal.Signals(self.signum).name
        return f"interrupted by {name}" + (" (Ctrl-C)" if self.signum == signal.SIGINT else "")


def prepare_scenario(ref: str | Path, overrides: Sequence[str] = (), fmu_dir: Path | None = None) -> Scenario:
    """Load a scenario (`system.scenario.load_scenario`) and check its validation rules too, so that
    everything wrong with it is reported before anything runs."""
    scenario = load_scenario(ref, overrides, fmu_dir=fmu_dir)
    check_scenario_rules(scenario)
    return scenario


def default_log_path(scenario: Scenario, logs_dir: Path = Path("logs")) -> Path:
    """The scenario's output template filled in (`system.scenario.OUTPUT_FIELDS`), inside `logs_dir`.

    ``{utc}`` is to the microsecond and the default template adds the process id, so runs started
    at once get names of their own. The result must stay inside `logs_dir`, through symlinks too
    (a symlinked folder inside pointing elsewhere is refused): ScenarioError otherwise."""
    template = scenario.output
    check_output_template(template, scenario.path)
    utc = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
    name = template.format(name=scenario.name, utc=utc, pid=os.getpid())
    check_log_relative(name, scenario.path)
    for part in Path(name).parts:
        if len(os.fsencode(part)) > 255:   # NAME_MAX of Linux and macOS: the OS would refuse it, exit 1
            raise ScenarioError(scenario.path, "output", f"{part[:40]!r}... is {len(os.fsencode(part))} bytes "
                                "long, more than a file name may have (255): shorten the name or the template")
    logs_dir = Path(logs_dir)
    path = logs_dir / name
    root = logs_dir.resolve()
    if not path.parent.resolve().is_relative_to(root) or path.is_symlink():
        raise ScenarioError(scenario.path, "output", f"{path} leads out of the logs folder {logs_dir} "
                            "(through a symlink); give other paths with --out")
    return path


def run_scenario(scenario: Scenario, options: RunOptions = RunOptions(), progress=None,
                 stop_requested=None) -> RunSummary:
    """Run `scenario` to its stop time (or the first failure, or a stop signal: see `StopSignals`)
    and summarize it. `stop_requested`: the caller's own stop request, asked between ticks as the
    master does (None: go on; a string: stop, with that reason)."""
    with StopSignals() as signals:
        def stop():
            return signals() or (stop_requested() if stop_requested is not None else None)
        summary = _run(scenario, options, progress, stop)
    # a signal after the last tick (while closing, finishing the log) stopped nothing: still recorded
    summary.stop_signal = signals.signum
    return summary


def _run(scenario: Scenario, options: RunOptions, progress, stop) -> RunSummary:
    system = scenario.system
    log = None
    fmus = dict.fromkeys(scenario.fmu_paths.values())
    with unpacked_for_run(fmus, keep=options.keep_unpacked) as unzipped:
        try:
            components = [FMUSlave(i.name, scenario.model_descriptions[i.name],
                                   unzipped[scenario.fmu_paths[i.name]], scenario.parameters[i.name],
                                   debug_logging=options.debug_logging)
                          for i in system.instances]
            # before a log is made: a refusal leaves no file
            engine = engine_for(options.engine, components, scenario.fmu_dir)
            stats = ImageErrorStats(components, system.roles.visual_controller)
            observers = [stats] + [make(components, system) for make in options.observers]
            if options.realtime:
                observers.insert(0, Pacer(options.realtime, [i.step_ns for i in system.instances]))
            if options.log:
                path = Path(options.output) if options.output else default_log_path(scenario, options.logs_dir)
                metadata = run_metadata(scenario)
                display = scenario.log.display_step_ns or DEFAULT_DISPLAY_STEP_NS
                log = McapLog(path, components, metadata, force=options.force, live=options.live,
                              block_rows=[rows_per_block(display, i.step_ns) for i in system.instances],
                              start_ns=system.start_ns, flush_every_ns=options.flush_every_ns,
                              fmu_dir=scenario.fmu_dir)
                roles = system.roles
                if scenario.log.foxglove and roles.plant is not None:
                    # before the log: the view's last messages must precede the log's end
                    parameters = {name: json.loads(v) for name, v in metadata["parameters"].items()}
                    observers.append(FoxgloveView(log, system, components, roles, parameters, scenario.log,
                                                  fmu_dir=scenario.fmu_dir))
                observers.append(log)
            master = make_master(engine, system, components, observers, scenario.fmu_dir)
            # what the set-up made (model descriptions, schemas, parameters) lives through the run: a
            # full collection during it would walk all of that again (16 ms, against a run of 160)
            gc.freeze()
            try:
                start = time.perf_counter()
                result = master.run(progress=progress, stop_requested=stop)
                wall = time.perf_counter() - start
            finally:
                gc.unfreeze()
        except BaseException:
            if log is not None:
                log.abort()
            raise
    return RunSummary(scenario=scenario.name, outcome=result.outcome,
                      sim_time_s=(result.end_ns - system.start_ns) / NS_PER_S, wall_time_s=wall,
                      final_error_px=stats.last, rms_error_px=stats.rms, max_error_px=stats.max if stats.n else None,
                      log_path=getattr(log, "final_path", None), result=result,
                      counts=dict(log.counts) if log else {}, engine=master.engine)
