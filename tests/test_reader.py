"""The log reader's fast path (cosim.record.reader.iter_chunk_messages) reads what mcap's reader reads,
and leaves every file it does not expect to mcap's reader, which reports the damage as before."""

import pytest
from mcap.reader import make_reader

import cosim.record.reader as reader
from cosim.run import RunOptions, run_scenario
from cosim.system.scenario import load_scenario


@pytest.fixture(scope="module")
def small_log(fmu_dir, tmp_path_factory):
    """A short run's log in many small chunks."""
    out = tmp_path_factory.mktemp("reader") / "small.mcap"
    run_scenario(load_scenario("tracking-compensated", ["stop_time=0.2"], fmu_dir=fmu_dir),
                 RunOptions(output=out, flush_every=37))
    return out


def _as_mcap_reads_it(path):
    with open(path, "rb") as f:
        return [(m.channel_id, m.sequence, m.log_time, m.publish_time, m.data)
                for _, _, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False)]


def test_fast_path_yields_what_mcap_yields(small_log):
    with open(small_log, "rb") as f:
        summary = make_reader(f).get_summary()
        assert len(summary.chunk_indexes) > 20
        fast = list(reader.iter_chunk_messages(f, summary))
    assert fast == _as_mcap_reads_it(small_log) and len(fast) > 1000


def _fields(log):
    return ({t: (c.log_times, c.messages, c.schema, c.schema_name) for t, c in log.channels.items()},
            log.metadata, log.summary_counts, log.problems)


@pytest.mark.parametrize("damage", ["none", "chunk byte", "chunk cut"])
def test_read_log_is_the_same_with_or_without_the_fast_path(small_log, tmp_path, monkeypatch, damage):
    data = bytearray(small_log.read_bytes())
    with open(small_log, "rb") as f:
        index = make_reader(f).get_summary().chunk_indexes[5]
    if damage == "chunk byte":   # inside a chunk's compressed records: its CRC no longer matches
        data[index.chunk_start_offset + index.chunk_length - 10] ^= 0xFF
    elif damage == "chunk cut":  # the chunk claims more records than it holds
        del data[index.chunk_start_offset + index.chunk_length - 10:index.chunk_start_offset + index.chunk_length]
    path = tmp_path / "x.mcap"
    path.write_bytes(bytes(data))
    fast = reader.read_log(path)
    monkeypatch.setattr(reader, "_read_chunks_fast", lambda *a: False)
    slow = reader.read_log(path)
    assert _fields(fast) == _fields(slow)
    assert bool(fast.problems) == (damage != "none")
