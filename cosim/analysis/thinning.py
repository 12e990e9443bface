"""Fewer points for drawing a long line, with no visible change: time series and x-y paths.

A time series (`decimate`) keeps the minimum and maximum of every bucket of samples: with more
buckets than the axes have pixels across, every pixel column still gets its extremes, so spikes
survive. An x-y path cannot be thinned so: the extremes of x and of y per bucket are not the points
where the path turns, and chords between them cut corners by tens of pixels where the path moves
fast. A path is simplified instead by how far it may move on the page (`simplify_path`, the
Ramer-Douglas-Peucker algorithm in output pixels): every dropped point lies within a fraction of a
pixel of the polyline drawn, which is the one bound that says the figure looks the same. (Arc-length
resampling would keep points evenly spaced, not where the path turns, and needs a second rule for
the turns; RDP keeps exactly the points that carry the shape.)
"""

from __future__ import annotations

import numpy as np

__all__ = ["decimate", "simplify_path", "thin_path", "segment_distances", "PATH_TOLERANCE_PX", "PIECE"]

PATH_TOLERANCE_PX = 0.25
"""Largest distance (output pixels) of a dropped path point from the polyline drawn: a quarter pixel
is below what antialiased drawing of a ~1 px line shows."""


def decimate(t: np.ndarray, y: np.ndarray, max_points: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """At most about `max_points` samples of (t, y), keeping the minimum and maximum of every bucket of
    samples (of each column, for a 2-D y) plus the first and last sample, in time order."""
    t, y = np.asarray(t), np.asarray(y)
    n = len(t)
    if max_points <= 0 or n <= max_points:
        return t, y
    cols = y.reshape(n, -1)
    buckets = max(1, max_points // (2 * cols.shape[1]))
    size = -(-n // buckets)
    full = n // size
    keep = [np.array([0, n - 1])]
    body = cols[:full * size].reshape(full, size, -1)
    base = (np.arange(full) * size)[:, None]
    keep += [(base + np.nanargmin(body, axis=1)).ravel(), (base + np.nanargmax(body, axis=1)).ravel()] \
        if np.isfinite(body).any() else []
    if full * size < n:
        tail = cols[full * size:]
        keep += [full * size + np.array([np.argmin(tail, axis=0), np.argmax(tail, axis=0)]).ravel()]
    idx = np.unique(np.concatenate(keep))
    return t[idx], y[idx]


def segment_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of each of `points` (n, 2) from the segment a-b (not the infinite line: a path that
    turns back beyond an end is seen)."""
    ab = b - a
    length2 = float(ab @ ab)
    if length2 == 0.0:
        return np.hypot(*(points - a).T)
    u = np.clip((points - a) @ ab / length2, 0.0, 1.0)
    return np.hypot(*(points - (a + u[:, None] * ab)).T)


def _rdp(p: np.ndarray, tolerance: float) -> np.ndarray:
    """Indices into the finite polyline `p` (n, 2) kept by Ramer-Douglas-Peucker within each piece
    of `PIECE` points: the pieces' ends, then recursively the point farthest from the chord while
    it is farther than `tolerance`.

    Which point splits a chord depends on that chord alone, not on the order chords are visited, so
    every chord of one level of the recursion is split at once (`_farthest`, a few NumPy calls per
    level instead of one per kept point). The pieces spare the first levels, each a pass over the
    whole path: a 600 s tracking path (600 000 points, about 97 000 kept) took 5.6 s one chord at a
    time, 2.3 s a level at a time from one chord, 0.6 s from pieces, keeping 1.6 % more points."""
    n = len(p)
    keep = np.zeros(n, bool)
    ends = np.unique(np.concatenate([np.arange(0, n, PIECE), [n - 1]]))
    keep[ends] = True
    a, b = ends[:-1], ends[1:]
    while len(a):        # a level at a time, not recursion: a path of 10^6 points would exceed Python's depth
        inner = b - a - 1
        a, b, inner = a[inner > 0], b[inner > 0], inner[inner > 0]
        split, dist = np.empty(len(a), np.int64), np.empty(len(a))
        batches = np.cumsum(inner) // _BATCH             # consecutive chords of about _BATCH points together
        for g in np.split(np.arange(len(a)), np.flatnonzero(np.diff(batches)) + 1) if len(a) else []:
            split[g], dist[g] = _farthest(p, a[g], b[g])
        far = dist > tolerance
        keep[split[far]] = True
        a, b = np.concatenate([a[far], split[far]]), np.concatenate([split[far], b[far]])
    return np.flatnonzero(keep)


PIECE = 1024
"""Points of a path simplified apart (`_rdp`); their ends are kept."""
_BATCH = 1 << 16
"""Points of the chords measured together (`_farthest`): at most 1 MB in each of its arrays,
beyond a piece or two."""


def _farthest(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index, distance) of the point of `p` farthest from each segment p[a]-p[b] among those
    between them (each a[i] + 1 < b[i]): the first of them at a tie, as `np.argmax` gives it."""
    inner = b - a - 1
    starts = np.cumsum(inner) - inner                  # where each chord's points begin in the flat arrays
    chord = np.repeat(np.arange(len(a)), inner)
    idx = np.arange(int(inner.sum())) - starts[chord] + a[chord] + 1
    start, ab = p[a], p[b] - p[a]
    length2 = (ab * ab).sum(axis=1)
    rel, ab_pt = p[idx] - start[chord], ab[chord]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.clip((rel * ab_pt).sum(axis=1) / length2[chord], 0.0, 1.0)
    u[length2[chord] == 0.0] = 0.0                     # a chord of length 0: the distance from its point
    d = np.hypot(rel[:, 0] - u * ab_pt[:, 0], rel[:, 1] - u * ab_pt[:, 1])
    farthest = np.maximum.reduceat(d, starts)
    hits = np.flatnonzero(d == farthest[chord])
    first = hits[np.unique(chord[hits], return_index=True)[1]]
    return idx[first], farthest


def simplify_path(points: np.ndarray, tolerance: float) -> np.ndarray:
    """The indices of `points` (n, 2, in the units of `tolerance`: pixels of the output) to draw so
    that every point left out lies within `tolerance` of the polyline through the ones kept.
    Non-finite points (where matplotlib breaks a line) are all kept; each finite run between them is
    simplified on its own."""
    p = np.asarray(points, dtype=float)
    finite = np.isfinite(p).all(axis=1)
    out = [np.flatnonzero(~finite)]
    edges = np.flatnonzero(np.diff(np.concatenate([[0], finite.astype(np.int8), [0]])))
    for start, stop in zip(edges[::2], edges[1::2]):
        out.append(start + _rdp(p[start:stop], tolerance))
    return np.unique(np.concatenate(out)).astype(int)


def thin_path(ax, points: np.ndarray, dpi: float, tolerance_px: float = PATH_TOLERANCE_PX) -> np.ndarray:
    """The rows of `points` (n, 2, data units of `ax`) to draw on `ax`, for a figure saved at `dpi`:
    every row left out lies within `tolerance_px` output pixels of the polyline through the rows
    kept. The axes' limits and aspect must be final: pixels come from the axes' own transform (after
    `apply_aspect`, which an equal-aspect axes otherwise applies only when drawn), rescaled from the
    figure's dpi to the saving one."""
    points = np.asarray(points, dtype=float)
    ax.apply_aspect()
    px = ax.transData.transform(points) * (dpi / ax.figure.dpi)
    return points[simplify_path(px, tolerance_px)]
