"""The log's batch encoding gives what each message means: the instance channels' protobuf block
messages decode, with the protobuf library, to each point's values; the Foxglove topics' batches give
what each message's single builder gives (tests/test_display_messages.py checks those against the
protobuf library). Its MCAP writer makes files that mcap's readers (indexed and streaming, CRCs
checked) read back whole; the log writes its windows when nothing more can fall into them, ordered by
log time and channel."""

from __future__ import annotations

import io
import math
from types import SimpleNamespace

import numpy as np
import orjson
import pytest
from mcap.reader import NonSeekingReader, make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Message

from cosim.geometry import CameraModel, Transform
from cosim.record import display_schema, messages as fx
from cosim.record import protobuf_wire as pb
from cosim.record.batch_json import Template, numbers, rows
from cosim.record.blocks import BlockEncoder
from cosim.record.instance_schema import InstanceSchema, field_layout
from cosim.record import mcap_log
from cosim.record.mcap_log import McapLog
from cosim.runtime.protocols import Chunk
from cosim.record.mcap_writer import ChunkWriter
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from logread import as_dict

RNG = np.random.default_rng(11)
SPECIAL = [0.0, -0.0, 1e-7, 1.5e-5, 1e-4, 0.1, 1.0, 100.0, 1e15, 1e16, 1.2345678901234567e17, 1e22, 5e-324,
           1.7976931348623157e308, -2.5, 3.0, 1.0 / 3.0]


def _floats(n: int) -> np.ndarray:
    """Doubles of every size and sign, the awkward ones included."""
    out = RNG.standard_normal(n) * 10.0 ** RNG.integers(-12, 18, n)
    out[: len(SPECIAL)] = SPECIAL[:n]
    return out


def test_numbers_and_rows_are_orjson_of_each_python_value():
    v = _floats(5000)
    assert numbers(v) == [orjson.dumps(x) for x in v.tolist()]
    block = v[:4998].reshape(-1, 3)
    assert rows(block) == [orjson.dumps(r)[1:-1] for r in block.tolist()]
    assert numbers(np.array([3, -7, 0], dtype=np.int64)) == [b"3", b"-7", b"0"]
    assert rows(np.array([[True, False]])) == [b"true,false"]
    assert numbers(np.zeros(0)) == [] and rows(np.zeros((2, 0))) == [b"", b""]


def test_template_fills_named_holes_and_keeps_percent_signs():
    t = Template(lambda hole: {"a%s": hole("x"), "b": [hole("y"), "100%", hole("x")], "c": {"d": 1.5}})
    assert t.names == ["x", "y", "x"]
    got = t.fill(2, {"x": [b"1", b"2"], "y": [b"[3]", b'"z"']})
    assert got == [orjson.dumps({"a%s": 1, "b": [[3], "100%", 1], "c": {"d": 1.5}}),
                   orjson.dumps({"a%s": 2, "b": ["z", "100%", 2], "c": {"d": 1.5}})]
    assert Template(lambda hole: {"k": "50%"}).fill(2, {}) == [b'{"k":"50%"}'] * 2


def _reference_point(t_ns: int, values: np.ndarray, layout, types) -> dict:
    """One point's fields as the log means them: t_ns, each field cast by its variables' type."""
    v = values.tolist()
    msg = {"t_ns": t_ns}
    for key, pos, is_array in layout:
        cast = {"Real": float, "Integer": int, "Boolean": bool}[types[pos[0]]]
        msg[key] = [cast(v[p]) for p in pos] if is_array else cast(v[pos[0]])
    return msg


def _points(block: dict, layout) -> list[dict]:
    """A decoded block message's points: element k of each column (an indexed field's k-th run)."""
    sizes = {key: len(pos) if is_array else None for key, pos, is_array in layout}
    out = []
    for k, t in enumerate(block["t_ns"]):
        point = {"t_ns": t}
        for key, size in sizes.items():
            point[key] = block[key][k * size:(k + 1) * size] if size else block[key][k]
        out.append(point)
    return out


def _protobuf_class(schema: InstanceSchema):
    """The message class the protobuf library makes of the schema's FileDescriptorSet."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(schema.descriptor_set()).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.message_name))


@pytest.mark.parametrize("rows", [1, 7, 20])
def test_instance_blocks_decode_with_the_protobuf_library_to_each_points_values(rows):
    # indices out of order, a one-element array, scalars of every type, an array of booleans
    names = ["q[3]", "q[1]", "q[2]", "mode", "flag", "x[1]", "gain", "in[2]", "in[1]"]
    types = ["Real", "Real", "Real", "Integer", "Boolean", "Real", "Real", "Boolean", "Boolean"]
    layout = field_layout(names)
    n = 140
    values = _floats(n * len(names)).reshape(n, len(names))
    values[:, 3] = RNG.integers(-5, 6, n) + RNG.choice([0.0, 0.25, -0.75], n)   # truncated towards zero
    values[:, 4] = RNG.choice([0.0, 1.0, -0.0, 2.0], n)
    values[:, 7:] = RNG.choice([0.0, 1.0], (n, 2))
    times = np.array(sorted(RNG.integers(0, 10**12, n).tolist()), dtype=np.int64)
    schema = InstanceSchema.for_component("M", names, types, [""] * len(names))
    blocks = schema.encode(times, values, rows)
    assert len(blocks) == n // rows and blocks.dtype.itemsize == schema.size(rows)   # one width: the fast path
    cls = _protobuf_class(schema)
    decoded = [p for b in blocks for p in _points(as_dict(cls.FromString(b.tobytes())), layout)]
    want = [_reference_point(t, row, layout, types) for t, row in zip(times.tolist(), values)][:len(decoded)]
    assert len(decoded) == n - n % rows and decoded == want
    # bit for bit, -0.0 and the extremes included
    assert np.array_equal(np.array([d["gain"] for d in decoded]).view(np.int64),
                          values[:len(decoded), 6].view(np.int64))
    empty = InstanceSchema.for_component("E", [], [], [])
    assert as_dict(_protobuf_class(empty).FromString(empty.encode(np.array([5]), np.zeros((1, 0)), 1)[0].tobytes())) \
        == {"t_ns": [5]}


def test_an_instance_schema_round_trips_through_its_file_records_and_decodes_its_blocks():
    names, types = ["a", "v[1]", "v[2]", "ok"], ["Real", "Real", "Real", "Boolean"]
    schema = InstanceSchema.for_component("Thing", names, types, ["m", "rad", "rad", ""], ["x", "y", "z", "w"])
    metadata = schema.channel_metadata(2)
    assert metadata["scara_cosim.block_rows"] == "2"
    back = InstanceSchema.from_channel(schema.message_name, schema.descriptor_set(), metadata)
    assert back.layout(2)[0] == schema.layout(2)[0] and [f.units for f in back.fields] == [("m",), ("rad", "rad"), ("",)]
    values = np.array([[1.5, -2.0, 3.0, 1.0], [0.0, 5e-324, -0.0, 0.0]] * 2)
    encoded = schema.encode(np.array([0, 10**9, 2 * 10**9, 3 * 10**9]), values, 2)
    raw = np.frombuffer(encoded.tobytes(), np.uint8).reshape(2, -1)
    assert back.rows_of(raw[0]) == 2
    columns = back.decode(raw, 2)
    assert columns["t_ns"].tolist() == [0, 10**9, 2 * 10**9, 3 * 10**9]
    assert columns["v"].tolist() == [[-2.0, 3.0], [5e-324, -0.0]] * 2 and columns["ok"].tolist() == [1.0, 0.0] * 2
    broken = raw.copy()
    broken[1, 0] ^= 0x10                       # another field number in the second message's first tag
    assert back.decode(broken, 2) is None
    with pytest.raises(ValueError, match="protobuf field name"):
        InstanceSchema.for_component("Bad", ["der(x)"], ["Real"], [""])
    with pytest.raises(ValueError, match="not in the channel's metadata"):
        InstanceSchema.from_channel(schema.message_name, schema.descriptor_set(), {})


def _plant():
    return fx.PlantGeometry(0.45, 0.35, 0.55)


def _camera():
    return CameraModel(theta=0.3, alpha=820.0, o=(320.0, 240.0), t_c=(0.5, 0.1, 1.6), d_x=0.1, width=640, height=480)


@pytest.mark.parametrize("with_target", [True, False])
def test_transform_batches_equal_encoding_each_frame_transforms(with_target):
    """A batch of /tf gives each message's values as the single-message builder does (the template
    writes a zero the builder leaves out; both mean 0), at batch sizes on both sides of the template's
    NumPy threshold."""
    plant, static = _plant(), [_camera().transform()]
    n = 200
    q = np.column_stack([RNG.uniform(-4, 4, n), RNG.uniform(-4, 4, n), RNG.uniform(-0.3, 0.3, n)])
    q[0] = (0.0, -0.0, 0.0)
    x = RNG.uniform(-1, 1, (n, 3))
    times = [0, 999_999_999, 1_000_000_000] + sorted(RNG.integers(0, 10**11, n - 3).tolist())
    batch = fx.FrameTransformsBatch(plant, static)
    got = batch(times, q, x if with_target else None)
    assert batch(times[:5], q[:5], x[:5] if with_target else None) == got[:5]
    want = []
    for t, qk, xk in zip(times, q.tolist(), x.tolist()):
        extra = [Transform("world", "target", tuple(xk), (0.0, 0.0, 0.0, 1.0))] if with_target else []
        want.append(fx.frame_transforms(t, fx.robot_transforms(qk, plant) + static + extra))
    assert [as_dict(FrameTransforms.FromString(g)) for g in got] == [as_dict(FrameTransforms.FromString(w))
                                                                     for w in want]
    assert got[1:] == want[1:]             # no zero among the holes past the first: the same bytes


def test_image_errors_are_the_norms_at_their_times():
    e = _floats(600).reshape(200, 3)[:, :3] / 1e150
    times = sorted(RNG.integers(0, 10**11, 200).tolist())
    cls = _protobuf_class(display_schema.IMAGE_ERROR)
    for k in (1, 20, 200):          # both sides of the template's NumPy threshold
        decoded = [as_dict(cls.FromString(m)) for m in fx.image_errors(times[:k], e[:k])]
        assert decoded == [{"t": t / 1e9, "norm": math.hypot(*ek)} for t, ek in zip(times[:k], e[:k].tolist())]
    assert fx.image_error(times[3], e[3]) == fx.image_errors(times, e)[3]


# -- the writer -------------------------------------------------------------------------------------

def _written(batches, metadata=()):
    """An in-memory MCAP with channels 1..3 and the given chunks; its bytes."""
    out = io.BytesIO()
    w = ChunkWriter(out, "test-profile", "test-library")
    sid = w.register_schema("s", "jsonschema", b"{}")
    for topic in ("/a", "/b", "/c"):
        w.register_channel(topic, "json", sid)
    for name, record in metadata:
        w.add_metadata(name, record)
    for channels, payloads, times in batches:
        seq = {}
        sequences = [seq.setdefault(c, 0) + 0 for c in channels]
        for k, c in enumerate(channels):
            sequences[k] = seq[c]
            seq[c] += 1
        w.write_chunk(channels, sequences, times, payloads)
    w.finish()
    return out.getvalue()


def test_chunks_read_back_in_order_through_the_index_and_the_stream():
    batches = [([1, 2, 1, 3, 1], [b'{"k":1}', b"[]", b"x" * 5000, b"abdeg", b""], [5, 5, 6, 6, 7]),
               ([3, 3, 2], [b"1", b"abdeg", b"3"], [9, 8, 10])]
    data = _written(batches, [("run", {"a": "b"})])
    want = [(c, t, p) for channels, payloads, times in batches for c, p, t in zip(channels, payloads, times)]

    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    got = [(ch.id, m.log_time, m.data) for _, ch, m in reader.iter_messages(log_time_order=False)]
    assert got == want
    assert [m.publish_time for _, _, m in reader.iter_messages(log_time_order=False)] == [t for _, t, _ in want]
    assert [m.sequence for _, ch, m in reader.iter_messages(log_time_order=False) if ch.id == 3] == [0, 0, 1]
    # log-time order goes through the message indexes
    assert [m.log_time for _, _, m in reader.iter_messages()] == sorted(t for _, t, _ in want)
    summary = reader.get_summary()
    assert summary.statistics.channel_message_counts == {1: 3, 2: 2, 3: 3}
    assert (summary.statistics.message_start_time, summary.statistics.message_end_time) == (5, 10)
    assert [(md.name, md.metadata) for md in reader.iter_metadata()] == [("run", {"a": "b"})]
    assert reader.get_header().profile == "test-profile"

    streamed = [(ch.id, m.log_time, m.data) for _, ch, m in
                NonSeekingReader(io.BytesIO(data), validate_crcs=True).iter_messages(log_time_order=False)]
    assert streamed == want


@pytest.mark.parametrize("where", [20, 200, -1])
def test_a_damaged_chunk_does_not_read(where):
    """Anywhere in the compressed records (its last byte is zstd's checksum of them)."""
    payloads = [b"%d" % k for k in range(400)]
    data = bytearray(_written([([1] * 400, payloads, list(range(400)))]))
    reader = make_reader(io.BytesIO(bytes(data)))
    chunk = reader.get_summary().chunk_indexes[0]
    start = chunk.chunk_start_offset + chunk.chunk_length - chunk.compressed_size
    data[start + where if where >= 0 else start + chunk.compressed_size + where] ^= 0x5A
    for read in (lambda f: make_reader(f).iter_messages(), lambda f: NonSeekingReader(f).iter_messages()):
        with pytest.raises(Exception):
            list(read(io.BytesIO(bytes(data))))


def test_a_file_without_messages_is_valid():
    reader = make_reader(io.BytesIO(_written([])))
    assert list(reader.iter_messages()) == [] and reader.get_summary().statistics.message_count == 0


# -- the log: batches, flushes, order ---------------------------------------------------------------

def _component(name, names, types=None):
    return SimpleNamespace(name=name, logged_names=names, logged_types=types or ["Real"] * len(names),
                           logged_units=[""] * len(names))


def _decoder(comps):
    """message record -> its content: the components' channels (ids 1, 2, ... in order) decoded with
    the protobuf library (a block: {"t_ns": [...], field: [...]}), the others as JSON."""
    classes = {k + 1: _protobuf_class(InstanceSchema.for_component(c.name, c.logged_names, c.logged_types,
                                                                   c.logged_units))
               for k, c in enumerate(comps)}

    def decode(m: Message):
        cls = classes.get(m.channel_id)
        return as_dict(cls.FromString(m.data)) if cls else orjson.loads(m.data)
    return decode


def _on_disk(path) -> list[Message]:
    """The messages a reader finds in what the file holds now (the run still going on)."""
    out = []
    try:
        for record in StreamReader(open(path, "rb"), skip_magic=False).records:
            if isinstance(record, Message):
                out.append(record)
    except Exception:
        pass   # the end that is not written yet
    return out


def _chunk(first_ms: int, last_ms: int, points: dict, n: int = 2) -> Chunk:
    """A chunk of ticks first_ms .. last_ms (1 ms base step) with {instance: (times in ms, rows)}."""
    times = [np.array([t * 1_000_000 for t in points[i][0]], dtype=np.int64) if i in points
             else np.empty(0, dtype=np.int64) for i in range(n)]
    values = [np.array(points[i][1], dtype=float) if i in points else np.empty((0, 1)) for i in range(n)]
    return Chunk(first_ms * 1_000_000, last_ms * 1_000_000, times, values)


class _Result:
    outcome, end_ns, error, failed_instance, messages, steps = "complete", 0, None, None, [], {}


def test_the_log_writes_a_window_once_nothing_more_can_fall_into_it(tmp_path):
    """Blocks of 2 points for /a (every 1 ms), 1 for /b (every 50 ms); windows of 0.1 s: the window
    [0, 0.1 s) is written when a chunk reaches 0.1 s, its messages by log time then channel (a block
    at its last point's time); the open block of /a is written at the end, with fewer points."""
    comps = [_component("a", ["u", "y[1]", "y[2]"]), _component("b", ["z"], ["Boolean"])]
    log = McapLog(tmp_path / "x.mcap", comps, {"run": {"k": "v"}}, block_rows=[2, 1])
    extra = log.add_topic("/extra", "E", b"{}")
    log.write(extra, 1_000_000, b'{"ready":1}')
    log.on_chunk(_chunk(0, 0, {0: ([0], [[1.0, 2.0, 3.0]]), 1: ([0], [[1.0]])}))
    log.on_status(0, "warning", "w")
    log.on_chunk(_chunk(1, 99, {0: (range(1, 100), [[k, 0.0, -k] for k in range(1, 100)]),
                                1: ([50], [[0.0]])}))
    assert _on_disk(log.partial) == []                 # nothing has reached 0.1 s
    log.on_chunk(_chunk(100, 100, {0: ([100], [[100.0, 0.0, -100.0]]), 1: ([100], [[1.0]])}))
    on_disk = _on_disk(log.partial)
    decode = _decoder(comps)
    first = [(m.log_time, m.channel_id) for m in on_disk]
    assert first[:4] == [(0, 2), (0, 3), (1_000_000, 1), (1_000_000, 4)]     # /b, the status, /a, /extra
    assert first == sorted(first) and {t for t, _ in first} <= set(range(0, 100_000_000, 1_000_000))
    blocks = [decode(m) for m in on_disk if m.channel_id == 1]
    assert len(blocks) == 50 and blocks[0] == {"t_ns": [0, 1_000_000], "u": [1.0, 1.0], "y": [2.0, 3.0, 0.0, -1.0]}
    assert [m.sequence for m in on_disk if m.channel_id == 1] == list(range(50))
    assert decode(next(m for m in on_disk if m.channel_id == 2)) == {"t_ns": [0], "z": [True]}
    assert log.counts == {"/a": 50, "/b": 3, "/cosim/status": 1, "/extra": 1}
    with pytest.raises(ValueError, match=r"/a: y not finite at t = 102000000 ns"):
        log.on_chunk(_chunk(101, 102, {0: ([101, 102], [[1.0, 0.0, 0.0], [1.0, math.inf, 0.0]])}))
    log.on_finish(_Result)
    with open(log.final_path, "rb") as f:
        messages = [m for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    last = [decode(m) for m in messages if m.channel_id == 1][-1]
    assert last == {"t_ns": [100_000_000], "u": [100.0], "y": [0.0, -100.0]}    # the open block, closed


@pytest.mark.parametrize("camera", [True, False])
def test_scene_updates_equal_encoding_each_scene(camera):
    path = RNG.uniform(-1, 1, (50, 3)).tolist()
    times = [0, 1_000_000_000, 12_500_000_000, 12_520_000_000]
    cam = _camera() if camera else None
    got = fx.scene_updates(times, _plant(), cam, path, with_target=camera)
    assert got == [pb.joined(fx.scene_update(fx.scene_entities(pb.stamp(t), _plant(), cam, path, with_target=camera)))
                   for t in times]
    decoded = SceneUpdate.FromString(got[2])
    assert decoded.SerializeToString(deterministic=True) == got[2]          # the protobuf library's own bytes
    assert [(e.timestamp.seconds, e.timestamp.nanos) for e in decoded.entities] == [(12, 500_000_000)] * len(
        decoded.entities)
    line = next(e for e in decoded.entities if e.id == "desired_path").lines[0]
    assert [[p.x, p.y, p.z] for p in line.points] == path


class _Live:
    """A stand-in for `live.LiveServer`: records what it is given."""

    def __init__(self):
        self.channels, self.published, self.thinned = [], [], set()

    def add_channel(self, topic, schema_name, schema, thinned=False, encoding="json"):
        self.channels.append(topic)
        if thinned:
            self.thinned.add(topic)
        return len(self.channels) - 1

    def publish(self, handle, log_time_ns, payload):
        self.published.append((self.channels[handle], log_time_ns, payload))


def test_with_a_live_server_a_display_message_goes_out_when_it_is_written(tmp_path):
    live = _Live()
    log = McapLog(tmp_path / "x.mcap", [_component("a", ["u"]), _component("b", ["v"])], {}, live=live)
    image = log.add_topic("/image", "I", b"{}")
    log.add_topic("/thin", "T", b"{}", live_thinned=True)
    assert live.thinned == {"/thin"}      # the server thins what it is told to (live.LiveServer.publish)
    for tick in range(3):
        log.write(image, tick * 1_000_000, b'"img%d"' % tick)
        log.on_chunk(_chunk(tick, tick, {0: ([tick], [[float(tick)]]), 1: ([tick], [[-1.0]])}))
        assert [(topic, t) for topic, t, _ in live.published][-1] == ("/image", tick * 1_000_000)
    # the display stream only: the instance channels /a and /b go to the file, not to the server
    assert live.channels == ["/cosim/status", "/image", "/thin"]
    assert live.published[0][2] == b'"img0"' and type(live.published[0][2]) is bytes


def test_a_preview_goes_to_the_live_server_only_and_a_quiet_message_to_the_file_only(tmp_path):
    live = _Live()
    comps = [_component("a", ["u"])]
    log = McapLog(tmp_path / "x.mcap", comps, {}, live=live)
    scene = log.add_topic("/scene", "S", b"{}")
    assert log.live and not McapLog(tmp_path / "y.mcap", [], {}).live
    log.on_chunk(_chunk(0, 0, {0: ([0], [[1.0]])}, n=1))
    log.preview(scene, 0, b'"so far"')
    log.write(scene, 0, b'"whole"', live=False)
    log.on_chunk(_chunk(1, 1, {0: ([1], [[2.0]])}, n=1))
    _Result.end_ns = 1_000_000
    log.on_finish(_Result)
    decode = _decoder(comps)
    served = [(topic, decode(Message(channel_id=0, log_time=0, data=p, publish_time=0, sequence=0)))
              for topic, _, p in live.published]
    assert served == [       # the instance channel /a goes to the file only
        ("/scene", "so far"), ("/cosim/status", {"t": 0.001, "level": "info", "message": "run complete at t = 0.001 s"})]
    with open(log.final_path, "rb") as f:
        found = [(c.topic, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]
    assert [topic for topic, _ in found] == ["/a", "/scene", "/a", "/cosim/status"]
    assert decode(Message(channel_id=1, log_time=0, data=found[2][1], publish_time=0, sequence=0)) == \
        {"t_ns": [1_000_000], "u": [2.0]}
    assert found[1][1] == b'"whole"' and found[3][1] == live.published[-1][2]


def test_the_live_server_thins_a_thinned_channel_on_log_time_alone():
    pytest.importorskip("foxglove")
    from cosim.record.live import LiveServer

    class Sink:          # stands for the SDK's channel with a client subscribed
        def __init__(self):
            self.times = []

        def has_sinks(self):
            return True

        def log(self, payload, log_time):
            self.times.append(log_time)

    class Server:        # the SDK's running server, for the clock it is sent
        def broadcast_time(self, t):
            pass

    server = LiveServer(port=0, image_step_ns=200_000_000)
    try:
        image = server.add_channel("/camera/image", "I", b"{}", thinned=True)
        plant = server.add_channel("/plant", "P", b"{}")
        server._server = Server()
        server._channels = [Sink(), Sink()]
        for t in range(0, 1_000_000_001, 20_000_000):      # 50 frames a second for 1 s
            server.publish(image, t, b"{}")
            server.publish(plant, t, b"{}")
        assert server._channels[0].times == [0, 200_000_000, 400_000_000, 600_000_000, 800_000_000, 1_000_000_000]
        assert len(server._channels[1].times) == 51
    finally:
        server._server = None
        server._channels = []
        server.close()


def test_a_window_of_more_than_chunk_bytes_goes_into_several_file_chunks(tmp_path):
    """The /scene messages are written at the end, all into the last window: 9 of 1.5 MiB make five
    file chunks of at most 4 MiB, in order, whatever else the window holds."""
    log = McapLog(tmp_path / "x.mcap", [_component("a", ["u"])], {}, block_rows=[1])
    scene = log.add_topic("/scene", "S", b"{}")
    log.on_chunk(_chunk(0, 0, {0: ([0], [[1.0]])}, n=1))
    big = [b'"' + bytes([65 + k]) * (3 << 19) + b'"' for k in range(9)]
    for k, payload in enumerate(big):
        log.write(scene, k * 1_000_000, payload, live=False)
    _Result.end_ns = 0
    log.on_finish(_Result)
    with open(log.final_path, "rb") as f:
        reader = make_reader(f)
        sizes = [c.uncompressed_size for c in reader.get_summary().chunk_indexes]
        data = [m.data for _, c, m in reader.iter_messages(log_time_order=False) if c.topic == "/scene"]
    assert data == big and len(sizes) == 5 and max(sizes) <= mcap_log.CHUNK_BYTES


def test_a_bool_of_more_than_one_byte_is_not_the_fixed_form():
    """A bit flip can make a bool's byte 2: protobuf reads it as true, the fixed-width view would read
    2.0, so such a message goes to the protobuf library (found by the log fuzzer: a traceback)."""
    schema = InstanceSchema.for_component("B", ["ok", "x"], ["Boolean", "Real"], ["", ""])
    raw = np.frombuffer(schema.encode(np.array([0, 1]), np.array([[1.0, 2.0], [0.0, 3.0]]), 2).tobytes(),
                        np.uint8).reshape(1, -1).copy()
    assert schema.well_formed(raw, 2)
    offset = next(o for f, o, _ in schema.layout(2).spans if f.name == "ok")
    raw[0, offset] = 2
    assert not schema.well_formed(raw, 2) and schema.decode(raw, 2) is None
    assert list(_protobuf_class(schema).FromString(raw.tobytes()).ok) == [True, False]


def test_the_compiled_block_encoder_gives_the_numpy_encoders_bytes():
    """blocks.c against InstanceSchema.encode: every kind (double, sfixed64 from integers and from
    doubles to truncate, bool from 0, 1 and other numbers), scalars and arrays in any column order,
    blocks of 1 to 25 points, -0.0, huge and tiny doubles."""
    rng = np.random.default_rng(11)
    names = ["a", "v[2]", "v[1]", "k", "flag", "w[1]", "w[2]", "w[3]", "n[1]", "n[2]", "b[1]", "b[2]"]
    types = ["Real", "Real", "Real", "Integer", "Boolean", "Real", "Real", "Real", "Integer", "Integer",
             "Boolean", "Boolean"]
    schema = InstanceSchema.for_component("Mixed", names, types, [""] * len(names))
    compiled, numpy_ = BlockEncoder(schema, compiled=True), BlockEncoder(schema, compiled=False)
    assert compiled.compiled and not numpy_.compiled
    kinds = {"Real": lambda n: rng.standard_normal(n) * 10.0 ** rng.integers(-300, 300, n),
             "Integer": lambda n: np.trunc(rng.uniform(-2e9, 2e9, n)) + rng.choice([0.0, 0.25, -0.75], n),
             "Boolean": lambda n: rng.choice([0.0, 1.0, 2.0, -1.0, 0.5], n)}
    for rows in (1, 2, 7, 20, 25):
        for blocks in (1, 3):
            n = rows * blocks
            values = np.column_stack([kinds[t](n) for t in types])
            values[0, 0], values[-1, 1] = -0.0, 5e-324
            times = np.cumsum(rng.integers(1, 10**9, n)).astype(np.int64)
            expected = numpy_.encode(times, values, rows)
            assert compiled.encode(times, values, rows).tobytes() == expected.tobytes() == \
                schema.encode(times, values, rows).tobytes(), (rows, blocks)
            # a column-sliced (non-contiguous) array gives the same
            wide = np.column_stack((values, values))[:, :len(names)]
            assert compiled.encode(times, wide, rows).tobytes() == expected.tobytes()
    with pytest.raises(ValueError, match="not whole blocks"):
        compiled.encode(np.zeros(5, dtype=np.int64), np.zeros((5, len(names))), 2)
