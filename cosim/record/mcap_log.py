"""The MCAP log: an observer that writes every instance's variables after each step.

One channel per instance (``/plant``, ``/camera``, ...), one JSON message per
communication point with named fields (arrays for indexed variables, so
Foxglove plots ``/plant.q[0]``), a jsonschema per channel, and a
``/cosim/status`` channel for warnings and the final status. log_time =
publish_time = simulation time in integer ns (plus `epoch_ns`, recorded in the
metadata).

Live view: given a `live.LiveServer` (``run --live``), the log tees into it every
channel it registers (same topic, schema name and JSON schema) and every message
it writes (same bytes, same log time), so a client sees what the file gets; an
observer can `preview` a message the file gets only later, at a time the clients
are past (the /scene), and write that one to the file alone.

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
import os
import re
from pathlib import Path
from typing import Sequence

import numpy as np
from mcap.writer import CompressionType, Writer

from .. import __version__
from .files import check_free, create_exclusive, publish

__all__ = ["McapLog", "field_layout", "dumps", "STATUS_TOPIC", "PROFILE", "FLUSH_EVERY_NS"]

STATUS_TOPIC = "/cosim/status"
PROFILE = "scara-cosim"
FLUSH_EVERY_NS = 100_000_000   # a killed run loses less than this much simulated time
_INDEXED = re.compile(r"^(.*)\[(\d+)\]$")
_JSON_TYPES = {"Real": "number", "Integer": "integer", "Boolean": "boolean"}

try:  # orjson is 2-3x faster; plain json is the fallback
    import orjson

    def dumps(obj) -> bytes:
        """One message as compact JSON (UTF-8 bytes)."""
        return orjson.dumps(obj)
except ImportError:  # pragma: no cover
    def dumps(obj) -> bytes:
        return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()


def field_layout(names: Sequence[str]) -> list[tuple[str, list[int], bool]]:
    """Group scalar names into message fields.

    ``q[1]``, ``q[2]``, ``q[3]`` -> ("q", [their positions], True); a scalar ``t_f`` -> ("t_f", [pos], False).
    """
    fields: dict[str, list[tuple[int, int]]] = {}
    arrays: set[str] = set()
    for pos, name in enumerate(names):
        m = _INDEXED.match(name)
        key, index = (m.group(1), int(m.group(2))) if m else (name, 0)
        if m:
            arrays.add(key)
        fields.setdefault(key, []).append((index, pos))
    return [(key, [p for _, p in sorted(items)], key in arrays) for key, items in fields.items()]


def _encoder(pos: list[int], is_array: bool, vtype: str):
    """A function taking the list of logged values to this field's JSON value."""
    cast = {"Real": None, "Integer": int, "Boolean": bool}[vtype]
    if not is_array:
        p = pos[0]
        return (lambda v: v[p]) if cast is None else (lambda v: cast(v[p]))
    if cast is None and pos == list(range(pos[0], pos[0] + len(pos))):
        a, b = pos[0], pos[0] + len(pos)
        return lambda v: v[a:b]
    return lambda v: [v[p] if cast is None else cast(v[p]) for p in pos]


def _schema(name: str, names, types, units, layout) -> dict:
    props = {"t": {"type": "number", "description": "simulation time, s"}}
    for key, positions, is_array in layout:
        jtype = _JSON_TYPES[types[positions[0]]]
        unit = ", ".join(dict.fromkeys(units[p] for p in positions if units[p])) or "no unit"
        if is_array:
            props[key] = {"type": "array", "items": {"type": jtype}, "minItems": len(positions),
                          "maxItems": len(positions), "description": f"{key}[0..{len(positions) - 1}], {unit}"}
        else:
            props[key] = {"type": jtype, "description": unit}
    return {"title": name, "type": "object", "properties": props,
            "required": list(props), "additionalProperties": False}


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
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=f"scara-cosim {__version__}")
        self._channels = []
        self._topics = []
        self._layouts = []
        self._converters = []
        self.counts: dict[str, int] = {}
        for comp in components:
            layout = field_layout(comp.logged_names)
            schema = _schema(comp.name, comp.logged_names, comp.logged_types, comp.logged_units, layout)
            sid = self._writer.register_schema(name=f"scara_cosim.{comp.name}", encoding="jsonschema",
                                               data=json.dumps(schema).encode())
            topic = f"/{comp.name}"
            self._channels.append(self._register(topic, f"scara_cosim.{comp.name}", json.dumps(schema).encode(),
                                                 sid))
            self.counts[topic] = 0
            self._layouts.append(layout)
            self._converters.append([_encoder(pos, is_array, comp.logged_types[pos[0]])
                                     for _, pos, is_array in layout])
            self._topics.append(topic)
        status_schema = {"title": "status", "type": "object",
                         "properties": {"t": {"type": "number"}, "level": {"type": "string"},
                                        "message": {"type": "string"}},
                         "required": ["t", "level", "message"], "additionalProperties": False}
        status_bytes = json.dumps(status_schema).encode()
        sid = self._writer.register_schema(name="scara_cosim.Status", encoding="jsonschema", data=status_bytes)
        self._status = self._register(STATUS_TOPIC, "scara_cosim.Status", status_bytes, sid)
        self.counts[STATUS_TOPIC] = 0
        self._since_flush = 0
        self._flushed_ns = 0
        self._last_status_ns = 0
        self._extra_topics: dict[int, str] = {}
        for name, record in metadata.items():
            self._writer.add_metadata(name, {k: str(v) for k, v in record.items()})

    def add_topic(self, topic: str, schema_name: str, schema: bytes) -> int:
        """Register one more JSON channel (e.g. a Foxglove topic) with its jsonschema; returns its handle
        for `write`. Its messages are counted in ``outcome.message_counts`` like every other topic."""
        if topic in self.counts:
            raise ValueError(f"topic {topic} is already registered")
        sid = self._writer.register_schema(name=schema_name, encoding="jsonschema", data=schema)
        channel = self._register(topic, schema_name, schema, sid)
        self.counts[topic] = 0
        self._extra_topics[channel] = topic
        return channel

    def _register(self, topic: str, schema_name: str, schema: bytes, schema_id: int) -> int:
        """A JSON channel in the file and, with a live server, the same topic and schema there."""
        channel = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=schema_id)
        if self._live is not None:
            self._live_handles[channel] = self._live.add_channel(topic, schema_name, schema)
        return channel

    def write(self, channel: int, t_ns: int, payload: bytes, live: bool = True) -> None:
        """Add one JSON-encoded message (`payload`) at simulation time `t_ns` to a channel from `add_topic`;
        not `live`: into the file only (a message written late, at a time the live clients are past)."""
        self._add(channel, self._extra_topics[channel], t_ns, payload, live)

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

    def _add(self, channel: int, topic: str, t_ns: int, payload: bytes, live: bool = True) -> None:
        stamp = self.epoch_ns + t_ns
        self._writer.add_message(channel, log_time=stamp, publish_time=stamp, data=payload,
                                 sequence=self.counts[topic])
        if self._live is not None and live:
            self._live.publish(self._live_handles[channel], stamp, payload)
        self.counts[topic] += 1
        self._since_flush += 1
        if self._since_flush >= self.flush_every or t_ns - self._flushed_ns >= self.flush_every_ns:
            self._writer.flush()
            self._file.flush()   # to the OS: what a SIGKILL cannot take back
            self._since_flush = 0
            self._flushed_ns = t_ns

    def on_values(self, instance: int, t_ns: int, values: np.ndarray) -> None:
        if not np.isfinite(values).all():
            bad = [k for k, p, _ in self._layouts[instance] if not np.isfinite(values[p]).all()]
            raise ValueError(f"{self._topics[instance]}: {', '.join(bad)} not finite at t = {t_ns} ns "
                             "(NaN is not JSON)")
        vals = values.tolist()
        msg = {"t": t_ns / 1e9}
        for (key, _, _), encode in zip(self._layouts[instance], self._converters[instance]):
            msg[key] = encode(vals)
        self._add(self._channels[instance], self._topics[instance], t_ns, dumps(msg))

    def on_status(self, t_ns: int, level: str, message: str) -> None:
        # status times must not run backwards on their channel
        t_ns = max(t_ns, self._last_status_ns)
        self._last_status_ns = t_ns
        self._add(self._status, STATUS_TOPIC, t_ns,
                  dumps({"t": t_ns / 1e9, "level": level, "message": message}))

    def on_finish(self, result) -> None:
        """Write the outcome, finish the file, and rename it if the run completed."""
        try:
            self.on_status(result.end_ns, "info" if result.outcome == "complete" else "error",
                           f"run {result.outcome} at t = {result.end_ns / 1e9:.9g} s"
                           + (f": {result.error}" if result.error else ""))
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
