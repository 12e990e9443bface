"""Figures: every shipped log gives its PNGs, and they show the logged data; PDF and SVG open; the
image plane holds the whole path; decimation keeps the extremes."""

import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from cosim.analysis.compare_plot import compare_figures
from cosim.analysis.plot import FigureOptions, decimate, image_limits, log_figures, settled_index
from cosim.run import RunOptions, run_scenario
from cosim.system.scenario import load_scenario, shipped_scenarios

REPO = Path(__file__).resolve().parent.parent
BASIC = {"features.png", "error.png", "vision_estimates.png", "image_plane.png", "tool_path.png", "joints.png"}
WITH_COMPENSATOR = BASIC | {"velocity_error.png", "robot_estimates.png"}
# the default run draws two tracking logs (the other tests here read them anyway): with and without the
# compensator's figures; every other shipped log's figures are a slow test
QUICK = {"tracking-dynamic", "tracking-compensated"}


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
    a = {p.name: p for p in figures("tracking-dynamic")}
    b = {p.name: p for p in figures("tracking-compensated")}
    assert set(a) == BASIC
    for name in BASIC:
        ia, ib = imread(a[name]), imread(b[name])
        assert ia.shape != ib.shape or np.abs(ia - ib).mean() > 1e-3, name


def test_compare_overlays_several_logs(paper_logs, tmp_path):
    logs = [paper_logs[n].log for n in ("tracking-kinematic", "tracking-dynamic", "tracking-compensated")]
    paths = compare_figures(logs, tmp_path)
    names = ["compare_features", "compare_error", "compare_vision_estimates", "compare_image_plane",
             "compare_tool_path", "compare_velocity_error", "compare_robot_estimates"]
    assert [p.name for p in paths] == [n + ".png" for n in names]
    for p in paths:
        assert _is_picture(p), p
    single = compare_figures(logs[:1], tmp_path / "one")
    # the kinematic log alone has no compensator: no robot estimates
    assert [p.name for p in single] == [p.name for p in paths[:-1]]
    # three curves draw more ink than one
    ink = lambda p: float((imread(p)[..., :3].mean(axis=2) < 0.9).mean())  # noqa: E731
    for many, one in zip(paths[:-1], single[:-1]):
        assert ink(many) > 1.05 * ink(one), many.name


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
    # 8 figures of the compensated log, 7 overlays
    assert len(r.stdout.split()) == 15 and all(Path(p).is_file() for p in r.stdout.split())
    bad = subprocess.run([sys.executable, "-m", "cosim", "plot", str(tmp_path / "missing.mcap")],
                         capture_output=True, text=True, env=env)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr


def test_cli_plot_formats_and_options(fmu_dir, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    log = run_scenario(load_scenario("tracking-dynamic", ["stop_time=0.3"], fmu_dir=fmu_dir),
                       RunOptions(output=tmp_path / "t.mcap")).log_path
    r = subprocess.run([sys.executable, "-m", "cosim", "plot", str(log), "--format", "svg", "--dpi", "50",
                        "--max-points", "500", "--out", str(tmp_path / "svg")], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() and all(p.endswith(".svg") and Path(p).is_file() for p in r.stdout.split())
    for bad in (["--format", "gif"], ["--dpi", "0"], ["--max-points", "-1"]):
        b = subprocess.run([sys.executable, "-m", "cosim", "plot", str(log), *bad, "--out", str(tmp_path / "x")],
                           capture_output=True, text=True, env=env)
        assert b.returncode == 2 and "Traceback" not in b.stderr, bad


@pytest.fixture(scope="module")
def short_log(fmu_dir, tmp_path_factory):
    """A 0.5 s compensated run: every kind of figure, quickly."""
    out = tmp_path_factory.mktemp("short")
    from cosim.record.reader import read_log
    return read_log(run_scenario(load_scenario("tracking-compensated", ["stop_time=0.5"], fmu_dir=fmu_dir),
                                 RunOptions(output=out / "short.mcap")).log_path)


@pytest.mark.slow   # another full set of figures; the default run draws two
def test_figures_from_the_columns_are_those_of_the_messages(short_log, tmp_path):
    """The columnar reader feeds the figures exactly what message-by-message JSON decoding gives: the
    same log held in memory as decoded messages draws byte-identical PNGs. Only the channels drawn
    are decoded."""
    from cosim.record.reader import Channel, Log, read_log
    from logread import read_log as read_with_mcap
    ref = read_with_mcap(short_log.path)
    channels = {t: Channel(t, ref["schemas"][t], "", [lt for lt, _ in ms], [m for _, m in ms])
                for t, ms in ref["messages"].items() if ms}
    eager = Log(short_log.path, channels, ref["metadata"], ref["counts"], [])
    lazy = read_log(short_log.path)
    a, b = log_figures(eager, tmp_path / "messages"), log_figures(lazy, tmp_path / "columns")
    assert [p.name for p in a] == [p.name for p in b] and len(a) == len(WITH_COMPENSATOR)
    for pa, pb in zip(a, b):
        assert pa.read_bytes() == pb.read_bytes(), pa.name
    decoded = {t for t, ch in lazy.channels.items() if ch.decoded}
    assert decoded == {"/visual_controller", "/plant", "/target", "/compensator"}


@pytest.mark.slow   # another full set of figures; the default run draws two
def test_pdf_figures_render(short_log, tmp_path):
    if shutil.which("pdftoppm") is None:
        if os.environ.get("SCARA_COSIM_CI") == "1":
            pytest.fail("pdftoppm (Debian poppler-utils) is needed to open the PDF figures")
        pytest.skip("pdftoppm (poppler-utils) is not installed")
    paths = log_figures(short_log, tmp_path, FigureOptions(fmt="pdf", dpi=72))
    assert {p.name for p in paths} == {n.replace(".png", ".pdf") for n in WITH_COMPENSATOR}
    for p in paths:
        assert p.read_bytes()[:5] == b"%PDF-", p
        png = tmp_path / p.stem
        subprocess.run(["pdftoppm", "-png", "-r", "60", "-singlefile", str(p), str(png)], check=True)
        assert _is_picture(png.with_suffix(".png")), p


@pytest.mark.slow   # another full set of figures; the default run draws two
def test_svg_figures_parse(short_log, tmp_path):
    paths = log_figures(short_log, tmp_path, FigureOptions(fmt="svg"))
    assert {p.name for p in paths} == {n.replace(".png", ".svg") for n in WITH_COMPENSATOR}
    for p in paths:
        root = ET.parse(p).getroot()
        assert root.tag.endswith("svg"), p
        assert len(root.findall(".//{http://www.w3.org/2000/svg}path")) > 20, p


def test_figure_options_are_checked():
    with pytest.raises(ValueError):
        FigureOptions(fmt="gif")
    with pytest.raises(ValueError):
        FigureOptions(dpi=0)


def test_image_axes_hold_every_path_point(paper_logs):
    # a path leaving the image (as positioning-dynamic's, which reaches y1 = 668 px) and a real log's
    leaving = np.array([[150.0, 145.0], [440.0, 668.0], [700.0, -30.0], [-12.0, 300.0]])
    logs = [leaving] + [paper_logs["tracking-dynamic"].log.channel("visual_controller").array(k)
                        for k in ("s", "s_d")]
    for path in logs:
        (x0, x1), (y_bottom, y_top) = image_limits([path], 640, 480)
        assert y_bottom > y_top      # rows grow downwards
        assert x0 <= path[:, 0].min() and path[:, 0].max() <= x1
        assert y_top <= path[:, 1].min() and path[:, 1].max() <= y_bottom
        assert x0 <= 0 and x1 >= 640 and y_top <= 0 and y_bottom >= 480     # the border too


def test_decimation_keeps_the_extremes():
    rng = np.random.default_rng(1)
    t = np.linspace(0, 60, 600_001)
    y = np.column_stack([np.sin(t) + 0.01 * rng.standard_normal(len(t)), np.cos(3 * t)])
    y[123_457, 0], y[400_001, 0], y[7, 1] = 9.0, -7.0, 5.0      # single-sample spikes
    td, yd = decimate(t, y, 2000)
    assert len(td) <= 2100 and np.all(np.diff(td) > 0)
    assert td[0] == t[0] and td[-1] == t[-1]
    for k in range(2):
        assert yd[:, k].max() == y[:, k].max() and yd[:, k].min() == y[:, k].min()
    one_t, one = decimate(t, y[:, 0], 1000)
    assert one.max() == 9.0 and one.min() == -7.0 and len(one) <= 1100
    assert decimate(t[:50], y[:50], 2000)[0] is not None and len(decimate(t[:50], y[:50], 2000)[0]) == 50


def test_settled_index():
    t = np.linspace(0, 10, 1001)
    norm = 100 * np.exp(-t) * np.abs(np.cos(5 * t)) + 0.1     # dips below 5 % while still ringing
    i = settled_index(norm, 0.05)
    assert np.all(norm[i:] < 5) and norm[i - 1] >= 5 and norm[np.argmax(norm < 5)] < 5 and np.argmax(norm < 5) < i
    assert settled_index(np.zeros(10)) == 0 and settled_index(np.ones(10)) == 0


def test_a_transparent_figure_is_saved_as_savefig_saves_it(tmp_path):
    # the cropped PNG is RGB on the figure's own opaque face; asked for transparency, savefig's RGBA
    import matplotlib
    from cosim.analysis.canvas import new_figure, save_cropped
    for transparent in (False, True):
        with matplotlib.rc_context({"savefig.transparent": transparent}):
            fig, ax = new_figure((6, 4), 100)
            ax.plot([0, 1], [0, 1])
            img = imread(save_cropped(fig, tmp_path / f"t{transparent}.png"))
        assert img.shape[2] == (4 if transparent else 3)
        assert (img[0, 0, 3] == 0) if transparent else np.all(img[0, 0] == 1.0)
