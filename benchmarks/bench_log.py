"""Side-by-side cost of what the log holds, on tracking-compensated, in one process.

    PYTHONPATH=. python benchmarks/bench_log.py [--repeat 3] [--stop 4]

Runs, interleaved so that machine drift hits all alike:
  nolog      no log at all                             (--no-log)
  instances  the per-instance channels only            (--no-foxglove)
  foxglove   plus /tf, /scene and the other Foxglove topics, no image (--no-image)
  image50    plus the camera image at 50 frames per second (the default)
  image      the image at every frame of the 1000 fps camera (--set log.image_step=0.001)
Prints the median wall time of each run, the log size, and the medians of the per-repetition
ratios to `nolog` and to `instances`.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

from cosim.run import RunOptions, run_scenario
from cosim.system.scenario import load_scenario

CASES = {"nolog": None, "instances": ["log.foxglove=false"], "foxglove": ["log.image=false"], "image50": [],
         "image": ["log.image_step=0.001"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--stop", type=float, default=4.0, help="simulated seconds per run")
    args = p.parse_args()
    times = {k: [] for k in CASES}
    sizes = {"nolog": 0}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):
            for name, extra in CASES.items():
                scenario = load_scenario("tracking-compensated", [f"stop_time={args.stop}"] + (extra or []))
                out = Path(tmp) / f"{name}.mcap"
                options = RunOptions(log=False) if extra is None else RunOptions(output=out, force=True)
                times[name].append(run_scenario(scenario, options).wall_time_s)
                if extra is not None:
                    sizes[name] = out.stat().st_size
    med = {k: statistics.median(v) for k, v in times.items()}

    def ratio(k, base):
        return statistics.median(a / b for a, b in zip(times[k], times[base]))
    print(f"tracking-compensated, {args.stop} s simulated, median of {args.repeat} interleaved runs")
    for k in CASES:
        print(f"  {k:10s} {med[k]:7.3f} s  {sizes[k] / 1e6:7.2f} MB   time x{ratio(k, 'nolog'):.2f} of nolog, "
              f"x{ratio(k, 'instances'):.2f} of instances")


if __name__ == "__main__":
    main()
