"""The record pipeline's ratios (issue 22), measured side by side in one run, against their targets.

    PYTHONPATH=. python benchmarks/bench_ratios.py [--only numpy,engines,log,tools,startup]
                                                   [--repeat 3] [--quick]

Ratios hold on a noisy machine, absolute times do not: every pair is run interleaved (A B A B ...,
--repeat times) in this one process (or its children); the table shows the median of the
per-repetition ratios and the median times.

Every tracking-compensated run is the whole scenario (4 pi s, 12,567 ticks) unless --stop says
otherwise: the issue states target 1 for it, and a shorter run would count the log's set-up and
finish (the /scene, the summary) as a larger share of each tick.

  numpy    tracking-compensated, full default log (Foxglove topics and the 50 fps image)
           against benchmarks/numpy_yardstick.py, the same sampled system as one NumPy loop
           (tests/test_yardstick.py checks they agree). Target: NumPy / co-simulation >= 50.
  engines  our master without log against ecos per tick, on the same SSP export
           (positioning-kinematic, Jacobi): "ours" is what `run` picks (the compiled executor),
           "python" the Python master; libcosim reported too. Target: master / ecos <= 1.
  log      tracking-compensated with the default log (Foxglove topics and the 50 fps image) / without
           log (target <= 2, goal 1.5); the same without the image / without log, and the default log /
           --no-image (the image's share): reported.
  floor    what any JSON log of this volume costs at least, whoever writes it: from the default log
           of tracking-compensated, (a) compressing its chunks' records again with the writer's
           zstd settings and (b) turning the instance channels' numbers into JSON text in one
           orjson call per channel (no per-message work at all), each against the run without
           log; the best "log / no log" and "NumPy / cosim" those two floors leave (reported).
           And what a binary encoding could reach at best: zstd of the instance channels'
           numbers as raw float64 (8 bytes a value, nothing else), against the run without log;
           the same with lz4, MCAP's other compression.
  tools    `scara-cosim validate` and `plot` of the 60 s positioning-dynamic log, each in a child
           process: wall time and peak memory (VmHWM of that child). Targets <= 1.5 s, <= 150 MB.
           The CPU time of the child (user + system, all its threads) is reported beside the wall
           time: on a shared machine it is the steadier number. --tools-log reuses a log.
  startup  `scara-cosim run positioning-kinematic --no-log` in a child: time from before its
           process starts to the master's first tick (target: none set; reported), and the
           heavy top-level imports of that process (python -X importtime).

--quick shortens every run (a smoke test of the script; its numbers are not the targets').
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cosim.run import RunOptions, run_scenario          # noqa: E402
from cosim.system.scenario import load_scenario         # noqa: E402

SECTIONS = ("numpy", "engines", "log", "floor", "tools", "startup")


def _yardstick():
    spec = importlib.util.spec_from_file_location("numpy_yardstick", ROOT / "benchmarks" / "numpy_yardstick.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _median(values):
    return statistics.median(values)


def _ratio(a, b):
    """Median of the per-repetition ratios a[k] / b[k]: each pair ran back to back, so a burst of
    load hits both of a pair, where the ratio of two medians could mix a quiet A with a busy B."""
    return statistics.median(x / y for x, y in zip(a, b))


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


class Table:
    def __init__(self):
        self.rows = []

    def add(self, what, value, target, ok, detail=""):
        self.rows.append((what, value, target, ok, detail))
        print(f"  -> {what}: {value}  (target {target})  {detail}", flush=True)

    def print(self):
        w = max(len(r[0]) for r in self.rows)
        print()
        print(f"{'ratio / measure':{w}s}  {'measured':>12s}  {'target':>10s}  met  detail")
        for what, value, target, ok, detail in self.rows:
            mark = "-" if ok is None else ("yes" if ok else "NO")
            print(f"{what:{w}s}  {value:>12s}  {target:>10s}  {mark:3s}  {detail}")


# ---------------------------------------------------------------- 1. against NumPy
def bench_numpy(args, table, tmp):
    y = _yardstick()
    stop = args.stop
    scenario = load_scenario("tracking-compensated", [f"stop_time={stop}"])
    ticks = round(stop * 1000)
    cosim, numpy_ = [], []
    for k in range(args.repeat):
        cosim.append(run_scenario(scenario, RunOptions(output=tmp / f"np{k}.mcap")).wall_time_s)
        numpy_.append(y.run(scenario).wall_s)
        print(f"  numpy rep {k}: cosim+log {cosim[-1]:.3f} s, numpy {numpy_[-1]:.3f} s", flush=True)
    c, n = _median(cosim), _median(numpy_)
    r = _ratio(numpy_, cosim)
    table.add("NumPy / cosim (full log)", f"{r:.2f}x", ">= 50x", r >= 50,
              f"tracking-compensated {stop} s: cosim {1e6 * c / ticks:.0f} us/tick, NumPy {1e6 * n / ticks:.0f} us/tick")


# ---------------------------------------------------------------- 2. against ecos and libcosim
def _ecos_time(ssp, n_steps, base_s, parameter_set):
    from ecospy.EcosSimulation import EcosSimulation
    sim = EcosSimulation(step_size=base_s, ssp_path=str(ssp))
    try:
        sim.init(parameter_set=parameter_set)
        start = time.perf_counter()
        sim.step(n_steps)
        return time.perf_counter() - start
    finally:
        sim.terminate()
        sim.free()


def _libcosim_time(ssp, n_steps):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy import CosimLogging
    CosimLogging.log_output_level(CosimLogging.CosimLogLevel.WARNING)
    ex = CosimExecution.from_ssp_file(str(ssp))
    start = time.perf_counter()
    assert ex.step(n_steps), "libcosim step failed"
    return time.perf_counter() - start


def bench_engines(args, table, tmp):
    from cosim.export.ssp import PARAMETER_SET, write_ssp
    scenario = load_scenario("positioning-kinematic", [f"stop_time={args.engine_stop}", "algorithm=jacobi"])
    ssp = write_ssp(scenario, tmp / "positioning-kinematic.ssp")
    n = (scenario.system.stop_ns - scenario.system.start_ns) // scenario.system.base_step_ns
    base_s = scenario.system.base_step_ns / 1e9
    engines = {"ours": lambda: run_scenario(scenario, RunOptions(log=False)).wall_time_s,
               "python": lambda: run_scenario(scenario, RunOptions(log=False, engine="python")).wall_time_s,
               "ecos": lambda: _ecos_time(ssp, n, base_s, PARAMETER_SET),
               "libcosim": lambda: _libcosim_time(ssp, n)}
    times = {k: [] for k in engines}
    for k in range(args.repeat):
        for name, fn in engines.items():
            try:
                times[name].append(fn())
            except (ImportError, OSError) as exc:
                print(f"  {name} unavailable: {exc}", flush=True)
        print("  engines rep %d: " % k + ", ".join(f"{a} {1e6 * v[-1] / n:.1f} us/tick" for a, v in times.items() if v),
              flush=True)
    med = {k: _median(v) / n * 1e6 for k, v in times.items() if v}
    if "ecos" in med:
        r = _ratio(times["ours"], times["ecos"])
        table.add("master (no log) / ecos", f"{r:.2f}x", "<= 1x", r <= 1.0,
                  f"positioning-kinematic Jacobi {n} ticks: ours {med['ours']:.1f}, ecos {med['ecos']:.1f} us/tick")
    if "libcosim" in med:
        r = _ratio(times["ours"], times["libcosim"])
        table.add("master (no log) / libcosim", f"{r:.2f}x", "(reported)", None,
                  f"libcosim {med['libcosim']:.1f} us/tick (thread pool: varies with load)")
    if "ecos" in med:
        r = _ratio(times["python"], times["ecos"])
        table.add("Python master (no log) / ecos", f"{r:.2f}x", "(reported)", None,
                  f"--engine python {med['python']:.1f} us/tick; "
                  f"compiled / Python {_ratio(times['ours'], times['python']):.3f}x")


# ---------------------------------------------------------------- 3. what the log costs
def bench_log(args, table, tmp):
    stop = args.stop
    scenario = load_scenario("tracking-compensated", [f"stop_time={stop}"])
    no_image = load_scenario("tracking-compensated", [f"stop_time={stop}", "log.image=false"])
    ticks = round(stop * 1000)
    t = {"log": [], "nolog": [], "noimage": []}
    for k in range(args.repeat):
        t["log"].append(run_scenario(scenario, RunOptions(output=tmp / f"log{k}.mcap")).wall_time_s)
        t["nolog"].append(run_scenario(scenario, RunOptions(log=False)).wall_time_s)
        t["noimage"].append(run_scenario(no_image, RunOptions(output=tmp / f"noimage{k}.mcap")).wall_time_s)
        print("  log rep %d: " % k + ", ".join(f"{a} {v[-1]:.3f} s" for a, v in t.items()), flush=True)
    med = {k: _median(v) for k, v in t.items()}
    r = _ratio(t["log"], t["nolog"])
    table.add("default log / no log", f"{r:.2f}x", "<= 2x", r <= 2.0,
              f"tracking-compensated {stop} s: log {1e6 * med['log'] / ticks:.0f}, "
              f"no log {1e6 * med['nolog'] / ticks:.0f} us/tick")
    r = _ratio(t["noimage"], t["nolog"])
    table.add("log --no-image / no log", f"{r:.2f}x", "(reported)", None,
              f"the Foxglove topics without the camera image: {1e6 * med['noimage'] / ticks:.0f} us/tick")
    r = _ratio(t["log"], t["noimage"])
    table.add("default log / --no-image", f"{r:.2f}x", "(reported)", None,
              f"the 50 fps image's share; "
              f"log {(tmp / 'log0.mcap').stat().st_size / 1e6:.1f} MB vs {(tmp / 'noimage0.mcap').stat().st_size / 1e6:.1f} MB")


# ---------------------------------------------------------------- 3b. the floor of a JSON log
def _chunk_records(path: Path) -> list[bytes]:
    """The uncompressed records of every chunk of the log at `path`."""
    from mcap.reader import make_reader
    from cosim.record import mcap_scan as scan
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        units = scan.units_from_index(str(path), summary.chunk_indexes, path.stat().st_size)
        return [scan.load_unit(f.fileno(), u, False)[0] for u in units]


def _instance_blocks(path: Path, instances) -> list[np.ndarray]:
    """Per instance channel: every message's numbers as one float64 array (n x width)."""
    from cosim.record.reader import read_log
    log = read_log(path)
    log.load(instances)
    blocks = []
    for name in instances:
        ch = log.channel(name)
        cols = [ch.array(f).reshape(len(ch), -1) for f in ch.fields]
        blocks.append(np.ascontiguousarray(np.hstack(cols), dtype=np.float64))
    return blocks


def bench_floor(args, table, tmp):
    import lz4.frame
    import orjson
    from cosim.record.mcap_writer import chunk_compressor
    y = _yardstick()
    stop = args.stop
    scenario = load_scenario("tracking-compensated", [f"stop_time={stop}"])
    instances = [i.name for i in scenario.system.instances]
    run_scenario(scenario, RunOptions(output=tmp / "floor.mcap"))
    chunks = _chunk_records(tmp / "floor.mcap")
    blocks = _instance_blocks(tmp / "floor.mcap", instances)
    compressor = chunk_compressor()

    def compress():
        start = time.perf_counter()
        for records in chunks:
            compressor.compress(records)
        return time.perf_counter() - start

    def digits():
        start = time.perf_counter()
        for block in blocks:
            orjson.dumps(block, option=orjson.OPT_SERIALIZE_NUMPY)
        return time.perf_counter() - start

    # the instance channels' numbers as 8 bytes each (what protobuf's packed doubles or CDR would
    # carry), in pieces of 1000 messages a channel, compressed as the chunks are
    pieces = [block[k:k + 1000].tobytes() for block in blocks for k in range(0, len(block), 1000)]

    def binary(compress):
        start = time.perf_counter()
        for piece in pieces:
            compress(piece)
        return time.perf_counter() - start
    t = {"nolog": [], "compress": [], "digits": [], "binary": [], "lz4": [], "numpy": []}
    for k in range(args.repeat):
        t["nolog"].append(run_scenario(scenario, RunOptions(log=False)).wall_time_s)
        t["compress"].append(compress())
        t["digits"].append(digits())
        t["binary"].append(binary(compressor.compress))
        t["lz4"].append(binary(lz4.frame.compress))     # MCAP's other chunk compression
        t["numpy"].append(y.run(scenario).wall_s)
        print("  floor rep %d: " % k + ", ".join(f"{a} {v[-1]:.3f} s" for a, v in t.items()), flush=True)
    megabytes = sum(map(len, chunks)) / 1e6
    values = sum(b.size for b in blocks)
    r = _ratio(t["compress"], t["nolog"])
    table.add("floor: zstd of the log / no log", f"{r:.2f}x", "(reported)", None,
              f"{megabytes:.0f} MB of chunk records in {1e3 * _median(t['compress']):.0f} ms "
              f"(no log {1e3 * _median(t['nolog']):.0f} ms)")
    r = _ratio(t["digits"], t["nolog"])
    table.add("floor: JSON digits / no log", f"{r:.2f}x", "(reported)", None,
              f"{values / 1e6:.2f} M instance values in {1e3 * _median(t['digits']):.0f} ms, one orjson call per channel")
    best = [(n + c + d) / n for n, c, d in zip(t["nolog"], t["compress"], t["digits"])]
    table.add("floor: best log / no log", f"{_median(best):.2f}x", "(<= 1.5x)", None,
              "no log + the two floors, nothing else" + (": the target lies below the floor"
                                                        if _median(best) > 1.5 else ""))
    best_numpy = [m / (n + c + d) for m, n, c, d in zip(t["numpy"], t["nolog"], t["compress"], t["digits"])]
    table.add("floor: best NumPy / cosim", f"{_median(best_numpy):.1f}x", "(>= 50x)", None,
              "the NumPy yardstick over (no log + the two floors)")
    r = [(n + b) / n for n, b in zip(t["nolog"], t["binary"])]
    table.add("floor: binary instance channels / no log", f"{_median(r):.2f}x", "(<= 1.5x)", None,
              f"no log + zstd of their {8 * values / 1e6:.0f} MB of float64 alone "
              f"({1e3 * _median(t['binary']):.0f} ms): no Foxglove topic, no image, no record")
    r = [(n + b) / n for n, b in zip(t["nolog"], t["lz4"])]
    table.add("floor: the same with lz4 / no log", f"{_median(r):.2f}x", "(<= 1.5x)", None,
              f"lz4 instead of zstd: {1e3 * _median(t['lz4']):.0f} ms, "
              f"{sum(len(lz4.frame.compress(p)) for p in pieces) / 1e6:.1f} MB against zstd's "
              f"{sum(len(compressor.compress(p)) for p in pieces) / 1e6:.1f} MB")


# ---------------------------------------------------------------- 4. validate and plot
# Runs `python -m MODULE ARGS...` and, as it exits, writes its peak resident memory (VmHWM, kB) to
# the file named first. Not the child's ru_maxrss: Linux carries the high-water mark of the memory a
# process had before exec into it, so a child of this (by then large) process would report this
# process's size whenever its own is smaller (219 MB for validate after the numpy section, 126 alone).
_PEAK = ("import atexit, re, runpy, sys\n"
         "out = sys.argv.pop(1)\n"
         "def peak():\n"
         "    with open('/proc/self/status') as f, open(out, 'w') as o:\n"
         "        o.write(re.search(r'VmHWM:\\s*(\\d+)', f.read()).group(1))\n"
         "atexit.register(peak)\n"
         "module = sys.argv.pop(2)\n"
         "sys.argv.pop(1)\n"
         "runpy.run_module(module, run_name='__main__', alter_sys=True)\n")


def _child(cmd) -> tuple[float, float, int, float]:
    """Run cmd (``[python, "-m", module, *args]``); (wall s, peak RSS MB of that child alone, exit code,
    CPU s of the child)."""
    assert cmd[1] == "-m", cmd
    fd, peak_file = tempfile.mkstemp(prefix="peak-")
    os.close(fd)
    start = time.perf_counter()
    p = subprocess.Popen([cmd[0], "-c", _PEAK, peak_file, *cmd[1:]], env=_env(), stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - start
    p.returncode = os.waitstatus_to_exitcode(status)
    err = p.stderr.read().decode(errors="replace")
    p.stderr.close()
    peak_kb = Path(peak_file).read_text()
    os.unlink(peak_file)
    if p.returncode not in (0, 1) or not peak_kb:   # validate exits 1 when a rule fails: still a measured run
        raise RuntimeError(f"{cmd} exited {p.returncode}: {err[-2000:]}")
    return wall, int(peak_kb) / 1024.0, p.returncode, usage.ru_utime + usage.ru_stime


def bench_tools(args, table, tmp):
    stop = args.tools_stop
    if args.tools_log:
        log = Path(args.tools_log)
        print(f"  positioning-dynamic log {log}: {log.stat().st_size / 1e6:.1f} MB", flush=True)
    else:
        log = tmp / "positioning-dynamic.mcap"
        start = time.perf_counter()
        summary = run_scenario(load_scenario("positioning-dynamic", [f"stop_time={stop}"]), RunOptions(output=log))
        print(f"  positioning-dynamic {stop} s log: {log.stat().st_size / 1e6:.1f} MB, written in "
              f"{time.perf_counter() - start:.1f} s ({summary.outcome})", flush=True)
    cmds = {"validate": [sys.executable, "-m", "cosim", "validate", str(log)],
            "plot": [sys.executable, "-m", "cosim", "plot", str(log), "--out", None]}
    res = {k: [] for k in cmds}
    for k in range(args.repeat):
        for name, cmd in cmds.items():
            cmd = [c if c is not None else str(tmp / f"figures{k}") for c in cmd]
            res[name].append(_child(cmd))
        print("  tools rep %d: " % k + ", ".join(f"{a} {v[-1][0]:.2f} s (CPU {v[-1][3]:.2f} s) {v[-1][1]:.0f} MB "
                                                f"(exit {v[-1][2]})" for a, v in res.items()), flush=True)
    for name, rows in res.items():
        wall = _median([r[0] for r in rows])
        cpu = _median([r[3] for r in rows])
        mem = max(r[1] for r in rows)
        table.add(f"{name} {stop:g} s log: time", f"{wall:.2f} s", "<= 1.5 s", wall <= 1.5,
                  f"positioning-dynamic, {log.stat().st_size / 1e6:.0f} MB log; CPU {cpu:.2f} s (user + system)")
        table.add(f"{name} {stop:g} s log: peak RSS", f"{mem:.0f} MB", "<= 150 MB", mem <= 150.0,
                  "VmHWM of the child (largest of the repetitions)")


# ---------------------------------------------------------------- 5. start-up
_FIRST_TICK = r"""
import sys, time
import cosim.runtime.master as _m
_run = _m.Master.run
def run(self, *a, stop_requested=None, **k):
    seen = []
    def first(inner=stop_requested):
        if not seen:
            seen.append(1)
            sys.stderr.write("FIRST_TICK %.6f\n" % time.time())
            sys.stderr.flush()
        return inner() if inner is not None else None
    return _run(self, *a, stop_requested=first, **k)
_m.Master.run = run
from cosim.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _importtime(args_run) -> list[tuple[float, str, int]]:
    """Packages imported by a run: (own import time in s summed over the package's modules, package,
    module count), largest first. Own (self) times add up without counting a nested import twice."""
    p = subprocess.run([sys.executable, "-X", "importtime", "-c", _FIRST_TICK, *args_run], env=_env(),
                       capture_output=True, text=True)
    own, count = {}, {}
    for line in p.stderr.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        self_us, _, name = line[len("import time:"):].split("|")
        package = name.strip().split(".")[0]
        own[package] = own.get(package, 0.0) + int(self_us) / 1e6
        count[package] = count.get(package, 0) + 1
    return sorted(((v, k, count[k]) for k, v in own.items()), reverse=True)


def bench_startup(args, table, tmp):
    run_args = ["run", "positioning-kinematic", "--no-log", "--quiet", "--set", "stop_time=0.01"]
    first, total = [], []
    for k in range(args.repeat):
        t0 = time.time()
        p = subprocess.run([sys.executable, "-c", _FIRST_TICK, *run_args], env=_env(), capture_output=True, text=True)
        t1 = time.time()
        if p.returncode != 0:
            raise RuntimeError(p.stderr[-2000:])
        mark = [l for l in p.stderr.splitlines() if l.startswith("FIRST_TICK")]
        first.append(float(mark[0].split()[1]) - t0)
        total.append(t1 - t0)
        print(f"  startup rep {k}: first tick after {first[-1]:.3f} s, process done after {total[-1]:.3f} s",
              flush=True)
    t_bare = _median([_bare_python() for _ in range(args.repeat)])
    tops = _importtime(run_args)
    heavy = ", ".join(f"{name} {1e3 * s:.0f} ms ({n} modules)" for s, name, n in tops[:8])
    f = _median(first)
    table.add("start-up to first tick", f"{f:.2f} s", "(reported)", None,
              f"bare python -c pass {t_bare:.2f} s; whole 10-tick run {_median(total):.2f} s")
    table.add("heaviest imports of a run", f"{sum(t[0] for t in tops):.2f} s", "(reported)", None, heavy)


def _bare_python() -> float:
    t0 = time.time()
    subprocess.run([sys.executable, "-c", "pass"], check=True)
    return time.time() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", default=",".join(SECTIONS), help="comma-separated subset of " + ", ".join(SECTIONS))
    p.add_argument("--repeat", type=int, default=3, help="interleaved repetitions (medians)")
    p.add_argument("--stop", type=float, default=None,
                   help="simulated s of the tracking-compensated runs (default: the scenario's 4 pi s, 12,567 ticks)")
    p.add_argument("--engine-stop", type=float, default=3.0, help="simulated s of the engine comparison")
    p.add_argument("--tools-stop", type=float, default=60.0, help="simulated s of the log validate/plot read")
    p.add_argument("--tools-log", help="an existing positioning-dynamic log for the tools section (not written anew)")
    p.add_argument("--quick", action="store_true", help="short runs, one repetition (checks the script only)")
    args = p.parse_args()
    if args.quick:
        args.repeat, args.stop, args.engine_stop, args.tools_stop = 1, 0.2, 0.3, 2.0
    if args.stop is None:
        args.stop = load_scenario("tracking-compensated").system.stop_ns / 1e9
    only = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = set(only) - set(SECTIONS)
    if unknown:
        p.error(f"unknown section(s) {sorted(unknown)}; choose from {', '.join(SECTIONS)}")
    load = os.getloadavg()
    print(f"bench_ratios: {', '.join(only)}; repeat {args.repeat}; {os.cpu_count()} CPUs, "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}", flush=True)
    table = Table()
    with tempfile.TemporaryDirectory() as tmp:
        for section in SECTIONS:
            if section in only:
                print(f"[{section}]", flush=True)
                globals()[f"bench_{section}"](args, table, Path(tmp))
    load = os.getloadavg()
    table.print()
    print(f"\nload average at the end {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    main()
