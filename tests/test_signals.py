"""Stop signals end a run between two ticks, never inside an observer or the MCAP writer (issue 15).

A Ctrl-C that raised KeyboardInterrupt while the writer assembled a chunk once dropped that chunk:
the outcome record counted 18,140 /plant messages, the file held 17,998. Now SIGINT, SIGTERM and
SIGHUP only set a flag (cosim.run.StopSignals) that the master reads before each tick. Here the
signal is delivered at random moments, many of them from inside the writer's chunk code, and
every time the outcome's message counts must be what the file holds.
"""

from __future__ import annotations

import json
import os
import random
import signal
import threading
import time

import pytest

from cosim.record.mcap_log import McapLog
from cosim.record.mcap_writer import ChunkWriter
from cosim.run import STOP_SIGNALS, RunOptions, StopSignals, run_scenario
from cosim.runtime import executor
from cosim.runtime.executor import CompiledMaster
from cosim.system.scenario import load_scenario
from logread import counted_messages, outcome_record, streamed_counts

DELIVERIES = int(os.environ.get("SCARA_COSIM_SIGNAL_DELIVERIES", "24"))
SEED = int(os.environ.get("SCARA_COSIM_SIGNAL_SEED", "15"))


def check_log(path) -> tuple[dict, dict]:
    """The outcome record and the per-topic counts in the file; asserts they agree."""
    in_file = counted_messages(path)
    outcome = outcome_record(path)
    claimed = {t: n for t, n in json.loads(outcome["message_counts"]).items() if n}
    assert claimed == in_file, f"{path}: the outcome record counts {claimed}, the file holds {in_file}"
    return outcome, in_file


@pytest.fixture
def known_handlers():
    """Python's own handlers while the test runs (SIGINT raises KeyboardInterrupt), whatever the session
    started with: a shell without job control starts background jobs with SIGINT ignored."""
    previous = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    for s in STOP_SIGNALS:
        if s != signal.SIGINT:
            signal.signal(s, signal.SIG_DFL)
    yield
    for s, h in previous.items():
        signal.signal(s, h)


@pytest.fixture
def stray_signals():
    """Catch stop signals that land outside a run (a timer firing just after a run ended):
    they must not kill the test process; the runs install their own handlers over these."""
    seen = []
    previous = {s: signal.signal(s, lambda signum, frame: seen.append(signum)) for s in STOP_SIGNALS}
    yield seen
    for s, h in previous.items():
        signal.signal(s, h)


class Trigger:
    """Sends `signum` to this process from inside the code it wraps, at the `at`-th call (1-based),
    and optionally once more from inside ChunkWriter.finish (a second signal while the log is finished)."""

    def __init__(self, signum, at, where, again_in_finish):
        self.signum, self.at, self.where, self.again = signum, at, where, again_in_finish
        self.calls, self.sent, self.hit = 0, 0, False   # hit: the at-th call came (and fired)
        self.final = False    # whether it fired while the master delivered the run's last ticks
        self.delivering_final = False

    def maybe_fire(self):
        self.calls += 1
        if self.calls == self.at:
            self.hit = True
            self.fire()

    def fire(self):
        self.sent += 1
        self.final = self.final or self.delivering_final
        os.kill(os.getpid(), self.signum)   # the handler runs right here, inside the wrapped code


def install(monkeypatch, trigger: Trigger, total_ticks: int):
    write_chunk = ChunkWriter.write_chunk
    compress = ChunkWriter.compress
    write = ChunkWriter._write
    queue = McapLog._queue
    finish = ChunkWriter.finish
    deliver = CompiledMaster._deliver

    # the compiled master reads the stop flag before each chunk it runs: a signal while it hands
    # over the last one finds no tick left to stop
    def delivering(self, ran, end, *a):
        trigger.delivering_final = end == total_ticks
        try:
            return deliver(self, ran, end, *a)
        finally:
            trigger.delivering_final = False
    monkeypatch.setattr(CompiledMaster, "_deliver", delivering)

    if trigger.where == "chunk-start":
        def wrapped(self, *a):
            trigger.maybe_fire()
            return write_chunk(self, *a)
        monkeypatch.setattr(ChunkWriter, "write_chunk", wrapped)
    elif trigger.where == "chunk-compress":   # the chunk's records are taken, not yet written
        def wrapped(self, records):
            trigger.maybe_fire()
            return compress(self, records)
        monkeypatch.setattr(ChunkWriter, "compress", wrapped)
    elif trigger.where == "chunk-written":   # the chunk is written, its message indexes not yet
        def wrapped(self, data):
            n = write(self, data)
            if data[:1] == b"\x06":   # a Chunk record
                trigger.maybe_fire()
            return n
        monkeypatch.setattr(ChunkWriter, "_write", wrapped)
    elif trigger.where == "message":   # inside the log observer, as it queues messages of any topic
        def wrapped(self, *a):
            trigger.maybe_fire()
            return queue(self, *a)
        monkeypatch.setattr(McapLog, "_queue", wrapped)
    if trigger.again:
        def finish_with_signal(self):
            trigger.fire()
            return finish(self)
        monkeypatch.setattr(ChunkWriter, "finish", finish_with_signal)


def test_signals_at_random_moments_never_lose_a_logged_message(fmu_dir, tmp_path, monkeypatch, stray_signals):
    rng = random.Random(SEED)
    # short runs and small chunks (of the log and of the compiled master), so that a delivery hits a
    # chunk being written often
    scenario = load_scenario("positioning-dynamic", ["stop_time=0.4"], fmu_dir=fmu_dir)
    monkeypatch.setattr(executor, "CHUNK_TICKS", 37)
    total_ticks = 401

    # a reference run: how many messages and seconds a whole run takes
    start = time.perf_counter()
    ref = run_scenario(scenario, RunOptions(output=tmp_path / "ref.mcap", flush_every_ns=20_000_000))
    wall = time.perf_counter() - start
    assert ref.outcome == "complete"
    _, ref_counts = check_log(ref.log_path)
    # how often the log queues messages (a batch of a topic at a time) while the master delivers
    # ticks in such a run (a signal while the log finishes has no tick left to stop)
    queued, delivering = [], []
    with monkeypatch.context() as m:
        queue, deliver = McapLog._queue, CompiledMaster._deliver
        m.setattr(McapLog, "_queue", lambda self, *a: (delivering and queued.append(1)) or queue(self, *a))
        m.setattr(CompiledMaster, "_deliver",
                  lambda self, *a: delivering.append(1) or deliver(self, *a) or delivering.clear())
        run_scenario(scenario, RunOptions(output=tmp_path / "count.mcap", flush_every_ns=20_000_000))

    results = []
    for k in range(DELIVERIES):
        signum = rng.choice(STOP_SIGNALS)
        where = ["chunk-start", "chunk-compress", "chunk-written", "message", "timer"][k % 5]
        again = rng.random() < 0.3
        window_ms = rng.choice([3, 20, 100])      # the log's windows: one file chunk each
        calls = 400 // window_ms - 1 if where.startswith("chunk") else len(queued)
        trigger = Trigger(signum, at=rng.randint(1, calls), where=where, again_in_finish=again)
        out = tmp_path / f"run{k}.mcap"
        with monkeypatch.context() as m:
            install(m, trigger, total_ticks)
            timer = None
            if where == "timer":
                def fire():
                    trigger.hit = True
                    trigger.fire()
                timer = threading.Timer(rng.uniform(0.0, 0.8 * wall), fire)
                timer.start()
            summary = run_scenario(scenario, RunOptions(output=out, flush_every_ns=window_ms * 1_000_000))
            if timer:
                timer.join()
        path = summary.log_path
        outcome, counts = check_log(path)
        assert outcome["outcome"] == summary.outcome
        if summary.outcome == "interrupted":
            name = signal.Signals(signum).name
            assert name in outcome["error"] and summary.stop_signal == signum
            assert path.name == out.name + ".partial" and not out.exists()
        else:   # a timer that fired after the last tick, or a trigger past the run's end
            assert summary.outcome == "complete" and path == out, (where, summary.result.error)
            assert counts == ref_counts
        results.append((where, signal.Signals(signum).name, trigger.hit, trigger.sent, summary.outcome,
                        counts.get("/plant", 0), trigger.final))
    interrupted = [r for r in results if r[4] == "interrupted"]
    print(f"\n{len(results)} runs (seed {SEED}), {sum(r[3] for r in results)} signals delivered, "
          f"{len(interrupted)} runs interrupted, {len(stray_signals)} signals after a run ended; "
          "counts equal in every log")
    for r in results:
        print("  %-14s %-7s hit=%-5s sent=%d %-11s /plant %d  last ticks=%s" % r)
    # the deliveries inside the writer and the log observer all stop their run, but for those that came
    # while the compiled master delivered the last ticks, after which there is nothing to stop
    assert all(r[4] == "interrupted" for r in results if r[0] != "timer" and r[2] and not r[6]), results
    assert len(interrupted) >= DELIVERIES * 3 // 5


def test_without_the_handlers_a_signal_inside_a_chunk_loses_messages(fmu_dir, tmp_path, monkeypatch,
                                                                    known_handlers):
    """The test above can see the bug: with KeyboardInterrupt raised inside the chunk code (the old
    behaviour), here after a chunk is written and before its message index, the outcome record and
    the file disagree (the window is written again when the log finishes)."""
    scenario = load_scenario("positioning-dynamic", ["stop_time=0.4"], fmu_dir=fmu_dir)
    trigger = Trigger(signal.SIGINT, at=3, where="chunk-written", again_in_finish=False)
    monkeypatch.setattr(StopSignals, "__enter__", lambda self: self)   # no handlers: Python's default
    monkeypatch.setattr(executor, "CHUNK_TICKS", 37)
    install(monkeypatch, trigger, total_ticks=401)
    summary = run_scenario(scenario, RunOptions(output=tmp_path / "old.mcap", flush_every_ns=20_000_000))
    assert summary.outcome == "interrupted"
    in_file = streamed_counts(summary.log_path)
    claimed = {t: n for t, n in json.loads(outcome_record(summary.log_path)["message_counts"]).items() if n}
    assert sum(claimed.values()) != sum(in_file.values())


def test_handlers_are_restored_after_a_run_and_ignored_signals_stay_ignored(known_handlers):
    before = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    hup = getattr(signal, "SIGHUP", None)
    try:
        if hup is not None:
            signal.signal(hup, signal.SIG_IGN)    # as under nohup
        with StopSignals() as stop:
            assert signal.getsignal(signal.SIGTERM) == stop._handle
            if hup is not None:
                assert signal.getsignal(hup) is signal.SIG_IGN
            assert stop() is None
            os.kill(os.getpid(), signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGINT)   # a second one: ignored, the first one stands
            assert stop() == "interrupted by SIGTERM" and stop.signum == signal.SIGTERM
        assert signal.getsignal(signal.SIGTERM) == before[signal.SIGTERM]
        assert signal.getsignal(signal.SIGINT) == before[signal.SIGINT]
    finally:
        for s, h in before.items():
            signal.signal(s, h)


def test_no_handlers_outside_the_main_thread():
    seen = {}

    def worker():
        with StopSignals() as stop:
            seen["handler"] = signal.getsignal(signal.SIGINT)
            seen["stop"] = stop()

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen == {"handler": signal.getsignal(signal.SIGINT), "stop": None}
