"""Several logs overlaid in the same panels as the per-log figures of `plot` (the paper's figs. 3-10
show the kinematic, dynamic and compensated cases together).

Each log has its colour; the desired values (features, image path, target) are those of the log
that runs longest, so they span the whole time axis, drawn under the data; a desired image path
that is a single point (a positioning task) is a goal marker, and each measured path has its start
and end marked.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..record.reader import Log
from .plot import (AXES, DESIRED, FEATURES, X_NAMES, FigureOptions, _controller, _desired_path, _ends, _Figures,
                   _has, _image_axes, _image_size, _legend_outside, _load_drawn, _robot_panel, _title,
                   _tracking, _true_x, _velocity_error, _velocity_norm_axes, _camera, constant)

__all__ = ["compare_figures"]


def _end_s(log: Log, instance: str) -> float:
    """The time (s) of `instance`'s last message in `log`."""
    t = log.times_s(instance)
    return float(t[-1]) if len(t) else -math.inf


def _colors(n):
    return [f"C{k % 10}" for k in range(n)]


def compare_figures(logs: list[Log], out: Path, options: FigureOptions | None = None) -> list[Path]:
    """Several logs overlaid in the same panels as the per-log figures: features, error norm, vision
    estimates, image plane, tool path, and where available velocity error norm and robot estimates."""
    out.mkdir(parents=True, exist_ok=True)
    _load_drawn(logs)
    f = _Figures(out, options or FigureOptions())
    vcs = [_controller(log) for log in logs]
    colors = _colors(len(logs))
    # the desired values are drawn from the log that runs longest: over the whole time axis
    ref, vc_ref = max(zip(logs, vcs), key=lambda lv: _end_s(*lv))
    t_ref = ref.times_s(vc_ref)
    paths = []

    fig, axes = f.figure(3, 1, figsize=(9, 7.5), sharex=True)
    for k, (ax, (name, unit)) in enumerate(zip(axes, FEATURES)):
        for log, vc, c in zip(logs, vcs, colors):
            f.line(ax, log.times_s(vc), log.channel(vc).array("s")[:, k], color=c, lw=1, label=_title(log))
        f.line(ax, t_ref, ref.channel(vc_ref).array("s_d")[:, k], label=f"desired ({ref.name})", **DESIRED)
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(alpha=0.3)
    _legend_outside(axes[0])
    axes[0].set_title("image features")
    axes[-1].set_xlabel("time (s)")
    paths.append(f.save(fig, "compare_features"))

    fig, ax = f.figure(figsize=(9, 4.5))
    for log, vc, c in zip(logs, vcs, colors):
        norm = np.linalg.norm(log.channel(vc).array("e"), axis=1)
        f.line(ax, log.times_s(vc), np.maximum(norm, 1e-14), color=c, lw=1, label=_title(log))
    ax.set_yscale("log")
    ax.axhline(1.0, color="r", lw=0.8, ls=":", label="1 px")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|e| (px)")
    ax.set_title("image error norm")
    ax.grid(alpha=0.3)
    _legend_outside(ax)
    paths.append(f.save(fig, "compare_error"))

    fig, (a1, a2) = f.figure(2, 1, figsize=(9, 6), sharex=True)
    truths = []
    for log, vc, c in zip(logs, vcs, colors):
        t, ch = log.times_s(vc), log.channel(vc)
        f.line(a1, t, np.degrees(ch.array("theta_hat")), color=c, lw=1, label=_title(log))
        f.line(a2, t, ch.array("alpha_hat"), color=c, lw=1, label=_title(log))
        truth = _camera(log, vc)
        if truth and (truth.theta, truth.alpha) not in truths:
            truths.append((truth.theta, truth.alpha))
            a1.axhline(math.degrees(truth.theta), label=f"true ({log.name})", **DESIRED)
            a2.axhline(truth.alpha, label=f"true ({log.name})", **DESIRED)
    a1.set_ylabel("theta (deg)")
    a2.set_ylabel("alpha (px)")
    a2.set_xlabel("time (s)")
    a1.set_title("estimated vision parameters")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    _legend_outside(a1)
    paths.append(f.save(fig, "compare_vision_estimates"))

    fig, ax = f.figure(figsize=(9, 6.4))
    s_all = [log.channel(vc).array("s") for log, vc in zip(logs, vcs)]
    desired = [(log, log.channel(vc).array("s_d")) for log, vc in zip(logs, vcs)]
    _image_axes(ax, *_image_size(ref, vc_ref), s_all + [s_d for _, s_d in desired])
    for log, s, c in zip(logs, s_all, colors):
        f.path(ax, s, color=c, lw=1, label=_title(log))
        _ends(ax, s, c, unlabelled=True)
    for marker, name in (("o", "start"), ("X", "end")):     # the shapes named once, in no log's colour
        ax.plot([], [], marker, color="w", mec="k", ms=8, ls="none", label=name)
    goals = []
    for log, s_d in sorted(desired, key=lambda d: d[0] is not ref):   # the reference first
        if log is ref or (constant(s_d[:, :2]) and not any(np.allclose(s_d[-1, :2], g) for g in goals)):
            _desired_path(ax, f, s_d, f" ({log.name})")
            goals.append(s_d[-1, :2])
    ax.set_title("image plane")
    _legend_outside(ax)
    paths.append(f.save(fig, "compare_image_plane"))

    with_plant = [(log, c) for log, c in zip(logs, colors) if _has(log, log.roles.plant)]
    if with_plant:
        fig, axes = f.figure(3, 1, figsize=(9, 7.5), sharex=True)
        for log, c in with_plant:
            x = log.channel(log.roles.plant).array("x")
            for k, ax in enumerate(axes):
                f.line(ax, log.times_s(log.roles.plant), x[:, k], color=c, lw=1, label=_title(log))
        targets = [log for log, _ in with_plant if _has(log, log.roles.target)]
        if targets:
            tref = max(targets, key=lambda log: _end_s(log, log.roles.target))
            xd = tref.channel(tref.roles.target).array("x_d")
            for k, ax in enumerate(axes):
                f.line(ax, tref.times_s(tref.roles.target), xd[:, k], label=f"x_d ({tref.name})", **DESIRED)
        for ax, name in zip(axes, AXES):
            ax.set_ylabel(f"{name} (m)")
            ax.grid(alpha=0.3)
        _legend_outside(axes[0])
        axes[0].set_title("tool position against the target")
        axes[-1].set_xlabel("time (s)")
        paths.append(f.save(fig, "compare_tool_path"))

        vel = [(log, c, _velocity_error(log)) for log, c in with_plant]
        vel = [(log, c, v) for log, c, v in vel if v is not None]
        if vel:
            fig, ax = f.figure(figsize=(9, 4.5))
            _velocity_norm_axes(ax, f, [(t, err, dict(color=c, lw=1, label=_title(log)))
                                        for log, c, (t, err) in vel])
            ax.set_xlabel("time (s)")
            paper = " (paper fig. 9)" if all(_tracking(log) for log, _, _ in vel) else ""
            ax.set_title(f"velocity error norm{paper}")
            ax.grid(alpha=0.3)
            _legend_outside(ax)
            paths.append(f.save(fig, "compare_velocity_error"))

    comps = [(log, c) for log, c in zip(logs, colors) if _has(log, log.roles.compensator)]
    if comps:
        fig, axes = f.figure(2, 3, figsize=(11, 5.5), sharex=True)
        shown = set()
        for log, c in comps:
            comp = log.roles.compensator
            t, X_hat = log.times_s(comp), log.channel(comp).array("X_hat")
            X = _true_x(log, comp)
            for k, (ax, name) in enumerate(zip(axes.flat, X_NAMES)):
                f.line(ax, t, X_hat[:, k], color=c, lw=1, label=_title(log))
                if X is not None and (k, X[k]) not in shown:
                    shown.add((k, X[k]))
                    ax.axhline(X[k], label=f"X (true, {log.name})", **DESIRED)
        for k, (ax, name) in enumerate(zip(axes.flat, X_NAMES)):
            truths = sorted(x for j, x in shown if j == k)
            _robot_panel(ax, name, f": true {truths[0]:.4g}" if len(truths) == 1 else "")
        for ax in axes[-1]:
            ax.set_xlabel("time (s)")
        axes[0, -1].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
        fig.suptitle("estimated robot parameters")
        fig.tight_layout()
        paths.append(f.save(fig, "compare_robot_estimates"))
    return paths
