"""Figures: every shipped log gives its PNGs, and they show the logged data."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from cosim.analysis.plot import compare_figures, log_figures
from cosim.run import RunOptions, run_scenario
from cosim.system.scenario import load_scenario, shipped_scenarios

REPO = Path(__file__).resolve().parent.parent
BASIC = {"features.png", "error.png", "vision_estimates.png", "image_plane.png"}
WITH_COMPENSATOR = BASIC | {"velocity_error.png", "robot_estimates.png"}
# the default run draws the tracking logs (the other tests here read them anyway): with and without the
# compensator's figures; every other shipped log's figures are a slow test
QUICK = {"tracking-kinematic", "tracking-dynamic", "tracking-compensated"}


@pytest.fixture(scope="module")
def figures(paper_logs, tmp_path_factory):
    """name -> the PNGs of that shipped log, drawn once for the module."""
    drawn = {}

    def draw(name):
        if name not in drawn:
            drawn[name] = log_figures(paper_logs[name].log, tmp_path_factory.mktemp(name))
        return drawn[name]
    return draw


def _is_picture(path):
    img = imread(path)
    return img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 500 and float(img[..., :3].std()) > 0.05


@pytest.mark.parametrize("name", [n if n in QUICK else pytest.param(n, marks=pytest.mark.slow)
                                  for n in shipped_scenarios()])
def test_every_shipped_log_gives_its_figures(paper_logs, figures, name):
    scenario = paper_logs[name].scenario
    paths = figures(name)
    expected = WITH_COMPENSATOR if "compensator" in scenario.data["instances"] else BASIC
    assert {p.name for p in paths} == expected
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and _is_picture(p), p


def test_figures_change_with_the_data(figures):
    a, b = figures("tracking-kinematic"), figures("tracking-dynamic")
    for pa, pb in zip(a, b):
        ia, ib = imread(pa), imread(pb)
        assert ia.shape != ib.shape or np.abs(ia - ib).mean() > 1e-3, pa.name


def test_compare_overlays_several_logs(paper_logs, tmp_path):
    logs = [paper_logs[n].log for n in ("tracking-kinematic", "tracking-dynamic", "tracking-compensated")]
    paths = compare_figures(logs, tmp_path)
    assert {p.name for p in paths} == {"compare_error.png", "compare_image_plane.png"}
    single = compare_figures(logs[:1], tmp_path / "one")
    # three curves draw more ink than one
    ink = lambda p: float((imread(p)[..., :3].mean(axis=2) < 0.9).mean())  # noqa: E731
    assert ink(paths[0]) > 1.2 * ink(single[0])


def test_cli_plot(fmu_dir, tmp_path):
    # the command's wiring, not the figures (above): short logs, read again in the subprocess
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    logs = [run_scenario(load_scenario(name, ["stop_time=0.5"], fmu_dir=fmu_dir),
                         RunOptions(output=tmp_path / f"{name}.mcap")).log_path
            for name in ("tracking-compensated", "tracking-dynamic")]
    r = subprocess.run([sys.executable, "-m", "cosim", "plot", str(logs[0]), "--compare", str(logs[1]),
                        "--out", str(tmp_path / "fig")],
                       capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert len(r.stdout.split()) == 8 and all(Path(p).is_file() for p in r.stdout.split())
    bad = subprocess.run([sys.executable, "-m", "cosim", "plot", str(tmp_path / "missing.mcap")],
                         capture_output=True, text=True, env=env)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
