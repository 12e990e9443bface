"""A small MCAP writer for messages that arrive in batches: one zstd chunk per batch, with its indexes.

mcap's own `Writer` builds every message record through its record classes (about 10 us a message)
and decides itself when a chunk ends; here a batch of already encoded messages (the log's window:
a few dozen block messages) becomes one chunk: the 31-byte heads of its messages one NumPy
structured array, the records one `bytes.join`, the message index one packed array per channel. Everything else (header, schemas, channels, metadata, statistics, the
summary with its offsets and CRC, the footer) is written with mcap's record classes, as its writer
does. The file is a standard indexed MCAP (https://mcap.dev/spec): schemas and channels stand in the
data section before the first chunk and again in the summary; metadata records are indexed.

Integrity: each chunk's zstd frame carries zstd's content checksum (XXH64 of the records), which every
reader verifies when it decompresses the chunk, so a damaged chunk fails to read; the chunk record's
own CRC-32 field is 0 ("not computed", as the spec allows): computing it too would read every chunk's
records once more, for what zstd's checksum already covers.
The data end record carries the CRC-32 of every byte before it (computed as the bytes are
written, compressed: ~1 ms per MB), so damage to what no chunk checksum covers (the metadata
records above all: what system ran) is seen too; the footer carries the summary's CRC-32.
"""

from __future__ import annotations

import io
import struct
import zlib
from typing import BinaryIO, NamedTuple

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, DataEnd, Footer, Header, Metadata, MetadataIndex, Schema, Statistics,
                          SummaryOffset)

__all__ = ["ChunkWriter", "PreparedChunk", "MAGIC", "chunk_compressor", "by_channel"]

MAGIC = b"\x89MCAP0\r\n"
COMPRESSION = "zstd"
# a message record's head: opcode, length, channel, sequence, log time, publish time (31 bytes, packed)
_MESSAGE_HEAD = np.dtype([("opcode", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
                          ("log_time", "<u8"), ("publish_time", "<u8")])
_HEAD_BYTES = _MESSAGE_HEAD.itemsize
_MESSAGE = int(Opcode.MESSAGE)
_CHUNK_HEAD = struct.Struct("<BQQQQI")   # opcode, length, start and end time, uncompressed size, CRC
_INDEX_HEAD = struct.Struct("<BQHI")     # opcode, length, channel, length of the entries
_CHUNK_INDEX_HEAD = struct.Struct("<QQQQI")   # start and end time, chunk offset and length, entries' length
_INDEX_ENTRY = struct.Struct("<HQ")           # channel, offset of its message index
_CHUNK_INDEX_TAIL = struct.Struct("<QI")      # message indexes' length, compression's length


class _Raw(bytes):
    """A record already in its bytes, written into a summary as mcap's record classes are."""

    def write(self, builder: RecordBuilder) -> None:
        builder.write(self)


def by_channel(channels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A stable order of messages by their channel ids, and where each channel's run starts in it
    (with the end appended): channel runs ``order[bounds[k]:bounds[k + 1]]``."""
    order = np.argsort(channels, kind="stable")
    grouped = channels[order]
    change = np.ones(len(grouped) + 1, dtype=bool)
    change[1:-1] = grouped[1:] != grouped[:-1]
    return order, np.flatnonzero(change)


def chunk_compressor() -> zstandard.ZstdCompressor:
    """The zstd compressor of a chunk (level -1, 128 kB window, 4096-entry table: see `ChunkWriter`)."""
    return zstandard.ZstdCompressor(compression_params=zstandard.ZstdCompressionParameters.from_level(
        -1, window_log=17, hash_log=12, write_checksum=True, write_content_size=True))


class PreparedChunk(NamedTuple):
    """A chunk's records (bytes) and, per message, its channel, log time and offset in them."""

    records: bytes
    channels: np.ndarray
    log_times: np.ndarray
    offsets: np.ndarray


class ChunkWriter:
    """Writes an MCAP file to `stream` (binary, writable), its chunks compressed with zstd.

    zstd's fast level -1 with a 128 kB window and a 4096-entry match table rather than its default
    level 3: on tracking-compensated's default log (19.1 MB of records in 126 chunks) level 3 takes
    66 ms to 7.5 MB, level 1 30-45 ms to 7.8 MB, level -1 20-24 ms to 7.8 MB (a small table stays
    in the processor's cache; the block messages' doubles are what decides the size, not the
    search). Any zstd decoder reads every level."""

    def __init__(self, stream: BinaryIO, profile: str, library: str):
        self._stream = stream
        self._offset = 0
        self._crc = 0                     # CRC-32 of every byte written so far: the data section's, at its end
        self._compressor = chunk_compressor()
        # a chunk's records are assembled here, in memory that stays the process's: a fresh 2 MB buffer
        # per chunk costs more in page faults than copying into it
        self._records = io.BytesIO()
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[_Raw] = []       # their records, packed
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._message_count = 0
        self._start_time: int | None = None
        self._end_time = 0
        self._write(MAGIC)
        self._write_records(Header(profile=profile, library=library))

    # -- records outside chunks ---------------------------------------------------------------

    def _write(self, data) -> None:
        self._stream.write(data)
        self._offset += len(data)
        self._crc = zlib.crc32(data, self._crc)

    def _write_records(self, *records) -> int:
        builder = RecordBuilder()
        for r in records:
            r.write(builder)
        data = builder.end()
        self._write(data)
        return len(data)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A schema record; returns its id (1, 2, ...)."""
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._write_records(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        """A channel record (with its metadata: a string map); returns its id (1, 2, ...)."""
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=dict(metadata or {}))
        self._channels.append(channel)
        self._write_records(channel)
        return channel.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record (string map), indexed in the summary."""
        offset = self._offset
        length = self._write_records(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    # -- chunks -------------------------------------------------------------------------------

    def compress(self, records) -> bytes:
        return self._compressor.compress(records)

    def write_chunk(self, channels, sequences, log_times, payloads: list) -> None:
        """One chunk holding these messages in this order (message k: channel id, sequence number,
        log time = publish time in ns, payload: bytes), followed by its message indexes. The
        numbers may be lists or integer arrays."""
        chunk = self.prepare_chunk(channels, sequences, log_times, payloads)
        if chunk is not None:
            self.write_prepared(chunk)

    def prepare_chunk(self, channels, sequences, log_times, payloads: list,
                      lengths: np.ndarray | None = None) -> "PreparedChunk | None":
        """`write_chunk`'s first half: the chunk's records and what its index needs, nothing written
        (None for no messages); `lengths`: the payloads' sizes, if the caller has them already.
        The caller may compress ``records`` elsewhere (another thread: zstandard lets go of the
        GIL) and give the result to `write_prepared`."""
        n = len(payloads)
        if not n:
            return None
        channels = np.asarray(channels, dtype=np.int64)
        log_times = np.asarray(log_times, dtype=np.int64)
        if lengths is None:
            lengths = np.fromiter(map(len, payloads), dtype=np.int64, count=n)
        heads = np.empty(n, dtype=_MESSAGE_HEAD)
        heads["opcode"] = _MESSAGE
        heads["length"] = lengths + (_HEAD_BYTES - 9)
        heads["channel"] = channels
        heads["sequence"] = sequences
        heads["log_time"] = heads["publish_time"] = log_times
        raw = heads.tobytes()
        pieces: list = [None] * (2 * n)
        pieces[0::2] = [raw[k:k + _HEAD_BYTES] for k in range(0, n * _HEAD_BYTES, _HEAD_BYTES)]
        pieces[1::2] = payloads
        records = b"".join(pieces)
        offsets = np.zeros(n, dtype=np.int64)
        np.cumsum(lengths[:-1] + _HEAD_BYTES, out=offsets[1:])
        return PreparedChunk(records, channels, log_times, offsets)

    def write_prepared(self, chunk: "PreparedChunk", data: bytes | None = None) -> None:
        """`write_chunk`'s second half: the chunk record (`data`: its records compressed by
        `compress`; None: compressed here) and its message indexes."""
        records, channels, log_times, offsets = chunk
        n = len(channels)
        data = self.compress(records) if data is None else data
        start, end = int(log_times.min()), int(log_times.max())

        name = COMPRESSION.encode()
        body = 8 + 8 + 8 + 4 + 4 + len(name) + 8 + len(data)
        chunk_offset = self._offset
        self._write(b"".join((_CHUNK_HEAD.pack(Opcode.CHUNK, body, start, end, len(records), 0),
                              struct.pack("<I", len(name)), name, struct.pack("<Q", len(data)), data)))

        index_offset = position = self._offset
        index_offsets = []                  # (channel, offset of its message index record)
        indexes = []
        # every channel's (log time, offset) pairs, the channels one after another, in one array
        order, bounds = by_channel(channels)
        pairs = np.empty((n, 2), dtype="<u8")
        pairs[:, 0], pairs[:, 1] = log_times[order], offsets[order]
        pairs = pairs.tobytes()
        bounds = bounds.tolist()
        for a, b in zip(bounds[:-1], bounds[1:]):
            channel, raw = int(channels[order[a]]), pairs[16 * a:16 * b]
            record = _INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + len(raw), channel, len(raw)) + raw
            index_offsets.append((channel, position))
            position += len(record)
            indexes.append(record)
            self._counts[channel] = self._counts.get(channel, 0) + len(raw) // 16
        self._write(b"".join(indexes))

        # the chunk's index record for the summary, packed here (mcap's record classes take ~40 calls)
        entries = b"".join(_INDEX_ENTRY.pack(c, o) for c, o in index_offsets)
        fields = (_CHUNK_INDEX_HEAD.pack(start, end, chunk_offset, 9 + body, len(entries)) + entries
                  + _CHUNK_INDEX_TAIL.pack(position - index_offset, len(name)) + name
                  + struct.pack("<QQ", len(data), len(records)))
        self._chunk_indexes.append(_Raw(struct.pack("<BQ", Opcode.CHUNK_INDEX, len(fields)) + fields))
        self._message_count += n
        self._start_time = start if self._start_time is None else min(self._start_time, start)
        self._end_time = max(self._end_time, end)

    # -- the end ------------------------------------------------------------------------------

    def finish(self) -> None:
        """The data end, the summary (schemas, channels, statistics, chunk and metadata indexes, their
        offsets), the footer and the closing magic. Does not close the stream."""
        self._write_records(DataEnd(data_section_crc=self._crc))
        summary_start = self._offset
        builder = RecordBuilder()
        offsets = []
        statistics = Statistics(
            message_count=self._message_count, schema_count=len(self._schemas), channel_count=len(self._channels),
            attachment_count=0, metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._start_time or 0, message_end_time=self._end_time,
            channel_message_counts=dict(self._counts))
        for opcode, group in ((Opcode.SCHEMA, self._schemas), (Opcode.CHANNEL, self._channels),
                              (Opcode.STATISTICS, [statistics]), (Opcode.CHUNK_INDEX, self._chunk_indexes),
                              (Opcode.METADATA_INDEX, self._metadata_indexes)):
            if not group:
                continue
            start = builder.count
            for record in group:
                record.write(builder)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=builder.count - start))
        offset_start = summary_start + builder.count
        for record in offsets:
            record.write(builder)
        summary = builder.end()
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start), zlib.crc32(summary))
        self._write(summary)
        self._write_records(Footer(summary_start=summary_start, summary_offset_start=offset_start, summary_crc=crc))
        self._write(MAGIC)
