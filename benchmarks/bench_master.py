"""Side-by-side wall time of the master on tracking-compensated, in one process.

    python benchmarks/bench_master.py [--repeat 3] [--stop 4]

Compares, interleaved so that machine drift hits all alike:
  raw      the master's raw FMI calls, MCAP log on   (the product)
  nolog    raw FMI calls, no log                     (cost of logging)
  wrapped  fmpy's convenience wrappers (FMU2Slave.setReal/getReal/doStep), log off
Prints the median of each and the ratios, which hold on a noisy machine.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from cosim.runtime.master import Master
from cosim.run import RunOptions, run_scenario
from cosim.system.scenario import load_scenario
from cosim.runtime.slave import FMUSlave


class WrappedSlave(FMUSlave):
    """The same component, but every call through fmpy's convenience wrappers (FMI 2.0)."""

    def input_setter(self, index):
        vrs = [self.inputs[k].valueReference for k in index]
        return lambda values: self._fmi.fmu.setReal(vrs, list(values))

    def get_outputs(self):
        real = [v.valueReference for v in self.outputs if v.type == "Real"]
        out = np.array(self._fmi.fmu.getReal(real))
        rest = [v.valueReference for v in self.outputs if v.type != "Real"]
        return np.concatenate([out, np.array(self._fmi.fmu.getBoolean(rest), dtype=float)]) if rest else out

    def do_step(self, t, h):
        self._fmi.fmu.doStep(t, h)


def run_wrapped(scenario) -> float:
    from fmpy import extract
    with tempfile.TemporaryDirectory() as tmp:
        dirs = {p: extract(str(p), unzipdir=str(Path(tmp) / p.stem)) for p in set(scenario.fmu_paths.values())}
        comps = [WrappedSlave(i.name, scenario.model_descriptions[i.name], dirs[scenario.fmu_paths[i.name]],
                              scenario.parameters[i.name]) for i in scenario.system.instances]
        start = time.perf_counter()
        result = Master(scenario.system, comps, []).run()
        wall = time.perf_counter() - start
        assert result.outcome == "complete", result.error
        return wall


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--stop", type=float, default=4.0, help="simulated seconds per run")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMI version of the component builds")
    args = p.parse_args()
    scenario = load_scenario("tracking-compensated", [f"stop_time={args.stop}", f"fmi_version={args.fmi}"])
    times = {"raw": [], "nolog": [], "wrapped": []}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeat):
            times["raw"].append(run_scenario(scenario, RunOptions(output=Path(tmp) / f"{k}.mcap")).wall_time_s)
            times["nolog"].append(run_scenario(scenario, RunOptions(log=False)).wall_time_s)
            if args.fmi == 2:   # the wrapped slave calls fmpy's FMI 2.0 wrappers
                times["wrapped"].append(run_wrapped(scenario))
    med = {k: statistics.median(v) for k, v in times.items() if v}
    ticks = round(args.stop * 1000)
    print(f"tracking-compensated, FMI {args.fmi}, {args.stop} s simulated ({ticks} ticks, 6 instances), "
          f"median of {args.repeat}")
    for k, v in med.items():
        print(f"  {k:8s} {v:7.3f} s   {1e6 * v / ticks:7.1f} us/tick")
    print(f"  log on / log off            = {med['raw'] / med['nolog']:.2f}")
    if "wrapped" in med:
        print(f"  fmpy wrappers / raw calls   = {med['wrapped'] / med['nolog']:.2f}  (both without log)")


if __name__ == "__main__":
    main()
