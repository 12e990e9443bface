"""Figures from a log, like the paper's figures 3 to 10 (PNG, PDF or SVG).

Per log: image features against the desired ones, the image error (norm and components), the vision
estimates against the truth, the feature trajectory in the image plane, the tool's Cartesian path
against the target x_d, the joint positions and velocities, and with a compensator the norm of its
velocity error and its robot-parameter estimates. `compare_plot.compare_figures` overlays several
logs (e.g. tracking on the kinematic robot, on the dynamic robot, and compensated) in the same panels,
as the paper's figures 3-10 overlay its cases. Everything comes from the log alone, but for the units
of the robot parameters (the Plant's variables.toml declares them).

Long time series are decimated per line to at most `max_points` points, keeping each bucket's minimum
and maximum (`decimate`), so spikes survive and drawing stays fast; x-y paths (the image plane) are
simplified to within a quarter of an output pixel (`thinning.thin_path`), so they are not bent.
Desired and true values are drawn under the data, thinner and grey, so they never hide it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from ..geometry import CameraModel
from ..record.reader import Log
from ..roles import ROBOT_PARAMETERS
from .canvas import new_figure, save_cropped, warm_up
from .forked import run_forked
from .scales import log_floor, robot_units, unit_text
from .thinning import decimate, thin_path

__all__ = ["log_figures", "decimate", "FigureOptions", "FORMATS",
           "settled_index", "image_limits", "truncation"]

X_NAMES = ROBOT_PARAMETERS
FEATURES = (("x1", "px"), ("y1", "px"), ("d_I", "px"))
JOINTS = (("q1", "rad", "rad/s"), ("q2", "rad", "rad/s"), ("q3", "m", "m/s"))
AXES = ("x", "y", "z")
FORMATS = ("png", "pdf", "svg")
SETTLE_FRACTION = 0.05     # the error-components panel is scaled from when |e| stays below 5 % of |e(0)|
# desired and true values: dashed, dark grey, thinner than the data and under it (lines are at zorder
# 2): a measured line on its reference hides the reference, never the reverse
DESIRED = dict(color="0.3", ls="--", lw=0.9, zorder=1.8)
MARKER_Z = 6                # start, end and goal markers: over every line


@dataclass(frozen=True)
class FigureOptions:
    fmt: str = "png"
    dpi: int = 110
    max_points: int = 4000    # per line; 0 draws every sample

    def __post_init__(self):
        if self.fmt not in FORMATS:
            raise ValueError(f"figure format {self.fmt!r}: use one of {', '.join(FORMATS)}")
        if self.dpi <= 0:
            raise ValueError(f"dpi {self.dpi}: must be positive")


# the fields the figures draw (another one costs its channel a second pass over the file)
DRAWN = {"s", "s_d", "e", "theta_hat", "alpha_hat", "q_dot_d", "x", "q", "q_dot", "q_dot_ref", "x_d", "q_dot_err",
         "X_hat"}


def _load_drawn(logs: list[Log]) -> None:
    """Decode the channels the figures draw (controller, plant, target, compensator), only the fields
    drawn, in one pass per log. Figures do not judge integrity: the CRCs are left to `validate`."""
    for log in logs:
        roles = log.roles
        log.load([roles.visual_controller, roles.plant, roles.target, roles.compensator], check_crcs=False,
                 fields=DRAWN)


def _controller(log: Log) -> str:
    name = log.roles.visual_controller
    if name is None or log.channel(name) is None or not len(log.channel(name)):
        raise ValueError(f"{log.path}: no visual controller messages to plot")
    return name


def _has(log: Log, instance: str | None) -> bool:
    return instance is not None and log.channel(instance) is not None and len(log.channel(instance)) > 0


def _camera(log: Log, vc: str) -> CameraModel | None:
    """The true camera whose features the controller `vc` receives, if the log says which."""
    found = log.source(vc, "s")
    return CameraModel.from_parameters(log.parameters(found[0])) if found else None


class _Figures:
    """Draws and saves with one set of options."""

    def __init__(self, out: Path, options: FigureOptions):
        self.out, self.o = out, options

    def line(self, ax, t, y, *args, **kw):
        td, yd = decimate(t, y, self.o.max_points)
        return ax.plot(td, yd, *args, **kw)

    def path(self, ax, xy, *args, **kw):
        """An x-y path on `ax`, whose limits and aspect are final, simplified for the saving dpi
        (every sample with max_points 0)."""
        xy = np.asarray(xy, dtype=float)[:, :2]
        drawn = xy if self.o.max_points <= 0 else thin_path(ax, xy, self.o.dpi)
        return ax.plot(drawn[:, 0], drawn[:, 1], *args, **kw)

    def figure(self, nrows: int = 1, ncols: int = 1, *, figsize: tuple[float, float], **kw):
        """(figure, axes) as `pyplot.subplots` gives them, at the saving dpi (`canvas.new_figure`)."""
        return new_figure(figsize, self.o.dpi, nrows, ncols, **kw)

    def save(self, fig, stem: str) -> Path:
        """`fig` written as `stem` in the options' format, cropped to what it shows: a PNG from one
        drawing (`canvas.save_cropped`), a vector format by `savefig(bbox_inches="tight")`."""
        path = self.out / f"{stem}.{self.o.fmt}"
        if self.o.fmt == "png":
            return save_cropped(fig, path)
        fig.savefig(path, dpi=self.o.dpi, bbox_inches="tight")
        return path


def _title(log: Log) -> str:
    return f"{log.name}" + ("" if log.outcome == "complete" else f" ({log.outcome}, partial)")


def _legend_outside(ax, **kw):
    """The legend right of the axes, never over the data."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0, **kw)


def settled_index(norm: np.ndarray, fraction: float = SETTLE_FRACTION) -> int:
    """The first sample from which `norm` stays below `fraction` of its peak (|e(0)| for an error that
    starts at its largest); 0 if it is all zero or does not end below that: nothing is then taken as
    the transient."""
    peak = float(np.nanmax(norm)) if len(norm) and np.isfinite(norm).any() else 0.0
    if peak <= 0 or not np.isfinite(peak):
        return 0
    above = np.nonzero(~(norm < fraction * peak))[0]
    i = int(above[-1]) + 1
    return i if i < len(norm) else 0


def _limits(values: np.ndarray, pad: float = 0.08) -> tuple[float, float]:
    v = values[np.isfinite(values)]
    if not len(v):
        return -1.0, 1.0
    lo, hi = float(v.min()), float(v.max())
    span = hi - lo or max(abs(hi), 1e-9)
    return lo - pad * span, hi + pad * span


def image_limits(paths: list[np.ndarray], width: float, height: float) -> tuple[tuple, tuple]:
    """(x limits, y limits) of the image plane holding the whole border and every point of `paths`;
    y decreasing (image rows grow downwards)."""
    pts = [np.asarray(p)[:, :2] for p in paths] + [np.array([[0.0, 0.0], [width, height]])]
    allp = np.concatenate(pts)
    allp = allp[np.isfinite(allp).all(axis=1)]
    xlo, xhi = allp[:, 0].min(), allp[:, 0].max()
    ylo, yhi = allp[:, 1].min(), allp[:, 1].max()
    m = 0.04 * max(xhi - xlo, yhi - ylo)
    return (xlo - m, xhi + m), (yhi + m, ylo - m)


def _image_size(log: Log, vc: str) -> tuple[float, float]:
    camera = _camera(log, vc)
    return (float(camera.width), float(camera.height)) if camera else (640.0, 480.0)


def constant(values: np.ndarray) -> bool:
    """Whether every finite row of `values` is the same (a positioning task's desired features): to
    within 1e-9 of their size, so a path of rounding noise counts as one point."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v).all(axis=1)] if v.ndim == 2 else v[np.isfinite(v)]
    return len(v) > 0 and bool(np.all(np.ptp(v, axis=0) <= 1e-9 * max(1.0, float(np.abs(v).max()))))


def _desired_path(ax, f, s_d, whose=""):
    """The desired image path: a goal marker if it is a single point (a positioning task; a line of
    length zero would not show), else a line under the data with the desired end marked. `whose`
    follows each label (" (log name)" in a comparison)."""
    ok = np.isfinite(s_d[:, :2]).all(axis=1)
    if not ok.any():
        return
    end = s_d[ok][-1, :2]
    if constant(s_d[:, :2]):
        ax.plot(*end, "*", color="k", ms=13, mfc="none", mew=1.4, zorder=MARKER_Z,
                label=f"goal{whose}: {end[0]:.0f}, {end[1]:.0f} px")
        return
    f.path(ax, s_d, label=f"desired{whose}", **DESIRED)
    ax.plot(*end, "*", color="k", ms=11, mfc="none", mew=1.2, zorder=MARKER_Z, label=f"desired at the end{whose}")


def _ends(ax, s, color, unlabelled=False):
    """Start (circle) and end (cross) markers of a measured image path, in its colour; `unlabelled`
    keeps them out of the legend (a comparison names the shapes once)."""
    ok = np.isfinite(s[:, :2]).all(axis=1)
    if not ok.any():
        return
    first, last = s[ok][0, :2], s[ok][-1, :2]
    ax.plot(*first, "o", color=color, ms=7, mec="k", mew=0.6, zorder=MARKER_Z,
            label="_" if unlabelled else "start")
    ax.plot(*last, "X", color=color, ms=9, mec="k", mew=0.6, zorder=MARKER_Z, label="_" if unlabelled else "end")


def _image_axes(ax, width, height, paths):
    from matplotlib.patches import Rectangle
    ax.add_patch(Rectangle((0, 0), width, height, fill=True, fc="0.96", ec="0.3", lw=1.2,
                           zorder=0, label=f"image border ({width:.0f} x {height:.0f})"))
    xl, yl = image_limits(paths, width, height)
    ax.set_xlim(*xl)
    ax.set_ylim(*yl)
    ax.set_aspect("equal")
    ax.set_xlabel("x1 (px)")
    ax.set_ylabel("y1 (px)")
    ax.grid(alpha=0.3)


# ---------------------------------------------------------------------------------------- one log

def features_figure(log: Log, f: _Figures) -> Path:
    """Features s (camera) and s_d (desired) against time, one panel per feature (paper figs. 3, 6)."""
    vc = _controller(log)
    t, ch = log.times_s(vc), log.channel(vc)
    s, s_d = ch.array("s"), ch.array("s_d")
    fig, axes = f.figure(3, 1, figsize=(9, 7.5), sharex=True)
    for k, (ax, (name, unit)) in enumerate(zip(axes, FEATURES)):
        f.line(ax, t, s[:, k], color="C0", lw=1.2, label=f"{name} (measured)")
        f.line(ax, t, s_d[:, k], label=f"{name} desired", **DESIRED)
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(alpha=0.3)
        _legend_outside(ax)
    axes[0].set_title(f"{_title(log)}: image features")
    axes[-1].set_xlabel("time (s)")
    return f.save(fig, "features")


def error_figure(log: Log, f: _Figures) -> Path:
    """Image error: its norm on a log scale (paper figs. 4, 7) and its components, scaled to after the
    start transient."""
    vc = _controller(log)
    t, e = log.times_s(vc), log.channel(vc).array("e")
    fig, (a1, a2) = f.figure(2, 1, figsize=(9, 6.5), sharex=True)
    norm = np.linalg.norm(e, axis=1)
    f.line(a1, t, np.maximum(norm, 1e-14), color="k", label="|e|")
    a1.set_yscale("log")
    a1.axhline(1.0, color="r", lw=0.8, ls=":", label="1 px")
    a1.set_ylabel("|e| (px)")
    a1.set_title(f"{_title(log)}: image error")
    for k, (name, unit) in enumerate(FEATURES):
        f.line(a2, t, e[:, k], lw=1, label=f"e_{name}")
    i0 = settled_index(norm)
    a2.set_ylim(*_limits(e[i0:]))
    a2.set_ylabel("e (px)")
    a2.set_xlabel("time (s)")
    if i0 > 0:
        a1.axvline(t[i0], color="0.5", lw=0.8, ls="--")
        a2.axvline(t[i0], color="0.5", lw=0.8, ls="--", label=f"t = {t[i0]:.2f} s")
        a2.set_title(f"components, y scaled to t >= {t[i0]:.2f} s (|e| stays < {SETTLE_FRACTION:.0%} of "
                     f"its peak {np.nanmax(norm):.0f} px); the start transient is clipped", fontsize=9)
    else:
        a2.set_title("components (full range)", fontsize=9)
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
        _legend_outside(ax)
    return f.save(fig, "error")


def vision_estimates_figure(log: Log, f: _Figures) -> Path:
    """theta_hat and alpha_hat against their true values (paper figs. 5, 8)."""
    vc = _controller(log)
    t, ch = log.times_s(vc), log.channel(vc)
    truth = _camera(log, vc)
    fig, (a1, a2) = f.figure(2, 1, figsize=(9, 6), sharex=True)
    f.line(a1, t, np.degrees(ch.array("theta_hat")), color="C0", label="theta_hat")
    f.line(a2, t, ch.array("alpha_hat"), color="C0", label="alpha_hat")
    if truth:
        a1.axhline(math.degrees(truth.theta), label="theta (true)", **DESIRED)
        a2.axhline(truth.alpha, label="alpha (true)", **DESIRED)
    a1.set_ylabel("theta (deg)")
    a2.set_ylabel("alpha (px)")
    a2.set_xlabel("time (s)")
    a1.set_title(f"{_title(log)}: estimated vision parameters")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
        _legend_outside(ax)
    return f.save(fig, "vision_estimates")


def image_plane_figure(log: Log, f: _Figures) -> Path:
    """The tool mark's path in the image against the desired path; the axes hold the whole path and
    the image border, so a path that leaves the image is seen leaving it."""
    vc = _controller(log)
    ch = log.channel(vc)
    s, s_d = ch.array("s"), ch.array("s_d")
    w, h = _image_size(log, vc)
    fig, ax = f.figure(figsize=(9, 6.4))
    _image_axes(ax, w, h, [s, s_d])
    f.path(ax, s, color="C0", lw=1.2, label="measured")
    _desired_path(ax, f, s_d)
    _ends(ax, s, "C0")
    outside = ~((s[:, 0] >= 0) & (s[:, 0] <= w) & (s[:, 1] >= 0) & (s[:, 1] <= h))
    note = f"; {outside.mean():.0%} of the samples outside the image" if outside.any() else ""
    ax.set_title(f"{_title(log)}: image plane{note}")
    _legend_outside(ax)
    return f.save(fig, "image_plane")


def _velocity_error(log: Log) -> tuple[np.ndarray, np.ndarray] | None:
    """(t, q' - q'_d): the compensator's own error if there is one; else the plant's q' against the
    q'_d it received (its input q_dot_ref, logged with it: the visual controller's q'_d as the
    co-simulation delivered it); else against the visual controller's q'_d held from its last step.

    A plant row at t_k holds q'(t_k), reached over the step before, and the input set at t_k, which
    acts over the step after: q'(t_k) is compared with the input of the row before (a kinematic
    plant's q' is then exactly its q'_ref; in the same row they differ by h q''_d, 0.1-0.4 rad/s)."""
    comp, plant, vc = log.roles.compensator, log.roles.plant, log.roles.visual_controller
    if _has(log, comp):
        return log.times_s(comp), log.channel(comp).array("q_dot_err")
    if not _has(log, plant) or len(log.channel(plant)) < 2:
        return None
    t, ch = log.times_s(plant), log.channel(plant)
    if "q_dot_ref" in ch.fields:
        return t[1:], ch.array("q_dot")[1:] - ch.array("q_dot_ref")[:-1]
    if _has(log, vc):
        tv, qd = log.times_s(vc), log.channel(vc).array("q_dot_d")
        held = qd[np.clip(np.searchsorted(tv, t[:-1], side="right") - 1, 0, None)]
        return t[1:], ch.array("q_dot")[1:] - held
    return None


def _tracking(log: Log) -> bool:
    """Whether the log's task is tracking (its desired features move), as the paper's fig. 9 is."""
    vc = log.roles.visual_controller
    return _has(log, vc) and not constant(log.channel(vc).array("s_d")[:, :2])


def _velocity_norm_axes(ax, f, lines) -> None:
    """|q' - q'_d| of each (t, err, style) in `lines` on a log axis floored a decade below the
    smallest meaningful value (`scales.log_floor`): an exact zero (a kinematic plant follows q'_d
    exactly) is drawn on the floor and says so, instead of stretching the axis to 1e-12. With no
    nonzero value at all the axis is linear from 0."""
    norms = [np.linalg.norm(err, axis=1) for _, err, _ in lines]
    floor = log_floor(norms)
    for (t, _, style), norm in zip(lines, norms):
        style = dict(style)
        if floor is not None and not np.any(norm[np.isfinite(norm)] >= floor):
            style["label"] = style.get("label", "|q'~|") + " (0: drawn on the axis floor)"
        f.line(ax, t, norm if floor is None else np.maximum(norm, floor), **style)
    if floor is None:
        ax.set_ylim(bottom=0)
    else:
        ax.set_yscale("log")
        ax.set_ylim(bottom=floor / 2)    # the floor itself a little above the axis line, to be seen
    ax.set_ylabel("|q' - q'_d|  (rad/s, m/s mixed)")


def velocity_error_figure(log: Log, f: _Figures) -> Path:
    """The norm of the velocity error |q' - q'_d| (of a tracking task: the paper's fig. 9), and its
    components below."""
    t, err = _velocity_error(log)
    fig, (a1, a2) = f.figure(2, 1, figsize=(9, 6.5), sharex=True)
    _velocity_norm_axes(a1, f, [(t, err, dict(color="k", lw=1, label="|q'~|"))])
    paper = " (as the paper's fig. 9)" if _tracking(log) else ""
    a1.set_title(f"{_title(log)}: velocity error norm{paper}")
    for k, (name, _, unit) in enumerate(JOINTS):
        f.line(a2, t, err[:, k], lw=1, label=f"{name}' error ({unit})")
    i0 = settled_index(np.linalg.norm(err, axis=1))
    a2.set_ylim(*_limits(err[i0:]))
    a2.set_title("components" + (f", y scaled to t >= {t[i0]:.2f} s (|q'~| stays < "
                                f"{SETTLE_FRACTION:.0%} of its peak; start transient clipped)" if i0 else ""),
                 fontsize=9)
    a2.set_xlabel("time (s)")
    a2.set_ylabel("q' - q'_d")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
        _legend_outside(ax)
    return f.save(fig, "velocity_error")


def _true_x(log: Log, compensator: str) -> np.ndarray | None:
    """The true robot parameters X: the parameters the log's metadata records for the plant whose q
    the compensator reads (its model, docs/model.md section 1.1)."""
    plant = (log.source(compensator, "q") or (None,))[0]
    try:
        return np.array([float(log.parameter(plant, k)) for k in X_NAMES]) if plant else None
    except KeyError:
        return None


def _robot_panel(ax, name: str, note: str = "") -> None:
    unit = unit_text(robot_units().get(name))
    ax.set_ylabel(f"{name} {unit}".strip(), fontsize=9)
    ax.set_title(f"{name}{note}", fontsize=9)
    ax.grid(alpha=0.3)


def robot_estimates_figure(log: Log, f: _Figures) -> Path:
    """The compensator's estimates X_hat, one panel per parameter, against the true X (paper fig. 10)."""
    comp = log.roles.compensator
    t, X_hat = log.times_s(comp), log.channel(comp).array("X_hat")
    X = _true_x(log, comp)
    fig, axes = f.figure(2, 3, figsize=(11, 5.5), sharex=True)
    for k, (ax, name) in enumerate(zip(axes.flat, X_NAMES)):
        f.line(ax, t, X_hat[:, k], color="C0", lw=1.2, label="X_hat")
        if X is not None:
            ax.axhline(X[k], label="X (true)", **DESIRED)
        _robot_panel(ax, name, f": end {X_hat[-1, k]:.4g}, true {X[k]:.4g}" if X is not None else "")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    axes[0, -1].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    fig.suptitle(f"{_title(log)}: estimated robot parameters")
    fig.tight_layout()
    return f.save(fig, "robot_estimates")


def tool_path_figure(log: Log, f: _Figures) -> Path:
    """The tool position x (plant) against the target x_d, per axis, and |x - x_d|."""
    plant, target = log.roles.plant, log.roles.target
    t, x = log.times_s(plant), log.channel(plant).array("x")
    fig, axes = f.figure(4, 1, figsize=(9, 9), sharex=True)
    xd = None
    if _has(log, target):
        tt, xd_raw = log.times_s(target), log.channel(target).array("x_d")
        xd = np.column_stack([np.interp(t, tt, xd_raw[:, k]) for k in range(3)])
    for k, (ax, name) in enumerate(zip(axes, AXES)):
        f.line(ax, t, x[:, k], color="C0", lw=1.2, label=f"{name} (tool)")
        if xd is not None:
            f.line(ax, t, xd[:, k], label=f"{name}_d (target)", **DESIRED)
        ax.set_ylabel(f"{name} (m)")
        ax.grid(alpha=0.3)
        _legend_outside(ax)
    if xd is not None:
        f.line(axes[3], t, np.maximum(np.linalg.norm(x - xd, axis=1), 1e-9), color="C3", lw=1,
               label="|x - x_d|")
        axes[3].set_yscale("log")
    axes[3].set_ylabel("|x - x_d| (m)")
    axes[3].grid(alpha=0.3)
    _legend_outside(axes[3])
    axes[0].set_title(f"{_title(log)}: tool position (world frame) against the target")
    axes[-1].set_xlabel("time (s)")
    return f.save(fig, "tool_path")


def joints_figure(log: Log, f: _Figures) -> Path:
    """Joint positions q and velocities q' (with the commanded q'_d), one row per joint."""
    plant, vc = log.roles.plant, log.roles.visual_controller
    t, ch = log.times_s(plant), log.channel(plant)
    q, q_dot = ch.array("q"), ch.array("q_dot")
    qd = (log.times_s(vc), log.channel(vc).array("q_dot_d")) if _has(log, vc) else None
    fig, axes = f.figure(3, 2, figsize=(12, 7.5), sharex=True)
    for k, (name, u_pos, u_vel) in enumerate(JOINTS):
        f.line(axes[k, 0], t, q[:, k], color="C0", lw=1.2, label=name)
        axes[k, 0].set_ylabel(f"{name} ({u_pos})")
        f.line(axes[k, 1], t, q_dot[:, k], color="C0", lw=1.2, label=f"{name}'")
        if qd is not None:
            f.line(axes[k, 1], qd[0], qd[1][:, k], label=f"{name}'_d (visual controller)",
                   **{**DESIRED, "lw": 0.9})
        axes[k, 1].set_ylabel(f"{name}' ({u_vel})")
        for ax in axes[k]:
            ax.grid(alpha=0.3)
    axes[0, 1].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    axes[0, 0].set_title("joint positions")
    axes[0, 1].set_title("joint velocities")
    fig.suptitle(f"{_title(log)}: joints")
    fig.tight_layout()
    return f.save(fig, "joints")


def log_figures(log: Log, out: Path, options: FigureOptions | None = None) -> list[Path]:
    """Every figure that applies to `log`, written into the folder `out`."""
    out.mkdir(parents=True, exist_ok=True)
    _load_drawn([log])
    f = _Figures(out, options or FigureOptions())
    figures = [features_figure, error_figure, vision_estimates_figure, image_plane_figure]
    if _has(log, log.roles.plant):
        figures += [tool_path_figure, joints_figure]
    if _has(log, log.roles.compensator):
        figures += [velocity_error_figure, robot_estimates_figure]
    warm_up()       # matplotlib imported once, before the copies that draw are forked
    started = sorted(figures, key=_LONGEST_FIRST.index)
    paths = run_forked([partial(figure, log, f) for figure in started])
    return [paths[started.index(figure)] for figure in figures]


# the order the figures are started in, so that the last to end on two cores is a short one (CPU s of
# each on a 60 s positioning-dynamic log: joints 0.48, tool path 0.42, error 0.32, features 0.23,
# image plane 0.21, vision 0.19; on a 600 s tracking log the image plane comes first, 2.1 s: its
# path keeps 97 000 points)
_LONGEST_FIRST = [image_plane_figure, joints_figure, robot_estimates_figure, tool_path_figure, error_figure,
                  velocity_error_figure, features_figure, vision_estimates_figure]


def _last_message_ns(channel) -> int | None:
    """The log time (ns) of `channel`'s last message; None if it has none. From the message records'
    times where the reader has them (`StoredChannel.message_times`, known from its first pass):
    the rows of a channel of blocks the figures do not draw would need its messages decoded, a
    second pass over the file (0.7 s of the 60 s positioning-dynamic log's plot), and a block's
    last point is logged at its message's time."""
    times = getattr(channel, "message_times", None)
    times = channel.times_ns if times is None else times
    return int(times[-1]) if len(times) else None


def truncation(log: Log) -> str | None:
    """One line saying that `log` does not hold its whole run, and where it ends; None if it does.

    From what reading the log already gave, at no cost: a `.partial` file name, an outcome other
    than complete (or none recorded), no summary section (the writer did not finish: a file cut
    short), the last message before the run's stop time. The CRCs are not checked here (a pass of
    its own over the file): that is `validate`'s work."""
    why = []
    if log.partial:
        why.append(".partial file")
    if log.outcome != "complete":
        why.append(f"outcome {log.outcome}")
    if log.summary_counts is None:
        why.append("no summary section (the file was cut short or the writer did not finish)")
    run = log.metadata.get("run", {})
    try:
        start, stop, epoch = (int(run.get(k, 0)) for k in ("start_ns", "stop_ns", "epoch_ns"))
    except (TypeError, ValueError):
        start = stop = epoch = 0
    ends = [t for t in map(_last_message_ns, log.channels.values()) if t is not None]
    end = max(ends) - epoch if ends else start
    if end < stop:
        why.append(f"its last message is at {(end - start) / 1e9:.6g} s of {(stop - start) / 1e9:.6g} s")
    if not why:
        return None
    return f"{log.path}: the log is incomplete ({'; '.join(why)}): the figures show it as far as it goes"

