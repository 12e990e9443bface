"""The velocity error the figures draw for a log without a compensator: the plant's q' against the
command it was driven by, with the co-simulation's timing. A plant row at t_k holds q'(t_k), reached
over the step [t_(k-1), t_k], and the input set at t_k for the step after; the ideal (kinematic) robot
follows its command exactly, so its velocity error is zero, not the command's change over one step."""

import os
import sys

import numpy as np

from cosim.analysis.plot import _velocity_error
from cosim.record.reader import read_log
from cosim.run import RunOptions, run_scenario
from cosim.system.scenario import load_scenario

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import oracle  # noqa: E402


def test_the_kinematic_robot_has_no_velocity_error(fmu_dir, tmp_path):
    scenario = load_scenario("tracking-kinematic", ["stop_time=2"], fmu_dir=fmu_dir)
    log = read_log(run_scenario(scenario, RunOptions(output=tmp_path / "tk.mcap")).log_path)
    ch = log.channel("plant")
    t, q, q_dot, q_dot_ref = log.times_s("plant"), ch.array("q"), ch.array("q_dot"), ch.array("q_dot_ref")
    h = float(np.diff(t).mean())

    # the oracle's ideal servo, stepped from each logged row with that row's input, gives the next row
    stepped = [oracle.plant_step_kinematic(q[k], q_dot_ref[k], h) for k in range(len(t) - 1)]
    np.testing.assert_allclose(np.array([s[0] for s in stepped]), q[1:], rtol=0, atol=1e-9)
    expected = q_dot[1:] - np.array([s[1] for s in stepped])        # zero: q' is the input it was given

    te, err = _velocity_error(log)
    np.testing.assert_array_equal(te, t[1:])
    np.testing.assert_allclose(err, expected, rtol=0, atol=1e-12)
    assert np.abs(err).max() < 1e-12

    # the same-row comparison counts the command's change over one step (h q''_d: 0.1-0.4 rad/s on the whole spiral)
    same_row = np.abs(q_dot - q_dot_ref)[t >= 1.0].max(axis=0)
    assert same_row[:2].min() > 0.05, same_row
