"""The protobuf message of an instance channel: its schema, its fixed-width wire form, block coding.

An instance channel (``/plant``, ``/camera``, ...) carries one message per **block** of its
communication points: a display step's worth (`rows_per_block`: 20 points of a 1 ms instance at
the default 20 ms), so that no channel of the log goes out above the display rate (Foxglove warns
of topics above 60 Hz) while every step is kept. A message holds its points as columns: ``t_ns``
(simulation time, ns) and one field per logged variable, an indexed variable ``q[1]`` .. ``q[3]``
being one field ``q`` whose values run point after point (q[1], q[2], q[3] of the first point,
then of the next). The message's log time is its last point's. The message type is named after
the model (``scara_cosim.Plant``) and built from the component's logged variables, which come
from its ``variables.toml`` through the model description, so the schema, the C code and the
model descriptions share one source.

Every field is a packed repeated field (proto3) of fixed-width values:

    t_ns      sfixed64   tag, length, n x 8 bytes
    Real      double     tag, length, n x k x 8 bytes   (k: 1, or an indexed variable's length)
    Integer   sfixed64   tag, length, n x k x 8 bytes
    Boolean   bool       tag, length, n x k bytes (0 or 1)

So every message of n points has the same bytes per field, and messages of n points are one
NumPy structured array: `InstanceSchema.encode` writes many blocks at once, `decode` turns
messages back into columns, with no loop over messages or points. Any protobuf reader decodes
them as usual (``mcap`` with ``mcap-protobuf-support``, Foxglove, ``@mcap/core`` with
protobufjs). What the wire form cannot say, an indexed variable's length and each variable's
unit and description, goes into the channel's metadata (`channel_metadata`), which
`from_channel` reads back.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np
from google.protobuf import descriptor_pb2

from .protobuf_wire import varint

__all__ = ["Field", "InstanceSchema", "field_layout", "rows_per_block", "SCHEMA_ENCODING", "MESSAGE_ENCODING",
           "METADATA_KEY", "ROWS_KEY"]

SCHEMA_ENCODING = "protobuf"       # MCAP's names: the schema is a FileDescriptorSet,
MESSAGE_ENCODING = "protobuf"      # a message its protobuf wire form
METADATA_KEY = "scara_cosim.fields"
ROWS_KEY = "scara_cosim.block_rows"     # points per message (the last message of a run may have fewer)
_INDEXED = re.compile(r"^(.*)\[(\d+)\]$")
_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_KIND = {"Real": "double", "Float64": "double", "Float32": "double",
         "Integer": "sfixed64", "Int32": "sfixed64", "Int64": "sfixed64", "Int16": "sfixed64", "Int8": "sfixed64",
         "UInt32": "sfixed64", "UInt16": "sfixed64", "UInt8": "sfixed64", "Enumeration": "sfixed64",
         "Boolean": "bool"}
_PROTO_TYPE = {"double": descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
               "sfixed64": descriptor_pb2.FieldDescriptorProto.TYPE_SFIXED64,
               "bool": descriptor_pb2.FieldDescriptorProto.TYPE_BOOL}
_KIND_OF_PROTO = {v: k for k, v in _PROTO_TYPE.items()}
_VALUE_DTYPE = {"double": "<f8", "sfixed64": "<i8", "bool": "u1"}
_JSON_TYPE = {"double": "number", "sfixed64": "integer", "bool": "boolean"}


def field_layout(names: Sequence[str]) -> list[tuple[str, list[int], bool]]:
    """Group scalar names into message fields, in the order of their first element.

    ``q[1]``, ``q[2]``, ``q[3]`` -> ("q", [their positions, by index], True); ``t_f`` -> ("t_f", [pos], False).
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


def rows_per_block(display_step_ns: int, step_ns: int) -> int:
    """Points of an instance of step `step_ns` in one message: as many as fit in a display step, at
    least one."""
    return max(1, display_step_ns // step_ns)


@dataclass(frozen=True)
class Field:
    """One message field: its name, protobuf kind (double, sfixed64, bool), number of elements (None: a
    scalar, not repeated), the unit and description of each element, and the positions of its
    elements among the instance's logged values."""

    name: str
    kind: str
    length: int | None
    units: tuple[str, ...] = ()
    descriptions: tuple[str, ...] = ()
    positions: tuple[int, ...] = ()

    @property
    def elements(self) -> int:
        """Values per point: the indexed variable's length, or 1."""
        return self.length or 1

    def wire_prefix(self, number: int, rows: int) -> bytes:
        """The bytes before the values of `rows` points: the tag and the packed field's byte length."""
        return varint(number << 3 | 2) + varint(rows * self.elements * (1 if self.kind == "bool" else 8))


_TIME = Field("t_ns", "sfixed64", None, ("ns",), ("simulation time",))


class BlockLayout(NamedTuple):
    """A message of some number of points, as bytes: its structured dtype (each field's prefix, then
    its values), one message with the prefixes set and the values zero, the prefixes' byte offsets
    and bytes (what `InstanceSchema.well_formed` checks), and each field (``t_ns`` first) with its
    values' offset and length in bytes."""

    dtype: np.dtype
    template: np.ndarray
    prefix_at: np.ndarray
    prefix_bytes: np.ndarray
    spans: list


class InstanceSchema:
    """The message type of one instance channel (`message_name`, e.g. ``scara_cosim.Plant``) with its
    `fields` after ``t``; field numbers are 1 for ``t`` and 2, 3, ... in order."""

    def __init__(self, message_name: str, fields: Sequence[Field]):
        self.message_name = message_name
        self.fields = tuple(fields)
        self.width = sum(len(f.positions) for f in self.fields)   # logged values per row
        self._layouts: dict[int, BlockLayout] = {}

    def layout(self, rows: int) -> "BlockLayout":
        """Everything about a message of `rows` points that its size decides, worked out once."""
        if rows not in self._layouts:
            parts, prefixes = [], []
            for number, f in enumerate((_TIME,) + self.fields, start=1):
                prefix = f.wire_prefix(number, rows)
                prefixes.append((f"_{number}", prefix))
                parts.append((f"_{number}", f"V{len(prefix)}"))
                parts.append((f.name, _VALUE_DTYPE[f.kind], (rows, f.length) if f.length else (rows,)))
            dtype = np.dtype(parts)
            fields = dtype.fields      # a new mapping at every access: asked once
            template = np.zeros(1, dtype=dtype)
            for key, prefix in prefixes:
                template[key] = np.void(prefix)
            self._layouts[rows] = BlockLayout(
                dtype, template,
                np.array([fields[k][1] + j for k, prefix in prefixes for j in range(len(prefix))], dtype=np.intp),
                np.frombuffer(b"".join(prefix for _, prefix in prefixes), dtype=np.uint8),
                [(f, fields[f.name][1], fields[f.name][0].itemsize) for f in (_TIME,) + self.fields])
        return self._layouts[rows]

    def size(self, rows: int) -> int:
        """Bytes of a message of `rows` points."""
        return self.layout(rows).dtype.itemsize

    # -- from the component, from the file ------------------------------------------------------

    @classmethod
    def for_component(cls, model: str, names: Sequence[str], types: Sequence[str], units: Sequence[str],
                      descriptions: Sequence[str] = ()) -> "InstanceSchema":
        """The schema of a component's logged variables (names ``x`` or ``x[k]``, their FMI types, units
        and descriptions); ValueError for a name that is no protobuf identifier or a field whose
        elements differ in type."""
        descriptions = list(descriptions) or [""] * len(names)
        fields = []
        for key, positions, is_array in field_layout(names):
            if not _IDENTIFIER.match(key) or key == "t":
                raise ValueError(f"{model}: logged variable {key!r} cannot be a protobuf field name")
            kinds = {_KIND.get(types[p], "double") for p in positions}
            if len(kinds) != 1:
                raise ValueError(f"{model}: the elements of {key} differ in type")
            fields.append(Field(key, kinds.pop(), len(positions) if is_array else None,
                                tuple(units[p] or "" for p in positions),
                                tuple(descriptions[p] or "" for p in positions), tuple(positions)))
        return cls(f"scara_cosim.{model}", fields)

    @classmethod
    def from_channel(cls, schema_name: str, schema_data: bytes, metadata: dict[str, str]) -> "InstanceSchema":
        """The schema a channel was written with, from its schema record (a FileDescriptorSet) and its
        metadata; ValueError if the descriptor is not of this fixed-width form, or disagrees with the
        metadata."""
        fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
        package, _, name = schema_name.rpartition(".")
        message = next((m for f in fds.file if f.package == package for m in f.message_type if m.name == name), None)
        if message is None:
            raise ValueError(f"the schema has no message {schema_name}")
        info = {f["name"]: f for f in json.loads(metadata.get(METADATA_KEY, "[]"))}
        fields = []
        for number, fd in enumerate(message.field, start=1):
            if fd.number != number:
                raise ValueError(f"field {fd.name} is number {fd.number}, not {number}")
            kind = _KIND_OF_PROTO.get(fd.type)
            if kind is None or fd.label != descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED or (
                    number == 1 and (fd.name != _TIME.name or kind != _TIME.kind)):
                raise ValueError(f"field {fd.name} is not of the fixed-width block form")
            if number == 1:
                continue
            if fd.name not in info:
                raise ValueError(f"field {fd.name}: not in the channel's metadata")
            meta = info[fd.name]
            length = meta.get("length")
            if length is not None and not (isinstance(length, int) and 0 < length < 1 << 16):
                raise ValueError(f"field {fd.name}: its length in the channel's metadata is not a count")
            fields.append(Field(fd.name, kind, length, tuple(meta.get("units", ())),
                                tuple(meta.get("descriptions", ()))))
        return cls(schema_name, fields)

    # -- what the file holds --------------------------------------------------------------------

    def descriptor_set(self) -> bytes:
        """The schema record's data: a FileDescriptorSet with the one message type (proto3)."""
        package, _, name = self.message_name.rpartition(".")
        file = descriptor_pb2.FileDescriptorProto(name=f"{self.message_name}.proto", package=package,
                                                  syntax="proto3")
        message = file.message_type.add(name=name)
        for number, f in enumerate((_TIME,) + self.fields, start=1):
            message.field.add(name=f.name, number=number, type=_PROTO_TYPE[f.kind],
                              label=descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED)
        return descriptor_pb2.FileDescriptorSet(file=[file]).SerializeToString(deterministic=True)

    def channel_metadata(self, rows: int) -> dict[str, str]:
        """The channel's metadata: each field's length (indexed variables), units and descriptions,
        and the points per message (`rows`)."""
        fields = []
        for f in self.fields:
            row = {"name": f.name, "units": list(f.units), "descriptions": list(f.descriptions)}
            if f.length is not None:
                row["length"] = f.length
            fields.append(row)
        return {METADATA_KEY: json.dumps(fields, separators=(",", ":")), ROWS_KEY: str(rows)}

    def json_schema(self) -> dict:
        """The message's fields as a JSON-schema object (what validation's field checks read): arrays
        with their length, each field's unit in its description."""
        props = {"t": {"type": "number", "description": "simulation time, s (t_ns / 1e9)"}}
        for f in self.fields:
            unit = ", ".join(dict.fromkeys(u for u in f.units if u)) or "no unit"
            if f.length is None:
                props[f.name] = {"type": _JSON_TYPE[f.kind], "description": unit}
            else:
                props[f.name] = {"type": "array", "items": {"type": _JSON_TYPE[f.kind]}, "minItems": f.length,
                                 "maxItems": f.length, "description": f"{f.name}[0..{f.length - 1}], {unit}"}
        return {"title": self.message_name, "type": "object", "properties": props, "required": list(props)}

    # -- blocks ---------------------------------------------------------------------------------

    def encode(self, times_ns: np.ndarray, values: np.ndarray, rows: int) -> np.ndarray:
        """Messages of `rows` points each for times `times_ns` (int64 ns of simulation time, a multiple
        of `rows` of them) and rows of logged values (n x width float64, as the component gives them:
        Integer and Boolean values as numbers), as a structured array whose records are the messages'
        bytes. Integers are truncated toward zero, Booleans are nonzero."""
        n = len(times_ns) // rows
        out = np.repeat(self.layout(rows).template, n)
        out[_TIME.name] = np.asarray(times_ns, dtype=np.int64).reshape(n, rows)
        for f in self.fields:
            block = values[:, list(f.positions)] if f.length is not None else values[:, f.positions[0]]
            if f.kind == "sfixed64":
                block = block.astype(np.int64)
            elif f.kind == "bool":
                block = block != 0.0
            out[f.name] = block.reshape(out[f.name].shape)
        return out

    def rows_of(self, message: bytes | np.ndarray) -> int | None:
        """The points a message holds, read from its first field's prefix (None if it has no such prefix)."""
        head = bytes(message[:11])
        if head[:1] != b"\x0a":
            return None
        length, shift = 0, 0
        for k, byte in enumerate(head[1:], start=1):
            length |= (byte & 0x7F) << shift
            shift += 7
            if not byte & 0x80:
                return length // 8 if length % 8 == 0 else None
        return None

    def well_formed(self, raw: np.ndarray, rows: int) -> bool:
        """Whether every message of `raw` (m x `size(rows)` uint8) has this schema's tags and lengths."""
        layout = self.layout(rows)
        if not (raw[:, layout.prefix_at] == layout.prefix_bytes).all():
            return False
        # a bool of more than one byte is no fixed-width bool (protobuf reads any varint as true)
        return not any((raw[:, offset:offset + nbytes] > 1).any() for f, offset, nbytes in layout.spans
                       if f.kind == "bool")

    def decode(self, raw: np.ndarray, rows: int, checked: bool = False) -> dict[str, np.ndarray] | None:
        """The columns of `raw`, m messages of `rows` points as a uint8 array m x `size(rows)`: ``t_ns``
        (int64, (m * rows,)) and each field (float64, (m * rows,) or (m * rows, length)); None if any
        message's tags or lengths are not this schema's (decode such messages one by one); `checked`:
        `well_formed` said so already."""
        if not checked and not self.well_formed(raw, rows):
            return None
        m = len(raw)
        columns = {}
        for f, offset, nbytes in self.layout(rows).spans:   # each field's bytes: a slice of every message, a view
            block = raw[:, offset:offset + nbytes]
            if f.kind == "bool":
                column = block.astype(np.float64)
            else:
                column = np.ascontiguousarray(block).view("<f8" if f.kind == "double" else "<i8")
                if f.kind == "sfixed64" and f is not _TIME:
                    column = column.astype(np.float64)
            columns[f.name] = column.reshape((m * rows, f.length) if f.length else m * rows)
        return columns
