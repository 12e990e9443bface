"""How one channel's messages are decoded: JSON, or protobuf, into columns or back into dicts.

`ChannelCodec.of` looks at a channel's schema record, message encoding and metadata once:

- ``json`` with a ``jsonschema``: the batch decoder of `columns` (one JSON array per chunk);
- ``protobuf`` whose schema is an instance channel's block message (`instance_schema`): each run of
  a chunk's messages of one size gathered into one NumPy array and viewed as records, no loop per
  message or point; a message with other tags is decoded one by one as below. Either way a block
  becomes its points: one row per point, ``t`` in seconds, and each point's log time
  (`Columns.row_times`: the message's log time less the points' distance to its last point);
- any other ``protobuf`` schema: message by message with the protobuf library, into dicts.

A message that cannot be decoded is left out and named (as a JSON message that is not an object is),
so a damaged or foreign channel costs a problem, never an exception.
"""

from __future__ import annotations

import json

import numpy as np
from google.protobuf.unknown_fields import UnknownFieldSet

from .columns import Columns, decode_batch
from .instance_schema import InstanceSchema

__all__ = ["ChannelCodec"]


def _message_class(name: str, data: bytes):
    """The protobuf message class of `name` in a FileDescriptorSet (ValueError, KeyError or a
    protobuf error if there is none)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(data).file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def _repeated(fd) -> bool:
    # protobuf 6 and later name it is_repeated; `label` is gone from 7
    return fd.is_repeated if hasattr(fd, "is_repeated") else fd.label == fd.LABEL_REPEATED


def _as_dict(message) -> dict:
    """A decoded protobuf message's fields (every field, set or not) as plain Python values."""
    out = {}
    for fd in message.DESCRIPTOR.fields:
        value = getattr(message, fd.name)
        if fd.message_type is not None:
            value = [_as_dict(v) for v in value] if _repeated(fd) else _as_dict(value)
        elif _repeated(fd):
            value = list(value)
        out[fd.name] = value
    return out


class ChannelCodec:
    """The decoder of one channel: `schema` is what validation reads of its fields (a JSON-schema
    object, also for protobuf channels: `InstanceSchema.json_schema`), `problem` why it cannot be
    decoded at all (None if it can)."""

    def __init__(self, encoding: str, schema: dict | None = None, instance: InstanceSchema | None = None,
                 message_class=None, problem: str | None = None):
        self.encoding, self.schema, self.instance = encoding, schema, instance
        self._class = message_class
        self.problem = problem

    @classmethod
    def of(cls, schema, encoding: str, metadata: dict[str, str]) -> "ChannelCodec":
        """The codec of a channel with schema record `schema` ((name, encoding, data) or None)."""
        if encoding != "protobuf":
            return cls(encoding, _json_schema(schema))
        if schema is None or schema[1] != "protobuf":
            return cls(encoding, problem="protobuf messages without a protobuf schema")
        name, _, data = schema
        try:
            message_class = _message_class(name, data)
        except Exception as exc:     # the protobuf library raises several kinds for a bad descriptor
            return cls(encoding, problem=f"its schema {name!r} is not a usable protobuf descriptor "
                                         f"({type(exc).__name__}: {exc})")
        try:
            instance = InstanceSchema.from_channel(name, data, metadata)
        except (ValueError, KeyError, TypeError):
            instance = None          # another protobuf message: decoded one by one
        return cls(encoding, instance.json_schema() if instance else None, instance, message_class)

    @property
    def blocks(self) -> bool:
        """Whether a message holds several points (an instance channel): rows are points, not messages."""
        return self.instance is not None

    # -- decoding -------------------------------------------------------------------------------

    def decode_into(self, columns: Columns, records: bytes, where) -> list[tuple[int, str]]:
        """Add the messages of one chunk (`where`: `mcap_scan.Found`) to `columns`; returns
        [(position, why)] of those left out."""
        if self.encoding != "protobuf":
            parts = [records[s:e] for s, e in zip(where.starts.tolist(), where.ends.tolist())]
            messages, bad = decode_batch(parts, where.objects)
            columns.add(messages)
            return bad
        if self._class is None:
            return []                # undecodable: the channel's one problem says so (`of`)
        if self.instance is not None:
            return self._blocks_into(columns, records, where)
        messages, bad = self._one_by_one(records, where)
        columns.add(messages)
        return bad

    def _blocks_into(self, columns: Columns, records: bytes, where) -> list[tuple[int, str]]:
        """An instance channel's messages of one chunk, as points."""
        bad = []
        for first, end, arrays in self._runs(records, where):
            if arrays is None:
                for k in range(first, end):
                    why = self._block_one(columns, records, where, k)
                    if why:
                        bad.append((k, why))
                continue
            self._add_points(columns, arrays, where.times[first:end])
        return bad

    def _add_points(self, columns: Columns, arrays: dict[str, np.ndarray], log_times: np.ndarray) -> None:
        """Columns of m messages' points (`InstanceSchema.decode`) with the messages' log times."""
        t_ns = arrays.pop("t_ns")
        rows = len(t_ns) // len(log_times)
        ends = t_ns[rows - 1::rows]
        columns.add_points({"t": t_ns / 1e9, **arrays}, t_ns + np.repeat(log_times - ends, rows))

    def _runs(self, records: bytes, where):
        """(first, end, columns or None) for each run of consecutive messages of one size: columns if
        every message of the run is the schema's fixed form, None to decode them one by one. (A
        chunk holds a few messages of a channel: plain lists beat NumPy on so few.)"""
        starts, ends = where.starts.tolist(), where.ends.tolist()
        first = 0
        while first < len(starts):
            size = ends[first] - starts[first]
            end = first + 1
            while end < len(starts) and ends[end] - starts[end] == size:
                end += 1
            rows = self.instance.rows_of(records[starts[first]:starts[first] + 11])
            arrays = None
            if rows and self.instance.size(rows) == size:
                raw = np.frombuffer(b"".join([records[s:s + size] for s in starts[first:end]]), dtype=np.uint8)
                arrays = self.instance.decode(raw.reshape(end - first, size), rows)
            yield first, end, arrays
            first = end

    def _block_one(self, columns: Columns, records: bytes, where, k: int) -> str | None:
        """Message k of the chunk with the protobuf library, as points; why it is left out, or None."""
        out, bad = self._one_by_one(records, _One(where, k))
        if bad:
            return bad[0][1]
        m = out[0]
        t_ns = np.asarray(m.get("t_ns", []), dtype=np.int64)
        n = len(t_ns)
        arrays = {}
        for f in self.instance.fields:
            values = np.asarray(m.get(f.name, []), dtype=np.float64)
            if n == 0 or len(values) != n * f.elements:
                return f"a {self.instance.message_name} block whose {f.name} has {len(values)} values for {n} points"
            arrays[f.name] = values.reshape((n, f.length) if f.length else n)
        self._add_points(columns, {"t_ns": t_ns, **arrays}, where.times[k:k + 1])
        return None
    def messages(self, records: bytes, where):
        """The messages of one chunk as dicts (those that decode)."""
        if self.encoding != "protobuf":
            parts = [records[s:e] for s, e in zip(where.starts.tolist(), where.ends.tolist())]
            return decode_batch(parts, where.objects)[0]
        if self._class is None:
            return []
        if self.instance is None:
            return self._one_by_one(records, where)[0]
        columns = Columns()
        self._blocks_into(columns, records, where)
        columns.finish()
        if not len(columns):
            return []
        kinds = {f.name: f.kind for f in self.instance.fields}
        lists = {k: (v.astype(bool) if kinds.get(k) == "bool" else
                     v.astype(np.int64) if kinds.get(k) == "sfixed64" else v).tolist() for k, v in columns.arrays.items()}
        return [dict(zip(lists, row)) for row in zip(*lists.values())]

    def _one_by_one(self, records: bytes, where) -> tuple[list[dict], list[tuple[int, str]]]:
        out, bad = [], []
        for k, (s, e) in enumerate(zip(where.starts.tolist(), where.ends.tolist())):
            try:
                message = self._class.FromString(bytes(records[s:e]))
            except Exception as exc:     # google.protobuf.message.DecodeError, and others on garbage
                bad.append((k, f"not a {self._class.DESCRIPTOR.full_name} message ({exc or type(exc).__name__})"))
                continue
            if len(UnknownFieldSet(message)):
                bad.append((k, f"a {self._class.DESCRIPTOR.full_name} message with fields its schema does not have"))
                continue
            out.append(_as_dict(message))
        return out, bad


class _One:
    """Message k of a chunk's `mcap_scan.Found`, as a Found of its own."""

    def __init__(self, where, k: int):
        self.starts, self.ends, self.times = where.starts[k:k + 1], where.ends[k:k + 1], where.times[k:k + 1]


def _json_schema(schema) -> dict | None:
    """A jsonschema record's (name, encoding, data) as a dict; None for another encoding or bad JSON."""
    if schema is None or schema[1] != "jsonschema":
        return None
    try:
        return json.loads(schema[2])
    except ValueError:
        return None
