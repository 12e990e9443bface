"""The log reader (cosim.record.reader) gives, as columns, what mcap's own reader and json give message by
message; decodes only the channels asked for; reads a damaged file up to its first damaged chunk; sees
one flipped bit anywhere in the file (the writer's section CRCs); and refuses a chunk declaring more
than the cap without allocating it."""

import json
import os
import subprocess
import sys
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
import zstandard
from mcap.reader import make_reader
from mcap.records import DataEnd, Footer
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

import cosim.record.reader as reader
from cosim.analysis.checks import CHECKS
from cosim.errors import LogError
from cosim.record import mcap_scan
from cosim.record.message_codec import ChannelCodec
from cosim.run import RunOptions, run_scenario
from cosim.system.scenario import load_scenario
from logread import read_log as read_with_mcap

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def small_log(fmu_dir, tmp_path_factory):
    """A short run's log in many small chunks (windows of 5 ms)."""
    out = tmp_path_factory.mktemp("reader") / "small.mcap"
    run_scenario(load_scenario("tracking-compensated", ["stop_time=0.2"], fmu_dir=fmu_dir),
                 RunOptions(output=out, flush_every_ns=5_000_000))
    return out


def _as_mcap_reads_it(path):
    with open(path, "rb") as f:
        return [(m.channel_id, m.sequence, m.log_time, m.publish_time, m.data)
                for _, _, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False)]


def test_iter_chunk_messages_yields_what_mcap_yields(small_log):
    with open(small_log, "rb") as f:
        summary = make_reader(f).get_summary()
        assert len(summary.chunk_indexes) > 20
        fast = list(reader.iter_chunk_messages(f, summary))
    assert fast == _as_mcap_reads_it(small_log) and len(fast) > 100


def _chunks(path):
    """(records, message index bytes) of every chunk, through the reader's bounded loader."""
    with open(path, "rb") as f:
        units = mcap_scan.units_from_index(path, make_reader(f).get_summary().chunk_indexes, path.stat().st_size)
    fd = os.open(path, os.O_RDONLY)
    try:
        return [mcap_scan.load_unit(fd, u, True) for u in units]
    finally:
        os.close(fd)


def _same_found(a, b):
    assert a.keys() == b.keys()
    for cid in a:
        for name in ("times", "starts", "ends"):
            assert np.array_equal(getattr(a[cid], name), getattr(b[cid], name)), (cid, name)


def test_the_message_index_is_used_only_as_the_records_confirm_it(small_log):
    chunks = _chunks(small_log)
    for records, index in chunks:
        _same_found(mcap_scan.locate_messages(records, index), mcap_scan.walk_records(records))
    # a message index pointing one record off, or naming another channel: the walk decides
    records, index = chunks[3]
    for at, delta in ((15 + 8, 1), (9, 1)):     # an entry's offset; the index record's channel id
        bad = bytearray(index)
        bad[at] = (bad[at] + delta) % 256
        _same_found(mcap_scan.locate_messages(records, bytes(bad)), mcap_scan.walk_records(records))


def test_columns_are_what_json_gives_message_by_message(small_log):
    ref = read_with_mcap(small_log)
    log = reader.read_log(small_log)
    assert set(log.channels) == {t for t, m in ref["messages"].items() if m}
    assert log.summary_counts == ref["counts"] and log.problems == []
    for topic, messages in ref["messages"].items():
        ch = log.channels[topic]
        assert ch.log_times == [t for t, _ in messages] and len(ch) == len(messages)
        if "fields" in ref["schemas"][topic] and ch.schema is None:    # protobuf, decoded message by message
            assert ch.fields == tuple(ref["schemas"][topic]["fields"]), topic
        elif "fields" in ref["schemas"][topic]:      # protobuf: the fields as the descriptor has them
            fields = ref["schemas"][topic]["fields"]    # t_ns, then the variables: every one a column
            assert list(ch.schema["properties"]) == ["t"] + list(fields)[1:] and list(fields)[0] == "t_ns"
            assert all(repeated for _, _, repeated in fields.values())
        else:
            assert ch.schema == ref["schemas"][topic]
        for key in messages[0][1]:
            try:
                expected = np.array([m[key] for _, m in messages], dtype=float)
            except (ValueError, TypeError) as exc:       # a string, a nested object: the same error
                with pytest.raises(type(exc)):
                    ch.array(key)
                continue
            assert np.array_equal(ch.array(key), expected, equal_nan=True), (topic, key)
        assert ch.fields == tuple(messages[0][1]) and ch.messages == [m for _, m in messages]
    assert log.metadata == ref["metadata"]
    with pytest.raises(KeyError):
        log.channel("plant").array("no_such_field")


def test_only_the_channels_asked_for_are_decoded(small_log, monkeypatch):
    decoded = []
    real = ChannelCodec.decode_into
    monkeypatch.setattr(ChannelCodec, "decode_into",
                        lambda self, columns, records, where: decoded.append(len(where.times))
                        or real(self, columns, records, where))
    log = reader.read_log(small_log)
    log.load(["plant", "camera"])
    n_plant, n_camera = log.channel("plant").message_count, log.channel("camera").message_count
    assert sum(decoded) == n_plant + n_camera and len(log.channels["/camera/image"]) > 0
    log.channel("plant").array("q")
    assert sum(decoded) == n_plant + n_camera        # decoded once, in the first pass
    log.channel("target").array("x_d")               # asked for later: a pass of its own, that channel only
    assert sum(decoded) == n_plant + n_camera + log.channel("target").message_count


def _damaged_copy(path, tmp_path, at_chunk, how):
    data = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        index = make_reader(f).get_summary().chunk_indexes[at_chunk]
    if how == "chunk byte":    # inside the compressed records
        data[index.chunk_start_offset + index.chunk_length - 10] ^= 0xFF
    elif how == "crc field":   # the records decompress, but their CRC is not the recorded one
        data[index.chunk_start_offset + 9 + 24] ^= 0xFF
    elif how == "chunk cut":   # the chunk claims more records than it holds
        del data[index.chunk_start_offset + index.chunk_length - 10:index.chunk_start_offset + index.chunk_length]
    out = tmp_path / "x.mcap"
    out.write_bytes(bytes(data))
    return out, index


def _messages_before(path, offset):
    """{topic: log times} of the messages in the chunks before file offset `offset`, read by mcap."""
    out = {}
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        keep = {c.chunk_start_offset for c in summary.chunk_indexes if c.chunk_start_offset < offset}
        for cid, _, log_time, _, _ in _records_of_chunks(f, summary, keep):
            out.setdefault(summary.channels[cid].topic, []).append(log_time)
    return out


def _records_of_chunks(f, summary, offsets):
    """Messages of the chunks at `offsets`, parsed by mcap's record classes from the file's bytes."""
    import io
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk
    for c in summary.chunk_indexes:
        if c.chunk_start_offset not in offsets:
            continue
        f.seek(c.chunk_start_offset + 9)
        chunk = Chunk.read(ReadDataStream(io.BytesIO(f.read(c.chunk_length - 9))))
        for record in breakup_chunk(chunk, validate_crc=True):
            if isinstance(record, Message):
                yield record.channel_id, record.sequence, record.log_time, record.publish_time, record.data


@pytest.mark.parametrize("damage", ["chunk byte", "crc field", "chunk cut"])
def test_a_damaged_chunk_ends_the_read_there(small_log, tmp_path, damage):
    path, index = _damaged_copy(small_log, tmp_path, 5, damage)
    whole = _messages_before(small_log, index.chunk_start_offset)
    log = reader.read_log(path)
    assert {t: c.message_times.tolist() for t, c in log.channels.items()} == whole
    assert log.problems and any(str(index.chunk_start_offset) in p or "record by record" in p for p in log.problems)


def test_crcs_unchecked_by_a_figure_pass_are_checked_when_problems_are_asked_for(small_log, tmp_path):
    path, index = _damaged_copy(small_log, tmp_path, 5, "crc field")
    log = reader.read_log(path)
    log.load(["plant"], check_crcs=False)
    full = len(log.channel("plant"))
    assert full == len(reader.read_log(small_log).channel("plant"))
    assert any("CRC" in p for p in log.problems)             # the CRC pass runs now, and cuts the channels
    checked = reader.read_log(path)
    assert len(log.channel("plant")) == len(checked.channel("plant")) < full
    assert np.array_equal(log.channel("plant").array("q"), checked.channel("plant").array("q"))
    assert len(log.channel("plant").array("q")) == len(log.channel("plant"))


def test_a_torn_file_is_read_record_by_record_as_far_as_it_goes(small_log, tmp_path):
    data = small_log.read_bytes()
    torn = tmp_path / "torn.mcap.partial"
    torn.write_bytes(data[:len(data) // 2])
    log = reader.read_log(torn)
    whole = reader.read_log(small_log)
    assert log.summary_counts is None and log.problems and log.metadata["run"] == whole.metadata["run"]
    plant = log.channel("plant")
    assert 0 < len(plant) < len(whole.channel("plant"))
    assert np.array_equal(plant.array("q"), whole.channel("plant").array("q")[:len(plant)])
    assert plant.schema == whole.channel("plant").schema


# -- the section CRCs ---------------------------------------------------------------------------------

def test_the_writer_seals_its_data_and_summary_sections(small_log):
    raw = small_log.read_bytes()
    with open(small_log, "rb") as f:      # mcap's reader checks the data section's CRC itself
        records = list(StreamReader(f, skip_magic=False, validate_crcs=True).records)
    data_end = next(r for r in records if isinstance(r, DataEnd))
    footer = next(r for r in records if isinstance(r, Footer))
    # the spec's ranges: every byte before the data end record; the summary and the footer up to its CRC
    assert data_end.data_section_crc == zlib.crc32(raw[:footer.summary_start - 13]) != 0
    assert footer.summary_crc == zlib.crc32(raw[footer.summary_start:len(raw) - 8 - 4]) != 0
    log = reader.read_log(small_log)
    assert log.problems == [] and log.crcs_absent == []


def test_one_flipped_bit_anywhere_in_the_file_is_a_problem(fmu_dir, tmp_path):
    # a log without the camera image (a few chunks of 10 ms, a few kB) keeps the 300 reads short
    out = tmp_path / "tiny.mcap"
    run_scenario(load_scenario("tracking-compensated", ["stop_time=0.03", "log.image=false"], fmu_dir=fmu_dir),
                 RunOptions(output=out, flush_every_ns=10_000_000))
    raw = out.read_bytes()
    run = raw.find(b"\x03\x00\x00\x00run") - 9       # the run metadata record: what system ran
    assert raw[run] == 0x0C
    run_end = run + 9 + int.from_bytes(raw[run + 1:run + 9], "little")
    positions = sorted(set(range(0, len(raw), len(raw) // 120)) | set(range(run, run_end, 11))
                       | set(range(len(raw) - 200, len(raw))))
    damaged, unseen = tmp_path / "flipped.mcap", []
    for pos in positions:
        data = bytearray(raw)
        data[pos] ^= 1 << (pos % 8)
        damaged.write_bytes(data)
        try:
            if not reader.read_log(damaged).problems:
                unseen.append(pos)
        except LogError:       # the magic, or a size beyond the cap: refused outright
            pass
    assert len(positions) > 250 and not unseen, f"flips at {unseen} went unseen"


def test_a_log_written_without_a_data_section_crc_fails_the_readable_rule(tmp_path):
    log = reader.read_log(_write_small_mcap(tmp_path / "plain.mcap", [b'{"t": 0}']))   # mcap's default writer
    assert log.problems == [] and log.crcs_absent == ["data section"]
    result = CHECKS["readable"].func(log, {}, {})
    assert result.measurements[0].value == 1 and "data section has no CRC" in result.detail


def _write_small_mcap(path, messages, chunk_size=1024, metadata=None):
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=chunk_size)
        w.start(profile="test", library="test_reader")
        sid = w.register_schema(name="s", encoding="jsonschema", data=b'{"type": "object"}')
        cid = w.register_channel(topic="/a", message_encoding="json", schema_id=sid)
        for k, data in enumerate(messages):
            w.add_message(cid, log_time=1000 * (k + 1), publish_time=1000 * (k + 1), data=data, sequence=k)
        w.add_metadata("run", metadata or {"instances": "[]"})
        w.finish()
    return path


def test_a_message_that_is_not_json_is_left_out_and_named(tmp_path):
    good = [json.dumps({"t": k * 1e-6, "v": [k, 2 * k]}).encode() for k in range(200)]
    data = good[:50] + [b'{"t": 1, "v": [1,'] + good[50:120] + [b"[1, 2]"] + good[120:]
    log = reader.read_log(_write_small_mcap(tmp_path / "j.mcap", data))
    log.load(["a"])                        # decoded in the first pass: its length is that of the JSON messages
    ch = log.channel("a")
    assert len(ch) == 200 and ch.times_ns[50] == 52_000 and ch.times_ns[120] == 123_000
    assert np.array_equal(ch.array("v"), np.array([[k, 2 * k] for k in range(200)], dtype=float))
    assert [p.split(" is ")[0] for p in log.problems] == ["/a: message at 51000 ns", "/a: message at 122000 ns"]


def test_a_field_a_message_lacks_is_a_key_error_and_a_ragged_one_a_value_error(tmp_path):
    data = [json.dumps({"t": k, "v": [k] * (2 if k != 700 else 3), **({"w": 1} if k != 900 else {})}).encode()
            for k in range(1000)]
    ch = reader.read_log(_write_small_mcap(tmp_path / "r.mcap", data)).channel("a")
    assert np.array_equal(ch.array("t"), np.arange(1000.0))
    with pytest.raises(KeyError):
        ch.array("w")
    with pytest.raises(ValueError):
        ch.array("v")
    assert ch.field_counts() == {3: 0, 2: 900}


# -- the decompression-bomb cap -------------------------------------------------------------------

def _bomb_chunk(claimed: int) -> bytes:
    """A zstd frame of `claimed` zero bytes (it says so in its header): ~32 bytes per MiB compressed."""
    c = zstandard.ZstdCompressor(level=1, write_content_size=True).compressobj(size=claimed)
    out = bytearray()
    block = bytes(4 << 20)
    for _ in range(claimed // len(block)):
        out += c.compress(block)
    return bytes(out + c.flush())


def _bomb_mcap(path, claimed=2 << 30, summary=True):
    """A log with the `run` metadata record and one zstd chunk claiming `claimed` bytes uncompressed."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Metadata, MetadataIndex, Schema,
                              Statistics)
    b = RecordBuilder()
    b.write(mcap_scan.MAGIC)
    Header(profile="scara-cosim", library="bomb").write(b)
    meta_offset = b.count
    Metadata(name="run", metadata={"instances": "[]"}).write(b)
    meta_length = b.count - meta_offset
    schema, channel = Schema(id=1, name="s", encoding="jsonschema", data=b"{}"), \
        Channel(id=1, schema_id=1, topic="/a", message_encoding="json", metadata={})
    schema.write(b)
    channel.write(b)
    chunk_offset = b.count
    data = _bomb_chunk(claimed)
    Chunk(compression="zstd", data=data, message_start_time=0, message_end_time=0, uncompressed_crc=0,
          uncompressed_size=claimed).write(b)
    chunk_length = b.count - chunk_offset
    DataEnd(data_section_crc=0).write(b)
    summary_start = b.count
    if summary:
        schema.write(b)
        channel.write(b)
        Statistics(message_count=1, schema_count=1, channel_count=1, attachment_count=0, metadata_count=1,
                   chunk_count=1, message_start_time=0, message_end_time=0, channel_message_counts={1: 1}).write(b)
        ChunkIndex(message_start_time=0, message_end_time=0, chunk_start_offset=chunk_offset,
                   chunk_length=chunk_length, message_index_offsets={}, message_index_length=0, compression="zstd",
                   compressed_size=len(data), uncompressed_size=claimed).write(b)
        MetadataIndex(offset=meta_offset, length=meta_length, name="run").write(b)
    Footer(summary_start=summary_start if summary else 0, summary_offset_start=0, summary_crc=0).write(b)
    b.write(mcap_scan.MAGIC)
    path.write_bytes(b.end())
    return path, chunk_offset


@pytest.mark.parametrize("summary", [True, False], ids=["indexed", "no-summary"])
def test_a_chunk_above_the_cap_is_refused_without_allocating_it(tmp_path, summary):
    path, offset = _bomb_mcap(tmp_path / "bomb.mcap", summary=summary)
    assert path.stat().st_size < 100_000
    with pytest.raises(reader.ChunkTooLarge, match=rf"{path}: chunk at offset {offset} declares 2147483648 bytes"):
        reader.read_log(path)
    for command in ("validate", "plot"):
        args = [sys.executable, "-m", "cosim", command, str(path)] + (["--out", str(tmp_path / "f")]
                                                                       if command == "plot" else [])
        code, peak_kib, err = _run_measured(args)
        assert code == 2, err
        assert len(err.strip().splitlines()) == 1 and str(path) in err and f"offset {offset}" in err, err
        assert peak_kib < 100 * 1024, peak_kib     # an idle interpreter is ~45 MB: the 2 GiB were never allocated


# started from a small Python of its own: a child forked from this test process would count this
# process's memory in its peak until it execs
_LAUNCHER = """
import json, os, subprocess, sys
p = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
err = p.stderr.read().decode()
_, status, usage = os.wait4(p.pid, 0)
print(json.dumps([os.waitstatus_to_exitcode(status), usage.ru_maxrss, err]))
"""


def _run_measured(args):
    """(exit code, peak RSS in KiB, stderr) of `args` run in a child process."""
    r = subprocess.run([sys.executable, "-c", _LAUNCHER, *args], cwd=REPO, capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(REPO)}, check=True)
    return tuple(json.loads(r.stdout))


def test_the_cap_is_above_every_chunk_the_writer_makes(small_log):
    with open(small_log, "rb") as f:
        sizes = [c.uncompressed_size for c in make_reader(f).get_summary().chunk_indexes]
    # the writer flushes a chunk every 1,000 messages: a 60 s log's largest (with camera images) is ~1.5 MB
    assert max(sizes) * 16 < reader.MAX_CHUNK_BYTES


def test_a_frame_holding_more_than_its_chunk_declares_is_damage_not_an_allocation():
    frame = _bomb_chunk(64 << 20)
    with pytest.raises(mcap_scan.Damage, match="holds 67108864 bytes, the chunk declares 1024"):
        mcap_scan._decompress("zstd", frame, 1024)
    unknown = zstandard.ZstdCompressor().compressobj()
    stream = unknown.compress(bytes(1 << 20)) + unknown.flush()
    with pytest.raises(zstandard.ZstdError):
        mcap_scan._decompress("zstd", stream, 1024)


def test_a_record_claiming_more_than_the_file_holds_is_read_as_short(tmp_path):
    path = tmp_path / "f.bin"
    path.write_bytes(b"x" * 100)
    with open(path, "rb") as f:
        bounded = mcap_scan.Bounded(f, 100)
        bounded.seek(90)
        assert bounded.read(1 << 40) == b"x" * 10


def test_the_bounded_view_reads_what_the_file_holds_in_its_tail_and_before(tmp_path, monkeypatch):
    monkeypatch.setattr(mcap_scan.Bounded, "TAIL_BYTES", 300)     # the file's last 300 bytes from memory
    data = bytes(range(256)) * 4
    path = tmp_path / "f.bin"
    path.write_bytes(data)
    with open(path, "rb") as f:
        bounded = mcap_scan.Bounded(f, len(data))
        for start in (0, 5, 699, 700, 701, 1000, 1023, 1024):
            for n in (0, 1, 7, 400, -1):
                assert bounded.seek(start) == start
                expected = data[start:] if n < 0 else data[start:start + n]
                assert bounded.read(n) == expected and bounded.tell() == start + len(expected), (start, n)
        bounded.seek(-10, os.SEEK_END)
        assert bounded.read(4) == data[-10:-6] and bounded.seek(2, os.SEEK_CUR) == len(data) - 4


def test_a_json_log_of_version_0_1_reads_to_the_same_columns(small_log, tmp_path):
    """Version 0.1 wrote every channel as JSON with a jsonschema: such a log still reads, value for
    value (tests/logedit.py writes one from the decoded messages, as 0.1's writer did)."""
    from logedit import rewrite
    log = reader.read_log(small_log)
    old = reader.read_log(rewrite(log, tmp_path / "v01.mcap"))
    with open(old.path, "rb") as f:
        encodings = {c.message_encoding for c in make_reader(f).get_summary().channels.values()}
    assert encodings == {"json"}
    assert old.problems == [] and set(old.channels) == set(log.channels)
    for name in ("plant", "camera", "visual_controller", "compensator"):
        new_ch, old_ch = log.channel(name), old.channel(name)
        assert list(old_ch.schema["properties"]) == list(new_ch.schema["properties"])
        for key in new_ch.schema["properties"]:
            assert np.array_equal(old_ch.array(key).view(np.int64), new_ch.array(key).view(np.int64)), (name, key)
    for rule in ("fields", "run_record", "message_counts"):
        result = CHECKS[rule].func(old, {}, {})
        assert result.measurements[0].value == 0, (rule, result.detail)


def _protobuf_damaged(path, out, damage):
    """`path` with its /plant messages passed through damage(k, payload) -> payload, k counting them
    from the file's first (their records' lengths and the chunks' sizes made to match, the chunks
    compressed again)."""
    sys.path.insert(0, str(Path(__file__).parent / "fuzz"))
    import log_fuzz as lf
    data, summary = lf.split(path.read_bytes())
    plant = next(struct_id for op, body in summary if op == lf.CHANNEL
                 for struct_id in [int.from_bytes(body[:2], "little")] if lf._read_string(body, 4)[0] == b"/plant")
    k = 0
    for i in [i for i, (op, _) in enumerate(data) if op == lf.CHUNK]:
        body = data[i][1]
        start, end, size, _ = struct.unpack_from("<QQQI", body, 0)
        compression, pos = lf._read_string(body, 28)
        records = zstandard.ZstdDecompressor().decompress(body[pos + 8:], max_output_size=size)
        out_records, pos = bytearray(), 0
        while pos < len(records):
            length = struct.unpack_from("<Q", records, pos + 1)[0]
            record = records[pos:pos + 9 + length]
            if record[0] == lf.MESSAGE and struct.unpack_from("<H", record, 9)[0] == plant:
                payload = damage(k, bytearray(record[31:]))
                record = bytes([lf.MESSAGE]) + struct.pack("<Q", 22 + len(payload)) + record[9:31] + bytes(payload)
                k += 1
            out_records += record
            pos += 9 + length
        compressed = zstandard.ZstdCompressor(write_checksum=True).compress(bytes(out_records))
        data[i] = (lf.CHUNK, lf.chunk_body(start, end, len(out_records), 0, compression, compressed))
    out.write_bytes(lf.layout(data, summary))
    return out


def test_a_damaged_protobuf_message_is_one_problem_and_the_rest_reads(small_log, tmp_path):
    def damage(k, payload):
        if k == 1:
            payload[0] = 0x7A          # field 15, bytes the schema does not have, where t_ns was
        elif k == 2:
            payload = payload[:200]    # cut inside its second field (t_ns: 3 + 160 bytes)
        return payload
    log = reader.read_log(_protobuf_damaged(small_log, tmp_path / "pb.mcap", damage))
    good = reader.read_log(small_log)
    plant, ref = log.channel("plant"), good.channel("plant")
    plant.array("q")
    problems = [p for p in log.problems if p.startswith("/plant")]
    assert len(problems) == 2, log.problems
    assert "fields its schema does not have" in problems[0] and "not a scara_cosim.Plant message" in problems[1]
    assert len(plant) == len(ref) - 40             # two blocks of 20 points
    keep = np.ones(len(ref), dtype=bool)
    keep[20:60] = False
    assert np.array_equal(plant.array("q"), ref.array("q")[keep]) and np.array_equal(plant.times_ns, ref.times_ns[keep])


def test_a_protobuf_schema_that_does_not_parse_is_one_problem(small_log, tmp_path):
    sys.path.insert(0, str(Path(__file__).parent / "fuzz"))
    import log_fuzz as lf
    data, summary = lf.split(small_log.read_bytes())
    for where in (data, summary):
        for i, (op, body) in enumerate(where):
            name, pos = lf._read_string(body, 2) if op == lf.SCHEMA else (b"", 0)
            if name == b"scara_cosim.Plant":
                encoding, pos = lf._read_string(body, pos)
                descriptor = lf._read_string(body, pos)[0]
                where[i] = (op, body[:2] + lf._string(name) + lf._string(encoding) + lf._string(descriptor[:20]))
    out = tmp_path / "schema.mcap"
    out.write_bytes(lf.layout(data, summary))
    log = reader.read_log(out)
    assert log.channel("plant").message_count == reader.read_log(small_log).channel("plant").message_count
    problems = [p for p in log.problems if p.startswith("/plant")]
    assert len(problems) == 1 and "not a usable protobuf descriptor" in problems[0], log.problems
    assert log.channel("camera").array("s").shape[1] == 3          # the other channels read
    fields = CHECKS["fields"].func(log, {}, {})
    assert fields.measurements[0].value == 1 and "/plant" in fields.detail


def test_an_empty_file_is_named_empty_not_bad_magic(tmp_path, capsys):
    """validate, plot and recover of a 0-byte file: one line saying it is empty, exit 2."""
    from cosim import cli
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogError, match="an empty file"):
        reader.read_log(empty)
    for command in (["validate", str(empty)], ["plot", str(empty), "--out", str(tmp_path / "fig")],
                    ["recover", str(empty)]):
        assert cli.main(command) == 2, command
        err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
        assert len(err) == 1 and "an empty file (0 bytes)" in err[0] and "magic" not in err[0], (command, err)


def test_load_reports_its_pass_chunk_by_chunk_and_later_passes_to_no_one(small_log):
    calls = []
    log = reader.read_log(small_log)
    log.load(["plant"], progress=lambda done, total: calls.append((done, total)))
    n = len(log._store.units)
    assert n > 5 and calls == [(k, n) for k in range(1, n + 1)]
    log.channel("camera").array("s")           # a pass of its own, after load returned
    assert len(calls) == n


def test_a_spilled_column_reads_back_every_block_as_written(monkeypatch):
    from cosim.record import columns
    monkeypatch.setattr(columns, "_BLOCK_BYTES", 1000)       # many blocks, each a write of its own
    rng = np.random.default_rng(3)
    blocks = [rng.normal(size=(int(n), 3)) for n in rng.integers(1, 90, size=40)]
    for spill in (columns.Spill(), _memory_spill(columns)):
        col = columns.SpilledColumn(spill, blocks[0])
        for b in blocks[1:]:
            col.append(b)
        whole = np.concatenate(blocks)
        assert np.array_equal(col.load(), whole) and col.nbytes == whole.nbytes
        col.truncate(101)
        assert np.array_equal(col.load(), whole[:101])
        with pytest.raises(ValueError):
            col.append(np.zeros((2, 4)))                     # a ragged field, as in memory
    empty = columns.SpilledColumn(columns.Spill(), np.zeros((5, 0)))
    assert empty.load().shape == (5, 0)


def test_a_spill_whose_disk_fills_keeps_the_rest_in_memory(monkeypatch):
    from cosim.record import columns
    monkeypatch.setattr(columns, "_BLOCK_BYTES", 1000)
    blocks = [np.arange(300.0).reshape(100, 3) + k for k in range(6)]
    col = columns.SpilledColumn(columns.Spill(), blocks[0])
    col.append(blocks[1])                            # written to the file

    def full(*args):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(columns.os, "pwrite", full)
    for b in blocks[2:]:
        col.append(b)
    assert np.array_equal(col.load(), np.concatenate(blocks))


def _memory_spill(columns):
    """A spill that could not make its temporary file: the blocks stay in memory."""
    spill = columns.Spill()
    spill._pid, spill._memory, spill._fd = os.getpid(), {}, None
    return spill


def test_columns_read_back_through_a_small_memory_budget_are_the_same(small_log, monkeypatch):
    whole = reader.read_log(small_log)
    whole.load([i["name"] for i in whole.instances])
    fields = [(t, k) for t, ch in whole.channels.items() if ch.decoded for k in ch.fields]
    expected = {(t, k): whole.channels[t].array(k).copy() for t, k in fields}
    monkeypatch.setattr(reader, "RECENT_BYTES", 4096)        # holds about one field: the rest is re-read
    small = reader.read_log(small_log)
    small.load([i["name"] for i in small.instances])
    for _ in range(2):
        for t, k in fields:
            assert np.array_equal(small.channels[t].array(k), expected[(t, k)], equal_nan=True), (t, k)
    assert small._store.recent._bytes <= 4096


def test_a_forked_copy_decoding_more_leaves_the_parents_columns_intact(small_log):
    """Figures are drawn in forked copies, each of which may decode a channel of its own: its columns
    must not land where the parent's are (the two share the spill file's descriptor)."""
    log = reader.read_log(small_log)
    log.load(["plant"])
    go_read, go_write = os.pipe()
    pid = os.fork()
    if pid == 0:                                  # the copy: once the parent has spilled, spill more
        try:
            os.read(go_read, 1)
            log.channel("target_camera").array("s")
        finally:
            os._exit(0)
    expected = reader.read_log(small_log).channel("camera").array("s")
    log.channel("camera").array("s")              # spilled by the parent after the fork
    os.write(go_write, b"x")
    os.waitpid(pid, 0)
    log._store.recent.forget("/camera")           # read it back from the spill
    assert np.array_equal(log.channel("camera").array("s"), expected)
