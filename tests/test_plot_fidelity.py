"""Figures that neither bend nor hide the data: an x-y path is thinned within a fraction of a pixel;
desired values lie under the data and span the longest log; a positioning goal is a marker; a
velocity error of exactly zero does not stretch its log axis; the robot estimates have units and
truths; a truncated log is plotted with one warning.

The figures' artists are looked at by keeping the figures open (pyplot's `close` is held back while
a figure function runs: everything else is the real drawing and saving)."""

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from cosim.analysis import plot
from cosim.analysis.compare_plot import compare_figures
from cosim.analysis.plot import FigureOptions
from cosim.record.reader import read_log
from cosim.roles import ROBOT_PARAMETERS
from cosim.run import RunOptions, run_scenario
from cosim.system.scenario import load_scenario

try:
    import tomllib
except ModuleNotFoundError:      # Python 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parent.parent


def _short(fmu_dir, out, name, stop):
    log = run_scenario(load_scenario(name, [f"stop_time={stop}", "log.foxglove=false"], fmu_dir=fmu_dir),
                       RunOptions(output=out / f"{name}-{stop}.mcap")).log_path
    return read_log(log)


@pytest.fixture(scope="module")
def short(fmu_dir, tmp_path_factory):
    """Short runs: tracking-compensated 0.5 s, tracking-kinematic 1 s (the longer), positioning-kinematic
    0.3 s (a constant desired point)."""
    out = tmp_path_factory.mktemp("fidelity")
    return {"tc": _short(fmu_dir, out, "tracking-compensated", 0.5), "tk": _short(fmu_dir, out, "tracking-kinematic", 1.0),
            "pk": _short(fmu_dir, out, "positioning-kinematic", 0.3)}


def _distances_to_polyline(points, poly):
    """Distance of every point (n, 2) from the polyline `poly` (m, 2): the nearest of its segments."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    length2 = np.maximum((ab ** 2).sum(axis=1), 1e-300)
    best = np.full(len(points), np.inf)
    for start in range(0, len(points), 2000):
        p = points[start:start + 2000, None, :]
        u = np.clip(((p - a) * ab).sum(axis=2) / length2, 0, 1)
        d = np.sqrt((((a + u[..., None] * ab) - p) ** 2).sum(axis=2)).min(axis=1)
        best[start:start + 2000] = d
    return best


def _pixels(ax, xy, dpi):
    """Output pixels (at the saving dpi) of data points on `ax`."""
    return ax.transData.transform(xy) * (dpi / ax.figure.dpi)


def _line(ax, label_start):
    """The one line (not a marker) whose label starts so."""
    lines = [ln for ln in ax.get_lines() if ln.get_label().startswith(label_start) and len(ln.get_xdata()) > 1]
    assert len(lines) == 1, [ln.get_label() for ln in ax.get_lines()]
    return lines[0]


# ------------------------------------------------------------------------------- x-y path thinning

def test_a_thinned_image_path_stays_within_a_quarter_pixel_of_the_full_one(paper_logs, kept, tmp_path):
    # positioning-dynamic's path sweeps hundreds of px in its first second: min/max thinning per
    # bucket of x drew chords tens of px off it
    log = paper_logs["positioning-dynamic"].log
    vc = log.roles.visual_controller
    s = log.channel(vc).array("s")[:, :2]
    options = FigureOptions()
    plot.image_plane_figure(log, plot._Figures(tmp_path, options))
    ax = kept[0].axes[0]
    drawn = _line(ax, "measured").get_xydata()
    assert len(drawn) < len(s) / 4          # thinned, not drawn whole
    d = _distances_to_polyline(_pixels(ax, s, options.dpi), _pixels(ax, drawn, options.dpi))
    assert d.max() < 0.26, d.max()


def test_a_thinned_image_path_renders_as_the_full_one(paper_logs, tmp_path):
    log = paper_logs["positioning-dynamic"].log
    plot._load_drawn([log])
    (tmp_path / "thin").mkdir()
    (tmp_path / "full").mkdir()
    thin = plot.image_plane_figure(log, plot._Figures(tmp_path / "thin", FigureOptions()))
    full = plot.image_plane_figure(log, plot._Figures(tmp_path / "full", FigureOptions(max_points=0)))
    a, b = imread(thin)[..., :3], imread(full)[..., :3]
    assert a.shape == b.shape
    differ = np.abs(a - b).max(axis=2) > 0.25
    # min/max thinning: ~1500 pixels off by more than a quarter of full scale; within 0.25 px: a few
    assert differ.sum() < 30, int(differ.sum())


def test_simplify_path_keeps_sharp_turns_of_a_spiral_within_the_tolerance():
    from cosim.analysis.thinning import simplify_path
    t = np.linspace(0, 12 * np.pi, 200_001)
    r = 20 + 10 * t
    spiral = np.column_stack([r * np.cos(t), r * np.sin(t)])
    spiral[::5000] += 40.0                           # sharp spikes: a turn there and back
    spiral[70_000:70_010] = np.nan                   # a break in the line
    keep = simplify_path(spiral, 0.25)
    assert len(keep) < len(spiral) / 20
    assert np.isnan(spiral[keep]).any(axis=1).sum() == 10           # the break is kept
    for part in (slice(0, 70_000), slice(70_010, None)):
        full = spiral[part]
        ends = np.flatnonzero(np.isfinite(spiral[keep]).all(axis=1))
        poly = spiral[keep][ends]
        poly = poly[(keep[ends] >= (part.start or 0)) & (keep[ends] < (part.stop or len(spiral)))]
        assert _distances_to_polyline(full, poly).max() <= 0.25
    assert all(k in keep for k in range(0, 70_000, 5000))         # every spike's tip



def _rdp_one_chord_at_a_time(p, tolerance):
    """Ramer-Douglas-Peucker as textbooks write it, recursively: the kept indices of `p` (n, 2)."""
    a, b = p[0], p[-1]
    if len(p) < 3:
        return list(range(len(p)))
    ab = b - a
    rel = p[1:-1] - a
    u = np.clip(rel @ ab / (ab @ ab), 0, 1) if ab @ ab > 0 else np.zeros(len(rel))
    d = np.hypot(*(rel - u[:, None] * ab).T)
    k = int(np.argmax(d))
    if d[k] <= tolerance:
        return [0, len(p) - 1]
    m = k + 1
    left, right = _rdp_one_chord_at_a_time(p[:m + 1], tolerance), _rdp_one_chord_at_a_time(p[m:], tolerance)
    return left + [m + i for i in right[1:]]


def test_a_path_is_simplified_piece_by_piece_as_recursive_rdp_does_it():
    # every chord of a level split at once gives the points recursion gives, piece by piece
    from cosim.analysis.thinning import PIECE, simplify_path
    rng = np.random.default_rng(7)
    walk = np.cumsum(rng.normal(scale=0.1, size=(5 * PIECE + 37, 2)), axis=0)
    walk[PIECE + 5:PIECE + 300] = walk[PIECE + 5]         # a stop: chords of length zero
    keep = simplify_path(walk, 0.25)
    ends = list(range(0, len(walk), PIECE)) + [len(walk) - 1]
    expected = sorted({a + i for a, b in zip(ends, ends[1:]) for i in _rdp_one_chord_at_a_time(walk[a:b + 1], 0.25)})
    assert keep.tolist() == expected
    assert len(walk) / 20 < len(keep) < len(walk) / 2      # thinned, and not to nothing


# ---------------------------------------------------------------------------- comparison figures

def test_the_desired_line_lies_under_the_data_and_spans_the_longest_log(short, kept, tmp_path):
    logs = [short["tc"], short["tk"]]        # the first log stops at 0.5 s, the second at 1 s
    paths = compare_figures(logs, tmp_path)
    by_name = dict(zip([p.stem for p in paths], kept))
    for ax in by_name["compare_features"].axes:
        desired = _line(ax, "desired")
        data = [ln for ln in ax.get_lines() if ln.get_label() in (logs[0].name, logs[1].name)]
        assert len(data) == 2 and all(desired.get_zorder() < ln.get_zorder() for ln in data)
        assert desired.get_linewidth() < min(ln.get_linewidth() for ln in data)
        assert desired.get_xdata().max() == pytest.approx(1.0, abs=1e-6)
    ax = by_name["compare_image_plane"].axes[0]
    desired = _line(ax, "desired (tracking-kinematic)")
    s_d = logs[1].channel(logs[1].roles.visual_controller).array("s_d")
    assert np.allclose(desired.get_xydata()[-1], s_d[-1, :2])        # the 1 s log's desired path, to its end
    assert all(desired.get_zorder() < ln.get_zorder() for ln in ax.get_lines()
               if ln.get_label() in (logs[0].name, logs[1].name))
    axes = by_name["compare_tool_path"].axes
    assert _line(axes[0], "x_d").get_xdata().max() == pytest.approx(1.0, abs=1e-6)


def _markers(ax, marker):
    return [ln for ln in ax.get_lines() if ln.get_marker() == marker and len(ln.get_xdata()) == 1]


def test_a_constant_desired_point_is_a_goal_marker_and_each_path_has_start_and_end(short, kept, tmp_path):
    logs = [short["pk"], short["tk"]]
    paths = compare_figures(logs, tmp_path)
    ax = dict(zip([p.stem for p in paths], kept))["compare_image_plane"].axes[0]
    goal = logs[0].channel(logs[0].roles.visual_controller).array("s_d")[0, :2]
    stars = [ln.get_xydata()[0] for ln in _markers(ax, "*")]
    assert any(np.allclose(p, goal) for p in stars)
    # no zero-length desired line: every line labelled desired has more than one distinct point
    for ln in ax.get_lines():
        if ln.get_label().startswith("desired") and ln.get_marker() in ("None", "", None):
            assert len(np.unique(ln.get_xydata(), axis=0)) > 1, ln.get_label()
    for log in logs:
        s = log.channel(log.roles.visual_controller).array("s")[:, :2]
        assert any(np.allclose(ln.get_xydata()[0], s[0]) for ln in _markers(ax, "o")), log.name
        assert any(np.allclose(ln.get_xydata()[0], s[-1]) for ln in _markers(ax, "X")), log.name


def test_single_log_image_plane_of_a_positioning_task_has_no_zero_length_desired_line(short, kept, tmp_path):
    log = short["pk"]
    plot._load_drawn([log])
    plot.image_plane_figure(log, plot._Figures(tmp_path, FigureOptions()))
    ax = kept[0].axes[0]
    goal = log.channel(log.roles.visual_controller).array("s_d")[0, :2]
    assert any(np.allclose(ln.get_xydata()[0], goal) for ln in _markers(ax, "*"))
    assert not [ln for ln in ax.get_lines() if ln.get_label() == "desired"]


# ------------------------------------------------------------------------------ velocity error

def test_an_exact_zero_velocity_error_does_not_stretch_the_log_axis(short, kept, tmp_path):
    logs = [short["tc"], short["tk"]]    # the kinematic plant follows q'_d exactly: |q'~| = 0
    paths = compare_figures(logs, tmp_path)
    ax = dict(zip([p.stem for p in paths], kept))["compare_velocity_error"].axes[0]
    err = np.linalg.norm(logs[0].channel(logs[0].roles.compensator).array("q_dot_err"), axis=1)
    smallest = err[err > 0].min()
    bottom, top = ax.get_ylim()
    assert ax.get_yscale() == "log"
    assert smallest / 100 <= bottom < smallest            # at most two decades below the smallest value
    assert math.log10(top / bottom) < 8, (bottom, top)      # not the 14 decades of a 1e-12 floor
    assert "fig. 9" in ax.get_title()                      # tracking logs: the paper's fig. 9


def test_the_paper_figure_is_named_only_for_tracking_logs(short, kept, tmp_path):
    paths = compare_figures([short["pk"], short["tk"]], tmp_path)
    ax = dict(zip([p.stem for p in paths], kept))["compare_velocity_error"].axes[0]
    assert "fig. 9" not in ax.get_title()


def test_robot_estimate_panels_have_units_and_the_true_values(short, kept, tmp_path):
    log = short["tc"]
    paths = compare_figures([log, short["tk"]], tmp_path)
    fig = dict(zip([p.stem for p in paths], kept))["compare_robot_estimates"]
    declared = tomllib.loads((REPO / "components" / "plant" / "variables.toml").read_text())["variables"]
    units = {v["name"]: v.get("unit") for v in declared}
    plant = log.roles.plant
    truth = log.parameters(plant)
    for ax, name in zip(fig.axes, ROBOT_PARAMETERS):
        unit = units[name]
        assert (("dimensionless" if unit == "1" else f"({unit})") in ax.get_ylabel()), (name, ax.get_ylabel())
        flat = [ln.get_ydata()[0] for ln in ax.get_lines() if len(set(ln.get_ydata())) == 1
                and ln.get_linestyle() == "--"]
        assert any(v == pytest.approx(truth[name]) for v in flat), name


# ---------------------------------------------------------------------------------- truncated log

def test_plot_of_a_truncated_log_warns_once_and_writes_the_figures(short, tmp_path):
    data = short["tc"].path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    r = subprocess.run([sys.executable, "-m", "cosim", "plot", str(cut), "--out", str(tmp_path / "fig")],
                       capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning: ") and str(cut) in lines[0], r.stderr
    assert " s of 0.5 s" in lines[0]        # where it ends, against the run's stop time
    assert r.stdout.split() and all(Path(p).is_file() for p in r.stdout.split())
    whole = subprocess.run([sys.executable, "-m", "cosim", "plot", str(short["tk"].path), "--out",
                            str(tmp_path / "whole")], capture_output=True, text=True, env=env)
    assert whole.returncode == 0 and whole.stderr == "", whole.stderr


def test_where_a_log_ends_is_read_without_decoding_the_channels_not_drawn(short, tmp_path):
    data = short["tc"].path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    log = read_log(cut)
    plot._load_drawn([log])
    drawn = {t for t, ch in log.channels.items() if ch.decoded}
    note = plot.truncation(log)
    assert {t for t, ch in log.channels.items() if ch.decoded} == drawn      # no second pass
    assert {t for t, ch in log.channels.items() if len(ch.message_times)} - drawn   # others there are
    every = read_log(cut)          # every channel's rows decoded: the last row of any
    end = max(int(ch.times_ns[-1]) for ch in every.channels.values() if len(ch))
    run = every.metadata["run"]
    at = (end - int(run["epoch_ns"]) - int(run["start_ns"])) / 1e9
    assert f"its last message is at {at:.6g} s of 0.5 s" in note, note
