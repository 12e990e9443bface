"""`run --live`: the log's topics served over the Foxglove WebSocket protocol while the run goes on.

A client (the `websockets` package) subscribes to
every channel the server advertises during a paced run (--realtime) and what it
receives must be what the same run wrote into its log: same topics, schema names
and schemas, and each message byte for byte at the same log time.

The client offers both names of the protocol, as Lichtblick and the Foxglove app do:
foxglove-sdk's server (0.30) answers only to ``foxglove.sdk.v1``, which is the
Foxglove WebSocket protocol ``foxglove.websocket.v1`` renamed (same messages).
"""

import asyncio
import base64
import json
import os
import re
import socket
import struct
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")

from mcap.reader import make_reader  # noqa: E402

from cosim.runtime.pacing import Pacer  # noqa: E402
from cosim.runtime.protocols import Chunk  # noqa: E402
from logread import as_dict  # noqa: E402

# a paced 2 s run served over WebSocket to a client: CI runs it (slow)
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]


def _start(args, fmu_dir):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "cosim", "run", "tracking-compensated", "--fmu-dir", str(fmu_dir),
                             "--quiet", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            cwd=ROOT)


def _live_url(proc) -> str:
    line = proc.stderr.readline()
    m = re.match(r"live view on (ws://127\.0\.0\.1:\d+) ", line)
    assert m, line + proc.stderr.read()
    return m.group(1)


async def _watch(url: str, proc, deadline: float, hold: float | None = None):
    """Subscribe to every advertised channel (as they come) and collect the messages until the server
    goes away (or `hold` seconds after connecting: then disconnect). Returns (channels by id, [(channel
    id, log time, payload, while the run was going on)], the server's capabilities, the times it sent as
    its clock, each with how many messages had come before it)."""
    channels, received, next_sub, sub_to_chan, capabilities, clock = {}, [], 1, {}, [], []
    while True:     # the server listens from the run's first message on: retry until then
        try:
            ws = await websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None)
            break
        except OSError:
            assert time.monotonic() < deadline and proc.poll() is None, "the live server never listened"
            await asyncio.sleep(0.05)
    if hold is not None:
        deadline = min(deadline, time.monotonic() + hold)
    async with ws:
        assert ws.subprotocol in SUBPROTOCOLS
        try:
            while time.monotonic() < deadline:
                frame = await asyncio.wait_for(ws.recv(), timeout=deadline - time.monotonic())
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg["op"] == "serverInfo":
                        capabilities = msg["capabilities"]
                    elif msg["op"] == "advertise":
                        subs = []
                        for ch in msg["channels"]:
                            channels[ch["id"]] = ch
                            subs.append({"id": next_sub, "channelId": ch["id"]})
                            sub_to_chan[next_sub] = ch["id"]
                            next_sub += 1
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                elif frame[0] == 0x01:   # message data: opcode, subscription id u32, log time u64, payload
                    sub, log_time = struct.unpack_from("<IQ", frame, 1)
                    received.append((sub_to_chan[sub], log_time, bytes(frame[13:]), proc.poll() is None))
                elif frame[0] == 0x02:   # time: opcode, timestamp u64; kept with the next message's index
                    clock.append((len(received), struct.unpack_from("<Q", frame, 1)[0]))
        except websockets.ConnectionClosed:
            pass   # the run ended and the server stopped
        except asyncio.TimeoutError:
            if hold is None:
                raise
    return channels, received, capabilities, clock


def test_live_serves_what_the_log_holds(fmu_dir, tmp_path):
    out = tmp_path / "live.mcap"
    proc = _start(["--set", "stop_time=2", "--out", str(out), "--live", "0", "--realtime", "1"], fmu_dir)
    try:
        url = _live_url(proc)
        channels, received, capabilities, clock = asyncio.run(_watch(url, proc, time.monotonic() + 25))
        stdout, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 0, err
    # --realtime 1: 2 s simulated take at least 2 s
    assert float(re.search(r"^wall time +([0-9.]+) s$", stdout, re.M).group(1)) >= 1.95, stdout

    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        logged = defaultdict(list)
        for _, channel, message in reader.iter_messages():
            logged[(channel.topic, message.log_time)].append(message.data)
        run = next(dict(md.metadata) for md in reader.iter_metadata() if md.name == "run")
    log_channels = {c.topic: (summary.schemas[c.schema_id], c.message_encoding) for c in summary.channels.values()}

    # the display stream: the log's topics but the instance channels (every step, the file's only), with
    # the same schema names, schemas and encoding
    instances = {f"/{i['name']}" for i in json.loads(run["instances"])}
    assert instances >= {"/plant", "/camera", "/visual_controller"}
    assert {c["topic"] for c in channels.values()} == set(log_channels) - instances
    for c in channels.values():
        schema, encoding = log_channels[c["topic"]]
        assert (c["encoding"], c["schemaName"], c["schemaEncoding"]) == (encoding, schema.name, schema.encoding)
        if schema.encoding == "protobuf":   # the protocol sends a binary schema as base64
            assert base64.b64decode(c["schema"]) == schema.data
        else:
            assert json.loads(c["schema"]) == json.loads(schema.data)

    # every message received is in the log at its log time, byte for byte, but /scene: the log writes
    # it when the run ends, at every second from the start, with the whole desired path; the server
    # gets instead, every second while the run goes on, the same scene with the path so far, and one
    # with the whole path at the end
    scenes = []
    for cid, log_time, payload, running in received:
        topic = channels[cid]["topic"]
        if topic == "/scene":
            scenes.append((log_time, _scene(payload), running))
        else:
            assert payload in logged[(topic, log_time)], (topic, log_time)
    scene_times = sorted(t for (topic, t) in logged if topic == "/scene")
    final = {t: _scene(logged[("/scene", t)][0]) for t in scene_times}
    times = [t for t, _, _ in scenes]
    assert times == sorted(set(times)), times            # never one older than the one before
    for log_time, scene, _ in scenes:
        whole = final[max(t for t in scene_times if t <= log_time)]
        assert [_untimed(e) for e in scene if e["id"] != "desired_path"] == \
            [_untimed(e) for e in whole if e["id"] != "desired_path"]
        so_far, path = _path(scene), _path(whole)
        assert 0 < len(so_far) <= len(path) and so_far == path[:len(so_far)], (log_time, len(so_far), len(path))
    assert any(running and len(_path(scene)) < len(_path(final[scene_times[-1]])) for _, scene, running in scenes)
    assert _path(scenes[-1][1]) == _path(final[scene_times[-1]])

    # the server's clock is the simulated time: it advertises it, sends it in order, each time the log
    # time of a message, and each message arrives within 1 s of the clock, beyond which Lichtblick warns
    # (the Foxglove topics of a time go out when the run has moved on; the clock bypasses queued messages)
    assert "time" in capabilities
    ticks = [t for _, t in clock]
    assert ticks and set(ticks) <= {t for (_, t) in logged}
    # in order, but for the run's start, sent first (see test_every_client_gets_the_runs_start)
    start = min(t for (_, t) in logged)
    assert ticks[0] == start or ticks[1] == start, ticks[:4]
    assert [t for t in ticks if t != start] == sorted(t for t in ticks if t != start)
    current, k = [], 0
    for i in range(len(received)):
        while k < len(clock) and clock[k][0] <= i:
            k += 1
        current.append(clock[k - 1][1] if k else None)
    off = [(abs(t - c), channels[cid]["topic"], t, c) for (cid, t, _, _), c in zip(received, current) if c is not None]
    assert max(off)[0] <= 1_000_000_000, max(off)
    # each topic written while the run goes on arrives while it goes on (the /scene carries the
    # whole desired path, so it is written when the run ends; /cosim/status only has the final line)
    during = {channels[cid]["topic"] for cid, _, _, running in received if running}
    assert set(log_channels) - instances - {"/scene", "/cosim/status"} <= during, sorted(set(log_channels) - during)
    # nothing of the paced run is lost by a client keeping up: from the first /tf message it got on
    # (the run does not wait for the client to subscribe), it got every one, in order
    got = [log_time for cid, log_time, _, _ in received if channels[cid]["topic"] == "/tf"]
    wrote = sorted(t for (topic, t), v in logged.items() if topic == "/tf")
    assert got == wrote[wrote.index(got[0]):]
    # the image and its marks are thinned to --live-image-step (default 0.2 s) of log time, on the same
    # times, counted from the log's first frame whoever listens; the log keeps all 50 a second
    for topic in ("/camera/image", "/camera/annotations"):
        frames = sorted(t for (tp, t) in logged if tp == topic)
        assert len(frames) == 101, (topic, len(frames))      # 2 s at 20 ms, both ends
        served, due = [], None
        for t in frames:
            if due is None or t >= due:
                served.append(t)
                due = t + 200_000_000
        live = [log_time for cid, log_time, _, _ in received if channels[cid]["topic"] == topic]
        assert live and live == served[served.index(live[0]):], (topic, live, served)


def test_every_client_gets_the_runs_start(fmu_dir, tmp_path):
    """Lichtblick's live player counts its start time, the origin of the plots' time axes, from the first
    time the server sends after connecting (cosim/record/live.py): each client, also one that connects
    mid-run or comes back, must get the run's start as the least of its times, at its first messages."""
    out = tmp_path / "live.mcap"
    proc = _start(["--set", "stop_time=4", "--out", str(out), "--live", "0", "--realtime", "1"], fmu_dir)

    async def clients(url):
        end = time.monotonic() + 30
        first = await _watch(url, proc, end, hold=1.0)              # from the start, for a second
        joining = asyncio.create_task(_watch(url, proc, end))        # mid-run, to the end
        await asyncio.sleep(0.5)
        back = await _watch(url, proc, end, hold=1.0)               # the first one again, while it watches
        return {"first": first, "joining": await joining, "back": back}
    try:
        seen = asyncio.run(clients(_live_url(proc)))
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 0, err
    with open(out, "rb") as f:
        start = min(message.log_time for _, _, message in make_reader(f).iter_messages())

    for name, (_, received, _, clock) in seen.items():
        ticks = [t for _, t in clock]
        assert received and min(ticks) == start, (name, ticks[:4])
        # before its first message or among its first few: the SDK can route a message to a new
        # subscription before its callback, which sends the start, has run (measured: at most 2)
        assert next(n for n, t in clock if t == start) <= 5, (name, clock[:4])
        # after it, the clock goes only forward, but back to the start when another client joins
        after = ticks[ticks.index(start):]
        assert all(b >= a or b == start for a, b in zip(after, after[1:])), (name, after)
        if name != "first":     # it did join mid-run: its first message is well after the start
            assert received[0][1] - start >= 500_000_000, (name, received[0][1])
    # the one watching when the first came back saw the start again, then the time it had
    joining = [t for _, t in seen["joining"][3]]
    assert joining.count(start) >= 2
    later = joining[joining.index(start, joining.index(start) + 1) + 1]
    assert later >= seen["back"][1][0][1] - 100_000_000, (later, seen["back"][1][0][1])


def _scene(payload: bytes) -> list[dict]:
    """The entities of a /scene message (a foxglove.SceneUpdate, decoded by Foxglove's compiled type)."""
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    return as_dict(SceneUpdate.FromString(payload))["entities"]


def _untimed(entity: dict) -> dict:
    return {k: v for k, v in entity.items() if k != "timestamp"}


def _path(entities: list[dict]) -> list:
    return next(e for e in entities if e["id"] == "desired_path")["lines"][0]["points"]


def test_without_live_nothing_listens(fmu_dir, tmp_path):
    psutil = pytest.importorskip("psutil")
    proc = _start(["--set", "stop_time=1", "--out", str(tmp_path / "x.mcap"), "--realtime", "1",
                   "--progress-lines"], fmu_dir)
    try:
        assert proc.stderr.readline().startswith("progress"), "the run did not start"
        listening = [c for c in psutil.Process(proc.pid).net_connections(kind="inet") if c.status == "LISTEN"]
        assert listening == []
        proc.communicate(timeout=30)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 0


def test_live_on_a_taken_port_fails_before_the_run(fmu_dir, tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        out = tmp_path / "x.mcap"
        proc = _start(["--set", "stop_time=1", "--out", str(out), "--live", str(port), "--progress-lines"], fmu_dir)
        stdout, err = proc.communicate(timeout=30)
    assert proc.returncode == 2
    assert err.splitlines() == [f"scara-cosim: error: cannot serve on 127.0.0.1:{port}: Address already in use"]
    assert stdout == "" and not out.exists() and not Path(str(out) + ".partial").exists()


def test_live_needs_the_log(fmu_dir):
    proc = _start(["--set", "stop_time=1", "--no-log", "--live", "0"], fmu_dir)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 2 and err.splitlines() == [
        "scara-cosim: error: --live serves the log's topics: it cannot go with --no-log"]


def test_pacer_holds_simulated_time_to_the_wall_clock():
    pacer = Pacer(2.0, [5_000_000, 1_000_000, 20_000_000])
    assert pacer.instances == {1}   # the instance with the smallest step
    start = time.perf_counter()
    assert pacer.chunk_ns == 20_000_000       # it asks for chunks of a display step at most
    for k in range(101):                      # 0.1 s simulated at factor 2: at least 0.05 s
        pacer.on_chunk(Chunk(1_000_000 * k, 1_000_000 * k, [], []))
    assert 0.05 <= time.perf_counter() - start < 1.0
    with pytest.raises(ValueError):
        Pacer(0, [1])


def test_realtime_factor_must_be_positive(fmu_dir):
    proc = _start(["--set", "stop_time=1", "--no-log", "--realtime", "0"], fmu_dir)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 2 and err.splitlines() == [
        "scara-cosim: error: --realtime 0.0: the factor must be positive"]
