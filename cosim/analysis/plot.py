"""Figures from a log, like the paper's figures 3 to 10, as PNG files.

Per log: image features against the desired ones, the image error norm, the
vision estimates against the truth, the feature trajectory in the image plane,
and with a compensator its velocity error and robot-parameter estimates.
`compare_figures` overlays several logs (e.g. tracking on the kinematic robot,
on the dynamic robot, and compensated). Everything comes from the log alone.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..geometry import CameraModel
from ..record.reader import Log
from ..roles import ROBOT_PARAMETERS

__all__ = ["log_figures", "compare_figures"]

X_NAMES = ROBOT_PARAMETERS
FEATURES = (("x1", "px"), ("y1", "px"), ("d_I", "px"))


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _controller(log: Log) -> str:
    name = log.roles.visual_controller
    if name is None or log.channel(name) is None or not len(log.channel(name)):
        raise ValueError(f"{log.path}: no visual controller messages to plot")
    return name


def _camera(log: Log, vc: str) -> CameraModel | None:
    """The true camera whose features the controller `vc` receives, if the log says which."""
    found = log.source(vc, "s")
    return CameraModel.from_parameters(log.parameters(found[0])) if found else None


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)
    return path


def _title(log: Log) -> str:
    return f"{log.name}" + ("" if log.outcome == "complete" else f" ({log.outcome}, partial)")


def features_figure(log: Log, out: Path) -> Path:
    """Features s (camera) and s_d (desired) against time, one panel per feature (paper figs. 3, 6, 8)."""
    plt = _pyplot()
    vc = _controller(log)
    t, ch = log.times_s(vc), log.channel(vc)
    s, s_d = ch.array("s"), ch.array("s_d")
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    for k, (ax, (name, unit)) in enumerate(zip(axes, FEATURES)):
        ax.plot(t, s[:, k], label=f"{name} (measured)")
        ax.plot(t, s_d[:, k], "--", label=f"{name} desired")
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[0].set_title(f"{_title(log)}: image features")
    axes[-1].set_xlabel("time (s)")
    return _save(fig, out / "features.png")


def error_figure(log: Log, out: Path) -> Path:
    """Image error: its norm on a log scale and its components (paper figs. 4, 7, 9)."""
    plt = _pyplot()
    vc = _controller(log)
    t, e = log.times_s(vc), log.channel(vc).array("e")
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    norm = np.linalg.norm(e, axis=1)
    a1.semilogy(t, np.maximum(norm, 1e-14), color="k", label="|e|")
    a1.axhline(1.0, color="r", lw=0.8, ls=":", label="1 px")
    a1.set_ylabel("|e| (px)")
    a1.set_title(f"{_title(log)}: image error")
    for k, (name, unit) in enumerate(FEATURES):
        a2.plot(t, e[:, k], label=f"e_{name}")
    a2.set_ylabel("e (px)")
    a2.set_xlabel("time (s)")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    return _save(fig, out / "error.png")


def vision_estimates_figure(log: Log, out: Path) -> Path:
    """theta_hat and alpha_hat against their true values (paper figs. 5, 10)."""
    plt = _pyplot()
    vc = _controller(log)
    t, ch = log.times_s(vc), log.channel(vc)
    truth = _camera(log, vc)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    a1.plot(t, np.degrees(ch.array("theta_hat")), label="theta_hat")
    a2.plot(t, ch.array("alpha_hat"), label="alpha_hat")
    if truth:
        a1.axhline(math.degrees(truth.theta), color="k", ls="--", lw=1, label="theta (true)")
        a2.axhline(truth.alpha, color="k", ls="--", lw=1, label="alpha (true)")
    a1.set_ylabel("theta (deg)")
    a2.set_ylabel("alpha (px)")
    a2.set_xlabel("time (s)")
    a1.set_title(f"{_title(log)}: estimated vision parameters")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    return _save(fig, out / "vision_estimates.png")


def _image_size(log: Log, vc: str) -> tuple[float, float]:
    camera = _camera(log, vc)
    return (float(camera.width), float(camera.height)) if camera else (640.0, 480.0)


def _image_axes(ax, width, height):
    ax.add_patch(_pyplot().Rectangle((0, 0), width, height, fill=False, ec="0.5", lw=1, ls="--"))
    ax.set_xlim(-0.05 * width, 1.05 * width)
    ax.set_ylim(1.05 * height, -0.05 * height)     # image rows grow downwards
    ax.set_aspect("equal")
    ax.set_xlabel("x1 (px)")
    ax.set_ylabel("y1 (px)")
    ax.grid(alpha=0.3)


def image_plane_figure(log: Log, out: Path) -> Path:
    """The tool mark's path in the image against the desired path, inside the image border."""
    plt = _pyplot()
    vc = _controller(log)
    ch = log.channel(vc)
    s, s_d = ch.array("s"), ch.array("s_d")
    fig, ax = plt.subplots(figsize=(8, 6.4))
    _image_axes(ax, *_image_size(log, vc))
    ax.plot(s_d[:, 0], s_d[:, 1], "--", color="C1", lw=1, label="desired")
    ax.plot(*s_d[-1, :2], "*", color="C1", ms=12, label="desired at the end")
    ax.plot(s[:, 0], s[:, 1], color="C0", lw=1, label="measured")
    ax.plot(*s[0, :2], "o", color="C0", label="start")
    ax.plot(*s[-1, :2], "x", color="C0", ms=9, label="end")
    ax.set_title(f"{_title(log)}: image plane (dashed: 640 x 480 border)")
    ax.legend(loc="best", fontsize=8)
    return _save(fig, out / "image_plane.png")


def velocity_error_figure(log: Log, out: Path, compensator: str) -> Path:
    """The compensator's velocity error q' - q'_d per joint (the paper's speed-error figure)."""
    plt = _pyplot()
    t, err = log.times_s(compensator), log.channel(compensator).array("q_dot_err")
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for k, unit in enumerate(("rad/s", "rad/s", "m/s")):
        ax.plot(t, err[:, k], label=f"joint {k + 1} ({unit})")
    ax.set_yscale("symlog", linthresh=0.01)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("q' - q'_d")
    ax.set_title(f"{_title(log)}: velocity error of the dynamic compensator")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, out / "velocity_error.png")


def robot_estimates_figure(log: Log, out: Path, compensator: str) -> Path:
    """The compensator's estimates X_hat relative to the true robot parameters X."""
    plt = _pyplot()
    plant = (log.source(compensator, "q") or (None,))[0]
    t, X_hat = log.times_s(compensator), log.channel(compensator).array("X_hat")
    X = np.array([float(log.parameter(plant, k)) for k in X_NAMES]) if plant else None
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for k, name in enumerate(X_NAMES):
        ax.plot(t, X_hat[:, k] / X[k] if X is not None else X_hat[:, k], label=name)
    if X is not None:
        ax.axhline(1.0, color="k", ls="--", lw=1, label="true value")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("X_hat / X" if X is not None else "X_hat")
    ax.set_title(f"{_title(log)}: estimated robot parameters")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8, ncol=4)
    return _save(fig, out / "robot_estimates.png")


def log_figures(log: Log, out: Path) -> list[Path]:
    """Every figure that applies to `log`, written into the folder `out`."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [features_figure(log, out), error_figure(log, out), vision_estimates_figure(log, out),
             image_plane_figure(log, out)]
    comp = log.roles.compensator
    if comp is not None and log.channel(comp) is not None and len(log.channel(comp)):
        paths += [velocity_error_figure(log, out, comp), robot_estimates_figure(log, out, comp)]
    return paths


def compare_figures(logs: list[Log], out: Path) -> list[Path]:
    """Error norms and image-plane paths of several logs overlaid (the paper's discussion of figs. 6-9)."""
    plt = _pyplot()
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for log in logs:
        vc = _controller(log)
        norm = np.linalg.norm(log.channel(vc).array("e"), axis=1)
        ax.semilogy(log.times_s(vc), np.maximum(norm, 1e-14), lw=1, label=_title(log))
    ax.axhline(1.0, color="r", lw=0.8, ls=":", label="1 px")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|e| (px)")
    ax.set_title("image error norm")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    paths = [_save(fig, out / "compare_error.png")]

    fig, ax = plt.subplots(figsize=(8, 6.4))
    first = logs[0]
    _image_axes(ax, *_image_size(first, _controller(first)))
    s_d = first.channel(_controller(first)).array("s_d")
    ax.plot(s_d[:, 0], s_d[:, 1], "--", color="k", lw=1, label=f"desired ({first.name})")
    for log in logs:
        s = log.channel(_controller(log)).array("s")
        ax.plot(s[:, 0], s[:, 1], lw=1, label=_title(log))
    ax.set_title("image plane")
    ax.legend(loc="best", fontsize=8)
    paths.append(_save(fig, out / "compare_image_plane.png"))
    return paths
