"""Speed-up of a study from 1 to 2 Dask workers (and in-process), 200 short runs.

    python benchmarks/bench_study.py [--workers 1 2] [--stop 0.3] [--batch 1 12] [--in-process] [--gains 40]

The study: positioning-kinematic, stop time 0.3 s, 5 frame delays x 40 gains from 10 to 400 (--gains
200: 1000 rows). Each configuration runs into a fresh folder; the wall time covers the whole
`run_study` (checking the levels, starting the LocalCluster, every row, the combined table). Prints
the wall times, the speed-up over the first Dask configuration and the 1-minute load average before
and after (other processes on the machine lower the speed-up).
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from cosim.study import StudyOptions, run_study

STUDY = """
scenario = "positioning-kinematic"
set = ["stop_time={stop}", "log.foxglove=false"]
[factors]
"camera.delay_frames" = [0, 1, 2, 3, 4]
[factors.lambda]
keys = ["visual_controller.lambda[1]", "visual_controller.lambda[2]", "visual_controller.lambda[3]"]
levels = [{levels}]
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--stop", type=float, default=0.3)
    ap.add_argument("--in-process", action="store_true", help="also time the in-process runner")
    ap.add_argument("--repeat", type=int, default=1, help="interleaved repetitions (the median is reported)")
    ap.add_argument("--batch", type=int, nargs="+", default=[None],
                    help="rows per Dask task, each value a configuration of its own (default: automatic)")
    ap.add_argument("--gains", type=int, default=40, help="gain levels (rows: 5 delays x this)")
    args = ap.parse_args()
    levels = ", ".join(repr(400.0 * k / args.gains) for k in range(1, args.gains + 1))  # 10 ... 400
    with tempfile.TemporaryDirectory() as tmp:
        study = Path(tmp) / "bench.toml"
        study.write_text(STUDY.format(stop=args.stop, levels=levels))
        configs = [("in-process", None, None)] if args.in_process else []
        configs += [(f"{n} worker(s)" + (f" batch {b}" if b else ""), n, b) for n in args.workers for b in args.batch]
        times: dict[str, list[float]] = {}
        for rep in range(args.repeat):
            for label, n, batch in configs:        # interleaved, so that the machine's load drifts over all alike
                load = os.getloadavg()[0]
                start = time.perf_counter()
                result = run_study(study, StudyOptions(out=Path(tmp) / f"{label.replace(' ', '_')}-{rep}",
                                                       in_process=n is None, workers=n, batch=batch))
                wall = time.perf_counter() - start
                times.setdefault(label, []).append(wall)
                print(f"{label:14s} {wall:7.2f} s  rows {len(result.table)}  mean task "
                      f"{result.table['wall_time_s'].mean() * 1e3:6.1f} ms  load {load:.2f} -> "
                      f"{os.getloadavg()[0]:.2f}", flush=True)
        median = {label: statistics.median(v) for label, v in times.items()}
        first = configs[1 if args.in_process else 0][0]     # the first Dask configuration
        base = median[first]
        for label, t in median.items():
            print(f"median {label:14s} {t:7.2f} s  speed-up {base / t:5.2f}x over {first}")

if __name__ == "__main__":
    main()
