"""The camera image's cost a frame: the C encoder against the NumPy one, side by side in one run.

    PYTHONPATH=. python benchmarks/bench_image.py [--frames 629] [--repeat 7] [--runs 3 --stop 4]

The frames are those of a servo like tracking-compensated's at 50 fps (640 x 480, two tool marks and
two target marks 52 px apart, the target closing in on the tool): apart, the four marks touch four
runs of rows; met, two. Each repetition encodes every frame with each of, interleaved so that machine
drift hits all alike:
  numpy   ImageEncoder(compiled=False).png, the reference
  c       ImageEncoder(compiled=True).png, what a run uses
  empty   the C encoder with no marks: the call, the background's segments, the CRC, the copy out
  deflate zlib level 1 of just the rows under the marks, one compressobj a run of rows (Python's
          zlib, so with its call overhead): what the encoders did with them before they stored
          them as they are
  rle, stored  the same rows with zlib's run-length strategy, or stored by zlib (level 0), with
          what each makes of them
Prints the median over repetitions of each one's mean time a frame, the median of the per-repetition
ratios numpy / c, and what a simulated second of frames costs at 50 fps.

--runs N: then whole tracking-compensated runs (--stop simulated seconds, default log), N times
interleaved: without the image (log.image=false), with it in C, with it in NumPy (ImageEncoder.png
set to the NumPy reference for that run); the image's cost a frame is the run's extra time over
the one without the image, divided by its frames.
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

from cosim.record.image import ImageEncoder, TARGET_RADIUS_PX
from cosim.run import RunOptions, run_scenario
from cosim.system.scenario import load_scenario

WIDTH, HEIGHT, FPS = 640, 480, 50
SECOND_MARK = (9.0, -51.5)        # px: the second mark from the first, as tracking-compensated's camera sees it


def frames(n: int) -> list[tuple[list, list]]:
    """n frames' (tool marks, target marks): the target circles the image's middle, the tool starts
    200 px off it and closes in, the error shrinking to 0.5 px by the end."""
    out = []
    for k in range(n):
        t = k / max(n - 1, 1)
        tx, ty = 320 + 40 * math.cos(4 * t), 170 + 30 * math.sin(4 * t)
        error = 200 * math.exp(-6 * t) + 0.5
        px, py = tx - error * 0.9, ty + error * 0.3
        out.append(([(px, py), (px + SECOND_MARK[0], py + SECOND_MARK[1])],
                    [(tx, ty), (tx + SECOND_MARK[0], ty + SECOND_MARK[1])]))
    return out


def touched_rows(tool, target) -> list[tuple[int, int]]:
    """The [first, end) runs of rows the encoders compress anew (their boxes: a mark's reach plus one
    pixel, the same rule as ImageEncoder._patch)."""
    rows = np.zeros(HEIGHT, bool)
    for marks, reach in ((tool, 6.0), (target, TARGET_RADIUS_PX + 2.0)):
        for _, cy in marks:
            y0, y1 = max(math.floor(cy - reach) - 1, 0), min(math.ceil(cy + reach) + 1, HEIGHT)
            rows[y0:max(y0, y1)] = True
    edges = np.flatnonzero(np.diff(np.concatenate([[0], rows.astype(int), [0]])))
    return list(zip(edges[::2], edges[1::2]))


def _deflate_cost(rows, level, strategy=zlib.Z_DEFAULT_STRATEGY):
    def run():
        for data in rows:
            z = zlib.compressobj(level, zlib.DEFLATED, -15, 8, strategy)
            z.compress(data)
            z.flush(zlib.Z_FULL_FLUSH)
    return run


def frame_costs(n_frames: int, repeat: int) -> None:
    numpy_, c = ImageEncoder(WIDTH, HEIGHT, compiled=False), ImageEncoder(WIDTH, HEIGHT, compiled=True)
    marks = frames(n_frames)
    for tool, target in marks:
        assert numpy_.png(tool, target) == c.png(tool, target)
    rows = []                           # the scanlines (filter byte 0, pixels) of each run of touched rows
    for m in marks:
        scanlines = np.pad(c.render(*m), ((0, 0), (1, 0)))
        rows += [scanlines[y0:y1].tobytes() for y0, y1 in touched_rows(*m)]
    runs_per_frame = [len(touched_rows(*m)) for m in marks]
    cases = {"numpy": lambda: [numpy_.png(*m) for m in marks], "c": lambda: [c.png(*m) for m in marks],
             "empty": lambda: [c.png([], []) for _ in marks], "deflate": _deflate_cost(rows, 1),
             "rle": _deflate_cost(rows, 1, zlib.Z_RLE), "stored": _deflate_cost(rows, 0)}
    # bytes the touched rows become: the frame is the background's other rows plus these
    def size(data, level, strategy):
        z = zlib.compressobj(level, zlib.DEFLATED, -15, 8, strategy)
        return len(z.compress(data) + z.flush(zlib.Z_FULL_FLUSH))
    made = {name: sum(size(r, level, strategy) for r in rows)
            for name, level, strategy in (("deflate", 1, 0), ("rle", 1, zlib.Z_RLE), ("stored", 0, 0))}
    per_frame = {k: [] for k in cases}
    for _ in range(repeat):
        for name, run in cases.items():
            start = time.perf_counter()
            run()
            per_frame[name].append((time.perf_counter() - start) / len(marks))
    med = {k: statistics.median(v) for k, v in per_frame.items()}
    ratio = statistics.median(a / b for a, b in zip(per_frame["numpy"], per_frame["c"]))
    share = statistics.median(a / b for a, b in zip(per_frame["deflate"], per_frame["c"]))
    print(f"{len(marks)} frames of {WIDTH} x {HEIGHT}, 4 marks, {sum(map(len, rows)) / len(marks) / 1e3:.1f} kB of "
          f"rows under the marks a frame in {statistics.mean(runs_per_frame):.1f} runs; median of {repeat} repetitions")
    for name in cases:
        size = f"   rows to {made[name] / len(marks) / 1e3:5.1f} kB" if name in made else ""
        print(f"  {name:8s} {med[name] * 1e6:8.1f} us a frame   {med[name] * FPS * 1e3:6.2f} ms a simulated second"
              + size)
    print(f"  numpy / c: x{ratio:.1f}   deflate / c: {share:.0%}")


def run_costs(repeat: int, stop: float) -> None:
    reference = ImageEncoder.png
    cases = {"no image": (["log.image=false"], reference), "c": ([], reference), "numpy": ([], ImageEncoder._png)}
    times = {k: [] for k in cases}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeat):
            for name, (extra, png) in cases.items():
                scenario = load_scenario("tracking-compensated", [f"stop_time={stop}", *extra])
                ImageEncoder.png = png
                try:
                    summary = run_scenario(scenario, RunOptions(output=Path(tmp) / "run.mcap", force=True))
                finally:
                    ImageEncoder.png = reference
                times[name].append(summary.wall_time_s)
    n_frames = round(stop * FPS) + 1
    extra = {k: [(t - base) / n_frames for t, base in zip(times[k], times["no image"])] for k in ("c", "numpy")}
    print(f"tracking-compensated, {stop} s simulated ({n_frames} frames), median of {repeat} interleaved runs")
    print(f"  no image {statistics.median(times['no image']):7.3f} s")
    for k in ("c", "numpy"):
        print(f"  {k:8s} {statistics.median(times[k]):7.3f} s   image {statistics.median(extra[k]) * 1e6:6.1f} us a frame")
    print(f"  run numpy / run c: x{statistics.median(a / b for a, b in zip(times['numpy'], times['c'])):.2f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=629, help="frames a repetition (629: 12.57 s at 50 fps)")
    p.add_argument("--repeat", type=int, default=7)
    p.add_argument("--runs", type=int, default=0, help="whole runs of each case (0: none)")
    p.add_argument("--stop", type=float, default=4.0, help="simulated seconds a whole run")
    args = p.parse_args()
    frame_costs(args.frames, args.repeat)
    if args.runs:
        run_costs(args.runs, args.stop)


if __name__ == "__main__":
    main()
