"""Read a run's MCAP log back into arrays: what validation, figures and analysis start from.

Only the file is read, never the scenario or the FMUs: a log written by this
runner, or by another tool with the same channels and metadata, is all that is
needed. A damaged file is read as far as it goes and the damage is recorded in
`Log.problems` instead of raising, so that validation can report it.
"""

from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import zstandard
from mcap.reader import make_reader
from mcap.records import Channel as ChannelRecord, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from ..errors import LogError
from ..roles import Roles, find_roles
from ..system.system import NS_PER_S

try:
    from orjson import loads as _loads
except ImportError:  # pragma: no cover
    _loads = json.loads

__all__ = ["Channel", "Log", "LogError", "read_log", "read_run_log", "iter_chunk_messages"]



@dataclass
class Channel:
    """One topic's messages in log order: integer-ns log times and decoded JSON bodies."""

    topic: str
    schema: dict | None
    schema_name: str = ""
    log_times: list[int] = field(default_factory=list)
    messages: list[dict] = field(default_factory=list)

    @cached_property
    def times_ns(self) -> np.ndarray:
        return np.array(self.log_times, dtype=np.int64)

    def array(self, name: str) -> np.ndarray:
        """Field `name` of every message as an array (n,) or (n, k); KeyError if a message lacks it.

        Computed once per field (checks ask for the same signals many times); do not modify it."""
        cache = self.__dict__.setdefault("_arrays", {})
        if name not in cache:
            cache[name] = np.array([m[name] for m in self.messages], dtype=float)
        return cache[name]

    def __len__(self) -> int:
        return len(self.messages)


@dataclass
class Log:
    path: Path
    channels: dict[str, Channel]
    metadata: dict[str, dict[str, str]]
    summary_counts: dict[str, int] | None      # from the summary section; None if it is missing
    problems: list[str]                        # damage found while reading

    @property
    def partial(self) -> bool:
        return self.path.name.endswith(".partial")

    def meta_json(self, record: str, key: str, default=None):
        """A JSON-encoded metadata value, decoded."""
        value = self.metadata.get(record, {}).get(key)
        return default if value is None else json.loads(value)

    @cached_property
    def instances(self) -> list[dict]:
        """[{name, fmu, step_ns, ...}] as the run recorded them."""
        return self.meta_json("run", "instances", [])

    def instance(self, name: str) -> dict | None:
        return next((i for i in self.instances if i["name"] == name), None)

    @cached_property
    def roles(self) -> Roles:
        """Which recorded instance is the plant, the camera, the controller, ... (see `cosim.roles`)."""
        return find_roles([(i["name"], i["fmu"]) for i in self.instances], self.connections)

    def instances_of(self, fmu: str) -> list[str]:
        """Names of the instances of model `fmu` (e.g. "Camera")."""
        return [i["name"] for i in self.instances if i["fmu"] == fmu]

    def parameters(self, instance: str) -> dict:
        """Every parameter value the instance ran with (defaults included)."""
        return self.meta_json("parameters", instance, {})

    def parameter(self, instance: str, name: str):
        """One parameter: a number, or an array for an indexed one ("o" gathers "o[1]", "o[2]")."""
        params = self.parameters(instance)
        if name in params:
            return params[name]
        values, k = [], 1
        while f"{name}[{k}]" in params:
            values.append(params[f"{name}[{k}]"])
            k += 1
        if not values:
            raise KeyError(f"{instance} has no parameter {name!r} in the log's metadata")
        return np.array(values, dtype=float)

    @cached_property
    def scenario(self) -> dict:
        """The scenario as run (after extends and overrides), or {} if not recorded."""
        return self.meta_json("scenario", "as_run", {})

    @cached_property
    def connections(self) -> list[tuple[str, str, str, str]]:
        """(source, output, target, input) per scalar connection, e.g. ("plant", "x[1]", "camera", "p[1]")."""
        out = []
        for text in self.meta_json("run", "connections", []):
            src, dst = (s.strip() for s in text.split("->"))
            a, _, o = src.partition(".")
            b, _, i = dst.partition(".")
            out.append((a, o, b, i))
        return out

    def source(self, instance: str, inp: str) -> tuple[str, str] | None:
        """(instance, output variable) feeding `instance.inp` (`inp[1]` for an array), e.g. ("plant", "x")."""
        for src, out, dst, i in self.connections:
            if dst == instance and i in (inp, f"{inp}[1]"):
                return src, out.partition("[")[0]
        return None

    def times_s(self, instance: str) -> np.ndarray:
        """Simulation times (s) of `instance`'s messages, the metadata's epoch taken off."""
        epoch = int(self.metadata.get("run", {}).get("epoch_ns", 0))
        return (self.channel(instance).times_ns - epoch) / NS_PER_S

    @property
    def name(self) -> str:
        return self.metadata.get("scenario", {}).get("name", self.path.stem)

    @property
    def outcome(self) -> str:
        return self.metadata.get("outcome", {}).get("outcome", "unknown (no outcome record)")

    def channel(self, instance: str) -> Channel | None:
        return self.channels.get(f"/{instance}")


def _decode_schema(schema) -> dict | None:
    if schema is None or schema.encoding != "jsonschema":
        return None
    try:
        return json.loads(schema.data)
    except ValueError:
        return None


def _add(channels, topic, schema, message, problems):
    """Append one message; `schema` is the raw record (decoded once, with the channel)."""
    _add_data(channels, topic, schema, message.log_time, message.data, problems)


def _add_data(channels, topic, schema, log_time, data, problems):
    ch = channels.get(topic)
    if ch is None:
        ch = channels[topic] = Channel(topic, _decode_schema(schema), schema.name if schema is not None else "")
    try:
        body = _loads(data)
    except ValueError as exc:
        problems.append(f"{topic}: message at {log_time} ns is not JSON ({exc})")
        return
    ch.log_times.append(log_time)
    ch.messages.append(body)


_CHUNK_HEAD = struct.Struct("<QQQII")   # message start and end time, uncompressed size and CRC, compression length
_U64 = struct.Struct("<Q")
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK, _MESSAGE = 0x06, 0x05


def iter_chunk_messages(f, summary, validate_crcs: bool = True):
    """(channel id, sequence, log time, publish time, data) of every message in the chunks that
    `summary` indexes, in the order of mcap's ``iter_messages(log_time_order=False)`` (chunk by chunk
    as indexed, records in chunk order), several times faster: records are cut out of each
    decompressed chunk with `struct` instead of one Python object each. Raises ValueError (or
    struct.error, KeyError) on anything it does not expect; callers then read with mcap itself."""
    for index in summary.chunk_indexes:
        f.seek(index.chunk_start_offset)
        record = f.read(index.chunk_length)
        if len(record) != index.chunk_length or record[0] != _CHUNK:
            raise ValueError(f"no chunk record at offset {index.chunk_start_offset}")
        end = 9 + _U64.unpack_from(record, 1)[0]
        _, _, size, crc, name_length = _CHUNK_HEAD.unpack_from(record, 9)
        pos = 9 + _CHUNK_HEAD.size
        compression = record[pos:pos + name_length].decode()
        pos += name_length
        data_length = _U64.unpack_from(record, pos)[0]
        pos += 8
        if pos + data_length > end or end > len(record):
            raise ValueError(f"chunk at offset {index.chunk_start_offset} is cut short")
        data = record[pos:pos + data_length]
        if compression == "zstd":
            data = zstandard.decompress(data, size)
        elif compression:
            raise ValueError(f"compression {compression!r} is left to mcap")
        if len(data) != size:
            raise ValueError(f"chunk at offset {index.chunk_start_offset}: {len(data)} bytes, not {size}")
        if validate_crcs and crc and zlib.crc32(data) != crc:
            raise ValueError(f"chunk at offset {index.chunk_start_offset}: CRC mismatch")
        pos, n = 0, len(data)
        while pos < n:
            opcode = data[pos]
            start = pos + 9
            pos = start + _U64.unpack_from(data, pos + 1)[0]
            if pos > n:
                raise ValueError(f"chunk at offset {index.chunk_start_offset}: a record runs past its end")
            if opcode == _MESSAGE:
                if pos - start < _MESSAGE_HEAD.size:
                    raise ValueError(f"chunk at offset {index.chunk_start_offset}: a message record too short")
                channel, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, start)
                yield channel, sequence, log_time, publish_time, data[start + _MESSAGE_HEAD.size:pos]


def _read_chunks_fast(f, summary, channels, problems) -> bool:
    """The messages of an indexed file through `iter_chunk_messages`; False (nothing added) if that
    cannot read it, and mcap's reader is to do it instead."""
    found: dict[str, Channel] = {}
    noted: list[str] = []
    topics: dict[int, tuple] = {}   # channel id -> (topic, schema record), looked up as mcap does
    try:
        for cid, _, log_time, _, data in iter_chunk_messages(f, summary, validate_crcs=True):
            if cid not in topics:
                ch = summary.channels[cid]
                topics[cid] = (ch.topic, summary.schemas[ch.schema_id] if ch.schema_id else None)
            topic, schema = topics[cid]
            _add_data(found, topic, schema, log_time, data, noted)
    except (ValueError, KeyError, struct.error, zstandard.ZstdError):
        return False
    channels.update(found)
    problems.extend(noted)
    return True


def _read_indexed(f, channels, metadata, problems):
    reader = make_reader(f, validate_crcs=True)
    summary = reader.get_summary()
    counts = None
    if summary is None:
        problems.append("no summary section (the writer did not finish)")
    elif summary.statistics is not None:
        counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    if not (summary is not None and summary.chunk_indexes and _read_chunks_fast(f, summary, channels, problems)):
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            _add(channels, channel.topic, schema, message, problems)
    for md in reader.iter_metadata():
        metadata[md.name] = dict(md.metadata)
    return counts


def _read_stream(f, channels, metadata, problems):
    """Record by record, up to the first damaged one (a file whose writer died)."""
    schemas, topics = {}, {}
    try:
        for record in StreamReader(f, skip_magic=False).records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, ChannelRecord):
                topics[record.id] = (record.topic, schemas.get(record.schema_id))
            elif isinstance(record, Message) and record.channel_id in topics:
                topic, schema = topics[record.channel_id]
                _add(channels, topic, schema, record, problems)
            elif isinstance(record, Metadata):
                metadata[record.name] = dict(record.metadata)
    except Exception as exc:  # the torn end of the file: keep what came before
        problems.append(f"file ends in a damaged record after {sum(len(c) for c in channels.values())} "
                        f"messages ({type(exc).__name__}: {exc})")


def read_run_log(path: str | Path) -> Log:
    """`read_log`, and LogError unless the file is the log of a run: it has the ``run`` metadata
    record every run writes first (a garbage file, or another tool's MCAP, has none to check)."""
    log = read_log(path)
    if not isinstance(log.metadata.get("run"), dict):
        damage = f" ({log.problems[0]})" if log.problems else ""
        raise LogError(f"{log.path}: not a run log: no 'run' metadata record{damage}")
    return log


def read_log(path: str | Path) -> Log:
    """Read every message and metadata record of the MCAP file at `path`."""
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such log file")
    problems: list[str] = []
    channels: dict[str, Channel] = {}
    metadata: dict[str, dict[str, str]] = {}
    counts = None
    with open(path, "rb") as f:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise LogError(f"{path}: not an MCAP file (bad magic)")
        f.seek(0)
        try:
            counts = _read_indexed(f, channels, metadata, problems)
        except Exception as exc:
            problems.append(f"indexed read failed ({type(exc).__name__}: {exc}); read record by record instead")
            channels.clear()
            metadata.clear()
            f.seek(0)
            _read_stream(f, channels, metadata, problems)
    return Log(path, channels, metadata, counts, problems)
