"""The figure of docs/scenarios.md (realistic-faults): the image error against time with the camera's faults marked.

    scara-cosim run realistic-faults --out /tmp/rf.mcap
    scara-cosim run positioning-dynamic --out /tmp/pd.mcap
    python docs/faults_figure.py /tmp/rf.mcap --fov-log /tmp/pd.mcap --out docs/realistic_faults.png

Top: |e| (px, log scale) over the whole run; middle: the same around a window (--zoom, s), where
single frames show; bottom (with --fov-log): another run's start (--fov-span, s), for its exits
from the field of view. Shaded: occlusions (grey), exits from the field of view (blue); ticks: lost
frames (red, at the top), outliers (orange, at the bottom). The faults are read from the camera's
logged flags (cosim.analysis.checks.sensor); black is the error the visual controller sees (e, from
the last valid features while none arrive), green the true one (the tool's projection against s_d).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from cosim import geometry
from cosim.analysis.checks.base import camera_truth, controller, error_norm, held, require, source
from cosim.analysis.checks.sensor import episodes, fault_flags
from cosim.record.reader import read_log

STYLE = {"drop": ("tab:red", "lost frames"), "occlusion": ("0.6", "occlusions"),
         "outlier": ("tab:orange", "outliers"), "fov": ("tab:blue", "out of view")}


def draw(ax, t_cam, flags, t, e, true_e, span=None):
    """|e| against time on `ax`, faults marked; `span` = (start, end) s limits the time axis."""
    sel = slice(None) if span is None else (t >= span[0]) & (t <= span[1])
    ax.semilogy(t[sel], np.maximum(true_e[sel], 1e-3), color="tab:green", lw=0.8, alpha=0.8,
                label="true |e| (the tool's projection)")
    ax.semilogy(t[sel], np.maximum(e[sel], 1e-3), color="k", lw=0.8, label="|e| the controller sees")
    period = float(np.median(np.diff(t_cam)))
    for kind in ("occlusion", "fov"):
        color, label = STYLE[kind]
        for k, (a, b) in enumerate(episodes(flags[kind])):
            ax.axvspan(t_cam[a], t_cam[b - 1] + period, color=color, alpha=0.35, lw=0, label=label if k == 0 else None)
    for kind, y in (("drop", 0.97), ("outlier", 0.03)):
        color, label = STYLE[kind]
        at = t_cam[flags[kind]]
        if span is not None:
            at = at[(at >= span[0]) & (at <= span[1])]
        ax.plot(at, np.full(at.shape, y), "|", color=color, ms=9, mew=1.5, transform=ax.get_xaxis_transform(),
                label=f"{label} ({int(flags[kind].sum())} frames)")
    if span is not None:
        ax.set_xlim(*span)
    ax.set_ylabel("|e| (px)")
    ax.grid(True, which="major", alpha=0.3)


def signals(log):
    """(camera times s, fault flags, controller times s, |e| px the controller sees, true |e| px) of the
    camera feeding the controller; the true error is the true camera's projection of the tool point,
    noise-free and undelayed, against the desired features the controller got."""
    vc = controller(log)
    cam, _ = source(log, vc, "s")
    plant, out = source(log, cam, "p")
    t, e = error_norm(log, vc)
    truth = camera_truth(log, cam)
    x = held(require(log, plant).times_ns, require(log, plant).array(out), require(log, vc).times_ns)
    s_true = geometry.project(x, truth.theta, truth.alpha, truth.o, truth.t_c, truth.d_x)
    true_e = np.linalg.norm(s_true - require(log, vc).array("s_d"), axis=1)
    return log.channel(cam).times_ns / 1e9, fault_flags(log, cam), t, e, true_e


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", help="a run log (.mcap) of a scenario with a camera and a visual controller")
    parser.add_argument("--out", required=True, help="the image to write (.png, .pdf or .svg)")
    parser.add_argument("--zoom", type=float, nargs=2, default=(6.9, 7.4), metavar=("START", "END"),
                        help="the time window of the middle panel, s (default: 6.9 7.4)")
    parser.add_argument("--fov-log", help="a run whose exits from the field of view the bottom panel shows")
    parser.add_argument("--fov-span", type=float, nargs=2, default=(0.0, 4.0), metavar=("START", "END"),
                        help="the time window of the bottom panel, s (default: 0 4)")
    args = parser.parse_args(argv)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    log = read_log(args.log)
    series = signals(log)
    panels = 3 if args.fov_log else 2
    fig, axes = plt.subplots(panels, 1, figsize=(9, 3.2 * panels), constrained_layout=True)
    draw(axes[0], *series)
    axes[0].set_title(f"{log.name}: image error and camera faults")
    draw(axes[1], *series, span=tuple(args.zoom))
    axes[1].set_title(f"{log.name}, {args.zoom[0]:g}-{args.zoom[1]:g} s", fontsize=10)
    if args.fov_log:
        other = read_log(args.fov_log)
        draw(axes[2], *signals(other), span=tuple(args.fov_span))
        axes[2].set_title(f"{other.name}, {args.fov_span[0]:g}-{args.fov_span[1]:g} s: exits from the field of view",
                          fontsize=10)
    handles = {}
    for ax in axes:
        for h, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label.split(" (")[0], (h, label))
    fig.legend([h for h, _ in handles.values()], [label for _, label in handles.values()], loc="outside lower center",
               ncol=3, fontsize=8, frameon=False)
    axes[-1].set_xlabel("t (s)")
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
