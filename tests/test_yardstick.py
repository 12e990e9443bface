"""benchmarks/numpy_yardstick.py runs the same sampled system as the FMUs under our master.

The yardstick is what benchmarks/bench_ratios.py measures the co-simulation against ("x times faster
than NumPy"); a yardstick that computed something else would make that ratio meaningless. Both run
tracking-compensated for 0.2 s (200 ticks, every component at 1 ms, RK4 with 5 sub-steps) and must
agree at every communication point to round-off: the FMUs' C and NumPy differ only in the order of
floating-point operations.
"""

import importlib.util
import sys
from pathlib import Path

import numpy as np

from cosim.run import RunOptions, run_scenario
from cosim.system.scenario import load_scenario

from logread import read_log

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "numpy_yardstick.py"
_spec = importlib.util.spec_from_file_location("numpy_yardstick", _PATH)
yardstick = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = yardstick   # dataclasses look their module up there
_spec.loader.exec_module(yardstick)

STOP = 0.2
# measured: 5e-15 (q), 8e-15 (e), 6e-16 (p_hat); one step of delay or a wrong sign is above 1e-3
RTOL_Q = 1e-9     # relative to max |q| over the run (rad, m)
RTOL_E = 1e-9     # relative to max |e| over the run (px)
RTOL_P = 1e-9     # relative to |p_hat| (1/px)


def test_yardstick_follows_the_cosimulation_log(fmu_dir, tmp_path):
    scenario = load_scenario("tracking-compensated", [f"stop_time={STOP}"], fmu_dir=fmu_dir)
    summary = run_scenario(scenario, RunOptions(output=tmp_path / "run.mcap"))
    assert summary.outcome == "complete", summary.result.error
    msgs = read_log(summary.log_path)["messages"]
    q_log = np.array([m["q"] for _, m in msgs["/plant"]])
    e_log = np.array([m["e"] for _, m in msgs["/visual_controller"]])
    p_log = np.array([m["p_hat"] for _, m in msgs["/visual_controller"]])
    t_log = np.array([t for t, _ in msgs["/plant"]]) * 1e-9

    traj = yardstick.run(scenario)
    assert len(traj.t) == len(q_log) == len(e_log) == round(STOP / 0.001) + 1
    np.testing.assert_allclose(traj.t, t_log, rtol=0, atol=1e-12)
    # the loop really moves: a wrong sign or a step of delay shows up far above round-off
    assert np.abs(np.diff(e_log, axis=0)).max() > 1.0
    for name, ref, got, rtol in (("q", q_log, traj.q, RTOL_Q), ("e", e_log, traj.e, RTOL_E),
                                 ("p_hat", p_log, traj.p_hat, RTOL_P)):
        scale = np.abs(ref).max()
        worst = np.abs(got - ref).max() / scale
        assert worst <= rtol, f"{name}: max |yardstick - log| / max |log| = {worst:.3g} > {rtol:g}"
