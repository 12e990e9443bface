"""The instance channels' block messages encoded in C: `InstanceSchema.encode`'s bytes, in one call.

`InstanceSchema.encode` (NumPy) is the reference: a structured array of the messages, filled a
field at a time, a few NumPy calls per field, and a plant has a dozen fields. ``blocks.c`` fills
every message from the same template in one pass (`fmu.build.build_block_encoder` compiles it
on first use, next to the tick executor; ctypes calls it without the GIL). Both give the same
bytes (tests/test_log_encoding.py); where C cannot be built (no compiler) NumPy takes over.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import numpy as np

from ..errors import BuildError
from ..fmu.build import build_block_encoder
from .instance_schema import InstanceSchema

__all__ = ["BlockEncoder", "KINDS"]

KINDS = {"time": 0, "double": 1, "sfixed64": 2, "bool": 3}     # blocks.c's KIND_*


@functools.lru_cache(maxsize=None)
def _library(fmu_dir: Path | None = None) -> ctypes.CDLL | None:
    """blocks.c compiled into `fmu_dir`'s lib/ (None: the default FMU folder), once per process and
    folder, or None when it cannot be."""
    try:
        lib = ctypes.CDLL(str(build_block_encoder(fmu_dir).path))
    except (BuildError, OSError):
        return None
    p, i64 = ctypes.c_void_p, ctypes.c_int64
    lib.blocks_encode.argtypes = [i64, i64, p, p, i64, p, i64, i64, p, p, p, p, p]
    lib.blocks_encode.restype = None
    return lib


class _Columns:
    """One message size's value columns, as blocks.c reads them: per field element, where its
    first value goes, how far apart its points are (bytes), its column among the logged values
    and its kind."""

    def __init__(self, schema: InstanceSchema, rows: int):
        layout = schema.layout(rows)
        source, offset, stride, kind = [], [], [], []
        for number, (f, start, _) in enumerate(layout.spans):
            size = 1 if f.kind == "bool" else 8
            for j in range(f.elements):
                source.append(f.positions[j] if number else 0)
                offset.append(start + j * size)
                stride.append(f.elements * size)
                kind.append(KINDS[f.kind] if number else KINDS["time"])
        self.count = len(source)
        self._keep = [np.array(a, dtype=np.int64) for a in (source, offset, stride)] + \
            [np.array(kind, dtype=np.int32), np.ascontiguousarray(layout.template).view(np.uint8)]
        # their addresses, taken once (an array's .ctypes costs a microsecond or two each time)
        self.source, self.offset, self.stride, self.kind, self.template = (a.ctypes.data for a in self._keep)
        self.dtype = layout.dtype


class BlockEncoder:
    """Encodes one instance channel's blocks (`InstanceSchema.encode`'s messages) in C, or with the
    schema's NumPy code when `compiled` is False or C cannot be built (None, the default: C when it
    can). `fmu_dir`: the folder whose lib/ holds the compiled encoder (None: the default)."""

    def __init__(self, schema: InstanceSchema, compiled: bool | None = None, fmu_dir: Path | None = None):
        self.schema = schema
        self._lib = _library(None if fmu_dir is None else Path(fmu_dir)) if compiled is not False else None
        if compiled and self._lib is None:
            raise BuildError("the compiled block encoder (cosim/record/blocks.c) could not be built")
        self.compiled = self._lib is not None
        self._columns: dict[int, _Columns] = {}

    def encode(self, times_ns: np.ndarray, values: np.ndarray, rows: int) -> np.ndarray:
        """`InstanceSchema.encode(times_ns, values, rows)`: the messages as a structured array."""
        if self._lib is None:
            return self.schema.encode(times_ns, values, rows)
        columns = self._columns.get(rows)
        if columns is None:
            columns = self._columns[rows] = _Columns(self.schema, rows)
        times = np.ascontiguousarray(times_ns, dtype=np.int64)
        values = np.ascontiguousarray(values, dtype=np.float64)
        n = len(times) // rows
        if values.shape != (n * rows, self.schema.width) or len(times) != n * rows:
            raise ValueError(f"{self.schema.message_name}: {values.shape} values and {len(times)} times are not "
                             f"whole blocks of {rows} points of {self.schema.width} values")
        out = np.empty(n, dtype=columns.dtype)
        self._lib.blocks_encode(n, rows, times.ctypes.data, values.ctypes.data, self.schema.width,
                                columns.template, columns.dtype.itemsize, columns.count,
                                columns.source, columns.offset, columns.stride, columns.kind, out.ctypes.data)
        return out
