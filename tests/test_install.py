"""A normal install: a wheel, in a fresh virtual environment, with no source tree in sight.

The wheel carries the components' C sources as package data; the first run builds the FMUs
into the per-user cache and runs. Slow (it installs the dependencies into a new venv), so it
runs in CI's slow pass, not in the default suite.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def sh(*args, **kwargs):
    return subprocess.run([str(a) for a in args], capture_output=True, text=True, timeout=600, **kwargs)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(bin folder of a fresh venv with the wheel installed, environment to run it in)."""
    root = tmp_path_factory.mktemp("install")
    wheel = sh(sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", root / "dist", REPO)
    assert wheel.returncode == 0, wheel.stderr
    (whl,) = (root / "dist").glob("scara_cosim-*.whl")
    venv = sh(sys.executable, "-m", "venv", root / "venv")
    assert venv.returncode == 0, venv.stderr
    bin_dir = root / "venv" / "bin"
    pip = sh(bin_dir / "python", "-m", "pip", "install", "-q", whl)
    assert pip.returncode == 0, pip.stderr
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "SCARA_COSIM_FMU_DIR", "VIRTUAL_ENV")}
    env.update(XDG_CACHE_HOME=str(root / "cache"), PATH=f"{bin_dir}{os.pathsep}{env.get('PATH', '')}")
    return bin_dir, env, root


def test_the_wheel_ships_the_c_sources_and_runs_from_them(installed):
    bin_dir, env, root = installed
    where = sh(bin_dir / "python", "-c", "import cosim.fmu.spec as s; print(s.COMPONENTS_DIR, s.IN_CHECKOUT)",
               env=env, cwd=root)
    folder, in_checkout = where.stdout.split()
    assert "site-packages" in folder and in_checkout == "False"
    assert (Path(folder) / "plant" / "model.c").is_file() and (Path(folder) / "fmi" / "fmi_instance.c").is_file()
    assert (Path(folder).parent / "runtime" / "tick_executor.c").is_file()   # the compiled master's source
    assert (Path(folder).parent / "record" / "image_png.c").is_file()        # the camera image's encoder


def test_an_installed_run_builds_into_the_user_cache_and_writes_its_log(installed):
    bin_dir, env, root = installed
    work = root / "work"
    work.mkdir()
    run = sh(bin_dir / "scara-cosim", "run", "positioning-kinematic", "--set", "stop_time=1", "--quiet",
             "--out", work / "pk.mcap", env=env, cwd=work)
    assert run.returncode == 0, run.stderr
    assert "outcome           complete" in run.stdout and (work / "pk.mcap").is_file()
    assert "engine            compiled" in run.stdout   # built from the wheel's source, into the cache
    built = {p.name for p in (root / "cache").glob("scara-cosim/*/fmus/*.fmu")}
    assert built == {"Plant.fmu", "Camera.fmu", "Target.fmu", "VisualController.fmu", "Compensator.fmu"}
    assert [p.name for p in (root / "cache").glob("scara-cosim/*/fmus/lib/image_png.so")] == ["image_png.so"]
    check = sh(bin_dir / "scara-cosim", "validate", work / "pk.mcap", env=env, cwd=work)
    assert check.returncode in (0, 1) and "readable" in check.stdout and "Traceback" not in check.stderr
