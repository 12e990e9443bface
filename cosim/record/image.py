"""The camera image for the log: what the camera reports, drawn as a mono8 picture.

A grey-scale industrial camera's view of the marks: tool marks are white
filled discs (255), target marks mid-grey rings (at most 128) over a black
image with a dark 80 px grid (40); where they overlap the brighter wins, so a
tool disc is never dimmed by a ring and its pixels above 128 are its own.
Discs and rings are anti-aliased by pixel coverage, so the intensity centroid
of a disc is its centre to well under a pixel. Pixel (i, j) covers
[i, i+1] x [j, j+1] in image coordinates (px, origin at the top-left corner),
the convention of the camera's features and of Foxglove's annotations, which
colour the marks on top of this image.

mono8 rather than rgb8: a frame is a third of the bytes to encode, compress
and store (at 1000 frames per second the image dominates the log's cost), and
colour adds nothing the annotations do not show. Base64 maps every 3 bytes to
4 characters independently, so `ImageEncoder` keeps the encoded background
and re-encodes only the byte runs under the marks.
"""

from __future__ import annotations

import base64
import math
from typing import Iterable

import numpy as np

__all__ = ["ImageEncoder", "TOOL_RADIUS_PX", "TARGET_RADIUS_PX"]

TOOL_RADIUS_PX = 5.0          # filled disc
TOOL_LEVEL = 255
TARGET_RADIUS_PX = 8.0        # ring centre line
TARGET_LEVEL = 128
_RING_WIDTH_PX = 2.0
_GRID_PX = 80
_GRID_LEVEL = 40


def _background(width: int, height: int) -> np.ndarray:
    img = np.zeros((height, width), dtype=np.uint8)
    img[::_GRID_PX, :] = _GRID_LEVEL
    img[:, ::_GRID_PX] = _GRID_LEVEL
    return img


class ImageEncoder:
    """Renders frames of a `width` x `height` mono8 camera image and encodes them as base64."""

    encoding = "mono8"

    def __init__(self, width: int, height: int):
        self.width, self.height = int(width), int(height)
        self.step = self.width                           # bytes per row
        self._background = _background(self.width, self.height)
        self._work = self._background.copy()             # the background plus this frame's marks
        self._encoded_background = base64.b64encode(self._background.tobytes())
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
        for marks, peak, coverage, reach in (
                (tool_marks, TOOL_LEVEL, lambda d: TOOL_RADIUS_PX + 0.5 - d, TOOL_RADIUS_PX + 1),
                (target_marks, TARGET_LEVEL, lambda d: _RING_WIDTH_PX / 2 + 0.5 - np.abs(d - TARGET_RADIUS_PX),
                 TARGET_RADIUS_PX + _RING_WIDTH_PX)):
            for cx, cy in marks:
                patch = self._patch(cx, cy, reach)
                if patch is None:
                    continue
                (y0, y1, x0, x1), d = patch
                level = coverage(d)     # the share of the pixel the mark covers, clipped to [0, 1]
                np.maximum(level, 0.0, out=level)
                np.minimum(level, 1.0, out=level)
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

    def pieces(self, tool_marks, target_marks) -> list:
        """The base64 text (ASCII) of the frame `render` draws, in pieces to be joined: the stored text of
        the background where the marks changed nothing, re-encoded text where they did."""
        boxes = self._draw(tool_marks, target_marks)
        flat = self._work.reshape(-1)
        # the bytes from each box's first to its last pixel (whole rows between: one call is cheaper
        # than one per row), widened to whole 3-byte groups of 4 base64 characters each; overlapping
        # boxes (marks close together) are merged
        spans = sorted(((y0 * self.width + x0) // 3 * 3, min(-(-((y1 - 1) * self.width + x1) // 3) * 3, flat.size))
                       for y0, y1, x0, x1 in boxes)
        merged: list[list[int]] = []
        for first, last in spans:
            if merged and first <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], last)
            else:
                merged.append([first, last])
        background = memoryview(self._encoded_background)
        out, done = [], 0
        for first, last in merged:
            out += [background[done:first // 3 * 4], base64.b64encode(flat[first:last].tobytes())]
            done = -(-last // 3) * 4
        out.append(background[done:])
        self._restore(boxes)
        return out

    def encode(self, tool_marks, target_marks) -> bytes:
        """The base64 text (ASCII) of the frame `render` draws, re-encoding only what the marks changed."""
        return b"".join(self.pieces(tool_marks, target_marks))
