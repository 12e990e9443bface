"""`validate` and `plot` of a short and a long log, side by side: wall time, CPU time and peak memory.

    PYTHONPATH=. python benchmarks/bench_tools_memory.py [--repeat 3] [--short LOG] [--long LOG] [--quick]

The logs are the issue's: positioning-dynamic for 60 s (the short one) and tracking-compensated
for 600 s (the long one), written first unless given. Each command runs as a child of
/usr/bin/time, whose maximum resident set size covers the command and the copies it forks (plot
draws its figures in several): a child of this process itself would inherit this process's peak
in its own (Linux carries it across exec). The repetitions are interleaved (short, long, short,
...), so a burst of load on the shared machine falls on both; the table gives the median wall and
CPU times and the largest peak.

Targets (the issue's): each tool <= 1.5 s and <= 150 MB on the short log; on the long one at most
10x its short-log time and <= 300 MB.

--quick writes 2 s and 20 s logs and runs once: a smoke test, not the targets.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cosim.run import RunOptions, run_scenario          # noqa: E402
from cosim.system.scenario import load_scenario         # noqa: E402

TIME = "/usr/bin/time"
LOGS = {"short": ("positioning-dynamic", 60.0), "long": ("tracking-compensated", 600.0)}


def _write_log(scenario: str, stop: float, out: Path) -> Path:
    start = time.perf_counter()
    run_scenario(load_scenario(scenario, [f"stop_time={stop}"]), RunOptions(output=out))
    print(f"  {scenario} {stop:g} s: {out.stat().st_size / 1e6:.0f} MB, written in "
          f"{time.perf_counter() - start:.0f} s", flush=True)
    return out


def measure(args: list[str]) -> tuple[float, float, float]:
    """(wall s, CPU s (user + system, its forked copies included), peak RSS MB) of
    ``python -m cosim ARGS`` run under /usr/bin/time."""
    fd, report = tempfile.mkstemp(prefix="time-")
    os.close(fd)
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    try:
        start = time.perf_counter()
        p = subprocess.run([TIME, "-f", "%U %S %M", "-o", report, sys.executable, "-m", "cosim", *args], env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        wall = time.perf_counter() - start
        if p.returncode not in (0, 1):             # validate exits 1 when a rule fails: still measured
            raise RuntimeError(f"{args} exited {p.returncode}: {p.stderr[-2000:]}")
        user, system, peak_kb = Path(report).read_text().split()[-3:]
    finally:
        os.unlink(report)
    return wall, float(user) + float(system), int(peak_kb) / 1024.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--short", help="an existing short log (not written anew)")
    p.add_argument("--long", help="an existing long log (not written anew)")
    p.add_argument("--quick", action="store_true", help="2 s and 20 s logs, one repetition (a smoke test)")
    args = p.parse_args(argv)
    if not shutil.which(TIME):
        print(f"{TIME} is needed (Debian: apt-get install time)", file=sys.stderr)
        return 2
    stops = {"short": 2.0, "long": 20.0} if args.quick else {k: v[1] for k, v in LOGS.items()}
    repeat = 1 if args.quick else args.repeat
    with tempfile.TemporaryDirectory(prefix="bench-tools-") as tmp:
        tmp = Path(tmp)
        logs = {}
        for which, (scenario, _) in LOGS.items():
            given = getattr(args, which)
            logs[which] = Path(given) if given else _write_log(scenario, stops[which], tmp / f"{which}.mcap")
        results: dict[tuple[str, str], list] = {}
        for k in range(repeat):
            for tool in ("validate", "plot"):
                for which, log in logs.items():
                    cmd = [tool, str(log)] + (["--out", str(tmp / f"figures-{which}-{k}")] if tool == "plot" else [])
                    results.setdefault((tool, which), []).append(measure(cmd))
                    wall, cpu, peak = results[(tool, which)][-1]
                    print(f"  rep {k}: {tool} {which}: {wall:.2f} s (CPU {cpu:.2f} s), {peak:.0f} MB", flush=True)
    print()
    names = {w: f"{LOGS[w][0]} {stops[w]:g} s" for w in LOGS}
    print(f"{'tool':9s} {'log':28s} {'wall s':>7s} {'CPU s':>7s} {'peak MB':>8s}  target")
    for tool in ("validate", "plot"):
        short = {}
        for which in LOGS:
            rows = results[(tool, which)]
            wall = statistics.median(r[0] for r in rows)
            cpu = statistics.median(r[1] for r in rows)
            peak = max(r[2] for r in rows)
            if which == "short":
                short = {"wall": wall, "cpu": cpu}
                target = f"<= 1.5 s, <= 150 MB: {'yes' if wall <= 1.5 and peak <= 150 else 'NO'}"
            else:
                ratio, cpu_ratio = wall / short["wall"], cpu / short["cpu"]
                met = ratio <= 10 and peak <= 300
                target = (f"<= 10x the short log's time ({ratio:.1f}x wall, {cpu_ratio:.1f}x CPU), <= 300 MB: "
                          f"{'yes' if met else 'NO'}")
            print(f"{tool:9s} {names[which]:28s} {wall:7.2f} {cpu:7.2f} {peak:8.0f}  {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
