"""The shipped layout's fixed plot scales fit what the shipped scenarios log: the velocity-error plot's
y range holds every compensated scenario's q'~ after the start-up transient (the first 0.2 s), with
room to spare, and not the transient itself (which would flatten the rest: it reaches 16-205)."""

import json
import re
from importlib import resources

import numpy as np
import pytest

from cosim.record.reader import read_log
from cosim.run import RunOptions, run_scenario
from cosim.system.scenario import load_scenario, shipped_scenarios

TRANSIENT_S = 0.2
COMPENSATED = [n for n in shipped_scenarios() if "compensator" in load_scenario(n).data["instances"]]


def _velocity_plot():
    layout = json.loads((resources.files("cosim.record") / "layout.json").read_text())
    return layout["configById"]["Plot!velocity"]


def test_the_shipped_scenarios_with_a_compensator_are_known():
    assert COMPENSATED == ["realistic-200fps", "tracking-compensated"]


@pytest.mark.parametrize("name", COMPENSATED)
def test_the_velocity_error_plot_holds_the_motion_after_the_transient(fmu_dir, tmp_path, name):
    cfg = _velocity_plot()
    low, high = cfg["minYValue"], cfg["maxYValue"]
    assert f"+-{high:g}" in cfg["lichtblickPanelTitle"] and low == -high
    log = read_log(run_scenario(load_scenario(name, ["log.image=false"], fmu_dir=fmu_dir),
                                RunOptions(output=tmp_path / f"{name}.mcap")).log_path)
    t = log.times_s("compensator")
    joints = [int(re.fullmatch(r"/compensator\.q_dot_err\[(\d)\]", p["value"]).group(1)) for p in cfg["paths"]]
    err = log.channel("compensator").array("q_dot_err")[:, joints]
    after = err[t >= TRANSIENT_S]
    # every value after the transient on the scale, and the largest at least half of it (not lost in it)
    assert low < after.min() and after.max() < high, (after.min(), after.max())
    assert np.abs(after).max() > high / 2, np.abs(after).max()
    # the transient off it
    assert np.abs(err[t < TRANSIENT_S]).max() > 5 * high
