"""MCAP files read chunk by chunk, never trusting a length the file declares: what `cosim.record.reader` builds on.

A log is a sequence of *units*: its chunks (from the summary's chunk index, or found by skimming
the file record by record when it has no summary) and, for a file written without chunks, runs
of messages outside any chunk. `load_unit` reads one unit's records (decompressed, its CRC
checked if asked); `locate_messages` finds the messages of each channel in them, through the
chunk's message index when that index provably covers every record, else by walking the records.
`section_crcs` checks the CRC-32s of the data section (metadata records included) and the summary.

Every length read from the file is checked before anything is allocated from it: a record may not
run past the end of the file, and a chunk may not declare more than `MAX_CHUNK_BYTES`
uncompressed (the writer's chunks are ~0.5 MB; a 64 KB zstd frame can claim gigabytes). Such a
chunk is refused with a `ChunkTooLarge` (a LogError naming the file and the chunk's offset);
any other inconsistency is `Damage` (a ValueError): the reader reads up to it and reports it.
"""

from __future__ import annotations

import io
import os
import struct
import threading
import zlib
from dataclasses import dataclass, field

import numpy as np
import zstandard

from ..errors import ChunkTooLarge, Damage

__all__ = ["MAGIC", "MAX_CHUNK_BYTES", "Damage", "ChunkTooLarge", "Bounded", "Unit", "Found", "Skim",
           "SectionCrcs", "section_crcs", "units_from_index", "skim", "load_unit", "locate_messages", "walk_records",
           "parse_string_map"]

MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_BYTES = 64 << 20
"""The largest uncompressed chunk a log may have (64 MiB); the writer's are ~0.5 MB (docs/safety.md)."""

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_METADATA, OP_DATA_END = 0x07, 0x0C, 0x0F
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_RECORD = struct.Struct("<BQ")            # opcode, record length
_CHUNK_HEAD = struct.Struct("<QQQII")     # message start and end time, uncompressed size and CRC, compression length
_MESSAGE_HEAD = struct.Struct("<HIQQ")    # channel id, sequence, log time, publish time
_MESSAGE_DATA = 9 + _MESSAGE_HEAD.size    # a message's data starts this far into its record


class Bounded:
    """A read-only view of a file that never reads (or allocates) past its end, whatever length is asked
    for: what mcap's own record parser gets, so a record claiming gigabytes costs nothing. (Not an
    io.RawIOBase: mcap would put a read-ahead buffer in front of it.)

    The file's last `TAIL_BYTES` are read once and served from memory: the summary section, which
    mcap's parser reads in pieces of a few bytes (a 600 s log's 6,575 chunk indexes are 200,000 reads),
    is there unless it is larger than that."""

    TAIL_BYTES = 8 << 20

    def __init__(self, f, size: int):
        self._f, self._size, self._pos = f, size, 0
        self._tail_at = max(0, size - self.TAIL_BYTES)
        f.seek(self._tail_at)
        self._tail = f.read(size - self._tail_at)
        self._tail_at = size - len(self._tail)      # a file shorter than it was said to be: what is there

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset, whence=io.SEEK_SET):
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._pos, io.SEEK_END: self._size}[whence]
        if base + offset < 0:
            raise OSError(f"seek to {base + offset}, before the start of the file")
        self._pos = base + offset
        return self._pos

    def tell(self) -> int:
        return self._pos

    def read(self, n=-1) -> bytes:
        left = max(0, self._size - self._pos)
        n = left if n is None or n < 0 else min(n, left)
        if self._pos >= self._tail_at:
            out = self._tail[self._pos - self._tail_at:self._pos - self._tail_at + n]
        else:
            self._f.seek(self._pos)
            out = self._f.read(n)
        self._pos += len(out)
        return out


@dataclass
class Unit:
    """A byte range of the file holding records: a chunk (`chunk` True: decompress, check the CRC) or
    a run of records outside any chunk. `index` is the chunk's message index (channel id -> file
    offset), None if unknown; `channels` the channel ids it holds per that index."""

    offset: int
    length: int
    chunk: bool = True
    size: int = 0                       # declared uncompressed size of a chunk
    index_length: int = 0               # bytes of message index records right after the chunk
    channels: frozenset | None = None


@dataclass
class Found:
    """Messages of one channel in one unit, in record order: log times and where each one's data lies."""

    times: np.ndarray                   # int64 ns
    starts: np.ndarray                  # data of message k is records[starts[k]:ends[k]]
    ends: np.ndarray
    objects: bool = False               # every message's data is '{' ... '}' (it may be a JSON object)


@dataclass
class Skim:
    """What a pass over the file's top-level records found (for a file without a usable summary)."""

    units: list[Unit] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)   # id -> name, encoding, data
    channels: dict[int, tuple] = field(default_factory=dict)   # id -> topic, schema id, encoding, metadata
    damage: str | None = None


@dataclass
class SectionCrcs:
    """What the file's own CRC-32s say of its data section and its summary section."""

    problems: list[str] = field(default_factory=list)   # a CRC that does not match, a footer not found
    absent: list[str] = field(default_factory=list)     # sections whose CRC field is 0 ("not computed")


_FOOTER = struct.Struct("<BQQQI")          # opcode, length (20), summary start, summary offset start, summary CRC
_DATA_END = struct.Struct("<BQI")          # opcode, length (4), data section CRC
_CRC_BLOCK = 4 << 20


def _crc_of(fd: int, start: int, end: int) -> int:
    crc = 0
    for at in range(start, end, _CRC_BLOCK):
        crc = zlib.crc32(os.pread(fd, min(_CRC_BLOCK, end - at), at), crc)
    return crc


def section_crcs(fd: int, file_size: int) -> SectionCrcs:
    """Check the data section's CRC (in the data end record: every byte of the file before it) and
    the summary's (in the footer: the summary section and the footer's fields up to the CRC).
    Reads the whole file once, in blocks; a file that does not end in a footer is a problem (a
    torn file: its other problems say more)."""
    out = SectionCrcs()
    footer_at = file_size - len(MAGIC) - _FOOTER.size
    if footer_at < len(MAGIC) or os.pread(fd, len(MAGIC), file_size - len(MAGIC)) != MAGIC:
        out.problems.append("the file does not end in the MCAP magic")
        return out
    opcode, length, summary_start, _, summary_crc = _FOOTER.unpack(os.pread(fd, _FOOTER.size, footer_at))
    if opcode != OP_FOOTER or length != _FOOTER.size - 9 or summary_start > footer_at:
        out.problems.append(f"no footer record at offset {footer_at}")
        return out
    data_end_at = (summary_start or footer_at) - _DATA_END.size
    head = os.pread(fd, _DATA_END.size, data_end_at) if data_end_at >= len(MAGIC) else b""
    opcode, length, data_crc = _DATA_END.unpack(head) if len(head) == _DATA_END.size else (None, None, None)
    if (opcode, length) != (OP_DATA_END, 4):
        out.problems.append(f"no data end record at offset {data_end_at}")
    elif data_crc == 0:
        out.absent.append("data section")
    elif _crc_of(fd, 0, data_end_at) != data_crc:
        out.problems.append("data section CRC mismatch: the file changed after it was written")
    if not summary_start:
        return out
    if summary_crc == 0:
        out.absent.append("summary section")
    elif _crc_of(fd, summary_start, footer_at + _FOOTER.size - 4) != summary_crc:
        out.problems.append("summary section CRC mismatch: the file changed after it was written")
    return out


def _check_size(path, offset: int, size: int) -> None:
    if size > MAX_CHUNK_BYTES:
        raise ChunkTooLarge(path, offset, size, MAX_CHUNK_BYTES)


def units_from_index(path, chunk_indexes, file_size: int) -> list[Unit]:
    """The chunks as the summary indexes them; ChunkTooLarge for one declaring more than the cap, Damage
    for one lying outside the file."""
    units = []
    for c in chunk_indexes:
        _check_size(path, c.chunk_start_offset, c.uncompressed_size)
        end = c.chunk_start_offset + c.chunk_length + c.message_index_length
        if c.chunk_length < 9 + _CHUNK_HEAD.size or end > file_size:
            raise Damage(f"the chunk index points outside the file (offset {c.chunk_start_offset})")
        units.append(Unit(c.chunk_start_offset, c.chunk_length, True, c.uncompressed_size, c.message_index_length,
                          frozenset(c.message_index_offsets) or None))   # none listed: unknown, not none
    return units


def parse_string_map(body, pos: int) -> tuple[dict[str, str], int]:
    """A map<string, string> at `pos` of `body`; Damage if it runs past the end."""
    (length,) = _U32.unpack_from(body, pos)
    pos += 4
    end = pos + length
    if end > len(body):
        raise Damage("a string map runs past its record")
    out = {}
    while pos < end:
        k, pos = _string(body, pos, end)
        v, pos = _string(body, pos, end)
        out[k] = v
    return out, pos


def _string(body, pos: int, end: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(body, pos)
    pos += 4
    if pos + n > end:
        raise Damage("a string runs past its record")
    return bytes(body[pos:pos + n]).decode(), pos + n


def _bytes(body, pos: int) -> tuple[bytes, int]:
    (n,) = _U32.unpack_from(body, pos)
    pos += 4
    if pos + n > len(body):
        raise Damage("a byte array runs past its record")
    return bytes(body[pos:pos + n]), pos + n


def parse_schema(body) -> tuple[int, tuple[str, str, bytes]]:
    (sid,) = _U16.unpack_from(body, 0)
    name, pos = _string(body, 2, len(body))
    encoding, pos = _string(body, pos, len(body))
    data, _ = _bytes(body, pos)
    return sid, (name, encoding, data)


def parse_channel(body) -> tuple[int, tuple[str, int, str, dict[str, str]]]:
    """(id, (topic, schema id, message encoding, metadata)) of a Channel record's body."""
    cid, sid = struct.unpack_from("<HH", body, 0)
    topic, pos = _string(body, 4, len(body))
    encoding, pos = _string(body, pos, len(body))
    metadata, _ = parse_string_map(body, pos)
    return cid, (topic, sid, encoding, metadata)


def skim(f, path, file_size: int) -> Skim:
    """The units, metadata and top-level schemas and channels of a file read record by record from the
    start, reading only record heads of chunks; stops at the footer or the first damaged record."""
    out = Skim()
    pos = len(MAGIC)
    loose_start = None

    def end_loose(at):
        nonlocal loose_start
        if loose_start is not None and at > loose_start:
            out.units.append(Unit(loose_start, at - loose_start, chunk=False))
        loose_start = None

    while pos < file_size:
        f.seek(pos)
        head = f.read(_RECORD.size)
        if len(head) < _RECORD.size:
            out.damage = f"a record cut short at offset {pos}"
            break
        opcode, length = _RECORD.unpack(head)
        end = pos + _RECORD.size + length
        if end > file_size:
            out.damage = f"the record at offset {pos} runs past the end of the file"
            break
        if opcode == OP_FOOTER:
            break
        try:
            if opcode == OP_CHUNK:
                end_loose(pos)
                if length < _CHUNK_HEAD.size:
                    raise Damage(f"chunk at offset {pos} is cut short")
                _, _, size, _, _ = _CHUNK_HEAD.unpack(f.read(_CHUNK_HEAD.size))
                _check_size(path, pos, size)
                out.units.append(Unit(pos, end - pos, True, size))
            elif opcode == OP_MESSAGE:
                if loose_start is None:
                    loose_start = pos
            elif opcode in (OP_SCHEMA, OP_CHANNEL, OP_METADATA):
                end_loose(pos)
                body = f.read(length)
                if opcode == OP_SCHEMA:
                    sid, schema = parse_schema(body)
                    out.schemas[sid] = schema
                elif opcode == OP_CHANNEL:
                    cid, channel = parse_channel(body)
                    out.channels[cid] = channel
                else:
                    name, p = _string(body, 0, len(body))
                    out.metadata[name] = parse_string_map(body, p)[0]
            else:
                end_loose(pos)
        except (Damage, struct.error, UnicodeDecodeError) as exc:
            out.damage = f"a damaged record at offset {pos} ({exc})"
            break
        pos = end
    end_loose(pos)
    return out


_THREAD = threading.local()


def _zstd() -> zstandard.ZstdDecompressor:
    """This thread's decompressor (one may not be shared between threads; making one per chunk costs)."""
    d = getattr(_THREAD, "zstd", None)
    if d is None:
        d = _THREAD.zstd = zstandard.ZstdDecompressor()
    return d


def _decompress(compression: str, data, size: int) -> bytes:
    """At most `size` bytes out, whatever the compressed data claims about itself."""
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        claimed = zstandard.get_frame_parameters(data).content_size
        if claimed != zstandard.CONTENTSIZE_UNKNOWN and claimed != size:
            raise Damage(f"its zstd frame holds {claimed} bytes, the chunk declares {size}")
        return _zstd().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame
        return lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size)
    raise Damage(f"unknown compression {compression!r}")


def load_unit(fd: int, unit: Unit, check_crc: bool) -> tuple[bytes, bytes]:
    """(records, message index bytes) of `unit`, read with pread (threads may share `fd`); Damage if the
    chunk is not what its index says, cannot be decompressed to its declared size, or fails its CRC."""
    buf = os.pread(fd, unit.length + unit.index_length, unit.offset)
    if len(buf) < unit.length:
        raise Damage("cut short")
    if not unit.chunk:
        return buf, b""
    opcode, length = _RECORD.unpack_from(buf, 0)
    if opcode != OP_CHUNK or 9 + length != unit.length:
        raise Damage("no chunk record there")
    _, _, size, crc, name_length = _CHUNK_HEAD.unpack_from(buf, 9)
    if size != unit.size:
        raise Damage(f"declares {size} bytes uncompressed, its index {unit.size}")
    pos = 9 + _CHUNK_HEAD.size + name_length
    if pos + 8 > unit.length:
        raise Damage("cut short")
    compression = buf[pos - name_length:pos].decode(errors="replace")
    (data_length,) = _U64.unpack_from(buf, pos)
    pos += 8
    if pos + data_length > unit.length:
        raise Damage("its data runs past its record")
    try:
        records = _decompress(compression, memoryview(buf)[pos:pos + data_length], size)
    except (zstandard.ZstdError, RuntimeError) as exc:
        raise Damage(f"cannot be decompressed ({exc})") from None
    if len(records) != size:
        raise Damage(f"{len(records)} bytes decompressed, not {size}")
    if check_crc and crc and zlib.crc32(records) != crc:
        raise Damage("CRC mismatch")
    return records, buf[unit.length:]


def walk_records(records: bytes, on_definition=None) -> dict[int, Found]:
    """The messages per channel id of a unit's records, by walking them one by one (the reference:
    `locate_messages` trusts an index only where it agrees with this). Schema and Channel records
    go to `on_definition(opcode, body)`. Damage if a record runs past the end."""
    times: dict[int, list] = {}
    pos, n = 0, len(records)
    while pos < n:
        if pos + 9 > n:
            raise Damage("a record cut short")
        opcode, length = _RECORD.unpack_from(records, pos)
        start, pos = pos + 9, pos + 9 + length
        if pos > n:
            raise Damage("a record runs past its end")
        if opcode == OP_MESSAGE:
            if length < _MESSAGE_HEAD.size:
                raise Damage("a message record too short")
            cid, _, log_time, _ = _MESSAGE_HEAD.unpack_from(records, start)
            times.setdefault(cid, []).append((log_time, start + _MESSAGE_HEAD.size, pos))
        elif opcode in (OP_SCHEMA, OP_CHANNEL) and on_definition is not None:
            on_definition(opcode, memoryview(records)[start:pos])
    out = {}
    buffer = np.frombuffer(records, dtype=np.uint8)
    for cid, rows in times.items():
        a = np.array(rows, dtype=np.int64).reshape(-1, 3)
        starts, ends = a[:, 1].copy(), a[:, 2].copy()
        out[cid] = Found(a[:, 0].copy(), starts, ends, bool(_braced(buffer, starts, ends).all()))
    return out


# the head of a message record, as NumPy reads it from the records at once
_MESSAGE_RECORD = np.dtype({"names": ["opcode", "length", "channel", "log_time"], "formats": ["u1", "<u8", "<u2", "<u8"],
                            "offsets": [0, 1, 9, 15], "itemsize": _MESSAGE_DATA})
_SPAN = np.arange(_MESSAGE_DATA)


def _braced(a: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Per message: its data (records `a`[start:end]) begins with '{' and ends with '}'."""
    last = len(a) - 1
    return (ends > starts) & (a[np.minimum(starts, last)] == 0x7B) & (a[np.clip(ends - 1, 0, last)] == 0x7D)


def _index_entries(index: bytes) -> list[tuple[int, np.ndarray]] | None:
    """(channel id, [[log time, offset], ...]) per message index record; None if malformed."""
    entries, pos, n = [], 0, len(index)
    while pos < n:
        if pos + 9 > n:
            return None
        opcode, length = _RECORD.unpack_from(index, pos)
        body_end = pos + 9 + length
        if opcode != OP_MESSAGE_INDEX or body_end > n or length < 6:
            return None
        cid, records_length = struct.unpack_from("<HI", index, pos + 9)
        if records_length % 16 or 6 + records_length > length:
            return None
        pairs = np.frombuffer(index, dtype="<u8", count=records_length // 8, offset=pos + 15).reshape(-1, 2)
        entries.append((cid, pairs))
        pos = body_end
    return entries


def _gaps_hold_no_message(records: bytes, gaps) -> bool:
    """True if every (start, end) range of `records` is whole records, none of them a message."""
    for start, end in gaps:
        pos = start
        while pos < end:
            if pos + 9 > end:
                return False
            opcode, length = _RECORD.unpack_from(records, pos)
            if opcode == OP_MESSAGE or length > end - pos - 9:
                return False
            pos += 9 + length
        if pos != end:
            return False
    return True


def locate_messages(records: bytes, index: bytes, on_definition=None) -> dict[int, Found]:
    """The messages per channel id in a unit's records (channels in the order they first appear): from
    its message index when the index names every message record exactly (checked against the
    records, all at once with NumPy), else by `walk_records`. Both give the same answer; the index
    only saves a Python loop per record."""
    entries = _index_entries(index) if index else None
    n = len(records)
    if not entries or on_definition is not None:
        return walk_records(records, on_definition)
    pairs = np.concatenate([p for _, p in entries])
    if not len(pairs) or (pairs[:, 1] > max(n - _MESSAGE_DATA, 0)).any():
        return walk_records(records)
    cids = np.concatenate([np.full(len(p), c, np.int64) for c, p in entries])
    order = np.argsort(pairs[:, 1])
    off = pairs[order, 1].astype(np.int64)
    a = np.frombuffer(records, dtype=np.uint8)
    head = a[off[:, None] + _SPAN].view(_MESSAGE_RECORD).ravel()
    lengths = head["length"]
    if (head["opcode"] != OP_MESSAGE).any() or (lengths < _MESSAGE_HEAD.size).any() or (lengths > n).any() \
            or (head["channel"] != cids[order]).any() or (head["log_time"] != pairs[order, 0]).any():
        return walk_records(records)
    ends = off + 9 + lengths.astype(np.int64)
    bounds = np.concatenate([[0], ends])
    starts = np.concatenate([off, [n]])
    if (bounds > starts).any():
        return walk_records(records)
    gaps = np.nonzero(bounds != starts)[0]
    if len(gaps) and not _gaps_hold_no_message(records, [(int(bounds[g]), int(starts[g])) for g in gaps]):
        return walk_records(records)
    out = {}
    channels = head["channel"]
    times = head["log_time"].astype(np.int64)
    begins = off + _MESSAGE_DATA
    braced = _braced(a, begins, ends)
    for cid in dict.fromkeys(channels.tolist()):
        sel = channels == cid
        out[cid] = Found(times[sel], begins[sel], ends[sel], bool(braced[sel].all()))
    return out
