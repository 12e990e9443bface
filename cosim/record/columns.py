"""JSON messages of one channel, decoded batch by batch into one NumPy column per field.

A batch (a chunk's messages of the channel) is decoded in one call, as one JSON array, and its
dicts are turned into columns and dropped, so what stays is the columns: a channel costs 8 bytes
per number it logged, however many messages it has. A field's column is exactly what
``np.array([m[field] for m in messages], dtype=float)`` over all messages gives, or the error that
expression raises (KeyError when a message lacks the field, ValueError for a string or a ragged
array, ...), raised when the field is asked for.
"""

from __future__ import annotations

import json

import numpy as np

try:
    from orjson import loads
except ImportError:  # pragma: no cover
    loads = json.loads

__all__ = ["Columns", "decode_batch", "loads"]

_FLUSH = 1024    # dicts held before they become columns: enough to make np.array cheap per message


def decode_batch(parts: list[bytes]) -> tuple[list, list[tuple[int, str]]]:
    """(decoded messages, [(position, why), ...] of the parts that are not JSON objects) for one batch.
    A part that is JSON but not an object is left out too.

    One JSON array of all parts when every part is an object on its own ('{' ... '}') and the array
    has one dict per part; otherwise part by part, so that a part that is not JSON is named."""
    if parts and all(p[:1] == b"{" and p[-1:] == b"}" for p in parts):
        try:
            out = loads(b"[" + b",".join(parts) + b"]")
        except ValueError:
            out = None
        if out is not None and len(out) == len(parts) and all(type(m) is dict for m in out):
            return out, []
    out, bad = [], []
    for k, p in enumerate(parts):
        try:
            m = loads(p)
        except ValueError as exc:
            bad.append((k, f"not JSON ({exc})"))
            continue
        if type(m) is dict:
            out.append(m)
        else:
            bad.append((k, "not a JSON object"))
    return out, bad


class Columns:
    """The columns of one channel, filled batch by batch (`add`) and closed by `finish`."""

    def __init__(self):
        self._pending: list[dict] = []
        self._parts: dict[str, list[np.ndarray]] = {}
        self._errors: dict[str, Exception] = {}
        self._n = 0               # messages turned into columns so far
        self._field_counts: dict[int, int] = {}
        self.first: dict | None = None
        self.arrays: dict[str, np.ndarray] = {}

    def add(self, messages: list) -> None:
        if messages and self.first is None:
            self.first = messages[0]
        self._pending.extend(messages)
        if len(self._pending) >= _FLUSH:
            self._flush()

    def _flush(self) -> None:
        batch, self._pending = self._pending, []
        if not batch:
            return
        lengths = np.fromiter(map(len, batch), dtype=np.int64, count=len(batch))
        for count in np.unique(lengths):
            self._field_counts.setdefault(int(count), self._n + int(np.argmax(lengths == count)))
        keys = list(batch[0])
        for key in list(self._parts):
            if key not in keys:
                self._fail(key, KeyError(key))
        for key in keys:
            if key in self._errors:
                continue
            if self._n and key not in self._parts:
                self._fail(key, KeyError(key))     # earlier messages lack it
                continue
            try:
                column = np.array([m[key] for m in batch], dtype=float)
            except (KeyError, ValueError, TypeError, OverflowError) as exc:
                self._fail(key, exc)
                continue
            self._parts.setdefault(key, []).append(column)
        self._n += len(batch)

    def _fail(self, key: str, exc: Exception) -> None:
        self._errors[key] = exc
        self._parts.pop(key, None)

    def finish(self) -> None:
        """Make the columns (one concatenation per field)."""
        self._flush()
        for key in list(self._parts):
            parts = self._parts.pop(key)       # freed field by field: the peak is one field's copy
            try:
                self.arrays[key] = parts[0] if len(parts) == 1 else np.concatenate(parts)
            except ValueError as exc:          # shapes differ between batches: a ragged field
                self._errors[key] = exc

    def column(self, key: str) -> np.ndarray:
        if key in self.arrays:
            return self.arrays[key]
        raise self._errors.get(key, KeyError(key))

    @property
    def field_counts(self) -> dict[int, int]:
        """{number of fields: index of the first message with that many}."""
        return dict(self._field_counts)

    def __len__(self) -> int:
        return self._n + len(self._pending)
