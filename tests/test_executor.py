"""The compiled tick executor (cosim/runtime/executor.py, tick_executor.c) against the Python master.

The Python master is the reference: on the same scenario the executor must make the same FMI calls
in the same order with the same arguments, tell every observer the same things in the same order
(values tick after tick, FMU messages after the tick they belong to, the outcome) and so write a
byte-identical log, though it cuts the ticks into chunks of many and the Python master gives one
tick each; and where a run ends early (an FMU error) it must end at the same tick. A stop request
or an observer's error ends it at a chunk boundary instead. The runs here use short chunks
(`CHUNK`, a prime) so that chunk boundaries fall anywhere against the 5 ms camera's frames and the
failures; the slow test runs the default chunk.
"""

from __future__ import annotations

import ctypes
import json
import os
import random
import signal
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from cosim import cli
from cosim.errors import BuildError, ConfigError
from cosim.record import mcap_log
from cosim.run import RunOptions, run_scenario
from cosim.runtime import executor, fmpy_binding
from cosim.runtime.executor import CompiledMaster, make_master
from cosim.runtime.master import Master
from cosim.runtime.slave import FMUSlave
from cosim.system.scenario import load_scenario, shipped_scenarios
from cosim.system.system import NS_PER_S
from fakes import Counter, Recorder
from logdigest import digest
from logread import counted_messages, outcome_record, read_log
from logread import read_log as points_source
from test_master import make_system

CHUNK = 37


def points_of(path: Path) -> dict[str, int]:
    """Points per instance channel in a log (mcap's reader)."""
    return points_source(path)["points"]


@pytest.fixture
def short_chunks(monkeypatch):
    monkeypatch.setattr(executor, "CHUNK_TICKS", CHUNK)


def cli_run(fmu_dir, out: Path, engine: str, name: str, *args: str) -> Path:
    """`scara-cosim run` with `engine`; the log's path (the .partial one of a run that did not complete)."""
    code = cli.main(["run", name, *args, "--engine", engine, "--quiet", "--fmu-dir", str(fmu_dir), "--out", str(out)])
    path = out if out.exists() else out.with_name(out.name + ".partial")
    assert code in (0, 1) and path.exists(), code
    return path


def chunk_layout(path: Path) -> list[tuple[int, int, int, list[int]]]:
    """Where the log's writer cut its chunks: per chunk, its first and last message times, its
    uncompressed size and its channels (the digest covers the messages, not how they are chunked)."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return [(c.message_start_time, c.message_end_time, c.uncompressed_size, sorted(c.message_index_offsets))
            for c in summary.chunk_indexes]


def same_log(fmu_dir, tmp_path, name, *args) -> tuple[str, int]:
    """Both engines' logs of one run: the same digest and the same chunks."""
    python_log = cli_run(fmu_dir, tmp_path / "python.mcap", "python", name, *args)
    compiled_log = cli_run(fmu_dir, tmp_path / "compiled.mcap", "compiled", name, *args)
    python = digest(python_log)
    assert digest(compiled_log) == python
    assert chunk_layout(compiled_log) == chunk_layout(python_log)
    return python


# -- 1. the same log -------------------------------------------------------------------------------

SHORT = {"positioning-kinematic": 0.4, "positioning-dynamic": 0.5, "positioning-law-b": 0.4,
         "tracking-kinematic": 0.3, "tracking-dynamic": 0.3, "tracking-compensated": 0.3, "realistic-200fps": 0.4,
         "realistic-faults": 0.4, "tracking-compensated-converging": 0.3}


def test_every_shipped_scenario_is_compared():
    assert set(SHORT) == set(shipped_scenarios())


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("name", sorted(SHORT))
def test_a_shortened_shipped_scenario_gives_the_python_masters_log(fmu_dir, tmp_path, short_chunks, name, algorithm):
    _, n = same_log(fmu_dir, tmp_path, name, "--set", f"stop_time={SHORT[name]}", "--set", f"algorithm={algorithm}")
    assert n > 10   # tracking-compensated under Jacobi fails at 11 ms (docs/engines.md), after 16 messages


@pytest.mark.parametrize("name,args", [
    ("realistic-200fps", ["--set", "camera.noise_std=0.5", "--set", "camera.delay_frames=2", "--set", "stop_time=0.5"]),
    ("tracking-compensated", ["--set", "log.image_step=0.001", "--set", "stop_time=0.1"]),   # every image
    ("tracking-compensated", ["--set", "algorithm=jacobi", "--set", "stop_time=2"]),          # NaN at 11 ms: failed
    ("positioning-kinematic", ["--set", "camera.t_c=[0.5, -0.15, 0.42]"]),                    # depth error at 0.245 s
    # the camera clamps from 0.33 s, and debug logging relays its events and everyone's initialization
    ("positioning-dynamic", ["--set", "camera.clip=true", "--debug-logging", "--set", "stop_time=0.5"]),
    # every sensor fault within 0.4 s: lost frames, an occlusion, outliers (the controller holds meanwhile)
    ("realistic-faults", ["--set", "stop_time=0.4", "--set", "camera.drop_probability=0.05",
                          "--set", "camera.occlusion_start=[0.2, 0, 0, 0]", "--set", "camera.occlusion_end=[0.25, 0, 0, 0]",
                          "--set", "camera.outlier_probability=0.05"]),
], ids=["noise-delay", "image", "jacobi-nan", "depth-error", "debug-messages", "sensor-faults"])
def test_variants_give_the_python_masters_log(fmu_dir, tmp_path, short_chunks, name, args):
    same_log(fmu_dir, tmp_path, name, *args)


@pytest.mark.parametrize("name,algorithm", [("realistic-200fps", "jacobi"), ("tracking-compensated", "gauss-seidel"),
                                            ("positioning-dynamic", "gauss-seidel")])
def test_fmi3_builds_give_the_python_masters_log(fmu_dir, fmi3_fmu_paths, tmp_path, short_chunks, name, algorithm):
    same_log(fmu_dir, tmp_path, name, "--fmi", "3", "--set", f"algorithm={algorithm}", "--set", "stop_time=0.3")


# Every shipped scenario at full length under its own algorithm and FMI 2.0, and three crossings of
# algorithm and version (each case runs a scenario twice: all 36 crossings would cost CI ~6 minutes).
FULL_LENGTH = [(name, "gauss-seidel", "2") for name in sorted(SHORT)] + [
    ("realistic-200fps", "jacobi", "3"), ("tracking-kinematic", "jacobi", "2"), ("positioning-kinematic", "gauss-seidel", "3")]


@pytest.mark.slow
@pytest.mark.parametrize("name,algorithm,fmi", FULL_LENGTH)
def test_a_full_length_shipped_scenario_gives_the_python_masters_log(fmu_dir, fmi3_fmu_paths, tmp_path, name,
                                                                     algorithm, fmi):
    same_log(fmu_dir, tmp_path, name, "--fmi", fmi, "--set", f"algorithm={algorithm}")


class CountingChunks:
    """Counts the chunks the log and the view get from a master, and the ticks in them."""

    def __init__(self, monkeypatch):
        from cosim.record.foxglove_view import FoxgloveView
        from cosim.record.mcap_log import McapLog
        self.chunks: dict[str, list[int]] = {}
        for cls in (McapLog, FoxgloveView):
            original = cls.on_chunk

            def counted(obj, chunk, _original=original, _key=cls.__name__):
                self.chunks.setdefault(_key, []).append((chunk.last_ns - chunk.first_ns) // 1_000_000 + 1)
                return _original(obj, chunk)
            monkeypatch.setattr(cls, "on_chunk", counted)


@pytest.mark.parametrize("window_ns", [7_000_000, mcap_log.FLUSH_EVERY_NS])
def test_the_log_is_the_same_however_the_ticks_come_in_chunks(fmu_dir, tmp_path, monkeypatch, short_chunks, window_ns):
    """The Python master gives the log and the view one tick a chunk, the executor up to `CHUNK`:
    the same file, cut into the same windows (7 ms: a window ends inside most of the executor's
    chunks and inside the camera's 4-point blocks; or the default 0.1 s)."""
    counting = CountingChunks(monkeypatch)
    scenario = load_scenario("tracking-compensated", ["stop_time=0.3", "log.image_step=0.005"], fmu_dir=fmu_dir)
    logs = {}
    for engine in ("python", "compiled"):
        counting.chunks.clear()
        summary = run_scenario(scenario, RunOptions(output=tmp_path / f"{engine}.mcap", engine=engine,
                                                    flush_every_ns=window_ns))
        assert summary.outcome == "complete" and summary.sim_time_s == 0.3
        logs[engine] = summary.log_path
        sizes = counting.chunks["McapLog"]
        assert counting.chunks["FoxgloveView"] == sizes and sum(sizes) == 301
        assert set(sizes) == ({1} if engine == "python" else {CHUNK, 301 % CHUNK})
    assert digest(logs["compiled"]) == digest(logs["python"])
    layout = chunk_layout(logs["compiled"])
    assert layout == chunk_layout(logs["python"]) and len(layout) == -(-301_000_000 // window_ns)


def test_a_tick_with_a_value_that_is_not_finite_is_a_chunk_of_its_own(fmu_dir, tmp_path, monkeypatch, short_chunks):
    """The plant's 52nd read of its logged values (at 25 ms: its reads alternate outputs and logged
    values) is made NaN on its way out of the FMU: the executor gives ticks 0 .. 24 ms as chunks,
    then 25 ms alone, which the log refuses; the run ends there as under the Python master, with
    the same log."""
    counting = CountingChunks(monkeypatch)
    scenario = load_scenario("tracking-compensated", ["stop_time=0.2"], fmu_dir=fmu_dir)
    logs = {}
    for engine in ("python", "compiled"):
        counting.chunks.clear()
        with monkeypatch.context() as m:
            FmiTap(m, poison=("plant", "fmi2GetReal", 52))
            summary = run_scenario(scenario, RunOptions(output=tmp_path / f"{engine}.mcap", engine=engine))
        assert summary.outcome == "failed" and summary.result.end_ns == 25_000_000
        assert summary.result.error == "ValueError: /plant: q_dot_ref not finite at t = 25000000 ns"
        logs[engine] = summary.log_path
    assert counting.chunks["McapLog"] == [25, 1]
    assert digest(logs["compiled"]) == digest(logs["python"])
    assert points_of(logs["compiled"])["/plant"] == 25


def test_a_complete_run_without_a_log_ends_at_the_stop_time(fmu_dir, short_chunks):
    """No log: the run's end is the last tick, not the start of the last chunk."""
    scenario = load_scenario("positioning-kinematic", ["stop_time=0.1"], fmu_dir=fmu_dir)
    for engine in ("python", "compiled"):
        summary = run_scenario(scenario, RunOptions(log=False, engine=engine))
        assert (summary.engine, summary.outcome, summary.result.end_ns) == (engine, "complete", 100_000_000)


def test_a_failed_run_is_partial_with_every_tick_before_the_failure(fmu_dir, tmp_path, short_chunks):
    path = cli_run(fmu_dir, tmp_path / "f.mcap", "compiled", "positioning-kinematic",
                   "--set", "camera.t_c=[0.5, -0.15, 0.42]", "--no-foxglove")
    assert path.name == "f.mcap.partial"
    log = read_log(path)
    outcome = log["metadata"]["outcome"]
    assert outcome["outcome"] == "failed" and outcome["failed_instance"] == "camera"
    end_ms = int(outcome["end_ns"]) // 1_000_000
    assert 0 < end_ms < 1000 and end_ms % CHUNK != 0          # inside a chunk
    assert log["points"]["/plant"] == end_ms                   # points 0 .. end - 1 ms


# -- 2. the same FMI calls and the same observations, injected failures and messages included ------------

class Journal:
    """An observer keeping everything it is told, in order (values as bytes: exact): a chunk's rows
    tick after tick, instance after instance."""

    def __init__(self, components=None, system=None):
        self.entries = []

    def on_chunk(self, chunk):
        assert chunk.first_ns <= chunk.last_ns
        rows = [(int(t), i, v) for i, (ts, vs) in enumerate(zip(chunk.times, chunk.values)) for t, v in zip(ts, vs)]
        assert all(chunk.first_ns <= t <= chunk.last_ns for t, _, _ in rows)
        for t, i, v in sorted(rows, key=lambda row: row[:2]):
            self.on_values(i, t, v)

    def on_values(self, instance, t_ns, values):
        assert type(t_ns) is int
        self.entries.append(("values", instance, t_ns, np.asarray(values, dtype=np.float64).tobytes()))

    def on_status(self, t_ns, level, message):
        self.entries.append(("status", t_ns, level, message))

    def on_finish(self, result):
        self.entries.append(("finish", result.outcome, result.end_ns, result.error, result.failed_instance,
                             result.messages, dict(result.steps)))


class FmiTap:
    """Wraps the FMI functions the loop calls (gets, set, step) of every FMU loaded while installed:
    records each call (instance, function, arguments, values) and may make a chosen call fail or
    log a message through its instance's logger, the way an FMU does."""

    FUNCTIONS = {"fmi2": ("fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2SetReal", "fmi2DoStep"),
                 "fmi3": ("fmi3GetFloat64", "fmi3GetInt32", "fmi3GetBoolean", "fmi3SetFloat64", "fmi3DoStep")}

    def __init__(self, monkeypatch, fail=None, messages=(), poison=None):
        """fail: (instance, function, n): the n-th call (1-based) returns Error after logging why.
        messages: (instance, function, every, level): every `every`-th call logs a message.
        poison: (instance, function, n): the n-th call's first value comes back NaN."""
        self.calls, self.fail, self.messages, self.poison = [], fail, list(messages), poison
        self.slaves: dict[str, FMUSlave] = {}
        self.count: dict[tuple[str, str], int] = {}
        # the bindings' slaves load their functions here (fmpy's own loader the first time)
        tap, load, initialize = self, fmpy_binding._SignaturesOnce._loadFunctions, FMUSlave.initialize

        def loaded(fmu):
            load(fmu)
            tap._wrap(fmu)

        def initialized(slave, start, stop):
            tap.slaves[slave.name] = slave
            return initialize(slave, start, stop)
        monkeypatch.setattr(fmpy_binding._SignaturesOnce, "_loadFunctions", loaded)
        monkeypatch.setattr(FMUSlave, "initialize", initialized)

    def _wrap(self, fmu):
        name = fmu.instanceName
        for fname in self.FUNCTIONS["fmi2" if "fmi2GetReal" in fmu._functions else "fmi3"]:
            real = fmu._functions[fname]
            proto = ctypes.CFUNCTYPE(real.restype, *real.argtypes)
            wrapper = proto(self._wrapper(name, fname, real))
            wrapper.argtypes, wrapper.argnames = real.argtypes, getattr(real, "argnames", None)
            fmu._functions[fname] = wrapper
            setattr(fmu, f"_tap_{fname}", wrapper)   # kept alive with the FMU

    def _wrapper(self, name, fname, real):
        def call(*args):
            key = (name, fname)
            self.count[key] = n = self.count.get(key, 0) + 1
            for inst, f, every, level in self.messages:
                if (inst, f) == key and n % every == 0:
                    self.slaves[name]._on_log({"info": 0, "warning": 1}[level], f"{f} call {n}")
            if self.fail == (name, fname, n):
                self.slaves[name]._on_log(3, f"{fname} call {n} refused")
                self.calls.append((name, fname, n, "refused"))
                return 3
            status = real(*args)
            if self.poison == (name, fname, n):
                args[3][0] = float("nan")
            self.calls.append((name, fname, n, status, self._arguments(fname, args)))
            return status
        return call

    @staticmethod
    def _arguments(fname, args):
        if fname.endswith("DoStep"):
            return args[1], args[2], bool(args[3])
        nvr = args[2]
        return [args[1][k] for k in range(nvr)], [float(args[3][k]) for k in range(nvr)]


def both_engines(monkeypatch, name, overrides, fmu_dir, fail=None, messages=(), engines=("python", "compiled"),
                 stop_requested=None, observers=(Journal,), chunk=CHUNK):
    """Per engine: (FMI calls, the Journal's entries, the summary)."""
    monkeypatch.setattr(executor, "CHUNK_TICKS", chunk)
    scenario = load_scenario(name, overrides, fmu_dir=fmu_dir)
    out = {}
    for engine in engines:
        with monkeypatch.context() as m:
            tap = FmiTap(m, fail, messages)
            made = []

            def maker(kind):
                def make(components, system):
                    made.append(kind(components, system))
                    return made[-1]
                return make
            options = RunOptions(log=False, engine=engine, observers=tuple(maker(o) for o in observers))
            summary = run_scenario(scenario, options, stop_requested=stop_requested() if stop_requested else None)
            assert summary.engine == engine
            out[engine] = (tap.calls, [o.entries for o in made if isinstance(o, Journal)], summary)
    return out


MULTIRATE = ("realistic-200fps", ["stop_time=0.2", "camera.delay_frames=2", "camera.noise_std=0.5"])


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("fmi", [2, 3])
def test_the_executor_makes_the_python_masters_fmi_calls(fmu_dir, fmi3_fmu_paths, monkeypatch, fmi, algorithm):
    name, overrides = MULTIRATE
    # messages from steps and from gets, at times that are not chunk boundaries
    f = "fmi2" if fmi == 2 else "fmi3"
    messages = [("camera", f"{f}DoStep", 3, "warning"), ("plant", f"{f}GetReal" if fmi == 2 else "fmi3GetFloat64", 11,
                                                          "info")]
    runs = both_engines(monkeypatch, name, [*overrides, f"algorithm={algorithm}", f"fmi_version={fmi}"], fmu_dir,
                        messages=messages)
    (calls_py, journal_py, s_py), (calls_c, journal_c, s_c) = runs["python"], runs["compiled"]
    assert s_py.outcome == s_c.outcome == "complete"
    assert len(calls_py) > 2000 and calls_c == calls_py
    assert journal_c == journal_py
    # the summary's image-error figures: from rows in the Python master, from blocks here, the same bits
    figures = [(s.final_error_px, s.rms_error_px, s.max_error_px) for s in (s_py, s_c)]
    assert figures[0] == figures[1] and all(f is not None for f in figures[0])
    statuses = [e for e in journal_py[0] if e[0] == "status"]
    assert any("DoStep" in e[3] for e in statuses) and any("Get" in e[3] for e in statuses)


# the n-th call of each kind, chosen to fall inside a chunk, on each kind of call the loop makes
FAILURES = [("camera", "fmi2GetReal", 51),       # its odd reads are its outputs (exchange),
            ("camera", "fmi2GetReal", 52),       # the even ones its logged values (observation)
            ("visual_controller", "fmi2GetBoolean", 33),
            ("plant", "fmi2SetReal", 120),       # the plant's inputs from the compensator
            ("target", "fmi2DoStep", 30),
            ("visual_controller", "fmi2DoStep", 1)]


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("fail", FAILURES, ids=lambda f: f"{f[0]}-{f[1]}-{f[2]}")
def test_an_fmu_error_mid_chunk_ends_the_run_as_the_python_master_does(fmu_dir, monkeypatch, fail, algorithm):
    name, overrides = MULTIRATE
    runs = both_engines(monkeypatch, name, [*overrides, f"algorithm={algorithm}"], fmu_dir, fail=fail,
                        messages=[("camera", "fmi2DoStep", 4, "warning")])
    (calls_py, journal_py, s_py), (calls_c, journal_c, s_c) = runs["python"], runs["compiled"]
    assert s_py.outcome == "failed" and s_py.result.failed_instance == fail[0]
    assert f"{fail[1]}" in s_py.result.error and f"call {fail[2]} refused" in s_py.result.error
    assert calls_c == calls_py and calls_py[-1][:3] == fail
    assert journal_c == journal_py
    assert (s_c.outcome, s_c.result.error, s_c.result.end_ns, s_c.result.messages, s_c.result.steps) == \
        (s_py.outcome, s_py.result.error, s_py.result.end_ns, s_py.result.messages, s_py.result.steps)


@pytest.mark.parametrize("fail", [("camera", "fmi3GetFloat64", 52), ("visual_controller", "fmi3GetBoolean", 33),
                                  ("plant", "fmi3SetFloat64", 120), ("camera", "fmi3DoStep", 7)],
                         ids=lambda f: f"{f[0]}-{f[1]}-{f[2]}")
def test_an_fmi3_error_mid_chunk_ends_the_run_as_the_python_master_does(fmu_dir, fmi3_fmu_paths, monkeypatch, fail):
    name, overrides = MULTIRATE
    runs = both_engines(monkeypatch, name, [*overrides, "fmi_version=3"], fmu_dir, fail=fail,
                        messages=[("camera", "fmi3DoStep", 4, "warning")])
    (calls_py, journal_py, s_py), (calls_c, journal_c, s_c) = runs["python"], runs["compiled"]
    assert s_py.outcome == "failed" and f"{fail[0]}: {fail[1]}" in s_py.result.error
    assert calls_c == calls_py and calls_py[-1][:3] == fail
    assert journal_c == journal_py
    assert (s_c.result.error, s_c.result.end_ns, s_c.result.messages) == \
        (s_py.result.error, s_py.result.end_ns, s_py.result.messages)


def test_the_failing_call_is_named_as_the_python_master_names_it(fmu_dir, monkeypatch):
    """A set names the inputs it sets, a step its time and size."""
    name, overrides = MULTIRATE
    for fail, named in [(("plant", "fmi2SetReal", 120), "fmi2SetReal(q_dot_ref[1], q_dot_ref[2], q_dot_ref[3])"),
                        (("camera", "fmi2DoStep", 7), "fmi2DoStep(t = 0.03 s, h = 0.005 s)")]:
        s = both_engines(monkeypatch, name, overrides, fmu_dir, fail=fail, engines=("compiled",))["compiled"][2]
        assert s.result.error.startswith(f"instance {fail[0]}: {named} returned Error"), s.result.error


# -- 3. stopping, progress, blocks --------------------------------------------------------------------

class StopAt(Journal):
    """Asks for a stop once it has seen instance 2 (the plant, every 1 ms) at `at_ns`."""

    at_ns = 123_000_000
    asked = None

    def on_values(self, instance, t_ns, values):
        super().on_values(instance, t_ns, values)
        if instance == 2 and t_ns >= self.at_ns:
            StopAt.asked = "stop requested by the test"


def test_a_stop_request_mid_chunk_ends_the_run_at_the_end_of_the_chunk(fmu_dir, monkeypatch):
    """The Python master stops at the next tick, the executor after the chunk under way: what it
    observed up to there is what the Python master observes up to there."""
    def requested():
        StopAt.asked = None
        return lambda: StopAt.asked
    runs = both_engines(monkeypatch, *MULTIRATE, fmu_dir, observers=(StopAt,), stop_requested=requested)
    (_, (journal_py,), s_py), (_, (journal_c,), s_c) = runs["python"], runs["compiled"]
    assert s_py.outcome == s_c.outcome == "interrupted" and s_py.result.end_ns == StopAt.at_ns + 1_000_000
    end = s_c.result.end_ns
    assert (end - StopAt.at_ns) // 1_000_000 <= CHUNK and (end // 1_000_000) % CHUNK == 0   # a chunk's start
    full = both_engines(monkeypatch, *MULTIRATE, fmu_dir, engines=("python",))["python"][1][0]
    assert journal_c[:-2] == [e for e in full if e[0] in ("values", "status") and (e[2] if e[0] == "values" else e[1]) < end]
    assert journal_py[:-2] == journal_c[:len(journal_py) - 2]


class RaisesAt(Journal):
    def on_values(self, instance, t_ns, values):
        super().on_values(instance, t_ns, values)
        if instance == 2 and t_ns == 77_000_000:
            raise RuntimeError("observer bug")


def test_an_observer_error_ends_the_run_at_the_start_of_its_chunk(fmu_dir, monkeypatch):
    """The observers after the raising one never get the chunk; the run ends at its first tick."""
    runs = both_engines(monkeypatch, *MULTIRATE, fmu_dir, observers=(Journal, RaisesAt, Journal))
    for engine, (_, (first, raising, last), summary) in runs.items():
        start = 77_000_000 if engine == "python" else 74_000_000    # 74 = 2 x CHUNK: the chunk's first tick
        assert (summary.outcome, summary.result.error, summary.result.end_ns) == \
            ("failed", "RuntimeError: observer bug", start)
        assert max(e[2] for e in last if e[0] == "values") == start - 1_000_000
        assert max(e[2] for e in first if e[0] == "values") == 77_000_000 + (0 if engine == "python" else 33_000_000)


def test_a_stop_comes_within_one_chunk_and_progress_is_the_python_masters(fmu_dir):
    scenario = load_scenario("positioning-kinematic", ["stop_time=2"], fmu_dir=fmu_dir)
    base = scenario.system.base_step_ns
    for engine in ("python", "compiled"):
        seen = []
        summary = run_scenario(scenario, RunOptions(log=False, engine=engine), progress=seen.append)
        assert summary.outcome == "complete" and summary.engine == engine
        if engine == "python":
            reference = seen
    assert seen == reference == list(range(0, 2_000_000_001, 500 * base))
    asked = []
    summary = run_scenario(scenario, RunOptions(log=False, engine="compiled"), progress=asked.append,
                           stop_requested=lambda: "enough" if asked and asked[-1] >= 500 * base else None)
    assert summary.outcome == "interrupted" and summary.result.error == "enough"
    # the chunk ran to its end
    assert 500 * base < summary.result.end_ns <= 500 * base + executor.CHUNK_TICKS * base
    # the next chunk, stepped in the executor's thread while this one was delivered, is not counted
    steps = {i.name: i.step_ns for i in scenario.system.instances}
    assert summary.result.steps == {name: summary.result.end_ns // step for name, step in steps.items()}


# -- 4. the parts ---------------------------------------------------------------------------------------

def test_seconds_of_integer_ns_are_the_python_masters(fmu_dir):
    """The executor passes FMI times as (double)t_ns / 1e9; Python as t_ns / NS_PER_S (int true division,
    correctly rounded): the same double below 2^53 ns."""
    lib = executor.load_library(fmu_dir)
    rng = random.Random(11)
    values = [0, 1, 999_999_999, 10**9, 2**53 - 1, 2**53 - 10**9]
    values += [k * 1_000_000 for k in range(0, 100_000, 7)] + [k * 5_000_000 for k in range(20_000)]
    values += [rng.randrange(2**53) for _ in range(100_000)] + [rng.randrange(10**13) for _ in range(100_000)]
    assert all(lib.executor_seconds(t) == t / NS_PER_S for t in values)


def test_auto_picks_the_executor_for_fmus_and_the_python_master_otherwise(fmu_dir, monkeypatch):
    fakes = [Counter("Counter", []), Recorder("Recorder", [])]
    system = make_system([(fakes[0], 1), (fakes[1], 1)], ["Counter.n -> Recorder.u"])
    assert type(make_master("auto", system, fakes)) is Master
    with pytest.raises(ConfigError, match="engine compiled: instance Counter is not an FMU"):
        make_master("compiled", system, fakes)
    with pytest.raises(ConfigError, match="engine 'fast'"):
        make_master("fast", system, fakes)
    scenario = load_scenario("positioning-kinematic", ["stop_time=0.01"], fmu_dir=fmu_dir)
    assert run_scenario(scenario, RunOptions(log=False)).engine == "compiled"
    assert run_scenario(scenario, RunOptions(log=False, engine="python")).engine == "python"

    def no_compiler(fmu_dir=None):
        raise BuildError("no C compiler: 'cc' not found (install gcc, or set CC)")
    monkeypatch.setattr(executor, "load_library", no_compiler)
    assert run_scenario(scenario, RunOptions(log=False)).engine == "python"
    with pytest.raises(ConfigError, match="engine compiled: the tick executor is not available: no C compiler"):
        run_scenario(scenario, RunOptions(log=False, engine="compiled"))


def test_a_run_loads_the_executor_from_its_scenarios_fmu_folder(fmu_dir, monkeypatch):
    """The folder the FMUs were built in (--fmu-dir) holds the executor the run loads, as `build` puts
    it there; the default folder is not touched."""
    asked = []
    real = executor.load_library

    def recording(folder=None):
        asked.append(folder)
        return real(folder)
    monkeypatch.setattr(executor, "load_library", recording)
    scenario = load_scenario("positioning-kinematic", ["stop_time=0.01"], fmu_dir=fmu_dir)
    assert scenario.fmu_dir == fmu_dir
    assert run_scenario(scenario, RunOptions(log=False)).engine == "compiled"
    assert asked and set(asked) == {fmu_dir} and (fmu_dir / "lib" / "tick_executor.so").is_file()


def test_the_cli_reports_an_engine_it_cannot_have_in_one_line(fmu_dir, monkeypatch, capsys):
    monkeypatch.setattr(executor, "load_library", lambda fmu_dir=None: (_ for _ in ()).throw(BuildError("no cc")))
    code = cli.main(["run", "positioning-kinematic", "--engine", "compiled", "--no-log", "--quiet",
                     "--fmu-dir", str(fmu_dir)])
    err = capsys.readouterr().err
    assert code == 2 and err.strip().count("\n") == 0 and "engine compiled" in err and "no cc" in err


def test_the_structures_match_the_c_source(fmu_dir):
    lib = executor.load_library(fmu_dir)
    for what, struct in enumerate((executor._Plan, executor._Instance, executor._ValueGroup, executor._Feed)):
        assert lib.executor_sizeof(what) == ctypes.sizeof(struct) > 0
    assert isinstance(CompiledMaster, type) and issubclass(CompiledMaster, Master)


@pytest.mark.parametrize("log", [True, False], ids=["log", "no-log"])
def test_sigterm_mid_run_finishes_the_log_as_interrupted_within_one_chunk(fmu_dir, tmp_path, log):
    """SIGTERM arrives (from the progress report at 0.5 s, so at a known point) while the compiled
    master runs: the run ends at the next chunk, the Python master's at the next tick; the log
    holds every tick before the end, whichever it is."""
    scenario = load_scenario("positioning-dynamic", ["stop_time=3"], fmu_dir=fmu_dir)
    ends = {}
    for engine in ("python", "compiled"):
        def progress(t_ns):
            if t_ns == 500_000_000:
                os.kill(os.getpid(), signal.SIGTERM)
        out = tmp_path / f"{engine}.mcap"
        summary = run_scenario(scenario, RunOptions(output=out, log=log, engine=engine), progress=progress)
        assert summary.engine == engine and summary.outcome == "interrupted" and summary.stop_signal == signal.SIGTERM
        assert summary.result.error == "interrupted by SIGTERM"
        ends[engine] = summary.result.end_ns
        if log:
            partial = out.with_name(out.name + ".partial")
            outcome = outcome_record(partial)
            assert outcome["outcome"] == "interrupted" and not out.exists()
            counts = counted_messages(partial)
            assert counts == {t: n for t, n in json.loads(outcome["message_counts"]).items() if n}
            assert points_of(partial)["/plant"] == summary.result.end_ns // 1_000_000     # ticks 0 .. end - 1 ms
    assert ends["python"] == 501_000_000
    assert 501_000_000 <= ends["compiled"] <= 500_000_000 + executor.CHUNK_TICKS * 1_000_000


def test_a_window_holds_its_messages_in_log_time_then_channel_order(fmu_dir, tmp_path, short_chunks):
    """The compensator (logged, not drawn) listed first and the target every 2 ms: both engines write
    each file chunk's messages ordered by log time, then channel id (ties: as they came)."""
    scenario = load_scenario("tracking-compensated", ["stop_time=0.2", "target.step=0.002"], fmu_dir=fmu_dir)
    instances = scenario.system.instances
    compensator = scenario.system.instance("compensator")
    instances[:] = [compensator] + [i for i in instances if i is not compensator]
    logs = {engine: run_scenario(scenario, RunOptions(output=tmp_path / f"{engine}.mcap", engine=engine)).log_path
            for engine in ("python", "compiled")}
    assert digest(logs["compiled"]) == digest(logs["python"])
    with open(logs["python"], "rb") as f:
        reader = make_reader(f)
        order = [(m.log_time, c.id, c.topic) for _, c, m in reader.iter_messages(log_time_order=False)]
        windows = [(c.message_start_time, c.message_end_time) for c in reader.get_summary().chunk_indexes]
    assert order[0][2] == "/cosim/status" and order[1][2] == "/tf"       # "run ... started", then the view at 0
    ids = {topic: cid for _, cid, topic in order}
    assert ids["/compensator"] == 1 and ids["/cosim/status"] > ids["/plant"]
    k = 0
    for start, end in windows[:-1]:    # the last holds the /scene, written at the end (late)
        inside = order[k:k + sum(1 for t, _, _ in order[k:] if start <= t <= end)]
        assert [(t, c) for t, c, _ in inside] == sorted((t, c) for t, c, _ in inside)
        k += len(inside)
