"""Protobuf messages written by hand: fields as bytes, and templates of one message shape filled a batch at a time.

A display topic writes many messages that differ only in a few numbers and their timestamp. Building
protobuf objects costs microseconds per message (tens for a /tf with seven transforms); here a
message is laid out once as pieces, constant bytes and named `Hole`s of fixed width, and a `Template`
of it is one NumPy structured array per batch: the constants broadcast, the holes filled from
columns, each row one message's bytes.

The bytes follow proto3 as the protobuf library writes them (field order as given, minimal varints,
packed repeated numbers), except that a hole is always written, also when its value is the default
(a zero double): proto3 readers take an explicitly written default like an absent one. Constant
fields at their default are left out, as the library does.

The one field of variable width is a ``google.protobuf.Timestamp`` (two varints): `stamp` encodes
one (its parts cached: display times repeat their nanoseconds), and a message with a timestamp hole is laid out once per timestamp width
(`StampedTemplate`), so a batch is filled in as many groups as it has widths (at most a few).
"""

from __future__ import annotations

import struct
from functools import lru_cache
from operator import itemgetter
from typing import Callable, Iterable, NamedTuple, Sequence, Union

import numpy as np

__all__ = ["Hole", "varint", "double", "doubles", "integer", "fixed32", "boolean", "string", "data", "message",
           "width", "joined", "Template", "StampedTemplate", "stamp"]

NS_PER_S = 1_000_000_000
_VARINT, _I64, _LEN, _I32 = 0, 1, 2, 5


class Hole(NamedTuple):
    """A place in a message filled per message: a NumPy dtype of fixed width (``<f8`` a double,
    ``(6,)<f8`` six packed doubles, ``V5`` five raw bytes)."""

    name: str
    dtype: str

    @property
    def width(self) -> int:
        return np.dtype(self.dtype).itemsize


Piece = Union[bytes, Hole]


def varint(n: int) -> bytes:
    """A non-negative integer as a protobuf varint (negative ones as their 64-bit two's complement)."""
    n &= (1 << 64) - 1
    out = bytearray()
    while True:
        low, n = n & 0x7F, n >> 7
        out.append(low | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _key(number: int, wire: int) -> bytes:
    return varint(number << 3 | wire)


def width(pieces: Sequence[Piece]) -> int:
    """Bytes the pieces take on the wire."""
    return sum(p.width if isinstance(p, Hole) else len(p) for p in pieces)


def double(number: int, value: float | Hole) -> list[Piece]:
    """A ``double`` field: a constant (left out when +0.0) or a hole of dtype ``<f8``."""
    if isinstance(value, Hole):
        return [_key(number, _I64), value]
    raw = struct.pack("<d", value)
    return [] if raw == bytes(8) else [_key(number, _I64) + raw]


def doubles(number: int, values: Sequence[float] | Hole) -> list[Piece]:
    """A ``repeated double`` field, packed: constants (left out when empty) or a hole ``(n,)<f8``."""
    if isinstance(values, Hole):
        return [_key(number, _LEN) + varint(values.width), values]
    if not len(values):
        return []
    raw = struct.pack(f"<{len(values)}d", *values)
    return [_key(number, _LEN) + varint(len(raw)) + raw]


def integer(number: int, value: int) -> list[Piece]:
    """A varint field (``int32``, ``int64``, ``uint32``, an enum), left out when 0."""
    return [_key(number, _VARINT) + varint(value)] if value else []


def fixed32(number: int, value: int) -> list[Piece]:
    """A ``fixed32`` field, left out when 0."""
    return [_key(number, _I32) + struct.pack("<I", value)] if value else []


def boolean(number: int, value: bool) -> list[Piece]:
    return [_key(number, _VARINT) + b"\x01"] if value else []


def data(number: int, value: bytes | Hole) -> list[Piece]:
    """A ``bytes`` field: a constant (left out when empty) or a hole ``V<width>``."""
    if isinstance(value, Hole):
        return [_key(number, _LEN) + varint(value.width), value]
    return [_key(number, _LEN) + varint(len(value)) + value] if value else []


def string(number: int, text: str | Hole) -> list[Piece]:
    """A ``string`` field: a constant (left out when empty) or a hole of its UTF-8 bytes ``V<width>``."""
    return data(number, text if isinstance(text, Hole) else text.encode())


def message(number: int, pieces: Sequence[Piece]) -> list[Piece]:
    """A message field (written also when empty: its presence says it is set)."""
    return [_key(number, _LEN) + varint(width(pieces)), *pieces]


def joined(pieces: Iterable[Piece]) -> bytes:
    """The bytes of pieces without holes."""
    out = b"".join(p for p in pieces if not isinstance(p, Hole))
    assert not any(isinstance(p, Hole) for p in pieces)
    return out


class Template:
    """One message shape with named holes, filled many messages at a time; a name may stand in several
    places (filled with the same value).

    A large batch is one uint8 array, n rows of the prototype message, and each hole's bytes are put
    in place with one scatter per name: a handful of NumPy calls whatever the number of holes. A small
    one (fewer than `NUMPY_FROM` messages, where those calls cost more than they save) is packed
    message by message with one `struct` call each."""

    NUMPY_FROM = 16

    def __init__(self, pieces: Sequence[Piece]):
        proto, places = bytearray(), {}
        # the struct form: its format, and per argument either a constant's index in `_constants` or a
        # slot's (a hole, or one double of a packed hole) after them
        fmt, constants, args, slots = ["<"], [], [], []
        for p in pieces:
            if isinstance(p, Hole):
                if p.width:
                    places.setdefault(p.name, (p.dtype, []))[1].append(len(proto))
                    assert places[p.name][0] == p.dtype, f"hole {p.name} has two dtypes"
                    proto += bytes(p.width)
                    dtype = np.dtype(p.dtype)
                    count = dtype.itemsize // 8 if dtype.base == np.float64 else 0
                    fmt.append(f"{count}d" if count else f"{dtype.itemsize}s")
                    index = list(places).index(p.name)
                    for j in range(max(count, 1)):
                        args.append(("slot", len(slots)))
                        slots.append((index, j if dtype.shape else -1))
            elif p:
                proto += p
                fmt.append(f"{len(p)}s")
                args.append(("constant", len(constants)))
                constants.append(bytes(p))
        self._struct = struct.Struct("".join(fmt))
        assert self._struct.size == len(proto)
        self._constants, self._slots = tuple(constants), slots
        order = [k if kind == "constant" else len(constants) + k for kind, k in args]
        getter = itemgetter(*order) if order else (lambda _: ())
        self._arguments = getter if len(order) != 1 else (lambda row: (getter(row),))
        self.size = len(proto)
        self.names = tuple(places)
        self._places = list(places.values())
        self._prototype = np.frombuffer(bytes(proto), dtype=np.uint8)
        # the doubles that stand in one place each go in with one scatter; every other hole by name:
        # its dtype and the byte positions it fills (places x width)
        single = [name for name, (dtype, starts) in places.items() if dtype == "<f8" and len(starts) == 1]
        self._doubles = (single, (np.array([places[name][1][0] for name in single])[:, None] + np.arange(8)
                                  ).reshape(-1))
        self._holes = [(name, np.dtype(dtype), (np.array(starts)[:, None] + np.arange(np.dtype(dtype).itemsize)
                                                 ).reshape(-1), len(starts))
                       for name, (dtype, starts) in places.items() if name not in single]

    def fill(self, n: int, columns) -> list[bytes]:
        """`n` messages; ``columns[name]`` holds the values of hole `name` (n of them, of its dtype; also
        as a list: of floats, of lists of floats for a packed hole, of bytes for a raw one)."""
        if n < self.NUMPY_FROM:
            return self._packed(n, columns)
        out = np.broadcast_to(self._prototype, (n, self.size)).copy()
        names, where = self._doubles
        if names:
            values = np.empty((n, len(names)), dtype=np.float64)
            for k, name in enumerate(names):
                values[:, k] = columns[name]
            out[:, where] = values.view(np.uint8)
        for name, dtype, where, count in self._holes:
            if isinstance(columns[name], list) and dtype.base.kind == "V":     # raw bytes
                raw = np.frombuffer(b"".join(columns[name]), dtype=np.uint8).reshape(n, dtype.itemsize)
            else:
                raw = np.ascontiguousarray(columns[name], dtype=dtype.base).view(np.uint8).reshape(n, dtype.itemsize)
            out[:, where] = raw if count == 1 else np.tile(raw, count)
        raw, size = out.tobytes(), self.size
        return [raw[k:k + size] for k in range(0, n * size, size)]

    def _packed(self, n: int, columns) -> list[bytes]:
        return list(map(self._pack, self._rows(n, columns)))

    def _rows(self, n: int, columns) -> list[tuple]:
        """Each message's hole values in the order of the struct's slots."""
        values = []
        for name, (dtype, _) in zip(self.names, self._places):
            column = columns[name]
            if dtype[0] == "V":
                column = column if isinstance(column, list) else \
                    [raw.tobytes() for raw in np.asarray(column).reshape(-1)]
            elif not isinstance(column, list):
                column = np.asarray(column, dtype=np.float64).tolist()
            values.append(column)
        per_slot = [values[index] if j < 0 else [v[j] for v in values[index]] for index, j in self._slots]
        return list(zip(*per_slot)) if per_slot else [()] * n

    def _pack(self, row: tuple) -> bytes:
        return self._struct.pack(*self._arguments(self._constants + row))


@lru_cache(maxsize=1 << 16)
def _stamp_part(key: int, value: int) -> bytes:
    return _key(key, _VARINT) + varint(value) if value else b""


def stamp(t_ns: int) -> bytes:
    """The body of a ``google.protobuf.Timestamp`` (seconds, nanos) for a time >= 0 in integer ns."""
    sec, nsec = divmod(int(t_ns), NS_PER_S)
    if sec < 0:
        raise ValueError(f"a time before 0 cannot be a Foxglove timestamp: {t_ns} ns")
    return _stamp_part(1, sec) + _stamp_part(2, nsec)     # display times repeat their nanos: cached


class StampedTemplate:
    """A message shape with a timestamp hole (``stamp``, any number of places) among fixed-width holes:
    `layout(stamp_hole)` gives its pieces for a timestamp hole of a given width; laid out once per width."""

    def __init__(self, layout: Callable[[Hole], Sequence[Piece]]):
        self._layout = layout
        self._templates: dict[int, Template] = {}

    def template(self, stamp_width: int) -> Template:
        t = self._templates.get(stamp_width)
        if t is None:
            t = self._templates[stamp_width] = Template(self._layout(Hole("stamp", f"V{stamp_width}")))
        return t

    def fill(self, times_ns, columns) -> list[bytes]:
        """One message per time (integer ns); ``columns[name]`` as for `Template.fill`, in time order."""
        raw = [stamp(t) for t in times_ns]
        widths = set(map(len, raw))
        if len(widths) == 1:
            return self.template(widths.pop()).fill(len(raw), {**columns, "stamp": raw})
        if len(raw) < Template.NUMPY_FROM and 0 not in widths:
            # a small batch: the holes come in the same order whatever the timestamp's width, so each
            # message is packed by its width's struct from one set of rows
            rows = self.template(len(raw[0]))._rows(len(raw), {**columns, "stamp": raw})
            return [self.template(len(s))._pack(row) for s, row in zip(raw, rows)]
        out: list = [None] * len(raw)
        small = len(raw) < Template.NUMPY_FROM      # then the columns are taken apart in Python, else with NumPy
        lengths = list(map(len, raw)) if small else np.fromiter(map(len, raw), dtype=np.int64, count=len(raw))
        numeric = {} if small else {name: np.asarray(column) for name, column in columns.items()
                                    if not (isinstance(column, list) and column and isinstance(column[0], bytes))}
        for w in sorted(widths):
            where = [k for k, n in enumerate(lengths) if n == w] if small else np.flatnonzero(lengths == w)
            template = self.template(w)
            part = {}
            for name in template.names:
                if name in numeric:
                    part[name] = numeric[name][where]
                elif name != "stamp":
                    column = columns[name]
                    part[name] = [column[k] for k in where] if isinstance(column, list) else \
                        np.asarray(column)[where]
            where = list(where) if small else where.tolist()
            part["stamp"] = [raw[k] for k in where]
            for k, payload in zip(where, template.fill(len(where), part)):
                out[k] = payload
        return out
