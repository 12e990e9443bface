"""The messages of one channel, decoded batch by batch into one NumPy column per field, kept on disk.

A batch (a chunk's messages of the channel) is decoded in one call (JSON: as one JSON array) and
its dicts are turned into columns and dropped. The columns do not stay in memory either: each
field's rows go, a block at a time, to a `Spill` (an unlinked temporary file, in TMPDIR), and
`Columns.column` reads one field back whole when it is asked for. So reading a log costs memory
for the fields in use, not for the log's length: a 600 s log decodes to about 600 MB of columns,
of which a check holds a few. A field's column is exactly what
``np.array([m[field] for m in messages], dtype=float)`` over all messages gives, or the error that
expression raises (KeyError when a message lacks the field, ValueError for a string or a ragged
array, ...), raised when the field is asked for.
"""

from __future__ import annotations

import json
import os
import tempfile
from itertools import chain

import numpy as np

try:
    from orjson import loads
except ImportError:  # pragma: no cover
    loads = json.loads

__all__ = ["Columns", "Growing", "Spill", "SpilledColumn", "decode_batch", "loads"]

_FLUSH = 1024    # dicts held before they become columns: enough to make np.array cheap per message
_BLOCK_BYTES = 256 << 10   # a column's rows held before they go to the spill: one write, few extents


def decode_batch(parts: list[bytes], objects: bool | None = None) -> tuple[list, list[tuple[int, str]]]:
    """(decoded messages, [(position, why), ...] of the parts that are not JSON objects) for one batch.
    A part that is JSON but not an object is left out too.

    One JSON array of all parts when every part looks like an object on its own ('{' ... '}': the
    caller may say so in `objects`) and the array has one dict per part; otherwise part by part, so
    that a part that is not JSON is named."""
    if objects is None:
        objects = bool(parts) and all(p[:1] == b"{" and p[-1:] == b"}" for p in parts)
    if objects:
        try:
            out = loads(b"[" + b",".join(parts) + b"]")
        except ValueError:
            out = None
        if out is not None and len(out) == len(parts) and set(map(type, out)) == {dict}:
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


def _column(values: list) -> np.ndarray:
    """np.array(values, dtype=float), the same numbers and errors, faster for the usual case: every value a
    number, or every value a list of numbers of one length (anything else goes to np.array)."""
    try:
        first = values[0]
        if type(first) is list:
            width = len(first)
            if set(map(len, values)) == {width}:
                return np.fromiter(chain.from_iterable(values), dtype=float,
                                   count=len(values) * width).reshape(len(values), width)
        else:
            return np.fromiter(values, dtype=float, count=len(values))
    except (TypeError, ValueError, OverflowError):
        pass
    return np.array(values, dtype=float)


class Growing:
    """An array filled row block by row block, its capacity doubled as needed (or set from a count the
    caller expects): a few large blocks of memory rather than thousands of small ones, which the
    C allocator could not give back once the decoded messages between them are freed."""

    def __init__(self, first: np.ndarray, capacity: int = 0):
        self.data = np.empty((max(capacity, 2 * len(first), 1024),) + first.shape[1:], dtype=first.dtype)
        self.n = 0
        self._shared = False       # `result` handed the array out: never resized in place again
        self.append(first)

    def append(self, rows: np.ndarray) -> None:
        """ValueError if the rows' shape differs from the first block's (a ragged field)."""
        if rows.shape[1:] != self.data.shape[1:]:
            raise ValueError(f"rows of shape {rows.shape[1:]} after rows of shape {self.data.shape[1:]}")
        if self._shared:           # someone holds the array: grow a copy
            self.data, self._shared = self.data[:self.n].copy(), False
        end = self.n + len(rows)
        if end > len(self.data):
            grown = np.empty((max(end, 2 * len(self.data)),) + self.data.shape[1:], dtype=self.data.dtype)
            grown[:self.n] = self.data[:self.n]
            self.data = grown
        self.data[self.n:end] = rows
        self.n = end

    def result(self) -> np.ndarray:
        """The rows filled: the first time, the spare capacity given back in place; later, a view."""
        if self._shared:
            return self.data[:self.n]
        if self.n < len(self.data):
            self.data.resize((self.n,) + self.data.shape[1:], refcheck=False)
        self._shared = True
        return self.data


class Spill:
    """Where decoded columns wait to be asked for: an unlinked temporary file (in TMPDIR; gone when the
    process ends, however it ends), written and read at explicit offsets. If no temporary file can be
    made, or it cannot be written (a full disk), the blocks from then on stay in memory instead (the
    same answers, without the saving).

    A forked copy of the process (figures are drawn in several) that spills more gets a file of its
    own: the parent's blocks stay readable to it, and neither overwrites the other's."""

    def __init__(self):
        self._pid = None
        self._file = None
        self._fd: int | None = None
        self._end = 0
        self._memory: dict[int, bytes] | None = None

    def _target(self) -> tuple[int | None, dict | None]:
        if self._pid != os.getpid():            # first write, or first write in a forked copy
            self._pid, self._end, self._memory = os.getpid(), 0, None
            try:
                self._file = tempfile.TemporaryFile(prefix="scara-cosim-columns-")
                self._fd = self._file.fileno()
            except OSError:
                self._file, self._fd, self._memory = None, None, {}
        return (None, self._memory) if self._memory is not None else (self._fd, None)

    def write(self, data: np.ndarray) -> tuple:
        """Store `data` (C-contiguous); the place to `read` it from."""
        fd, memory = self._target()
        raw = memoryview(np.ascontiguousarray(data)).cast("B")
        at = self._end
        self._end += len(raw)
        if memory is not None:
            memory[at] = bytes(raw)
            return memory, at
        done = 0
        try:
            while done < len(raw):
                done += os.pwrite(fd, raw[done:], at + done)
        except OSError:
            self._memory = memory = {}          # this block and the later ones: in memory
            memory[at] = bytes(raw)
            return memory, at
        return self._file, at

    @staticmethod
    def read(place: tuple, out: np.ndarray) -> None:
        """Fill `out` (C-contiguous) from `place`, as many bytes as it holds."""
        where, at = place
        raw = memoryview(out).cast("B")
        if isinstance(where, dict):
            raw[:] = where[at][:len(raw)]
            return
        done = 0
        while done < len(raw):
            n = os.preadv(where.fileno(), [raw[done:]], at + done)
            if n <= 0:
                raise OSError(f"the column spill file ends at {at + done} bytes")
            done += n


class SpilledColumn:
    """One field's rows, appended block by block and kept in a `Spill`; `load` reads them back whole
    (a new array each time). Rows of another shape than the first block's are a ValueError (a
    ragged field)."""

    def __init__(self, spill: Spill, first: np.ndarray):
        self._spill = spill
        self.dtype, self.shape = first.dtype, first.shape[1:]
        self._row_bytes = max(1, first.dtype.itemsize * int(np.prod(self.shape, dtype=np.int64)))
        self._extents: list[tuple[tuple | None, int]] = []     # (place in the spill, rows)
        self._pending: list[np.ndarray] = []
        self._pending_rows = 0
        self.n = 0
        self.append(first)

    def append(self, rows: np.ndarray) -> None:
        if rows.shape[1:] != self.shape:
            raise ValueError(f"rows of shape {rows.shape[1:]} after rows of shape {self.shape}")
        self._pending.append(np.asarray(rows, dtype=self.dtype))
        self._pending_rows += len(rows)
        self.n += len(rows)
        if self._pending_rows * self._row_bytes >= _BLOCK_BYTES:
            self.flush()

    def flush(self) -> None:
        if not self._pending:
            return
        block = self._pending[0] if len(self._pending) == 1 else np.concatenate(self._pending)
        place = self._spill.write(block) if block.nbytes else None    # rows of no values: nothing to keep
        self._extents.append((place, len(block)))
        self._pending, self._pending_rows = [], 0

    @property
    def nbytes(self) -> int:
        return self.n * self._row_bytes

    def truncate(self, rows: int) -> None:
        """Keep the first `rows` rows only (a later pass found damage after them)."""
        self.n = min(self.n, rows)

    def load(self) -> np.ndarray:
        """The rows, read from the spill into a new array."""
        self.flush()
        out = np.empty((self.n,) + self.shape, dtype=self.dtype)
        pos = 0
        for place, rows in self._extents:
            if pos >= self.n:
                break
            take = min(rows, self.n - pos)
            if place is not None:
                Spill.read(place, out[pos:pos + take])
            pos += take
        return out


class Columns:
    """The columns of one channel, filled batch by batch (`add`) and closed by `finish`; `expected` is
    how many messages the caller expects (a capacity, not a limit); `keep`, if given, the only fields
    to make columns of (the others are parsed, and dropped). With a `spill`, the columns are kept
    there (`SpilledColumn`), else in memory."""

    def __init__(self, expected: int = 0, keep: frozenset | None = None, spill: Spill | None = None):
        self._expected = expected
        self._spill = spill
        self.keep = keep
        self._pending: list[dict] = []
        self._parts: dict[str, Growing] = {}
        self._errors: dict[str, Exception] = {}
        self._n = 0               # messages turned into columns so far
        self._field_counts: dict[int, int] = {}
        self.first: dict | None = None
        self.arrays: dict[str, np.ndarray | SpilledColumn] = {}
        self._row_times: Growing | None = None
        self.row_times: np.ndarray | None = None   # with `add_points`: each row's log time (int64 ns)

    def add(self, messages: list) -> None:
        if messages and self.first is None:
            self.first = messages[0]
        self._pending.extend(messages)
        if len(self._pending) >= _FLUSH:
            self._flush()

    def add_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """A batch already in columns (every message has every field): {field: (n,) or (n, k) floats}."""
        n = len(next(iter(arrays.values()))) if arrays else 0
        if not n:
            return
        self._flush()
        if self.first is None:
            self.first = {k: v[0].tolist() for k, v in arrays.items()}
        self._field_counts.setdefault(len(arrays), self._n)
        self._append(list(arrays), arrays.__getitem__, n)

    def add_points(self, arrays: dict[str, np.ndarray], log_times: np.ndarray) -> None:
        """`add_arrays` of rows that are not messages (an instance channel's points), with each row's
        log time."""
        if not len(log_times):
            return
        self.add_arrays(arrays)
        if self._row_times is None:
            self._row_times = Growing(log_times, self._expected)
        else:
            self._row_times.append(log_times)

    def _flush(self) -> None:
        batch, self._pending = self._pending, []
        if not batch:
            return
        lengths = np.fromiter(map(len, batch), dtype=np.int64, count=len(batch))
        for count in np.unique(lengths):
            self._field_counts.setdefault(int(count), self._n + int(np.argmax(lengths == count)))
        self._append(list(batch[0]), lambda key: _column([m[key] for m in batch]), len(batch))

    def _append(self, fields: list, column_of, n: int) -> None:
        """n more messages whose fields are `fields` (the first message's, for a batch of dicts), each
        field's column made by `column_of(field)`; a field the earlier messages lack, or these lack, or
        whose column cannot be made, fails (its error raised when it is asked for)."""
        keys = [k for k in fields if self.keep is None or k in self.keep]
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
                column = column_of(key)
                if key in self._parts:
                    self._parts[key].append(column)
                elif self._spill is not None:
                    self._parts[key] = SpilledColumn(self._spill, column)
                else:
                    self._parts[key] = Growing(column, self._expected)
            except (KeyError, ValueError, TypeError, OverflowError) as exc:
                self._fail(key, exc)
        self._n += n

    def _fail(self, key: str, exc: Exception) -> None:
        self._errors[key] = exc
        self._parts.pop(key, None)

    def finish(self) -> None:
        """Close the columns: in memory, one array per field; spilled, the last rows written."""
        self._flush()
        for key in list(self._parts):
            part = self._parts.pop(key)
            if isinstance(part, SpilledColumn):
                part.flush()
                self.arrays[key] = part
            else:
                self.arrays[key] = part.result()
        if self._row_times is not None:
            self.row_times, self._row_times = self._row_times.result(), None

    def column(self, key: str) -> np.ndarray:
        """Field `key`'s column (read from the spill: a new array each call), or the error it has."""
        if key in self.arrays:
            found = self.arrays[key]
            return found.load() if isinstance(found, SpilledColumn) else found
        raise self._errors.get(key, KeyError(key))

    def truncate(self, rows: int) -> None:
        """Keep the first `rows` rows of every column (and of the rows' log times)."""
        for key, found in list(self.arrays.items()):
            if isinstance(found, SpilledColumn):
                found.truncate(rows)
            else:
                self.arrays[key] = found[:rows]
        if self.row_times is not None:
            self.row_times = self.row_times[:rows]

    @property
    def field_counts(self) -> dict[int, int]:
        """{number of fields: index of the first message with that many}."""
        return dict(self._field_counts)

    def __len__(self) -> int:
        return self._n + len(self._pending)
