"""The FMI 3.0 builds: model descriptions equivalent to FMI 2.0's, the same trajectories in
the paper's loop, and the FMI 3.0-only parts of the layer (time variable, value counts, event
mode, instantiation, plain-text logger). The component tests run their bad-input and
state-machine cases on both builds through the `any_fmu_paths` fixture."""

import ctypes
import hashlib
import os
import sys

import fmpy
import fmpy.validation
import numpy as np
import pytest
from fmpy.fmi3 import FMU3Slave

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import oracle as o  # noqa: E402
from fmu_driver import ERROR, FMICallException, FMUInstance  # noqa: E402
from logread import read_log  # noqa: E402

from cosim.fmu import model_description  # noqa: E402
from cosim.run import RunOptions, run_scenario  # noqa: E402
from cosim.errors import ScenarioError  # noqa: E402
from cosim.system.scenario import load_scenario  # noqa: E402

NAMES = ["Plant", "Camera", "Target", "VisualController", "Compensator"]


# ---------------------------------------------------------------- model descriptions
def _variables(md):
    return [(v.name, v.valueReference, v.causality, v.variability, v.initial, v.start, v.unit,
             v.displayUnit, v.min, v.max, v.description) for v in md.modelVariables
            if v.causality != "independent"]


@pytest.mark.parametrize("name", NAMES)
def test_fmi3_model_description_is_the_fmi2_one(fmu_paths, fmi3_fmu_paths, name):
    """Same scalars (names, value references, causality, variability, initial, start, unit,
    bounds), the same output dependencies and initial unknowns, the same token; only FMI 3.0's
    type names and its independent variable differ."""
    md2 = fmpy.read_model_description(str(fmu_paths[name]))
    md3 = fmpy.read_model_description(str(fmi3_fmu_paths[name]))
    assert (md2.fmiVersion, md3.fmiVersion) == ("2.0", "3.0")
    assert md3.guid == md2.guid  # FMI 3.0's instantiationToken, as fmpy reads it
    assert md3.coSimulation.modelIdentifier == md2.coSimulation.modelIdentifier == name
    assert _variables(md3) == _variables(md2)
    types = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}
    assert [types[v.type] for v in md2.modelVariables] == \
        [v.type for v in md3.modelVariables if v.causality != "independent"]
    time = md3.modelVariables[0]
    assert (time.name, time.valueReference, time.causality, time.type) == ("time", 0, "independent", "Float64")

    def structure(unknowns):
        return [(u.variable.name, None if u.dependencies is None else [d.name for d in u.dependencies])
                for u in unknowns]
    assert structure(md3.outputs) == structure(md2.outputs)
    assert structure(md3.initialUnknowns) == structure(md2.initialUnknowns)
    assert md2.outputs, "every component has outputs"


@pytest.mark.parametrize("name", NAMES)
def test_model_description_read_maps_fmi3_types(fmu_paths, fmi3_fmu_paths, name):
    two, three = model_description.read(fmu_paths[name]), model_description.read(fmi3_fmu_paths[name])
    assert [v.type for v in three.modelVariables if v.causality != "independent"] == \
        [v.type for v in two.modelVariables]


# ---------------------------------------------------------------- the paper's loop, both versions
def _run(name, tmp_path, fmu_dir, version, overrides):
    scenario = load_scenario(name, [f"fmi_version={version}", *overrides], fmu_dir=fmu_dir)
    assert {md.fmiVersion for md in scenario.model_descriptions.values()} == {f"{version}.0"}
    summary = run_scenario(scenario, RunOptions(output=tmp_path / f"{name}-fmi{version}.mcap"))
    assert summary.outcome == "complete", summary.result.error
    return summary, read_log(summary.log_path)


@pytest.mark.parametrize("name,overrides", [
    ("tracking-compensated", ["stop_time=1.0"]),
    ("realistic-200fps", ["stop_time=1.0", "algorithm=jacobi"]),   # frame delay, pixel noise, 5 ms camera
])
def test_fmi2_and_fmi3_give_identical_trajectories(fmu_dir, tmp_path, name, overrides):
    """The same C code behind either API: every logged value of every instance at every
    communication point is bit-identical (the JSON messages are byte-equal)."""
    s2, log2 = _run(name, tmp_path, fmu_dir, 2, overrides)
    s3, log3 = _run(name, tmp_path, fmu_dir, 3, overrides)
    assert log2["metadata"]["run"]["fmi_version"] == "2" and log3["metadata"]["run"]["fmi_version"] == "3"
    assert log2["metadata"]["fmus"] != log3["metadata"]["fmus"]   # different files were run
    assert log2["counts"] == log3["counts"] and sum(log2["points"].values()) > 2000
    topics = [t for t in log2["messages"] if t != "/cosim/status"]
    for topic in topics:
        assert [(t, d) for tp, t, d in log2["raw"] if tp == topic] == \
            [(t, d) for tp, t, d in log3["raw"] if tp == topic], topic
    # and the loop did something: the image error moved by many pixels over the run
    errors = [np.linalg.norm(m["e"]) for _, m in log3["messages"]["/visual_controller"]]
    assert max(errors) - min(errors) > 10.0
    assert s2.final_error_px == s3.final_error_px and s2.rms_error_px == s3.rms_error_px


def test_fmi_version_key_is_checked(fmu_dir):
    for bad in ("fmi_version=4", "fmi_version=3.0", "fmi_version=true"):
        with pytest.raises(ScenarioError) as exc:
            load_scenario("tracking-kinematic", [bad], fmu_dir=fmu_dir)
        assert exc.value.key == "fmi_version", str(exc.value)


# ---------------------------------------------------------------- FMI 3.0 specifics
def test_time_is_value_reference_0_and_read_only(fmi3_fmu_paths):
    with FMUInstance(fmi3_fmu_paths["Target"], "target") as t:
        for k in range(3):
            assert t.get("time") == pytest.approx(k * 0.01, abs=1e-15)
            np.testing.assert_allclose(t.get("x_d"), o.spiral(k * 0.01)[0], rtol=0, atol=1e-12)
            t.step(None, 0.01)
        with pytest.raises(FMICallException) as exc:
            t.fmu.setFloat64([0], [1.0])
        assert exc.value.status == ERROR
        assert any("time" in m and "cannot be set" in m for m in t.texts(ERROR)), t.messages


def test_value_count_must_match_value_references(fmi3_fmu_paths):
    """All variables are scalars: nValues != nValueReferences is an error that names both."""
    with FMUInstance(fmi3_fmu_paths["Camera"], "camera") as c:
        vr = c.variables["p[1]"].valueReference
        vrs = (ctypes.c_uint32 * 1)(vr)
        values = (ctypes.c_double * 2)(0.5, 0.5)
        status = c.raw_status("SetFloat64", vrs, 1, values, 2)
        assert status == ERROR
        assert any("2 values for 1 value references" in m for m in c.texts(ERROR)), c.messages


@pytest.mark.parametrize("getter", ["getInt32", "getFloat32", "getInt64", "getBoolean"])
def test_wrong_type_names_the_fmi3_type(fmi3_fmu_paths, getter):
    with FMUInstance(fmi3_fmu_paths["Camera"], "camera") as c:
        c.set("p", [0.6, 0.1, 0.3])
        vr = c.variables["s[1]"].valueReference
        with pytest.raises(FMICallException) as exc:
            getattr(c.fmu, getter)([vr])
        assert exc.value.status == ERROR
        assert any(f"s[1] (value reference {vr}) is of type Float64" in m for m in c.texts(ERROR)), c.messages


def _raw_slave(path, tmp_path, name="raw"):
    md = fmpy.read_model_description(str(path))
    unzip = fmpy.extract(str(path), unzipdir=str(tmp_path / name))
    return md, FMU3Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                         instanceName=name)


@pytest.mark.parametrize("case", ["event mode", "wrong token"])
def test_instantiation_refused_with_a_reason(fmi3_fmu_paths, tmp_path, case):
    md, slave = _raw_slave(fmi3_fmu_paths["Plant"], tmp_path)
    messages = []
    if case == "wrong token":
        slave.guid = "{not-%s-this-one}"
    try:
        with pytest.raises(Exception, match="Failed to instantiate"):
            slave.instantiate(eventModeUsed=case == "event mode",
                              logMessage=lambda env, status, cat, msg: messages.append((status, msg.decode())))
    finally:
        slave.freeLibrary()
    assert messages and all(s == ERROR for s, _ in messages)
    if case == "event mode":
        assert "no event mode" in messages[0][1]
    else:  # FMI 3.0 messages are plain text: the '%' from the importer arrives once, not doubled
        assert "{not-%s-this-one}" in messages[0][1] and "%%" not in messages[0][1]


def test_model_exchange_is_refused(fmi3_fmu_paths, tmp_path):
    md, slave = _raw_slave(fmi3_fmu_paths["Target"], tmp_path)
    messages = []
    from fmpy.fmi3 import fmi3InstanceEnvironment, fmi3LogMessageCallback
    callback = fmi3LogMessageCallback(lambda env, status, cat, msg: messages.append(msg.decode()))
    try:
        instance = slave.fmi3InstantiateModelExchange(b"me", md.guid.encode(), b"", False, False,
                                                      fmi3InstanceEnvironment(), callback)
    finally:
        slave.freeLibrary()
    assert not instance
    assert messages == ["this FMU supports co-simulation only"]


@pytest.mark.parametrize("call", ["EnterEventMode", "EnterStepMode", "EnterConfigurationMode",
                                  "EvaluateDiscreteStates"])
def test_interfaces_not_provided_refuse_with_a_reason(fmi3_fmu_paths, call):
    with FMUInstance(fmi3_fmu_paths["Target"], "target") as t:
        assert t.raw_status(call) == ERROR
        assert any(f"fmi3{call}" in m for m in t.texts(ERROR)), t.messages
        t.step(None, 1e-3)   # a refused call changes nothing: the instance still steps
        np.testing.assert_allclose(t.get("x_d"), o.spiral(1e-3)[0], rtol=0, atol=1e-12)


# ---------------------------------------------------------------- both versions
def test_parameter_is_fixed_after_initialization(any_fmu_paths):
    with FMUInstance(any_fmu_paths["Camera"], "camera") as c:
        with pytest.raises(FMICallException) as exc:
            c.set("alpha", 900.0)
        assert exc.value.status == ERROR
        assert any("alpha is fixed after initialization" in m for m in c.texts(ERROR)), c.messages
        assert c.get("s").shape == (3,)   # still usable


def test_outputs_cannot_be_set_and_step_needs_initialization(any_fmu_paths):
    with FMUInstance(any_fmu_paths["Plant"], "plant", initialize=False) as p:
        with pytest.raises(FMICallException):
            p.step(0.0, 1e-3)
        assert any("DoStep is not allowed in state 'instantiated'" in m for m in p.texts(ERROR)), p.messages
        with pytest.raises(FMICallException):
            p.set("x[1]", 1.0)
        assert any("x[1] is calculated by the FMU and cannot be set" in m for m in p.texts(ERROR)), p.messages


def test_fmu_state_round_trip(any_fmu_paths):
    """canGetAndSetFMUstate/State: a saved state, restored, replays the same steps exactly."""
    with FMUInstance(any_fmu_paths["Plant"], "plant") as p:
        get, set_, free = ("getFMUstate", "setFMUstate", "freeFMUstate") if p.version == 2 else \
            ("getFMUState", "setFMUState", "freeFMUState")
        p.set("q_dot_ref", [0.5, -0.2, 0.01])
        p.step(0.0, 1e-3)
        state = getattr(p.fmu, get)()
        p.step(1e-3, 1e-3)
        after = p.get("q")
        getattr(p.fmu, set_)(state)
        q1, _ = o.plant_step_rk4(o.ik([0.63, 0.22, 0.35]), np.zeros(3), [0.5, -0.2, 0.01], o.X_TRUE, 1e-3, 5)
        np.testing.assert_allclose(p.get("q"), q1, rtol=0, atol=1e-11)  # back at t = 1 ms (q0 decimal rounding)
        p.step(1e-3, 1e-3)
        np.testing.assert_array_equal(p.get("q"), after)
        getattr(p.fmu, free)(state)


# ---------------------------------------------------------------- command line
def test_cli_runs_the_fmi3_build(fmu_dir, fmi3_fmu_paths, tmp_path, capsys):
    from cosim import cli
    out = tmp_path / "run.mcap"
    code = cli.main(["run", "tracking-kinematic", "--fmi", "3", "--set", "stop_time=0.05", "--out", str(out),
                     "--fmu-dir", str(fmu_dir), "--quiet"])
    assert code == 0, capsys.readouterr().err
    log = read_log(out)
    assert log["metadata"]["run"]["fmi_version"] == "3"
    sha = {name: f.split("sha256:")[1] for name, f in log["metadata"]["fmus"].items()}
    assert sha["plant"] == hashlib.sha256(fmi3_fmu_paths["Plant"].read_bytes()).hexdigest()


def test_cli_rejects_an_unknown_fmi_version(capsys):
    from cosim import cli
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", "tracking-kinematic", "--fmi", "4"])
    assert exc.value.code == 2
    assert "invalid choice: 4" in capsys.readouterr().err


def test_cli_build_covers_both_versions(fmu_dir, fmi3_fmu_paths, capsys):
    """`build` (both versions) and `build --fmi 3` on the session's up-to-date folder: nothing is
    recompiled, and each FMU is reported where its version lives, the tick executor in lib/."""
    from cosim import cli
    capsys.readouterr()
    executor = f"current {fmu_dir / 'lib' / 'tick_executor.so'}"
    assert cli.main(["build", "--fmu-dir", str(fmu_dir)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert sorted(lines) == sorted([f"current {fmu_dir / f'{n}.fmu'}" for n in NAMES] +
                                   [f"current {fmu_dir / 'fmi3' / f'{n}.fmu'}" for n in NAMES] + [executor])
    assert cli.main(["build", "--fmu-dir", str(fmu_dir), "--fmi", "3"]) == 0
    assert sorted(capsys.readouterr().out.splitlines()) == \
        sorted([f"current {p}" for p in fmi3_fmu_paths.values()] + [executor])
