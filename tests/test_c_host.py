"""An FMU built here, loaded by a non-Python host: tests/host/fmu_host.c, compiled in the test
with `cc` against the same FMI headers the FMU build uses, dlopens the extracted binary,
instantiates it with its own callbacks, sets parameters and inputs, initializes, steps and
prints outputs; the printed numbers are compared with the NumPy oracle. Both FMI versions."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import fmpy
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import oracle as o  # noqa: E402

from cosim.fmu import build  # noqa: E402

pytestmark = pytest.mark.slow   # compiles a C host, and needs the FMI 3.0 builds too

HOST_SOURCE = Path(__file__).parent / "host" / "fmu_host.c"
H = 1e-3          # s, communication step
STEPS = 50


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def host(request, fmu_paths, fmi3_fmu_paths, tmp_path_factory):
    """(compiled host executable, {model: (extracted FMU folder, model description)}) of one version."""
    version = request.param
    cc = shutil.which(os.environ.get("CC", "cc"))
    assert cc, "no C compiler 'cc' on PATH: the host test needs one (CI installs gcc)"
    out = tmp_path_factory.mktemp(f"host{version}")
    exe = out / "fmu_host"
    compile_ = subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror",
                               f"-DFMI_VERSION={version}", f"-I{build.FMI_HEADER_DIRS[version]}",
                               str(HOST_SOURCE), "-o", str(exe), "-ldl"], capture_output=True, text=True)
    assert compile_.returncode == 0, compile_.stderr
    paths = fmu_paths if version == 2 else fmi3_fmu_paths
    fmus = {}
    for name in ("Target", "Plant"):
        folder = fmpy.extract(str(paths[name]), unzipdir=str(out / name))
        fmus[name] = (folder, fmpy.read_model_description(str(paths[name])))
    return exe, fmus


def run_host(host, name, settings: dict, outputs: list[str], token=None):
    """Run the C host on FMU `name`; settings by FMI name (floats as r:, ints as i:).
    Returns (CompletedProcess, rows as an array: time then the outputs)."""
    exe, fmus = host
    folder, md = fmus[name]
    vr = {v.name: v.valueReference for v in md.modelVariables}
    args = [f"i:{vr[key]}={value}" if isinstance(value, int) else f"r:{vr[key]}={float(value)!r}"
            for key, value in settings.items()]
    cmd = [str(exe), folder, md.coSimulation.modelIdentifier, token or md.guid, repr(H), str(STEPS), *args,
           ",".join(str(vr[n]) for n in outputs)]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    rows = np.array([[float(x) for x in line.split()] for line in result.stdout.splitlines()]) \
        if result.returncode == 0 else None
    return result, rows


def test_target_spiral_from_a_c_host(host):
    """x_d(t) is analytic: the spiral of the spec around a centre the host sets, shape set as an
    integer; every communication point to 1e-12 m."""
    centre = np.array([0.5, 0.0, 0.4])
    result, rows = run_host(host, "Target", {"shape": 1, "centre[1]": 0.5, "centre[2]": 0.0, "centre[3]": 0.4},
                            ["x_d[1]", "x_d[2]", "x_d[3]", "x_d_dot[1]", "x_d_dot[2]", "x_d_dot[3]"])
    assert result.returncode == 0, result.stderr
    assert rows.shape == (STEPS + 1, 7)
    np.testing.assert_array_equal(rows[:, 0], np.arange(STEPS + 1) * H)
    default_centre = np.array([0.540, -0.046, 0.423])
    for t, *values in rows:
        x, xd = o.spiral(t)
        np.testing.assert_allclose(values[:3], x - default_centre + centre, rtol=0, atol=1e-12)
        np.testing.assert_allclose(values[3:], xd, rtol=0, atol=1e-12)


def test_plant_dynamics_from_a_c_host(host):
    """The dynamic plant (RK4, 5 sub-steps) from a start the host sets, with a held q'_ref the
    host sets before initialization: q, q' and the tool position x = fk(q) follow the oracle's
    RK4 step by step."""
    q0, u = np.array([0.1, 1.2, -0.15]), np.array([0.8, -0.5, 0.02])
    settings = {**{f"q0[{i + 1}]": q0[i] for i in range(3)}, **{f"q_dot_ref[{i + 1}]": u[i] for i in range(3)},
                "mode": 1, "n_sub": 5}
    names = [f"{b}[{i}]" for b in ("q", "q_dot", "x") for i in (1, 2, 3)]
    result, rows = run_host(host, "Plant", settings, names)
    assert result.returncode == 0, result.stderr
    q, v = q0.copy(), np.zeros(3)
    for k, (t, *values) in enumerate(rows):
        assert t == pytest.approx(k * H, abs=1e-15)
        np.testing.assert_allclose(values[0:3], q, rtol=0, atol=1e-12)
        np.testing.assert_allclose(values[3:6], v, rtol=0, atol=1e-10)
        np.testing.assert_allclose(values[6:9], o.fk(q), rtol=0, atol=1e-12)
        q, v = o.plant_step_rk4(q, v, u, o.X_TRUE, H, 5)
    assert np.linalg.norm(rows[-1, 1:4] - q0) > 1e-3   # it moved


def test_bad_parameter_reaches_the_c_hosts_logger(host):
    """A non-finite parameter is refused; the FMU's reason arrives through the host's own logger
    callback and the host exits 1."""
    result, _ = run_host(host, "Plant", {"l1": float("nan")}, ["x[1]"])
    assert result.returncode == 1
    assert "l1 = nan is not a finite number" in result.stderr
    assert "fmu_host: set Real/Float64 failed" in result.stderr


def test_wrong_token_is_refused_with_a_literal_message(host):
    """The host's FMI 2.0 logger formats the message as printf would: the FMU escaped the '%'
    of the importer's token, so it prints literally (FMI 3.0 messages are plain text)."""
    result, _ = run_host(host, "Target", {}, ["x_d[1]"], token="{bad-%s-%d}")
    assert result.returncode == 1
    assert "{bad-%s-%d} does not match" in result.stderr, result.stderr
    assert "fmu_host: instantiate failed" in result.stderr
