"""Debug logging (category logEvents, only with logging on) and repeated initialization, in the
shared FMI layer, against both FMI versions."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from fmu_driver import OK, FMUInstance  # noqa: E402

from cosim.fmu.spec import parameter_enum  # noqa: E402

NAMES = ["Plant", "Camera", "Target", "VisualController", "Compensator"]


def _session(fmu, logging: bool | None, categories=()):
    """Switch debug logging (None: leave the instantiation default, off), initialize, step,
    reset, initialize again, step, terminate; return the logEvents messages."""
    if logging is not None:
        fmu.fmu.setDebugLogging(logging, list(categories))
    fmu.initialize({})
    fmu.step(0.0, 1e-3)
    fmu.fmu.reset()
    fmu.initialize({})
    fmu.step(0.0, 1e-3)
    fmu.terminate()
    return [m for m in fmu.messages if m.category == "logEvents"]


@pytest.mark.parametrize("name", NAMES)
def test_debug_logging_on_reports_events_in_log_events(any_fmu_paths, name):
    with FMUInstance(any_fmu_paths[name], initialize=False) as fmu:
        events = _session(fmu, True)
    assert events, "no logEvents message with debug logging on"
    assert all(m.status == OK for m in events)
    assert any("reset" in m.text.lower() for m in events), [m.text for m in events]


@pytest.mark.parametrize("name", NAMES)
def test_debug_logging_off_reports_no_events(any_fmu_paths, name):
    with FMUInstance(any_fmu_paths[name], initialize=False) as fmu:
        assert _session(fmu, None) == []
    with FMUInstance(any_fmu_paths[name], initialize=False) as fmu:
        assert _session(fmu, False) == []


def test_log_events_is_a_category_of_its_own(any_fmu_paths):
    """Logging on for the error category only: no events; naming logEvents: events."""
    with FMUInstance(any_fmu_paths["Plant"], initialize=False) as fmu:
        assert _session(fmu, True, ["logStatusError"]) == []
    with FMUInstance(any_fmu_paths["Plant"], initialize=False) as fmu:
        assert _session(fmu, True, ["logEvents"])


def test_an_unknown_log_category_is_refused(any_fmu_paths):
    with FMUInstance(any_fmu_paths["Plant"], initialize=False) as fmu:
        with pytest.raises(Exception):
            fmu.fmu.setDebugLogging(True, ["logEverything"])
        assert any("unknown log category 'logEverything'" in t for t in fmu.texts())


def test_camera_reports_the_start_of_clamping(any_fmu_paths):
    # clipping applies to what the camera measures: on the article's endless image plane (with a real
    # field of view a mark outside the image is not measured, so nothing is clamped)
    params = {"clip": True, "field_of_view": parameter_enum("camera", "field_of_view").UNBOUNDED,
              "p": [0.5, -0.15, 0.4]}
    with FMUInstance(any_fmu_paths["Camera"], initialize=False) as fmu:
        fmu.fmu.setDebugLogging(True, [])
        fmu.initialize(params)
        for k in range(3):
            fmu.step(k * 1e-2, 1e-2)
        fmu.set("p", [5.0, 5.0, 0.4])       # far outside the image: clamped from now on
        for k in range(3, 6):
            fmu.step(k * 1e-2, 1e-2)
        clamps = [m.text for m in fmu.messages if m.category == "logEvents" and "clamped" in m.text]
    assert len(clamps) == 1, clamps


CASES = {"Plant": {"mode": parameter_enum("plant", "mode").DYNAMIC, "q_dot_ref": [0.3, -0.2, 0.05]},
         "Camera": {"noise_std": 0.5, "seed": 7, "delay_frames": 2,
                    "rate_mode": parameter_enum("camera", "rate_mode").DIFFERENCE, "p": [0.5, -0.1, 0.4],
                    "p_dot": [0.1, 0.0, 0.0]},
         "Target": {},
         "VisualController": {"s": [300.0, 250.0, 50.0], "q": [-0.17, 1.18, -0.2]},
         "Compensator": {"q_dot_d": [0.1, 0.2, 0.0], "q_dot": [0.0, 0.1, 0.0]}}
OUTPUT = {"Plant": "q", "Camera": "s", "Target": "x_d", "VisualController": "q_dot_d", "Compensator": "q_dot_ref"}


def _trajectory(fmu, name, params, read_in_init_mode: bool):
    v = fmu.version
    if v == 2:
        fmu.fmu.setupExperiment(startTime=0.0)
        fmu.fmu.enterInitializationMode()
    else:
        fmu.fmu.enterInitializationMode(startTime=0.0)
    for key, value in params.items():
        fmu.set(key, value)
        if read_in_init_mode:   # each read in initialization mode runs model_initialize again
            fmu.get(OUTPUT[name])
    fmu.fmu.exitInitializationMode()
    fmu.time = 0.0
    out = [fmu.get(OUTPUT[name])]
    for k in range(20):
        fmu.step(k * 1e-3, 1e-3)
        out.append(fmu.get(OUTPUT[name]))
    return np.array(out)


@pytest.mark.parametrize("name", NAMES)
def test_initializing_again_gives_the_same_run(any_fmu_paths, name):
    """model_initialize may run several times (reads in initialization mode, a reset): the run
    is bit for bit the one after a single initialization."""
    params = CASES[name]
    with FMUInstance(any_fmu_paths[name], initialize=False) as fmu:
        once = _trajectory(fmu, name, params, read_in_init_mode=False)
        fmu.fmu.reset()
        again = _trajectory(fmu, name, params, read_in_init_mode=True)
    assert np.array_equal(once, again)
