"""The camera image for the log: what the camera reports, drawn as an 8-bit grey picture, stored as PNG.

A grey-scale industrial camera's view of the marks: tool marks are white
filled discs (255), target marks mid-grey rings (at most 128) over a black
image with a dark 80 px grid (40); where they overlap the brighter wins, so a
tool disc is never dimmed by a ring and its pixels above 128 are its own.
Discs and rings are anti-aliased by pixel coverage, so the intensity centroid
of a disc is its centre to well under a pixel. Pixel (i, j) covers
[i, i+1] x [j, j+1] in image coordinates (px, origin at the top-left corner),
the convention of the camera's features and of Foxglove's annotations, which
colour the marks on top of this image.

PNG (lossless, in ``foxglove.CompressedImage``) rather than raw pixels: a frame
is about 40 kB instead of 307 kB, which the log would otherwise compress again
at every frame (at 50 frames per second the raw image was four fifths of the
bytes the log compressed and a third of its cost). The frames differ from the background
only in the few rows under the marks, so `ImageEncoder` compresses the
background's rows once, each into a deflate segment of its own (ended by a
full flush: byte-aligned and referring to nothing before it, so segments can
be put together in any order), and per frame writes only the rows the marks
touch anew, as stored deflate blocks (the bytes as they are, `_stored`):
deflating them (zlib's level 1) made a frame about 9 kB but was most of its cost, and the log's
zstd compresses the stored rows as well (the default log 8.01 MB against 8.04)
at less CPU in all (measured side by side on whole runs, 3 pairs: the run's
process CPU 15 % lower, its wall time 10 % lower). The stream's Adler-32 is the background's, corrected by the
pixels the marks changed: A = 1 + sum(d_i), B = n + sum((n - i) d_i) mod 65521
over the n bytes d_i of the scanlines.

Two encoders give the same bytes: ``image_png.c`` (`fmu.build.build_image_encoder`
compiles it on first use, next to the tick executor; ctypes calls it without the
GIL), which `ImageEncoder.png` uses, and the NumPy code below, the readable
reference, which takes over when the C one cannot be built (no compiler, no
zlib header). A mark with a NaN or infinite coordinate draws nothing in either.
Where a frame's time goes (``benchmarks/bench_image.py``, frames like
tracking-compensated's): with the rows under the marks deflated at level 1
(about 30 kB in two to four runs of rows), zlib was 80-85 % of the C encoder's
time; stored, drawing, copying and the checksums are what is left.
"""

from __future__ import annotations

import ctypes
import functools
import math
import struct
import weakref
import zlib
from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import BuildError
from ..fmu.build import build_image_encoder

__all__ = ["ImageEncoder", "TOOL_RADIUS_PX", "TARGET_RADIUS_PX"]

TOOL_RADIUS_PX = 5.0          # filled disc
TOOL_LEVEL = 255
TARGET_RADIUS_PX = 8.0        # ring centre line
TARGET_LEVEL = 128
BATCH_FRAMES = 8              # `ImageEncoder.pngs`: frames' worst-case capacity in one C call's buffer
_RING_WIDTH_PX = 2.0
_GRID_PX = 80
_GRID_LEVEL = 40
# each mark's shape as (edge, radius, reach, peak): a disc covers edge - d of a pixel whose centre is
# d px from the mark's, a ring edge - |d - radius| (clipped to [0, 1]), times peak; no pixel further
# than reach is touched. Both encoders draw from these.
_DISC = (TOOL_RADIUS_PX + 0.5, TOOL_RADIUS_PX, TOOL_RADIUS_PX + 1, float(TOOL_LEVEL))
_RING = (_RING_WIDTH_PX / 2 + 0.5, TARGET_RADIUS_PX, TARGET_RADIUS_PX + _RING_WIDTH_PX, float(TARGET_LEVEL))


def _background(width: int, height: int) -> np.ndarray:
    img = np.zeros((height, width), dtype=np.uint8)
    img[::_GRID_PX, :] = _GRID_LEVEL
    img[:, ::_GRID_PX] = _GRID_LEVEL
    return img


def _deflate(data: bytes, level: int) -> bytes:
    """`data` as one raw deflate segment ended by a full flush (not a final block)."""
    compressor = zlib.compressobj(level, zlib.DEFLATED, -15)
    return compressor.compress(data) + compressor.flush(zlib.Z_FULL_FLUSH)


_STORED_MAX = 65535     # bytes a stored deflate block holds at most


def _stored(data: bytes) -> bytes:
    """`data` as one raw deflate segment of stored blocks, none final: each a zero head byte (the
    segment is byte-aligned), its length and the length's complement (little-endian 16 bits),
    then the bytes as they are. zlib's level 0 makes such blocks too, but cuts them where its
    output buffer ends, which differs between callers."""
    return b"".join(struct.pack("<BHH", 0, len(piece), len(piece) ^ 0xFFFF) + piece
                    for piece in (data[k:k + _STORED_MAX] for k in range(0, len(data), _STORED_MAX)))


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_ZLIB_HEADER = b"\x78\x01"                                     # deflate, 32 kB window, fastest
_FINAL_BLOCK = zlib.compressobj(1, zlib.DEFLATED, -15).flush()   # an empty last block
_ADLER = 65521


@functools.lru_cache(maxsize=4)
def _png_background(width: int, height: int) -> tuple:
    """What every frame's PNG shares, once per image size (read-only): the scanlines (a filter
    byte, 0: none, then the row's pixels); each of the background's rows as a deflate segment at
    zlib's best level, 9 (rows alike share theirs: on the grid and off it; a frame's rows under the
    marks are stored, `_stored`); the Adler-32 weights n - i of the pixels; the
    background's two Adler-32 sums; the IHDR chunk.

    One segment per row rather than per block of rows: a PNG of blocks is smaller (3.3 kB, not
    8.6), but the log's zstd finds each row's segment in the frames before it, so the file is
    smaller this way: 14.6 MB for tracking-compensated's default log against 15.2 MB (14.6 MB
    with the raw pixels of before)."""
    scanlines = np.zeros((height, width + 1), dtype=np.uint8)
    scanlines[:, 1:] = _background(width, height)
    rows = list(map(bytes, scanlines))
    alike = {row: _deflate(row, 9) for row in set(rows)}
    segments = tuple(alike[row] for row in rows)
    n = scanlines.size
    weights = (n - np.arange(n, dtype=np.int64)).reshape(scanlines.shape)[:, 1:]
    sums = (int(scanlines.sum(dtype=np.int64)), int((weights * scanlines[:, 1:]).sum()))
    scanlines.flags.writeable = weights.flags.writeable = False
    return scanlines, segments, weights, sums, _png_chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))


@functools.lru_cache(maxsize=None)
def _library(fmu_dir: Path | None = None) -> ctypes.CDLL | None:
    """image_png.c compiled into `fmu_dir`'s lib/ (`fmu.build.build_image_encoder`; None: the
    default FMU folder), once per process and folder, or None when it cannot be: no compiler, no
    zlib header. ctypes releases the GIL for each call."""
    try:
        lib = ctypes.CDLL(str(build_image_encoder(fmu_dir).path))
    except (BuildError, OSError):
        return None
    p, i64 = ctypes.c_void_p, ctypes.c_int64
    lib.image_new.argtypes, lib.image_new.restype = [i64, i64, p, p, p, p, p], p
    lib.image_free.argtypes, lib.image_free.restype = [p], None
    lib.image_capacity.argtypes, lib.image_capacity.restype = [p], i64
    lib.image_png.argtypes, lib.image_png.restype = [p, ctypes.c_char_p, i64, ctypes.c_char_p, i64, p, i64], i64
    lib.image_png_frames.argtypes, lib.image_png_frames.restype = [p, i64, p, p, p, p, p, i64, p], i64
    return lib


class _CompiledFrames:
    """One image size's encoder in C (image_png.c), over the background's scanlines and row segments."""

    @classmethod
    def open(cls, lib: ctypes.CDLL, scanlines: np.ndarray, segments: tuple) -> "_CompiledFrames | None":
        """The encoder, or None when C refuses the size (a side of 2^24 px or more) or has no memory."""
        height, stride = scanlines.shape
        offsets = np.cumsum([0, *map(len, segments)], dtype=np.int64)
        shapes = [np.array(shape, dtype=np.float64) for shape in (_DISC, _RING)]
        handle = lib.image_new(stride - 1, height, scanlines.ctypes.data, b"".join(segments), offsets.ctypes.data,
                               shapes[0].ctypes.data, shapes[1].ctypes.data)
        return cls(lib, handle) if handle else None

    def __init__(self, lib: ctypes.CDLL, handle: int):
        self._lib, self._handle = lib, handle
        self._finalizer = weakref.finalize(self, lib.image_free, handle)
        self._capacity = lib.image_capacity(handle)
        self._out = ctypes.create_string_buffer(self._capacity)
        self._out_address = ctypes.addressof(self._out)
        self._batch: np.ndarray | None = None      # `pngs`'s output buffer, made on first use

    def png(self, tool_marks, target_marks) -> bytes:
        tool = [c for cx, cy in tool_marks for c in (float(cx), float(cy))]
        target = [c for cx, cy in target_marks for c in (float(cx), float(cy))]
        size = self._lib.image_png(self._handle, struct.pack(f"{len(tool)}d", *tool), len(tool) // 2,
                                   struct.pack(f"{len(target)}d", *target), len(target) // 2,
                                   self._out_address, self._capacity)
        if size < 0:        # cannot happen: image_capacity bounds what deflate can make of every row
            raise RuntimeError("the compiled image encoder ran out of its output buffer")
        return ctypes.string_at(self._out_address, size)

    def pngs(self, frames) -> list[bytes]:
        """`png` of each (tool marks, target marks) of `frames`, as few C calls as fit a buffer of
        BATCH_FRAMES frames' capacity (usually one)."""
        if self._batch is None:
            self._batch = np.empty(BATCH_FRAMES * self._capacity, dtype=np.uint8)
        # one contiguous array a side: C reads them as plain int64 and double arrays
        counts = [np.array([len(marks) for marks in side], dtype=np.int64) for side in zip(*frames)] if frames else []
        coords = [np.array([c for marks in side for xy in marks for c in xy] or [0.0], dtype=np.float64)
                  for side in zip(*frames)] if frames else []
        starts = [np.concatenate(([0], np.cumsum(2 * n))) for n in counts]
        lengths = np.zeros(len(frames), dtype=np.int64)
        out, k = [], 0
        while k < len(frames):
            done = self._lib.image_png_frames(
                self._handle, len(frames) - k, coords[0].ctypes.data + 8 * int(starts[0][k]),
                counts[0][k:].ctypes.data, coords[1].ctypes.data + 8 * int(starts[1][k]), counts[1][k:].ctypes.data,
                self._batch.ctypes.data, self._batch.nbytes, lengths[k:].ctypes.data)
            if done <= 0:   # cannot happen: the buffer holds at least one frame's capacity
                raise RuntimeError("the compiled image encoder ran out of its output buffer")
            raw = self._batch[:int(lengths[k:k + done].sum())].tobytes()
            ends = np.cumsum(lengths[k:k + done]).tolist()
            out += [raw[a:b] for a, b in zip([0] + ends[:-1], ends)]
            k += done
        return out


class ImageEncoder:
    """Renders frames of a `width` x `height` 8-bit grey camera image and encodes them as PNG.

    `compiled`: encode in C (image_png.c) when True, in NumPy when False; None (the default): in C
    when it compiles here, else in NumPy. Both give the same bytes. One frame at a time per encoder.
    `fmu_dir`: the folder whose lib/ holds the compiled encoder (None: `fmu.build.default_fmu_dir`)."""

    format = "png"

    def __init__(self, width: int, height: int, compiled: bool | None = None, fmu_dir: Path | None = None):
        self.width, self.height = int(width), int(height)
        (self._scanlines, self._row_segments, self._weights, self._sums,
         self._ihdr) = _png_background(self.width, self.height)
        lib = _library(None if fmu_dir is None else Path(fmu_dir)) if compiled is not False else None
        if compiled and lib is None:
            raise BuildError("the compiled image encoder (cosim/record/image_png.c) could not be built")
        self._compiled = None if lib is None else _CompiledFrames.open(lib, self._scanlines, self._row_segments)
        if compiled and self._compiled is None:
            raise MemoryError(f"the compiled image encoder could not set up a {self.width} x {self.height} frame")
        self.compiled = self._compiled is not None
        self._background = self._scanlines[:, 1:]        # read-only, shared by every encoder of this size
        self._work = self._background.copy()             # the background plus this frame's marks
        self._cols = np.arange(self.width, dtype=np.float64)    # pixel indices, for the distances
        self._rows = np.arange(self.height, dtype=np.float64)

    def _patch(self, cx: float, cy: float, reach: float):
        """The pixel box (rows, cols) that a mark centred at (cx, cy) px of radius `reach` can touch,
        and each of its pixels' distance (px) from the centre to the pixel's centre."""
        x0, x1 = max(math.floor(cx - reach) - 1, 0), min(math.ceil(cx + reach) + 1, self.width)
        y0, y1 = max(math.floor(cy - reach) - 1, 0), min(math.ceil(cy + reach) + 1, self.height)
        if x0 >= x1 or y0 >= y1:
            return None
        dx = self._cols[x0:x1] + (0.5 - cx)
        dy = self._rows[y0:y1] + (0.5 - cy)
        return (y0, y1, x0, x1), np.sqrt(np.add.outer(dy * dy, dx * dx))

    def _draw(self, tool_marks, target_marks) -> list[tuple[int, int, int, int]]:
        """Draw the marks into the working frame; return the pixel boxes they changed."""
        boxes = []
        (disc_edge, _, disc_reach, disc_peak), (ring_edge, ring_radius, ring_reach, ring_peak) = _DISC, _RING
        for marks, peak, coverage, reach in (
                (tool_marks, disc_peak, lambda d: disc_edge - d, disc_reach),
                (target_marks, ring_peak, lambda d: ring_edge - np.abs(d - ring_radius), ring_reach)):
            for cx, cy in marks:
                if not (math.isfinite(cx) and math.isfinite(cy)):
                    continue            # a mark nowhere: nothing to draw
                patch = self._patch(cx, cy, reach)
                if patch is None:
                    continue
                (y0, y1, x0, x1), d = patch
                level = coverage(d)     # the share of the pixel the mark covers, clipped to [0, 1]
                np.clip(level, 0.0, 1.0, out=level)
                level *= peak
                view = self._work[y0:y1, x0:x1]
                np.maximum(view, np.rint(level, out=level).astype(np.uint8), out=view)
                boxes.append((y0, y1, x0, x1))
        return boxes

    def _restore(self, boxes) -> None:
        for y0, y1, x0, x1 in boxes:
            self._work[y0:y1, x0:x1] = self._background[y0:y1, x0:x1]

    def render(self, tool_marks: Iterable[tuple[float, float]],
               target_marks: Iterable[tuple[float, float]]) -> np.ndarray:
        """The frame (height x width uint8) with tool marks and target marks (image points, px;
        marks off the image are clipped)."""
        boxes = self._draw(tool_marks, target_marks)
        img = self._work.copy()
        self._restore(boxes)
        return img

    def png(self, tool_marks, target_marks) -> bytes:
        """The PNG file (8-bit grey) of the frame `render` draws: the background's compressed rows where
        the marks changed nothing, rows compressed anew where they did (see the module's docstring)."""
        if self._compiled is not None:
            return self._compiled.png(tool_marks, target_marks)
        return self._png(tool_marks, target_marks)

    def pngs(self, frames) -> list[bytes]:
        """`png` of each (tool marks, target marks) of `frames`: in C, one call for the batch (a thread
        encoding them takes the GIL once, not once a frame)."""
        if self._compiled is not None:
            return self._compiled.pngs(frames)
        return [self._png(tool, target) for tool, target in frames]

    def _png(self, tool_marks, target_marks) -> bytes:
        """`png` in NumPy: the reference the C encoder's bytes are tested against."""
        boxes = self._draw(tool_marks, target_marks)
        runs: list[list[int]] = []          # the rows the marks touch, as merged [first, end) runs,
        for y0, y1, x0, x1 in sorted(boxes):    # and the columns they touch there
            if runs and y0 <= runs[-1][1]:
                run = runs[-1]
                run[1:] = max(run[1], y1), min(run[2], x0), max(run[3], x1)
            else:
                runs.append([y0, y1, x0, x1])
        total, weighted = self._sums
        parts, done = [_ZLIB_HEADER], 0
        for y0, y1, x0, x1 in runs:
            scanlines = self._scanlines[y0:y1].copy()
            scanlines[:, 1:] = self._work[y0:y1]
            parts += self._row_segments[done:y0]
            parts.append(_stored(scanlines.tobytes()))
            change = self._work[y0:y1, x0:x1].astype(np.int64) - self._background[y0:y1, x0:x1]
            total += int(change.sum())
            weighted += int((self._weights[y0:y1, x0:x1] * change).sum())
            done = y1
        self._restore(boxes)
        adler = (self._scanlines.size + weighted) % _ADLER << 16 | (1 + total) % _ADLER
        parts += self._row_segments[done:]
        parts += [_FINAL_BLOCK, struct.pack(">I", adler)]
        return b"".join((_PNG_SIGNATURE, self._ihdr, _png_chunk(b"IDAT", b"".join(parts)), _png_chunk(b"IEND", b"")))
