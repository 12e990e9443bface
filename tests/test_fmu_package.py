"""The FMU files: validation, stand-alone simulation, modelDescription vs variables.toml,
packaging, source build and reproducible builds."""

import os
import re
import shutil
import sys
import xml.etree.ElementTree as ET
import zipfile
from concurrent.futures import ThreadPoolExecutor

import fmpy
import fmpy.validation
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import oracle as o  # noqa: E402
from fmu_driver import FMUInstance  # noqa: E402

from cosim.fmu import build, codegen, model_description  # noqa: E402
from cosim.fmu.spec import COMPONENTS_DIR, load_component  # noqa: E402

FOLDERS = {"Plant": "plant", "Camera": "camera", "Target": "target",
           "VisualController": "visual_controller", "Compensator": "compensator"}
NAMES = list(FOLDERS)


def test_every_component_is_built(any_fmu_paths):
    assert set(any_fmu_paths) == set(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_validate_fmu(any_fmu_paths, name):
    """fmpy's validation (schema, structure) of the FMI 2.0 and the FMI 3.0 build."""
    assert fmpy.validation.validate_fmu(str(any_fmu_paths[name])) == []


# ---------------------------------------------------------------- simulate alone
# Tolerances below: same formulas as the oracle on O(1) values (m, rad, rad/s) -> 1e-12 absolute,
# pixels O(100) -> 1e-9 px; q0 + t q'_ref differs from the FMU's summed steps by ~1e-16 per step.
Q0 = np.array([-0.170097759987329, 1.178939924960308, -0.2])  # Plant q0 default (variables.toml)
QD = np.array([0.4, -0.3, 0.05])


def _rows(result, base, n=3):
    return np.column_stack([result[f"{base}[{i}]"] for i in range(1, n + 1)])


def _check_plant(r):
    # kinematic mode with a constant q'_ref: q(t) = q0 + t q'_ref (up to summing the steps),
    # q' = 0 at t = 0 (state) and q'_ref after the first step
    for t, x, xd in zip(r["time"], _rows(r, "x"), _rows(r, "x_dot")):
        np.testing.assert_allclose(x, o.fk(Q0 + t * QD), rtol=0, atol=1e-12)
        np.testing.assert_allclose(xd, o.fk_rate(Q0 + t * QD, QD) if t > 0 else 0.0, rtol=0, atol=1e-12)


def _check_camera(r):
    p = [0.6, 0.1, 0.3]
    np.testing.assert_allclose(_rows(r, "s"), np.tile(o.project(p), (len(r), 1)), rtol=0, atol=1e-9)
    assert np.all(r["in_view"])


def _check_target(r):
    for t, x in zip(r["time"], _rows(r, "x_d")):
        np.testing.assert_allclose(x, o.spiral(t)[0], rtol=0, atol=1e-12)


def _check_vc(r):
    # constant inputs and e = 0: p_hat does not adapt, q'_d is constant = oracle
    q = np.array([0.2, 1.1, -0.1])
    s = np.array([300.0, 200.0, 50.0])
    ref = o.vc_output(s, [0, 0, 0], s, [5.0, -3.0, 1.0], q, o.true_p(1.2 * o.THETA, 1.1 * o.ALPHA), 10.0)
    np.testing.assert_allclose(_rows(r, "q_dot_d"), np.tile(ref["q_dot_d"], (len(r), 1)),
                               rtol=0, atol=1e-12 * np.abs(ref["q_dot_d"]).max())


def _check_compensator(r):
    # q' = q'_d constant: q'~ = 0, no adaptation, w = q'_d: q'_ref = C(q, q', X_hat0) q'_d
    q = np.array([0.0, 0.7, 0.0])
    ref = o.compensator_output(QD, q, QD, QD, 1.5 * o.X_TRUE, 200.0, 1e-3)["q_dot_ref"]
    np.testing.assert_allclose(_rows(r, "q_dot_ref"), np.tile(ref, (len(r), 1)), rtol=0, atol=1e-12)


SIMULATIONS = {
    "Plant": ({"mode": 0, **{f"q_dot_ref[{i + 1}]": QD[i] for i in range(3)}}, _check_plant),
    "Camera": ({"p[1]": 0.6, "p[2]": 0.1, "p[3]": 0.3}, _check_camera),
    "Target": ({}, _check_target),
    "VisualController": ({"q[1]": 0.2, "q[2]": 1.1, "q[3]": -0.1, "s[1]": 300.0, "s[2]": 200.0,
                          "s[3]": 50.0, "s_d[1]": 300.0, "s_d[2]": 200.0, "s_d[3]": 50.0,
                          "s_d_dot[1]": 5.0, "s_d_dot[2]": -3.0, "s_d_dot[3]": 1.0}, _check_vc),
    "Compensator": ({"q[2]": 0.7, **{f"q_dot_d[{i + 1}]": QD[i] for i in range(3)},
                     **{f"q_dot[{i + 1}]": QD[i] for i in range(3)}}, _check_compensator),
}


@pytest.mark.parametrize("name", NAMES)
def test_simulates_alone(any_fmu_paths, name):
    """fmpy.simulate_fmu runs each FMU (FMI 2.0 and 3.0) on its own, with fmpy's validation, and
    the recorded outputs agree with the oracle."""
    start_values, check = SIMULATIONS[name]
    messages = []
    status_arg = 2 if fmpy.read_model_description(str(any_fmu_paths[name])).fmiVersion == "2.0" else 1
    result = fmpy.simulate_fmu(str(any_fmu_paths[name]), start_time=0.0, stop_time=0.05, step_size=1e-3,
                               output_interval=1e-3, start_values=start_values,
                               logger=lambda *args: messages.append(args))
    assert len(result) == 51 and result["time"][-1] == pytest.approx(0.05)
    for field in result.dtype.names:
        assert np.all(np.isfinite(result[field].astype(float))), field
    check(result)
    assert not [m for m in messages if m[status_arg] >= 2], messages  # no error logged


# ---------------------------------------------------------------- modelDescription
def _start(var):
    if var.start is None:
        return None
    if var.type == "Real":
        return float(var.start)
    if var.type == "Integer":
        return int(var.start)
    assert var.start in ("true", "false"), var.start
    return var.start == "true"


@pytest.mark.parametrize("name", NAMES)
def test_model_description_matches_variables_toml(any_fmu_paths, name):
    spec = load_component(COMPONENTS_DIR / FOLDERS[name])
    md = model_description.read(any_fmu_paths[name])  # FMI 3.0 type names mapped to FMI 2.0's
    assert md.modelName == spec.name == name
    assert md.coSimulation.modelIdentifier == name
    if md.fmiVersion == "3.0":
        time = md.modelVariables.pop(0)   # FMI 3.0's independent variable, not in variables.toml
        assert (time.name, time.valueReference, time.causality) == ("time", 0, "independent")
    got = [(v.name, v.valueReference, v.causality, v.type, v.variability, _start(v), v.unit)
           for v in md.modelVariables]
    want = [(s.name, s.value_reference, s.causality, s.type, s.variability, s.start,
             s.unit if s.type == "Real" else None) for s in spec.scalars]
    assert got == want
    # initial where the table fixes it (fmpy fills in FMI's default for inputs)
    assert [v.initial for v, s in zip(md.modelVariables, spec.scalars) if s.initial] == \
        [s.initial for s in spec.scalars if s.initial]
    for v, s in zip(md.modelVariables, spec.scalars):
        if s.max is not None:
            assert float(v.max) == s.max, s.name
        low = s.min if s.min is not None else s.above
        if low is not None and s.type != "Boolean":
            assert float(v.min) == low, s.name
    # ModelStructure: every output, with exactly the inputs it declares in depends_on
    outputs = {u.variable.name: sorted(d.name for d in (u.dependencies or [])) for u in md.outputs}
    inputs = spec.by_causality("input")
    assert outputs == {s.name: sorted(i.name for i in inputs if i.field in s.depends_on)
                       for s in spec.by_causality("output")}
    assert len({v.valueReference for v in md.modelVariables}) == len(md.modelVariables)


def test_camera_delay_line_is_sized_by_the_generated_max_of_delay_frames():
    spec = load_component(COMPONENTS_DIR / "camera")
    header = codegen.variables_header(spec)
    m = re.search(r"^#define\s+CAMERA_DELAY_FRAMES_MAX\s+(\d+)\b", header, re.M)
    assert m and int(m.group(1)) == spec.variable("delay_frames").max
    config = (COMPONENTS_DIR / "camera" / "config.h").read_text()
    assert "line[CAMERA_DELAY_FRAMES_MAX + 1]" in config and "MAX_DELAY" not in config


@pytest.mark.parametrize("name", NAMES)
def test_fmu_zip_contents(any_fmu_paths, name):
    with zipfile.ZipFile(any_fmu_paths[name]) as z:
        files = set(z.namelist())
        assert z.testzip() is None
        md = ET.fromstring(z.read("modelDescription.xml"))
        version = int(md.get("fmiVersion")[0])
        platform = {2: "linux64", 3: "x86_64-linux"}[version]   # FMI 3.0 names platforms by tuple
        assert {"modelDescription.xml", "sources/buildDescription.xml",
                f"binaries/{platform}/{name}.so"} <= files
        build_desc = ET.fromstring(z.read("sources/buildDescription.xml"))
    config = build_desc.find("BuildConfiguration")
    assert config.get("modelIdentifier") == name
    listed = {f.get("name") for f in build_desc.iter("SourceFile")}
    assert listed == {"fmi_instance.c", "solver.c", f"fmi{version}_wrapper.c", "model.c", "variables.c"}
    if version == 2:   # FMI 3.0 lists sources in buildDescription.xml only
        assert {f.get("name") for f in md.iter("File")} == listed
    assert {f"sources/{f}" for f in listed} <= files
    # every header the sources include is shipped too
    assert {"sources/fmi_model.h", "sources/fmi_instance.h", "sources/solver.h", "sources/config.h",
            "sources/variables.h"} <= files


@pytest.mark.slow
def test_source_fmu_builds_with_fmpy(any_fmu_paths, tmp_path):
    """fmpy.build.build_platform_binary compiles the shipped sources of the Camera (FMI 2.0 and
    3.0); the rebuilt binary gives the oracle's outputs. One component only (cmake costs ~2 s a
    build): every FMU ships the same file set, which test_fmu_zip_contents checks for all five."""
    import fmpy.build

    if shutil.which("cmake") is None:   # .ci/run installs it and sets SCARA_COSIM_CI: there it must run
        if os.environ.get("SCARA_COSIM_CI"):
            pytest.fail("cmake is not installed, and CI requires this test to run")
        pytest.skip("cmake is not installed")
    unzipdir, build_dir = tmp_path / "fmu", tmp_path / "build"
    build_dir.mkdir()
    fmpy.extract(str(any_fmu_paths["Camera"]), unzipdir=str(unzipdir))
    lib, = (unzipdir / "binaries").glob("*/Camera.so")
    lib.unlink()
    fmpy.build.build_platform_binary(str(unzipdir), build_dir=str(build_dir))
    assert lib.is_file()
    p, pd = np.array([0.6, 0.1, 0.3]), np.array([0.1, -0.2, 0.3])
    with FMUInstance(any_fmu_paths["Camera"], "rebuilt", {"theta": 0.3, "delay_frames": 1},
                     unzipdir=unzipdir) as c:
        c.set("p", p)
        c.set("p_dot", pd)
        np.testing.assert_allclose(c.get("s"), o.project(p, theta=0.3), rtol=0, atol=1e-9)
        c.step(0.0, 1e-3)
        c.set("p", p + 0.1)
        np.testing.assert_allclose(c.get("s"), o.project(p, theta=0.3), rtol=0, atol=1e-9)
        np.testing.assert_allclose(c.get("s_dot"), o.project_rate(p, pd, theta=0.3), rtol=0, atol=1e-9)


@pytest.mark.slow
def test_builds_are_byte_identical(fmu_paths, tmp_path):
    """build_component(force=True) twice gives the same bytes; every component's rebuild in
    another folder equals the session's build (no path or time stamp leaks into the FMU)."""
    first = build.build_component("camera", tmp_path / "a", force=True)
    again = build.build_component("camera", tmp_path / "a", force=True)
    assert first.rebuilt and again.rebuilt and first.path == again.path
    camera_bytes = first.path.read_bytes()
    # the five rebuilds run two at a time (the compiler runs in a subprocess) to save time
    with ThreadPoolExecutor(max_workers=2) as pool:
        rebuilt = list(pool.map(lambda f: build.build_component(f, tmp_path / "b", force=True),
                                FOLDERS.values()))
    for name, built in zip(FOLDERS, rebuilt):
        assert built.rebuilt and built.path.name == f"{name}.fmu"
        assert built.path.read_bytes() == fmu_paths[name].read_bytes(), name
        if name == "Camera":
            assert built.path.read_bytes() == camera_bytes
    # unchanged inputs: not rebuilt without force, and the file is untouched
    stamp = first.path.stat().st_mtime_ns
    assert not build.build_component("camera", tmp_path / "a").rebuilt
    assert first.path.stat().st_mtime_ns == stamp and first.path.read_bytes() == camera_bytes


LOGGER_PROBE = r"""
import sys, fmpy
from fmpy.fmi2 import FMU2Slave
md = fmpy.read_model_description(sys.argv[1])
fmu = FMU2Slave(guid="{bad-%d%%}", unzipDirectory=fmpy.extract(sys.argv[1], unzipdir=sys.argv[2]),
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="probe")
try:
    fmu.instantiate()  # fmpy's default callbacks: a native logger that printf-formats the message
except Exception as exc:
    print("instantiate:", exc)
"""


def test_logger_message_is_not_a_format_string(fmu_paths, tmp_path):
    """FMI 2.0's logger takes `message` as a printf format (plus arguments). Text the FMU already
    formatted must not be re-interpreted by an importer that formats it: a '%' that came from the
    importer (here in a wrong GUID) must reach the log literally. Run in a subprocess because a
    '%s' there could crash the importer."""
    import subprocess

    r = subprocess.run([sys.executable, "-c", LOGGER_PROBE, str(fmu_paths["Target"]), str(tmp_path / "fmu")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "instantiate: Failed to instantiate model" in r.stdout  # the wrong GUID is refused
    assert "{bad-%d%%}" in r.stdout, r.stdout


@pytest.mark.slow
def test_fmi3_build_is_byte_identical(fmi3_fmu_paths, tmp_path):
    """The FMI 3.0 build is as reproducible as the FMI 2.0 one: a forced rebuild of the Camera in
    another folder equals the session's FMI 3.0 Camera byte for byte."""
    again = build.build_component("camera", tmp_path, force=True, fmi_version=3)
    assert again.rebuilt and again.path == tmp_path / "fmi3" / "Camera.fmu"
    assert again.path.read_bytes() == fmi3_fmu_paths["Camera"].read_bytes()



def _write_same_archive(path, barrier, rounds=60):
    barrier.wait()   # start together: the race is in the last rename, a few ms per round
    for _ in range(rounds):
        build.write_zip(path, {"a.bin": os.urandom(1) * 200_000, "modelDescription.xml": b"<x/>"})


def test_two_processes_writing_one_fmu_at_once_both_succeed(tmp_path):
    """Parallel test workers and two terminals build the same FMU at the same time: each writes its
    own temporary file, so neither finds its temporary renamed away by the other, and what is left
    is a whole archive."""
    import multiprocessing
    target = tmp_path / "Plant.fmu"
    ctx = multiprocessing.get_context("spawn")
    barrier = ctx.Barrier(2)
    writers = [ctx.Process(target=_write_same_archive, args=(target, barrier)) for _ in range(2)]
    for w in writers:
        w.start()
    for w in writers:
        w.join(120)
    assert [w.exitcode for w in writers] == [0, 0]
    with zipfile.ZipFile(target) as z:
        assert z.testzip() is None and sorted(z.namelist()) == ["a.bin", "modelDescription.xml"]
    assert [p.name for p in tmp_path.iterdir()] == ["Plant.fmu"]


def test_a_process_checks_a_component_again_only_when_a_file_it_builds_from_or_into_changes(tmp_path,
                                                                                             monkeypatch):
    """`build_component` remembers a component it found up to date (a study checks the FMUs before
    every row): it runs the check again when a stat of any input or output changed, and only then."""
    component = tmp_path / "src" / "camera"
    shutil.copytree(build.COMPONENTS_DIR / "camera", component)
    out = tmp_path / "fmus"
    first = build.build_component(component, out)
    assert first.rebuilt
    checks = []
    check = build._build_component
    monkeypatch.setattr(build, "_build_component", lambda *a: checks.append(a[0]) or check(*a))
    assert not build.build_component(component, out).rebuilt and checks == []            # remembered
    source = component / "model.c"
    source.write_text(source.read_text() + "\n/* edited */\n")
    assert build.build_component(component, out).rebuilt and len(checks) == 1            # new content
    assert not build.build_component(component, out).rebuilt and len(checks) == 1
    os.utime(component / "config.h", ns=(1, 1))
    assert not build.build_component(component, out).rebuilt and len(checks) == 2        # touched only
    first.path.unlink()
    assert build.build_component(component, out).rebuilt and len(checks) == 3            # output gone
    assert build.build_component(component, out, force=True).rebuilt and len(checks) == 4
    monkeypatch.setenv("CC", "cc -O1")
    assert build.build_component(component, out).rebuilt and len(checks) == 5            # compiler setting
    (component / "NOTES").write_text("a file the folder did not hold\n")
    build.build_component(component, out)
    assert len(checks) == 6                                                              # a file added


def test_a_process_checks_the_tick_executor_again_only_when_its_source_or_library_changes(tmp_path, monkeypatch):
    source = tmp_path / "tick_executor.c"
    shutil.copy(build.EXECUTOR_SOURCE, source)
    monkeypatch.setattr(build, "EXECUTOR_SOURCE", source)
    out = tmp_path / "fmus"
    first = build.build_executor(out)
    assert first.rebuilt and first.path == out / "lib" / "tick_executor.so"
    checks = []
    check = build._build_executor
    monkeypatch.setattr(build, "_build_executor", lambda *a: checks.append(a[0]) or check(*a))
    assert not build.build_executor(out).rebuilt and checks == []                        # remembered
    os.utime(source, ns=(1, 1))
    assert not build.build_executor(out).rebuilt and len(checks) == 1                    # touched only
    source.write_text(source.read_text() + "\n/* edited */\n")
    assert build.build_executor(out).rebuilt and len(checks) == 2                        # new content
    first.path.unlink()
    assert build.build_executor(out).rebuilt and len(checks) == 3                        # library gone
    assert not build.build_executor(out).rebuilt and len(checks) == 3
