"""Read a run's MCAP log back as NumPy columns: what validation, figures and analysis start from.

Only the file is read, never the scenario or the FMUs: a log written by this
runner, or by another tool with the same channels and metadata, is all that is
needed. A damaged file is read as far as it goes and the damage is recorded in
`Log.problems` instead of raising, so that validation can report it.

`read_log` reads the summary and the metadata only. The messages are read when
first asked for, chunk by chunk (`cosim.record.mcap_scan`: every declared length
checked, chunks above `MAX_CHUNK_BYTES` refused), in one pass that takes every
channel's log times and decodes only the channels asked for, into one column per
field (`cosim.record.columns`): a channel nobody asks for (the camera image, /tf,
/scene) is never decoded. `Log.load` names the channels to decode in the first
pass; a channel asked for later costs a pass over the chunks that hold it.

The decoded columns wait in a temporary file (`columns.Spill`, in TMPDIR: as many
bytes as the decoded numbers, 8 a value) and are read back one field at a time when
asked for; the last ones read stay in memory up to `RECENT_BYTES`. Memory then grows
with the fields a caller holds at once and with the channels' log times (8 bytes a
message), not with the log's length times its width.

The channels of a file are read up to its first damaged chunk (a record that is not
what it claims, data that cannot be decompressed to its declared size, a CRC
mismatch): that chunk and the later ones are left out, and the damage is a problem.
When the problems are asked for, the data section's CRC (which covers the metadata
records) and the summary's are checked too.
"""

from __future__ import annotations

import gc
import json
import os
import struct
from collections import OrderedDict, deque
from concurrent.futures import ThreadPoolExecutor
from functools import cached_property
from itertools import islice
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from ..errors import LogError
from ..roles import Roles, find_roles
from ..system.system import NS_PER_S
from . import mcap_scan as scan
from .columns import Columns, Growing, Spill
from .mcap_scan import MAX_CHUNK_BYTES, ChunkTooLarge
from .message_codec import ChannelCodec

__all__ = ["Channel", "StoredChannel", "Log", "LogError", "ChunkTooLarge", "MAX_CHUNK_BYTES", "RECENT_BYTES",
           "read_log", "read_run_log", "iter_chunk_messages"]

_WORKERS = max(1, min(4, os.cpu_count() or 1))   # threads reading, decompressing and checking chunks
_AHEAD = 2 * _WORKERS                            # chunks in flight: bounds the memory of a pass
RECENT_BYTES = 32 << 20
"""Bytes of columns kept in memory after they were read back: the checks ask for the same fields several
times in a row. Reading one back again costs little (a 600 s log's 3-vector field, 14 MB, comes from the
page cache in milliseconds), so this is kept small: memory is for what the caller computes."""


class _Recent:
    """The columns read back lately, the oldest dropped past `budget` bytes (an array a caller still
    holds stays alive with it, of course)."""

    def __init__(self, budget: int):
        self.budget = budget
        self._arrays: OrderedDict[tuple[str, str], np.ndarray] = OrderedDict()
        self._bytes = 0

    def get(self, topic: str, name: str, load) -> np.ndarray:
        key = (topic, name)
        found = self._arrays.get(key)
        if found is not None:
            self._arrays.move_to_end(key)
            return found
        found = load()
        if found.nbytes <= self.budget:
            self._arrays[key] = found
            self._bytes += found.nbytes
            while self._bytes > self.budget:
                _, old = self._arrays.popitem(last=False)
                self._bytes -= old.nbytes
        return found

    def forget(self, topic: str) -> None:
        """Drop what is kept of `topic` (its columns were decoded again, or cut short)."""
        for key in [k for k in self._arrays if k[0] == topic]:
            self._bytes -= self._arrays.pop(key).nbytes


class Channel:
    """One topic's messages in log order, held in memory: integer-ns log times and decoded JSON bodies.

    What a log edited in memory is made of (tests/logedit.py); a log read from a file has
    `StoredChannel`s, which answer the same questions from columns."""

    def __init__(self, topic: str, schema: dict | None, schema_name: str = "", log_times=None, messages=None):
        self.topic, self.schema, self.schema_name = topic, schema, schema_name
        self.log_times: list[int] = list(log_times or [])
        self.messages: list[dict] = list(messages or [])
        self._arrays: dict[str, np.ndarray] = {}

    @cached_property
    def times_ns(self) -> np.ndarray:
        """Log times (int64 ns)."""
        return np.array(self.log_times, dtype=np.int64)

    def array(self, name: str) -> np.ndarray:
        """Field `name` of every message as an array (n,) or (n, k); KeyError if a message lacks it.

        Computed once per field (checks ask for the same signals many times); do not modify it."""
        if name not in self._arrays:
            self._arrays[name] = np.array([m[name] for m in self.messages], dtype=float)
        return self._arrays[name]

    @property
    def fields(self) -> tuple[str, ...]:
        """The field names of the first message (() if there is none)."""
        return tuple(self.messages[0]) if self.messages else ()

    def field_counts(self) -> dict[int, int]:
        """{number of fields: index of the first message with that many}."""
        out: dict[int, int] = {}
        for k, m in enumerate(self.messages):
            out.setdefault(len(m), k)
        return out

    def iter_messages(self):
        """The decoded messages in order."""
        return iter(self.messages)

    def message(self, k: int) -> dict:
        return self.messages[k]

    def __len__(self) -> int:
        return len(self.messages)


class StoredChannel:
    """One topic of a log file: its log times, and its fields as columns, read from the file when first
    asked for (see the module's docstring).

    Its messages are its message records; decoding leaves out those that are not JSON objects (each
    named in the log's problems), so a channel decoded after its length was taken can shrink:
    `Log.load` decodes in the first pass, before anything is counted."""

    def __init__(self, store: "_Store", topic: str, schema: dict | None, schema_name: str, codec: "ChannelCodec"):
        self._store = store
        self.topic, self.schema, self.schema_name = topic, schema, schema_name
        self.codec = codec
        self._raw_times: Growing | None = None     # every message record's log time, in the order read
        self._unit_counts: dict[int, int] = {}     # unit number -> message records in it
        self._unit_rows: dict[int, int] = {}       # unit number -> decoded rows (points) of a block channel
        self._dropped: list[int] = []              # record positions whose data is not a JSON object
        self._times: np.ndarray | None = None
        self._columns: Columns | None = None
        self._messages: list[dict] | None = None

    @property
    def blocks(self) -> bool:
        """Whether its messages hold several points each (an instance channel): then its rows, times and
        length are its points', decoded from the messages."""
        return self.codec is not None and self.codec.blocks

    @property
    def message_count(self) -> int:
        """Message records read (less those that could not be decoded)."""
        raw = self._raw_times.n if self._raw_times is not None else 0
        return raw - len(self._dropped)

    @property
    def times_ns(self) -> np.ndarray:
        """Log times (int64 ns) of the rows: of the messages (once decoded: of those that decode), or
        of a block channel's points."""
        if self.blocks:
            times = self._decoded().row_times
            return times if times is not None else np.empty(0, np.int64)
        return self.message_times

    @property
    def message_times(self) -> np.ndarray:
        """Log times (int64 ns) of the message records (once decoded: of those that decode)."""
        if self._times is None:
            raw = self._raw_times.result() if self._raw_times is not None else np.empty(0, np.int64)
            self._times = np.delete(raw, self._dropped) if self._dropped else raw
        return self._times

    @property
    def log_times(self) -> list[int]:
        return self.times_ns.tolist()

    @property
    def decoded(self) -> bool:
        """True once its JSON has been decoded (a channel nobody asked for never is)."""
        return self._columns is not None

    def _decoded(self) -> Columns:
        if self._columns is None:
            self._store.decode({self.topic})
        return self._columns

    def array(self, name: str) -> np.ndarray:
        """Field `name` of every message as an array (n,) or (n, k); KeyError if a message lacks it.

        Decoded once per channel (every field at once), read back from the spill when asked for and
        kept a while (`RECENT_BYTES`): the same array to the next caller, so do not modify it."""
        columns = self._decoded()
        if columns.keep is not None and name not in columns.keep:
            self._columns = None            # decoded for some fields only (Log.load): now all of them
            columns = self._decoded()
        return self._store.recent.get(self.topic, name, lambda: columns.column(name))

    @property
    def fields(self) -> tuple[str, ...]:
        """The field names of the first message (() if there is none)."""
        first = self._decoded().first
        return tuple(first) if first else ()

    def field_counts(self) -> dict[int, int]:
        """{number of fields: index of the first message with that many}."""
        return self._decoded().field_counts

    def iter_messages(self):
        """The decoded messages in order, read chunk by chunk (for the rare look at whole messages)."""
        if self._messages is not None:
            yield from self._messages
            return
        self._decoded()
        yield from self._store.iter_messages(self.topic)

    def message(self, k: int) -> dict:
        return next(islice(self.iter_messages(), k, None))

    @property
    def messages(self) -> list[dict]:
        """Every message as a dict, kept once asked for (tests edit logs message by message): memory for
        the whole channel; prefer `array`."""
        if self._messages is None:
            self._messages = list(self.iter_messages())
        return self._messages

    def __len__(self) -> int:
        return len(self.times_ns)

    def _truncate(self, units: int) -> None:
        """Forget what units `units` and later held (a later pass found one of them damaged)."""
        kept = sum(n for i, n in self._unit_counts.items() if i < units)
        if self._raw_times is not None:
            self._raw_times.n = min(self._raw_times.n, kept)
        self._unit_counts = {i: n for i, n in self._unit_counts.items() if i < units}
        self._dropped = [k for k in self._dropped if k < kept]
        self._times = None
        self._messages = None
        if self._columns is not None:
            rows = kept - len(self._dropped)
            if self.blocks:
                rows = sum(n for i, n in self._unit_rows.items() if i < units)
            self._columns.truncate(rows)
            self._store.recent.forget(self.topic)
        self._unit_rows = {i: n for i, n in self._unit_rows.items() if i < units}


class _Store:
    """The messages of one log file: its units (chunks) and what the passes over them found."""

    def __init__(self, path: Path, units: list[scan.Unit], topics: dict[int, tuple], indexed: bool):
        self.path = path
        self.units = units
        self.indexed = indexed             # False: channels are defined inside the chunks (no summary)
        # channel id -> (topic, schema (name, encoding, data) | None, (message encoding, channel metadata))
        self.topics: dict[int, tuple] = dict(topics)
        self.schemas: dict[int, tuple] = {}
        self.all: dict[str, StoredChannel] = {}
        self.problems: list[str] = []
        self.extent = len(units)           # units before the first damaged one
        self.scanned = False
        self.crc_checked = False
        self.sections: scan.SectionCrcs | None = None   # the data and summary sections' CRCs, once checked
        self.wanted: set[str] = set()
        self.want_crc = True
        self.keep: frozenset | None = None   # the fields Log.load asked for (None: all)
        self.expected: dict[str, int] = {}    # messages per topic the summary counts: capacities, not limits
        self.progress = None                  # Log.load's progress(done, total), for the pass it starts
        self.spill = Spill()                  # where the decoded columns wait (columns.Spill)
        self.recent = _Recent(RECENT_BYTES)   # the columns read back lately

    # ------------------------------------------------------------------ what the passes give
    def channels(self) -> dict[str, StoredChannel]:
        self.scan()
        return {t: c for t, c in self.all.items() if c.message_count}

    def scan(self) -> None:
        if not self.scanned:
            self._pass(set(self.wanted), self.want_crc, first=True)

    def decode(self, topics: set[str]) -> None:
        self.scan()
        missing = {t for t in topics if t in self.all and self.all[t]._columns is None}
        if missing:
            self._pass(missing, False, first=False)

    def check_crcs(self) -> None:
        self.scan()
        if not self.crc_checked:
            self._pass(set(), True, first=False)
        if self.sections is None:
            with open(self.path, "rb") as f:
                self.sections = scan.section_crcs(f.fileno(), os.fstat(f.fileno()).st_size)
            self.problems += self.sections.problems

    # ------------------------------------------------------------------ definitions
    def _channel(self, cid: int) -> StoredChannel | None:
        found = self.topics.get(cid)
        if found is None:
            return None
        topic, schema, (encoding, metadata) = found
        ch = self.all.get(topic)
        if ch is None:
            codec = ChannelCodec.of(schema, encoding, metadata)
            if codec.problem:
                self.problems.append(f"{topic}: {codec.problem}")
            ch = self.all[topic] = StoredChannel(self, topic, codec.schema, schema[0] if schema else "", codec)
        return ch

    def _define(self, opcode: int, body) -> None:
        """A Schema or Channel record met inside a chunk of a file without a summary."""
        if opcode == scan.OP_SCHEMA:
            sid, schema = scan.parse_schema(body)
            self.schemas.setdefault(sid, schema)
        else:
            cid, (topic, sid, encoding, metadata) = scan.parse_channel(body)
            self.topics.setdefault(cid, (topic, self.schemas.get(sid), (encoding, metadata)))

    # ------------------------------------------------------------------ one pass
    def _pass(self, decode: set[str], check_crc: bool, first: bool) -> None:
        """Read the units up to the first damaged one: every channel's log times (`first`), the
        columns of the `decode` topics, the CRCs (`check_crc`)."""
        ids = {cid for cid, (t, *_) in self.topics.items() if t in decode}
        todo = [(i, u) for i, u in enumerate(self.units[:self.extent])
                if first or check_crc or u.channels is None or u.channels & ids]
        keep = self.keep if first else None
        columns = {t: Columns(self.expected.get(t, 0), keep, self.spill) for t in decode}
        seen: dict[str, int] = {}          # message records of a decoded topic met so far this pass
        for topic in decode:
            if topic in self.all:
                self.all[topic]._unit_rows = {}
        dropped: dict[str, list[int]] = {t: [] for t in decode}
        unknown: set[int] = set()
        gc_was = gc.isenabled()
        gc.disable()                       # the decoded dicts hold no cycles; sweeping them is all cost
        fd = os.open(self.path, os.O_RDONLY)
        try:
            with ThreadPoolExecutor(_WORKERS) as pool:
                for done, ((i, unit), result) in enumerate(_in_order(pool, fd, todo, check_crc, self.indexed),
                                                           start=1):
                    if self.progress is not None:
                        self.progress(done, len(todo))
                    if isinstance(result, scan.Damage):
                        self._damaged(i, unit, result)
                        break
                    records, index, found = result
                    if found is None:      # channels defined inside the chunks: located here, in order
                        try:
                            found = scan.locate_messages(records, index, self._define)
                        except (scan.Damage, struct.error, UnicodeDecodeError) as exc:
                            self._damaged(i, unit, exc)
                            break
                    for cid, where in found.items():
                        ch = self._channel(cid) if first else self.all.get(self.topics.get(cid, ("",))[0])
                        if ch is None:
                            unknown.add(cid)
                            continue
                        if first:
                            if ch._raw_times is None:
                                ch._raw_times = Growing(where.times, self.expected.get(ch.topic, 0))
                            else:
                                ch._raw_times.append(where.times)
                            ch._unit_counts[i] = ch._unit_counts.get(i, 0) + len(where.times)
                        if ch.topic in columns:
                            base = seen.get(ch.topic, 0)
                            seen[ch.topic] = base + len(where.times)
                            before = len(columns[ch.topic])
                            bad = ch.codec.decode_into(columns[ch.topic], records, where)
                            ch._unit_rows[i] = ch._unit_rows.get(i, 0) + len(columns[ch.topic]) - before
                            for k, why in bad:
                                dropped[ch.topic].append(base + k)
                                self.problems.append(f"{ch.topic}: message at {int(where.times[k])} ns is {why}")
        finally:
            os.close(fd)
            if gc_was:
                gc.enable()
        if unknown and first:
            self.problems.append(f"messages on channel id(s) {', '.join(map(str, sorted(unknown)))}, which the "
                                 "file does not define, are left out")
        if first:
            self.scanned = True
        if check_crc:
            self.crc_checked = True
        for topic, cols in columns.items():
            ch = self.all.get(topic)
            if ch is None:
                continue
            cols.finish()
            ch._columns = cols
            self.recent.forget(topic)
            if dropped[topic]:
                ch._dropped = dropped[topic]
                ch._times = None

    def _damaged(self, i: int, unit: scan.Unit, exc: Exception) -> None:
        what = "chunk" if unit.chunk else "records"
        self.problems.append(f"{what} at offset {unit.offset} is damaged ({exc}); it and the "
                             f"{len(self.units) - i - 1} after it are not read")
        if i < self.extent:
            self.extent = i
            for ch in self.all.values():
                ch._truncate(i)

    def iter_messages(self, topic: str):
        """The messages of `topic` as dicts, chunk by chunk, without the ones that are not JSON objects."""
        ids = {cid for cid, (t, *_) in self.topics.items() if t == topic}
        fd = os.open(self.path, os.O_RDONLY)
        try:
            for i, unit in enumerate(self.units[:self.extent]):
                if unit.channels is not None and not unit.channels & ids:
                    continue
                try:
                    records, index = scan.load_unit(fd, unit, False)
                    found = scan.locate_messages(records, index)
                except scan.Damage:
                    return
                for cid in ids & set(found):
                    yield from self.all[topic].codec.messages(records, found[cid])   # a chunk's at once
        finally:
            os.close(fd)


def _load_located(fd: int, unit: scan.Unit, check_crc: bool, locate: bool):
    """(records, message index, messages per channel or None) of `unit`: `locate` finds its messages
    too (not for a file whose channels are defined inside its chunks: those definitions are read in
    order). Damage for a unit that does not load, or whose records cannot be walked."""
    records, index = scan.load_unit(fd, unit, check_crc)
    if not locate:
        return records, index, None
    try:
        return records, index, scan.locate_messages(records, index)
    except (struct.error, UnicodeDecodeError) as exc:
        raise scan.Damage(str(exc)) from None


def _in_order(pool, fd: int, todo, check_crc: bool, locate: bool):
    """(item, (records, index, found) or Damage) for each (number, unit) of `todo`, in order, loaded (and
    located, see `_load_located`) by the pool's threads a few units ahead (zstd, zlib, pread and much
    of NumPy let go of the GIL while they work)."""
    it = iter(todo)
    pending = deque((item, pool.submit(_load_located, fd, item[1], check_crc, locate))
                    for item in islice(it, _AHEAD))
    while pending:
        item, future = pending.popleft()
        nxt = next(it, None)
        if nxt is not None:
            pending.append((nxt, pool.submit(_load_located, fd, nxt[1], check_crc, locate)))
        try:
            yield item, future.result()
        except scan.Damage as exc:
            for _, f in pending:
                f.cancel()
            yield item, exc
            return


class Log:
    """A run's log: metadata, the summary's message counts, the channels (by topic) and the damage found.

    Built by `read_log` from a file (channels read when first asked for), or in memory from
    `Channel`s (``Log(path, channels, metadata, summary_counts, problems)``)."""

    def __init__(self, path, channels: dict | None, metadata: dict[str, dict[str, str]],
                 summary_counts: dict[str, int] | None, problems: list[str], store: _Store | None = None):
        self.path = Path(path)
        self._channels = channels
        self.metadata = metadata
        self.summary_counts = summary_counts        # from the summary section; None if it is missing
        self._problems = problems
        self._store = store

    @property
    def channels(self) -> dict:
        """Topic -> channel, for every topic with at least one message read."""
        return self._store.channels() if self._store is not None else self._channels

    @property
    def problems(self) -> list[str]:
        """Damage found while reading (the chunks' checksums and the data and summary sections' CRCs checked)."""
        if self._store is None:
            return self._problems
        self._store.check_crcs()
        return self._problems + self._store.problems

    @property
    def crcs_absent(self) -> list[str]:
        """The sections ("data section", "summary section") whose CRC the writer did not compute (0):
        damage to them cannot be seen. Checks the CRCs, as `problems` does."""
        if self._store is None:
            return []
        self._store.check_crcs()
        return list(self._store.sections.absent)

    def load(self, instances, check_crcs: bool = True, fields=None, progress=None) -> None:
        """Decode the channels of `instances` (names, or topics starting with "/") in the first pass over
        the file, checking the CRCs on the way unless told not to: one pass instead of one per
        channel. `fields`, if given, are the only fields kept as columns (another one asked for
        later costs a pass). `progress(done, total)`, if given, is called after each chunk this call's
        pass reads (a long log takes seconds). Does nothing for a log in memory; once the first pass
        is done, decodes the channels not decoded yet in a pass of their own."""
        store = self._store
        if store is None:
            return
        store.progress = progress
        try:
            topics = {n if n.startswith("/") else f"/{n}" for n in instances if n}
            if store.scanned:
                store.decode({t for t in topics if t in store.all})
                return
            store.wanted |= topics
            store.want_crc = check_crcs
            store.keep = frozenset(fields) if fields is not None else None
            store.scan()
        finally:
            store.progress = None     # later passes (a channel asked for afterwards) report to no one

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

    def channel(self, instance: str):
        return self.channels.get(f"/{instance}")


def read_run_log(path: str | Path) -> Log:
    """`read_log`, and LogError unless the file is the log of a run: it has the ``run`` metadata
    record every run writes first (a garbage file, or another tool's MCAP, has none to check)."""
    log = read_log(path)
    if not isinstance(log.metadata.get("run"), dict):
        damage = f" ({log.problems[0]})" if log.problems else ""
        raise LogError(f"{log.path}: not a run log: no 'run' metadata record{damage}")
    return log


def _summary(f, size: int, problems: list[str]):
    """(summary, metadata) through mcap's reader on a bounded view of the file; (None, None) if the file
    has no usable summary (the problem noted)."""
    try:
        f.seek(0)
        reader = make_reader(scan.Bounded(f, size))
        summary = reader.get_summary()
        if summary is None:
            problems.append("no summary section (the writer did not finish)")
            return None, None
        metadata = {md.name: dict(md.metadata) for md in reader.iter_metadata()}
        return summary, metadata
    except ChunkTooLarge:
        raise
    except Exception as exc:  # a torn or damaged end of file: read it record by record instead
        problems.append(f"indexed read failed ({type(exc).__name__}: {exc}); read record by record instead")
        return None, None


def read_log(path: str | Path) -> Log:
    """The log at `path`: its summary and metadata read now, its messages when first asked for.

    LogError if it is not an MCAP file, or if a chunk declares more than MAX_CHUNK_BYTES uncompressed
    (`ChunkTooLarge`, naming the chunk's offset)."""
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such log file")
    problems: list[str] = []
    size = path.stat().st_size
    if size == 0:
        raise LogError(f"{path}: an empty file (0 bytes), not a log")
    with open(path, "rb") as f:
        if f.read(len(scan.MAGIC)) != scan.MAGIC:
            raise LogError(f"{path}: not an MCAP file (bad magic)")
        summary, metadata = _summary(f, size, problems)
        counts = None
        if summary is not None and summary.statistics is not None:
            counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()
                      if c in summary.channels}
        units = None
        if summary is not None and summary.chunk_indexes:
            try:
                units = scan.units_from_index(path, summary.chunk_indexes, size)
            except scan.Damage as exc:
                problems.append(f"{exc}; read record by record instead")
        if units is not None:
            topics = {cid: (c.topic, _schema_record(summary.schemas.get(c.schema_id)),
                            (c.message_encoding, dict(c.metadata))) for cid, c in summary.channels.items()}
            store = _Store(path, units, topics, indexed=True)
            # a capacity hint only (a column grows past it): never more rows than the chunks' declared
            # (capped) sizes can hold, nor more 8-byte numbers than the file has bytes
            room = min(sum(u.size for u in units) // 31, size // 8)
            store.expected = {t: min(n, room) for t, n in (counts or {}).items()}
        else:
            skimmed = scan.skim(f, path, size)
            if skimmed.damage:
                problems.append(f"file ends in {skimmed.damage}")
            if metadata is None:
                metadata = skimmed.metadata
            store = _Store(path, skimmed.units, {}, indexed=False)
            store.schemas.update(skimmed.schemas)
            for cid, (topic, sid, encoding, channel_metadata) in skimmed.channels.items():
                store.topics[cid] = (topic, skimmed.schemas.get(sid), (encoding, channel_metadata))
    return Log(path, None, metadata, counts, problems, store)


def _schema_record(schema) -> tuple | None:
    return None if schema is None else (schema.name, schema.encoding, schema.data)


def iter_chunk_messages(f, summary, validate_crcs: bool = True):
    """(channel id, sequence, log time, publish time, data) of every message in the chunks that
    `summary` indexes, in the order of mcap's ``iter_messages(log_time_order=False)`` (chunk by chunk
    as indexed, records in chunk order). Raises ValueError (or struct.error, KeyError) on anything it
    does not expect, and ChunkTooLarge for a chunk declaring more than MAX_CHUNK_BYTES."""
    size = os.fstat(f.fileno()).st_size
    units = scan.units_from_index(getattr(f, "name", "log"), summary.chunk_indexes, size)
    for unit in units:
        records, _ = scan.load_unit(f.fileno(), unit, validate_crcs)
        pos, n = 0, len(records)
        while pos < n:
            opcode = records[pos]
            start = pos + 9
            pos = start + struct.unpack_from("<Q", records, pos + 1)[0]
            if pos > n:
                raise ValueError(f"chunk at offset {unit.offset}: a record runs past its end")
            if opcode == scan.OP_MESSAGE:
                channel, sequence, log_time, publish_time = struct.unpack_from("<HIQQ", records, start)
                yield channel, sequence, log_time, publish_time, records[start + 22:pos]

