"""The MCAP log: an observer that writes every instance's variables, a chunk of ticks at a time.

One channel per instance (``/plant``, ``/camera``, ...) carrying one protobuf message per block of
its communication points (`instance_schema`: a display step's worth, every point kept, fields as
packed columns; the block's log time is its last point's), and a JSON ``/cosim/status`` channel
for warnings and the final status; other observers add channels (`add_topic`: the Foxglove view).
log_time = publish_time = simulation time in integer ns (plus `epoch_ns`, recorded in the
metadata).

One delivery shape: the log takes `protocols.Chunk` objects, whichever master runs, and the file
does not depend on how the ticks were cut into chunks. A chunk's rows are appended to each
instance's open block; every complete block is encoded (all of a chunk's blocks of an instance
in one call, `blocks`). The file's chunks are windows of `flush_every_ns` (0.1 s) of log
time from the run's start: a window is written, its messages ordered by (log time, channel)
with ties in the order they came, as soon as nothing more can fall into it, i.e. once a chunk
has reached its end (the observers that write into the log come before it: the Foxglove view).
A message that comes for a window already written (the /scene, written when the run ends) goes
with the last window.

Threads: the log has one of its own (`background`) for work that lets go of the GIL, so that it
runs on the second core while the observers' Python goes on: the Foxglove view's camera frames
(a message may be an object whose ``result()`` gives its bytes, taken when its window is written)
and the zstd compression of each file chunk, laid out here and written here in order. Every
window a chunk completes is in the file when `on_chunk` returns, as without the thread.

Live view: given a `live.LiveServer` (``run --live``), the log tees into it every channel it
registers but the instance channels (the display stream: same topic, schema name, schema and
encoding) and every message of those as it is written to the log (same bytes, same log time; the
camera image thinned, see `live`); an observer can `preview` a message the file gets only
later, at a time the clients are past (the /scene), and write that one to the file alone.

Crash safety: each window is flushed to the operating system when it is written, so a killed run
(SIGKILL, power aside) loses at most the window under way (0.1 s of simulated time) plus the
chunk it was given last (a block not yet complete is in it); ``scara-cosim recover`` turns what
is left into a finished log. The file is created exclusively as ``<path>.partial`` (never shared
with another run, never through a symlink: `files.create_exclusive`) and given its name `<path>`
only when the run completed, without replacing a file there unless `force` (`files.publish`). A
run that failed or was interrupted keeps the ``.partial`` name but is still a finished, indexed
MCAP whose metadata record ``outcome`` and last status message say what happened.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import orjson

from .. import __version__
from .blocks import BlockEncoder
from .files import check_free, create_exclusive, publish
from .instance_schema import MESSAGE_ENCODING, SCHEMA_ENCODING, InstanceSchema, field_layout
from .mcap_writer import ChunkWriter, by_channel

__all__ = ["McapLog", "field_layout", "dumps", "STATUS_TOPIC", "PROFILE", "FLUSH_EVERY_NS", "CHUNK_BYTES"]

STATUS_TOPIC = "/cosim/status"
PROFILE = "scara-cosim"
FLUSH_EVERY_NS = 100_000_000   # a killed run loses less than this much simulated time (plus a chunk)
CHUNK_BYTES = 4 << 20          # a window holding more bytes of payloads goes into several file chunks

# the finiteness check below multiplies by zero: an inf there is reported as a ValueError, not a warning
warnings.filterwarnings("ignore", "invalid value encountered in dot", RuntimeWarning, __name__)


def dumps(obj) -> bytes:
    """One message as compact JSON (UTF-8 bytes)."""
    return orjson.dumps(obj)


class _Block:
    """An instance channel's open block: the points given since its last message."""

    def __init__(self, schema: InstanceSchema, rows: int, fmu_dir=None):
        self.schema, self.rows = schema, rows
        self._encoder = BlockEncoder(schema, fmu_dir=fmu_dir)
        self.times: list[np.ndarray] = []
        self.values: list[np.ndarray] = []
        self.n = 0

    def add(self, times: np.ndarray, values: np.ndarray) -> tuple[list[int], list[bytes]]:
        """Append a chunk's points; return the messages of the blocks now complete: their log times
        (ns) and payloads. Only the points left over are copied (the chunk's arrays may be reused)."""
        if self.n:
            times, values = np.concatenate(self.times + [times]), np.concatenate(self.values + [values])
        count = len(times) - len(times) % self.rows
        out = self._encode(times, values, count, self.rows) if count else ([], [])
        self.times, self.values, self.n = [times[count:].copy()], [values[count:].copy()], len(times) - count
        return out

    def close(self) -> tuple[list[int], list[bytes]]:
        """The message of what is left (fewer points than a block), if anything: (log times, payloads)."""
        if not self.n:
            return [], []
        out = self._encode(self.times[0], self.values[0], self.n, self.n)
        self.times, self.values, self.n = [], [], 0
        return out

    def _encode(self, times: np.ndarray, values: np.ndarray, count: int, rows: int) -> tuple[list[int], list[bytes]]:
        """The messages of the first `count` points, `rows` each: log times and payloads."""
        raw = self._encoder.encode(times[:count], values[:count], rows)
        return times[rows - 1:count:rows].tolist(), [message.tobytes() for message in raw]


def _file_chunks(ready: np.ndarray, windows: np.ndarray, payloads: list) -> list[tuple]:
    """The messages `ready` (queue positions, in file order: by window first) cut into file chunks:
    one per window, a window of more than CHUNK_BYTES of payloads (the /scene, written at the end)
    cut before the message that would take it over (so a chunk stays far below what a reader
    accepts). Per chunk: its queue positions, its payloads and their sizes."""
    out = []
    for picked in np.split(ready, np.flatnonzero(np.diff(windows[ready])) + 1):
        mine = list(map(payloads.__getitem__, picked.tolist()))
        sizes = np.fromiter(map(len, mine), dtype=np.int64, count=len(mine))
        if sizes.sum() <= CHUNK_BYTES:
            out.append((picked, mine, sizes))
            continue
        start, total = 0, 0
        for k, size in enumerate(sizes.tolist()):
            if k > start and total + size > CHUNK_BYTES:
                out.append((picked[start:k], mine[start:k], sizes[start:k]))
                start, total = k, 0
            total += size
        out.append((picked[start:], mine[start:], sizes[start:]))
    return out


def _ranks(channels: np.ndarray) -> np.ndarray:
    """Each message's place among those of its channel in the array (0, 1, ... per channel)."""
    order, bounds = by_channel(channels)
    ranks = np.empty(len(channels), dtype=np.int64)
    ranks[order] = np.arange(len(channels)) - np.repeat(bounds[:-1], np.diff(bounds))
    return ranks


class McapLog:
    """Observer writing an MCAP file. `components` give names, types and units of what they log."""

    def __init__(self, path: str | Path, components: Sequence, metadata: dict[str, dict[str, str]],
                 epoch_ns: int = 0, block_rows: Sequence[int] | None = None, start_ns: int = 0,
                 flush_every_ns: int = FLUSH_EVERY_NS, force: bool = False, live=None, fmu_dir=None):
        """`block_rows`: points per message of each component's channel (`instance_schema.rows_per_block`;
        None: one each); `start_ns`: the run's start, where the first window begins; `fmu_dir`: the
        folder whose lib/ holds the compiled block encoder (`blocks`; None: the default)."""
        self.path = Path(path)
        # the tee: a `live.LiveServer` (or None) that gets every served channel and its messages
        self._live = live
        self._live_handles: dict[int, int] = {}
        self.partial = self.path.with_name(self.path.name + ".partial")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.epoch_ns = epoch_ns
        self.start_ns = start_ns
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
        self._topic: list[str | None] = [None]    # per channel id (index 0 unused)
        self._given: list[int] = [0]              # messages given, per channel
        self._sequence: list[int] = [0]           # messages written, per channel
        # the queue: messages given and not yet written, as they came
        self._q_times: list[int] = []
        self._q_channels: list[int] = []
        self._q_payloads: list[bytes] = []
        self._written_until = 0                   # windows below this index are in the file
        # a thread for work that lets go of the GIL (the camera image's PNGs, zstd): `background`
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mcap-log")
        self._schema_ids: dict[tuple[str, bytes], int] = {}   # one schema record per message type
        rows = list(block_rows) if block_rows is not None else [1] * len(components)
        self._channels, self._layouts, self._zeros, self._blocks = [], [], [], []
        for comp, n in zip(components, rows):
            schema = InstanceSchema.for_component(
                getattr(comp, "model_name", comp.name), comp.logged_names, comp.logged_types,
                getattr(comp, "logged_units", [""] * len(comp.logged_names)),
                getattr(comp, "logged_descriptions", ()))
            self._channels.append(self._register(f"/{comp.name}", schema.message_name, schema.descriptor_set(),
                                                 encoding=MESSAGE_ENCODING, metadata=schema.channel_metadata(n),
                                                 served=False))
            self._layouts.append(field_layout(comp.logged_names))
            self._zeros.append(np.zeros(len(comp.logged_names)))
            self._blocks.append(_Block(schema, n, fmu_dir))
        status_schema = {"title": "status", "type": "object",
                         "properties": {"t": {"type": "number"}, "level": {"type": "string"},
                                        "message": {"type": "string"}},
                         "required": ["t", "level", "message"], "additionalProperties": False}
        self._status = self._register(STATUS_TOPIC, "scara_cosim.Status", json.dumps(status_schema).encode())
        self._last_status_ns = 0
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
        """Messages per topic given to the log so far (written or queued; an instance's open block not)."""
        return {topic: self._given[c] for c, topic in enumerate(self._topic) if topic}

    def add_topic(self, topic: str, schema_name: str, schema: bytes, live_thinned: bool = False,
                  encoding: str = "json", metadata: dict[str, str] | None = None) -> int:
        """Register one more channel (e.g. a Foxglove topic): `encoding` "json" with a jsonschema, or
        "protobuf" with a FileDescriptorSet as `schema`; returns its handle for `write`. Its messages
        are counted in ``outcome.message_counts`` like every other topic. `live_thinned`: a live
        server serves it at its image rate, not every message (`live.LiveServer`). `metadata`: the
        channel's (e.g. its fields' units)."""
        if topic in self._topic:
            raise ValueError(f"topic {topic} is already registered")
        return self._register(topic, schema_name, schema, live_thinned, encoding, metadata)

    def _register(self, topic: str, schema_name: str, schema: bytes, live_thinned: bool = False,
                  encoding: str = "json", metadata: dict | None = None, served: bool = True) -> int:
        """A channel in the file (`encoding` "json" with a jsonschema, or "protobuf" with a
        FileDescriptorSet) and, with a live server and `served`, the same topic and schema there (the
        display stream: the instance channels go to the file only)."""
        schema_encoding = "jsonschema" if encoding == "json" else SCHEMA_ENCODING
        sid = self._schema_ids.get((schema_name, schema))
        if sid is None:
            sid = self._schema_ids[schema_name, schema] = self._writer.register_schema(
                name=schema_name, encoding=schema_encoding, data=schema)
        channel = self._writer.register_channel(topic=topic, message_encoding=encoding, schema_id=sid,
                                                metadata=metadata)
        assert channel == len(self._topic)
        self._topic.append(topic)
        self._given.append(0)
        self._sequence.append(0)
        if self._live is not None and served:
            self._live_handles[channel] = self._live.add_channel(topic, schema_name, schema, thinned=live_thinned,
                                                                 encoding=encoding)
        return channel

    def write(self, channel: int, t_ns: int, payload, live: bool = True) -> None:
        """Add one message at simulation time `t_ns` to a channel from `add_topic`: its encoded bytes,
        or an object whose ``result()`` gives them once its `background` work is done (taken when
        its window is written); a live server gets it now unless not `live` (a message written
        late, at a time the live clients are past)."""
        if live and channel in self._live_handles:
            payload = payload if payload.__class__ is bytes else payload.result()
            self._live.publish(self._live_handles[channel], self.epoch_ns + t_ns, payload)
        self._queue(channel, [t_ns], [payload])

    def window_runs(self, times_ns: np.ndarray) -> list[tuple[int, int]]:
        """The runs [a, b) of these sorted times (int64 ns) that fall into one window each."""
        windows = (np.asarray(times_ns) - self.start_ns) // self.flush_every_ns
        bounds = [0, *(np.flatnonzero(np.diff(windows)) + 1).tolist(), len(windows)]
        return [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]

    def background(self, work: Callable, *args) -> Future:
        """Run `work(*args)` in the log's thread, in the order asked; its future. For work that lets
        go of the GIL (C through ctypes), so that it overlaps the observers' Python: the caller
        writes messages whose ``result()`` waits for it."""
        return self._pool.submit(work, *args)

    def write_many(self, channel: int, times_ns: list[int], payloads: list, live: bool = True) -> None:
        """`write` of each message of a batch (times in integer ns, in order; payloads as `write` takes)."""
        if live and channel in self._live_handles:
            for t_ns, payload in zip(times_ns, payloads):
                self.write(channel, t_ns, payload)
            return
        self._queue(channel, times_ns, payloads)

    def _queue(self, channel: int, times_ns: list[int], payloads: list) -> None:
        self._q_times += times_ns
        self._q_channels += [channel] * len(times_ns)
        self._q_payloads += payloads
        self._given[channel] += len(times_ns)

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

    # -- the observer ---------------------------------------------------------------------------

    def on_chunk(self, chunk) -> None:
        """Append the chunk's points to each instance's open block (a chunk holding a value that is not
        finite is refused whole: ValueError), then write every window the chunk completed."""
        given = [(i, chunk.times[i], chunk.values[i]) for i in range(len(self._channels)) if len(chunk.times[i])]
        for i, times, values in given:
            # one dot product per point: 0 * x is 0 for every finite x and NaN for NaN and inf
            finite = np.isfinite(values.dot(self._zeros[i]))
            if not finite.all():
                k = int(np.argmin(finite))
                self._refuse(i, int(times[k]), values[k])
        for i, times, values in given:
            self.write_many(self._channels[i], *self._blocks[i].add(times, values), live=False)
        self._write_windows(chunk.last_ns)

    def _write_windows(self, horizon_ns: int | None) -> None:
        """Write, one file chunk each, the windows that end at or before `horizon_ns` (None: every
        window: the run has ended), and flush the file to the operating system."""
        if not self._q_times:
            return
        times = np.array(self._q_times, dtype=np.int64)
        channels = np.array(self._q_channels, dtype=np.int64)
        windows = np.maximum((times - self.start_ns) // self.flush_every_ns, self._written_until)
        until = (int(windows.max()) + 1 if horizon_ns is None
                 else max(self._written_until, (horizon_ns - self.start_ns) // self.flush_every_ns))
        order = np.lexsort((channels, times, windows))     # stable: ties in the order they came
        ready = order[windows[order] < until]
        if not len(ready):
            return
        payloads = self._q_payloads
        self._resolve(ready.tolist())
        done = np.zeros(len(times), dtype=bool)
        try:
            # each chunk's records, compressed in the log's thread while the next one's are laid out
            sequence = np.array(self._sequence, dtype=np.int64)
            pending = []
            for picked, mine, sizes in _file_chunks(ready, windows, payloads):
                chans = channels[picked]
                chunk = self._writer.prepare_chunk(chans, sequence[chans] + _ranks(chans),
                                                   times[picked] + self.epoch_ns, mine, sizes)
                sequence = sequence + np.bincount(chans, minlength=len(sequence))
                pending.append((picked, sequence, chunk, self._pool.submit(self._writer.compress, chunk.records)))
            for picked, sequence, chunk, data in pending:
                self._writer.write_prepared(chunk, data.result())
                self._sequence = sequence.tolist()      # written: numbered, and out of the queue
                done[picked] = True
                self._file.flush()       # to the OS: what a SIGKILL cannot take back
        finally:
            left = np.flatnonzero(~done).tolist()
            self._q_times = times[left].tolist()
            self._q_channels = channels[left].tolist()
            self._q_payloads = list(map(payloads.__getitem__, left))
            self._written_until = max(self._written_until, int(windows[done].max()) + 1 if done.any() else 0)
        self._written_until = until

    def _resolve(self, positions: list[int]) -> None:
        """Wait for the queued messages at `positions` still being made in the background. One whose
        work failed leaves the queue with every other unmade one (and the counts: the file holds
        what it says it does), and its error is raised: the log can still be finished."""
        payloads = self._q_payloads
        try:
            for k in positions:
                if payloads[k].__class__ is not bytes:
                    payloads[k] = payloads[k].result()
        except BaseException:
            keep = [k for k, p in enumerate(payloads) if p.__class__ is bytes]
            for k in set(range(len(payloads))) - set(keep):
                self._given[self._q_channels[k]] -= 1
            self._q_times = [self._q_times[k] for k in keep]
            self._q_channels = [self._q_channels[k] for k in keep]
            self._q_payloads = [payloads[k] for k in keep]
            raise

    def _refuse(self, instance: int, t_ns: int, values: np.ndarray) -> None:
        bad = [k for k, p, _ in self._layouts[instance] if not np.isfinite(values[p]).all()]
        raise ValueError(f"{self._topic[self._channels[instance]]}: {', '.join(bad)} not finite at t = "
                         f"{t_ns} ns")

    def on_status(self, t_ns: int, level: str, message: str) -> None:
        # status times must not run backwards on their channel
        t_ns = max(t_ns, self._last_status_ns)
        self._last_status_ns = t_ns
        self.write(self._status, t_ns, dumps({"t": t_ns / 1e9, "level": level, "message": message}))

    def on_finish(self, result) -> None:
        """Write the outcome, finish the file, and rename it if the run completed."""
        try:
            self.on_status(result.end_ns, "info" if result.outcome == "complete" else "error",
                           f"run {result.outcome} at t = {result.end_ns / 1e9:.9g} s"
                           + (f": {result.error}" if result.error else ""))
            for i, block in enumerate(self._blocks):
                self.write_many(self._channels[i], *block.close(), live=False)
            self._write_windows(None)
            outcome = {"outcome": result.outcome, "end_ns": str(result.end_ns),
                       "error": result.error or "", "failed_instance": result.failed_instance or "",
                       "fmu_messages": json.dumps(result.messages),
                       "steps": json.dumps(result.steps), "message_counts": json.dumps(self.counts)}
            self._writer.add_metadata("outcome", outcome)
            self._writer.finish()
        finally:
            self._pool.shutdown(wait=True)
            self._file.close()
        if result.outcome == "complete":
            publish(self.partial, self.path, self.force)
        self.final_path = self.path if result.outcome == "complete" else self.partial

    def abort(self) -> None:
        """Close the file without finishing it (the writer failed)."""
        self._pool.shutdown(wait=True)
        try:
            self._file.close()
        except OSError:
            pass
