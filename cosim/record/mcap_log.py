"""The MCAP log: an observer that writes every instance's variables after each step.

One channel per instance (``/plant``, ``/camera``, ...), one protobuf message
per communication point with named fields (repeated fields for indexed
variables, so Foxglove plots ``/plant.q[0]``; `instance_schema` builds the
message type of each model and its fixed-width wire form), and a JSON
``/cosim/status`` channel for warnings and the final status; other observers
add JSON channels (`add_topic`: the Foxglove view). log_time = publish_time =
simulation time in integer ns (plus `epoch_ns`, recorded in the metadata).

Cost: a message is queued as it comes (an instance's values as raw bytes, or
whatever its channel's encoder takes; under the compiled executor a chunk's
messages at once, `on_values_block` and `on_blocks_end`) and encoded with the
others of its channel when the log flushes (an instance channel's batch as one
NumPy structured array; a JSON channel's through `batch_json`, one template per
channel and the numbers of the whole batch turned into text at once); the batch
becomes one chunk (`mcap_writer.ChunkWriter`), its messages in the order they came.

Live view: given a `live.LiveServer` (``run --live``), the log tees into it every
channel it registers (same topic, schema name, schema and encoding) and every message
it writes (same bytes, same log time; the camera image thinned, see `live`), so a
client sees what the file gets; an observer can `preview` a message the file gets
only later, at a time the clients are past (the /scene), and write that one to
the file alone. With a live server
the queue is encoded (and published) at every new tick rather than at every
flush, so a client lags one tick behind, not a flush.

Crash safety: the writer flushes a chunk (to the operating system, not just
Python's buffer) every `flush_every` messages and whenever the log's time has
advanced `flush_every_ns` (0.1 s of simulated time) since the last flush, so a
killed run (SIGKILL, power aside) loses less than 0.1 s of simulated time and
fewer than `flush_every` messages; ``scara-cosim recover`` turns what is left into
a finished log. The file is created exclusively as ``<path>.partial`` (never
shared with another run, never through a symlink: `files.create_exclusive`)
and given its name `<path>` only when the run completed, without replacing a
file there unless `force` (`files.publish`). A run that failed or was
interrupted keeps the ``.partial`` name but is still a finished, indexed MCAP
whose metadata record ``outcome`` and last status message say what happened.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

import numpy as np
import orjson

from .. import __version__
from .files import check_free, create_exclusive, publish
from .instance_schema import MESSAGE_ENCODING, SCHEMA_ENCODING, InstanceSchema, field_layout
from .mcap_writer import ChunkWriter

__all__ = ["McapLog", "InstanceEncoder", "field_layout", "dumps", "STATUS_TOPIC", "PROFILE", "FLUSH_EVERY_NS",
           "CHUNK_BYTES"]

STATUS_TOPIC = "/cosim/status"
PROFILE = "scara-cosim"
FLUSH_EVERY_NS = 100_000_000   # a killed run loses less than this much simulated time
CHUNK_BYTES = 4 << 20          # a batch holding this many bytes of ready payloads (images) is flushed early

# the finiteness check below multiplies by zero: an inf there is reported as a ValueError, not a warning
warnings.filterwarnings("ignore", "invalid value encountered in dot", RuntimeWarning, __name__)

# an encoder takes the times (ns) and the queued items of one channel's batch, returns their payloads
Encoder = Callable[[list, list], list]


def dumps(obj) -> bytes:
    """One message as compact JSON (UTF-8 bytes)."""
    return orjson.dumps(obj)


class InstanceEncoder:
    """An instance's protobuf messages (`instance_schema.InstanceSchema`) from rows of its logged values,
    a batch at a time: the rows become one structured array, its rows the messages' bytes."""

    def __init__(self, schema: InstanceSchema):
        self.schema = schema

    def __call__(self, times_ns: list[int], items: list[bytes]) -> list[bytes]:
        n = len(items)
        values = np.frombuffer(b"".join(items), dtype=np.float64).reshape(n, self.schema.width)
        raw, size = self.schema.encode(np.array(times_ns, dtype=np.int64), values).tobytes(), self.schema.size
        return [raw[k:k + size] for k in range(0, n * size, size)]


class _Staged(NamedTuple):
    """Messages of one channel from a chunk's blocks, with the place row-by-row delivery gives them."""
    channel: int
    t_ns: np.ndarray                # their times
    items: list                     # what the channel's encoder takes, one per message
    at_ns: np.ndarray | int         # the communication point whose delivery makes each: its time,
    at_instance: np.ndarray | int   # its instance,
    maker: int                      # who makes it there (_BY_VIEW before _BY_LOG),
    rank: int                       # and its rank among what that one makes there
    sizes: list | None              # bytes of each ready payload (`write`'s flush rule), or None


_BY_VIEW, _BY_LOG = 0, 1    # the Foxglove view is listed before the log


def row_bytes(values: np.ndarray) -> list[bytes]:
    """Each row of a 2-D float64 array as its bytes (what `values.tobytes()` of the row gives)."""
    raw, width = values.tobytes(), values.shape[1] * 8
    return [raw[k:k + width] for k in range(0, len(raw), width)] if width else [b""] * len(values)


def _ready(times_ns: list[int], items: list[bytes]) -> list[bytes]:
    """The encoder of a channel whose messages arrive encoded."""
    return items


class McapLog:
    """Observer writing an MCAP file. `components` give names, types and units of what they log."""

    def __init__(self, path: str | Path, components: Sequence, metadata: dict[str, dict[str, str]],
                 epoch_ns: int = 0, flush_every: int = 1000, flush_every_ns: int = FLUSH_EVERY_NS,
                 force: bool = False, live=None):
        self.path = Path(path)
        # the tee: a `live.LiveServer` (or None) that gets every channel and message the log gets
        self._live = live
        self._live_handles: dict[int, int] = {}
        self.partial = self.path.with_name(self.path.name + ".partial")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.epoch_ns = epoch_ns
        self.flush_every = flush_every
        self.flush_every_ns = flush_every_ns
        self.force = force
        # the .partial first (exclusive: whoever holds it owns the name), then the final name's check
        self._file = create_exclusive(self.partial, "--out")
        try:
            check_free(self.path, force)
        except BaseException:
            self._file.close()
            os.unlink(self.partial)
            raise
        self._writer = ChunkWriter(self._file, profile=PROFILE, library=f"scara-cosim {__version__}")
        # per channel id (index 0 unused): topic, encoder, messages written, and the queue (times, items)
        self._topic: list[str | None] = [None]
        self._encoder: list[Encoder | None] = [None]
        self._written: list[int] = [0]
        self._times: list[list[int]] = [[]]
        self._items: list[list] = [[]]
        self._order: list[int] = []          # the channel of every queued message, in the order they came
        self._encoded: list[tuple] = []      # batches encoded, not yet in a chunk: (channels, sequences, stamps, payloads)
        self._encoded_count = 0              # their messages (with a live server only: see `_on_values_live`)
        self._quiet: set[int] = set()        # with a live server: the queued messages (by place) it does not get
        self._ready_bytes = 0
        self._flush_at_ns = flush_every_ns
        self._live_tick: int | None = None
        self._channels = []
        self._layouts = []
        self._zeros = []
        self._schema_ids: dict[tuple[str, bytes], int] = {}   # one schema record per message type
        for comp in components:
            schema = InstanceSchema.for_component(
                getattr(comp, "model_name", comp.name), comp.logged_names, comp.logged_types,
                getattr(comp, "logged_units", [""] * len(comp.logged_names)),
                getattr(comp, "logged_descriptions", ()))
            self._channels.append(self._register(f"/{comp.name}", schema.message_name, schema.descriptor_set(),
                                                 InstanceEncoder(schema), encoding=MESSAGE_ENCODING,
                                                 metadata=schema.channel_metadata(), served=False))
            self._layouts.append(field_layout(comp.logged_names))
            self._zeros.append(np.zeros(len(comp.logged_names)))
        status_schema = {"title": "status", "type": "object",
                         "properties": {"t": {"type": "number"}, "level": {"type": "string"},
                                        "message": {"type": "string"}},
                         "required": ["t", "level", "message"], "additionalProperties": False}
        self._status = self._register(STATUS_TOPIC, "scara_cosim.Status", json.dumps(status_schema).encode(), _ready)
        self._last_status_ns = 0
        self._staged: list[tuple] = []       # a chunk's messages from blocks, not yet queued (see `on_blocks_end`)
        if live is not None:
            self.on_values = self._on_values_live
            self.on_values_block = None          # a live client gets every tick as it completes: rows
        for name, record in metadata.items():
            self.add_metadata(name, record)
        run = metadata.get("run", {})
        if "start_ns" in run:     # so that a status panel shows the run from its first moment, not only its end
            start, stop = int(run["start_ns"]), int(run.get("stop_ns", run["start_ns"]))
            name = metadata.get("scenario", {}).get("name", "")
            self.on_status(start, "info", f"run{' of ' + name if name else ''} started: to t = {stop / 1e9:.9g} s, "
                                          f"{run.get('algorithm', '?')} exchange")

    @property
    def counts(self) -> dict[str, int]:
        """Messages per topic given to the log so far (written or queued)."""
        return {topic: self._written[c] + len(self._items[c]) for c, topic in enumerate(self._topic) if topic}

    def add_topic(self, topic: str, schema_name: str, schema: bytes, encoder: Encoder | None = None,
                  live_thinned: bool = False, encoding: str = "json", metadata: dict[str, str] | None = None) -> int:
        """Register one more channel (e.g. a Foxglove topic): `encoding` "json" with a jsonschema, or
        "protobuf" with a FileDescriptorSet as `schema`; returns its handle
        for `write`. Its messages are counted in ``outcome.message_counts`` like every other topic.
        Without `encoder` a message is written as its payload; with one, `write` queues any item and
        ``encoder(times_ns, items)`` turns a batch of them into payloads when the log flushes.
        `live_thinned`: a live server serves it at its image rate, not every message (`live.LiveServer`).
        `metadata`: the channel's (e.g. its fields' units)."""
        if topic in self._topic:
            raise ValueError(f"topic {topic} is already registered")
        return self._register(topic, schema_name, schema, encoder or _ready, live_thinned, encoding, metadata)

    def _register(self, topic: str, schema_name: str, schema: bytes, encoder: Encoder,
                  live_thinned: bool = False, encoding: str = "json", metadata: dict | None = None,
                  served: bool = True) -> int:
        """A channel in the file (`encoding` "json" with a jsonschema, or "protobuf" with a
        FileDescriptorSet) and, with a live server and `served`, the same topic and schema there (the
        display stream: the instance channels, every step, go to the file only)."""
        schema_encoding = "jsonschema" if encoding == "json" else SCHEMA_ENCODING
        sid = self._schema_ids.get((schema_name, schema))
        if sid is None:
            sid = self._schema_ids[schema_name, schema] = self._writer.register_schema(
                name=schema_name, encoding=schema_encoding, data=schema)
        channel = self._writer.register_channel(topic=topic, message_encoding=encoding, schema_id=sid,
                                                metadata=metadata)
        assert channel == len(self._topic)
        for table, value in ((self._topic, topic), (self._encoder, encoder), (self._written, 0),
                             (self._times, []), (self._items, [])):
            table.append(value)
        if self._live is not None and served:
            self._live_handles[channel] = self._live.add_channel(topic, schema_name, schema, thinned=live_thinned,
                                                                 encoding=encoding)
        return channel

    def write(self, channel: int, t_ns: int, item, live: bool = True) -> None:
        """Add one message at simulation time `t_ns` to a channel from `add_topic`: its encoded payload, or
        the item its encoder takes; not `live`: into the file only (a message written late, at a time
        the live clients are past)."""
        if not live and self._live is not None:
            self._quiet.add(len(self._order))
        if self._encoder[channel] is _ready:
            self._ready_bytes += len(item)
        self._add(channel, t_ns, item)
        if self._ready_bytes >= CHUNK_BYTES:
            self._flush(t_ns)

    @property
    def live(self) -> bool:
        """Whether a live server gets the log's messages (``run --live``)."""
        return self._live is not None

    def preview(self, channel: int, t_ns: int, payload: bytes) -> None:
        """Send one message on a channel from `add_topic` to the live server only, not into the file: what
        the log can write only later (the /scene with the whole desired path), as far as it is known now."""
        if self._live is not None:
            self._live.publish(self._live_handles[channel], self.epoch_ns + t_ns, payload)

    def add_metadata(self, name: str, record: dict[str, str]) -> None:
        """One more metadata record (string values), e.g. describing topics added by another observer."""
        self._writer.add_metadata(name, {k: str(v) for k, v in record.items()})

    def _add(self, channel: int, t_ns: int, item) -> None:
        self._order.append(channel)
        self._times[channel].append(t_ns)
        self._items[channel].append(item)
        if len(self._order) + self._encoded_count >= self.flush_every or t_ns >= self._flush_at_ns:
            self._flush(t_ns)

    def _encode(self) -> None:
        """Encode the queued messages, in the order they came, and publish them to the live server."""
        order = self._order
        if not order:
            return
        self._order = []
        channels = np.array(order, dtype=np.uint16)
        stamps = np.empty(len(order), dtype=np.int64)
        sequences = np.empty(len(order), dtype=np.int64)
        payloads: list = [None] * len(self._topic)
        for c, items in enumerate(self._items):
            if not items:
                continue
            times = self._times[c]
            self._items[c], self._times[c] = [], []
            first = self._written[c]
            self._written[c] = first + len(items)
            mask = channels == c
            stamps[mask] = times
            sequences[mask] = np.arange(first, first + len(items))
            payloads[c] = iter(self._encoder[c](times, items))
        stamps += self.epoch_ns
        merged = list(map(next, map(payloads.__getitem__, order)))
        self._encoded.append((channels, sequences, stamps, merged))
        self._encoded_count += len(merged)
        if self._live is not None:
            handles, quiet = self._live_handles, self._quiet
            for k, (c, stamp, payload) in enumerate(zip(order, stamps.tolist(), merged)):
                if k not in quiet and c in handles:
                    self._live.publish(handles[c], stamp, payload)
            quiet.clear()

    def _flush(self, t_ns: int) -> None:
        """Encode what is queued, write it as one chunk and flush the file to the operating system."""
        self._encode()
        batches, self._encoded, self._encoded_count = self._encoded, [], 0
        self._ready_bytes = 0
        self._flush_at_ns = t_ns + self.flush_every_ns
        if len(batches) == 1:
            self._writer.write_chunk(*batches[0])
        elif batches:   # with a live server: one batch per tick since the last flush
            channels, sequences, stamps, payloads = zip(*batches)
            self._writer.write_chunk(np.concatenate(channels), np.concatenate(sequences), np.concatenate(stamps),
                                     [p for batch in payloads for p in batch])
        self._file.flush()   # to the OS: what a SIGKILL cannot take back

    def on_values(self, instance: int, t_ns: int, values: np.ndarray) -> None:
        # one dot product: 0 * x is 0 for every finite x and NaN for NaN and inf
        if not math.isfinite(values.dot(self._zeros[instance])):
            self._refuse(instance, t_ns, values)
        self._add(self._channels[instance], t_ns, values.tobytes())

    # -- blocks (the compiled executor's chunks; see docs/engines.md) ----------------------------
    #
    # The file must hold the messages in the order row-by-row delivery makes them. So a block's
    # messages, and those the Foxglove view stages for the same chunk, wait in `_staged` with the
    # place each would have had: the communication point (time, instance) whose `on_values` call
    # would have made it, who made it there (the view, listed before the log, or the log itself)
    # and its rank among that one's messages. `on_blocks_end` sorts them by place and queues them
    # as `_add` and `write` would have, flushing after the same messages.

    def on_values_block(self, instance: int, t_ns: np.ndarray, values: np.ndarray) -> None:
        """An instance's messages of one chunk (`runtime.protocols.BlockObserver`), staged."""
        finite = np.isfinite(values).all(axis=1)
        if not finite.all():   # the executor delivers such a chunk row by row: this is a safeguard
            k = int(np.argmin(finite))
            self._refuse(instance, int(t_ns[k]), values[k])
        times = t_ns.copy()
        self._staged.append(_Staged(self._channels[instance], times, row_bytes(values), times, instance, _BY_LOG, 0,
                                    None))

    def stage(self, channel: int, t_ns: np.ndarray, items: list, at_ns: np.ndarray, at_instance: np.ndarray,
              rank: int) -> None:
        """`write` for messages an observer listed before the log makes from a chunk's blocks: each
        message k at time ``t_ns[k]``, made where `on_values` of instance ``at_instance[k]`` at
        ``at_ns[k]`` would have made it, `rank`-th of those made there."""
        sizes = [len(item) for item in items] if self._encoder[channel] is _ready else None
        self._staged.append(_Staged(channel, t_ns, items, at_ns, at_instance, _BY_VIEW, rank, sizes))

    def on_blocks_end(self) -> None:
        """Queue the chunk's staged messages in their row-by-row order (see above)."""
        staged = [s for s in self._staged if len(s.t_ns)]
        self._staged = []
        if not staged:
            return
        counts = [len(s.t_ns) for s in staged]

        def column(field: str) -> np.ndarray:
            return np.concatenate([np.broadcast_to(np.asarray(getattr(s, field), dtype=np.int64), (n,))
                                   for s, n in zip(staged, counts)])
        order = np.lexsort([column(f) for f in ("rank", "maker", "at_instance", "at_ns")])   # last key first
        sizes = np.concatenate([np.zeros(n, dtype=np.int64) if s.sizes is None else np.asarray(s.sizes, dtype=np.int64)
                                for s, n in zip(staged, counts)])
        items = [item for s in staged for item in s.items]
        self._add_many(column("channel")[order], column("t_ns")[order], list(map(items.__getitem__, order.tolist())),
                       sizes[order])

    def _add_many(self, channels: np.ndarray, times: np.ndarray, items: list, sizes: np.ndarray) -> None:
        """Queue messages as one `_add` (or `write`, for the `sizes` bytes of ready payloads) per
        message would, flushing after the same ones: when the queue reaches `flush_every`, when a
        message's time reaches the flush time, when the ready payloads since the last flush reach
        CHUNK_BYTES."""
        pos, m = 0, len(items)
        while pos < m:
            queued = len(self._order) + self._encoded_count
            last = min(m - 1, pos + max(0, self.flush_every - queued - 1))    # by the count
            late = np.flatnonzero(times[pos:last + 1] >= self._flush_at_ns)
            if late.size:
                last = pos + int(late[0])
            full = np.flatnonzero(self._ready_bytes + np.cumsum(sizes[pos:last + 1]) >= CHUNK_BYTES)
            if full.size:
                last = pos + int(full[0])
            segment = channels[pos:last + 1]
            self._order.extend(segment.tolist())
            for c in np.unique(segment).tolist():
                where = (np.flatnonzero(segment == c) + pos).tolist()
                self._times[c].extend(times[where].tolist())
                self._items[c].extend(map(items.__getitem__, where))
            self._ready_bytes += int(sizes[pos:last + 1].sum())
            flush = (len(self._order) + self._encoded_count >= self.flush_every
                     or times[last] >= self._flush_at_ns or self._ready_bytes >= CHUNK_BYTES)
            pos = last + 1
            if flush:
                self._flush(int(times[last]))

    def _on_values_live(self, instance: int, t_ns: int, values: np.ndarray) -> None:
        """`on_values` with a live server: the completed ticks go out at a new tick, not at the next flush."""
        if t_ns != self._live_tick:
            self._live_tick = t_ns
            self._encode()
        McapLog.on_values(self, instance, t_ns, values)

    def _refuse(self, instance: int, t_ns: int, values: np.ndarray) -> None:
        bad = [k for k, p, _ in self._layouts[instance] if not np.isfinite(values[p]).all()]
        raise ValueError(f"{self._topic[self._channels[instance]]}: {', '.join(bad)} not finite at t = "
                         f"{t_ns} ns")

    def on_status(self, t_ns: int, level: str, message: str) -> None:
        # status times must not run backwards on their channel
        t_ns = max(t_ns, self._last_status_ns)
        self._last_status_ns = t_ns
        self._add(self._status, t_ns, dumps({"t": t_ns / 1e9, "level": level, "message": message}))

    def on_finish(self, result) -> None:
        """Write the outcome, finish the file, and rename it if the run completed."""
        try:
            self.on_status(result.end_ns, "info" if result.outcome == "complete" else "error",
                           f"run {result.outcome} at t = {result.end_ns / 1e9:.9g} s"
                           + (f": {result.error}" if result.error else ""))
            self._flush(result.end_ns)
            outcome = {"outcome": result.outcome, "end_ns": str(result.end_ns),
                       "error": result.error or "", "failed_instance": result.failed_instance or "",
                       "fmu_messages": json.dumps(result.messages),
                       "steps": json.dumps(result.steps), "message_counts": json.dumps(self.counts)}
            self._writer.add_metadata("outcome", outcome)
            self._writer.finish()
        finally:
            self._file.close()
        if result.outcome == "complete":
            publish(self.partial, self.path, self.force)
        self.final_path = self.path if result.outcome == "complete" else self.partial

    def abort(self) -> None:
        """Close the file without finishing it (the writer failed)."""
        try:
            self._file.close()
        except OSError:
            pass
