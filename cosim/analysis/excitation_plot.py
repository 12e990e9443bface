"""Figures of the compensator's excitation (cosim.analysis.excitation): Gram singular values and
averaged adaptation rates per window, X_hat / X over time, and the share of Phi X the estimate misses."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..roles import ROBOT_PARAMETERS
from .excitation import CompensatorSeries, excitation_windows, residual_ratio

__all__ = ["excitation_figures"]


def _centres(windows) -> np.ndarray:
    return np.array([0.5 * (w.t0 + w.t1) for w in windows])


def excitation_figures(runs: dict[str, CompensatorSeries], window_s: float, folder: Path) -> list[Path]:
    """Three PNGs in `folder` for the runs (name -> series); returns their paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    windows = {n: excitation_windows(s, window_s) for n, s in runs.items()}
    colours = dict(zip(runs, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    paths = []

    fig, (ax_s, ax_r) = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    first = next(iter(runs))
    sv = np.array([w.singular for w in windows[first]])
    for j in range(sv.shape[1]):
        ax_s.semilogy(_centres(windows[first]), sv[:, j], "o-", ms=3, label=f"sigma {j + 1}")
    ax_s.set(xlabel="window centre (s)", ylabel="singular value (rad/s s^0.5)",
             title=f"relative Gram of Phi along the path ({first}, {window_s:g} s windows)")
    ax_s.legend(fontsize=7, ncol=2)
    for n, ws in windows.items():
        rates = np.array([w.rates for w in ws])
        for j in range(rates.shape[1]):
            ax_r.semilogy(_centres(ws), np.clip(rates[:, j], 1e-12, None), "o-", ms=3, color=colours[n],
                          label=n if j == 0 else None)
    span = max(s.t[-1] - s.t[0] for s in runs.values())
    ax_r.axhline(1.0 / span, color="k", ls="--", lw=1, label=f"1 / run length ({span:.3g} s)")
    ax_r.set(xlabel="window centre (s)", ylabel="rate (1/s)", title="averaged adaptation rates, all six directions")
    ax_r.legend(fontsize=7)
    paths.append(folder / "claim4_excitation.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(runs), figsize=(5.5 * len(runs), 4), squeeze=False, sharey=True,
                             constrained_layout=True)
    for ax, (n, s) in zip(axes[0], runs.items()):
        ratio = s.X_hat / s.X
        for k, p in enumerate(ROBOT_PARAMETERS):
            ax.plot(s.t, ratio[:, k], label=p)
        ax.axhline(1.0, color="k", ls="--", lw=1)
        ax.set(xlabel="t (s)", title=f"X_hat / X: {n}")
        ax.legend(fontsize=7, ncol=3)
    axes[0][0].set_ylabel("estimate / truth")
    paths.append(folder / "claim4_estimates.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.5, 4), constrained_layout=True)
    for n, s in runs.items():
        rel = [residual_ratio(s, w) for w in windows[n]]
        ax.semilogy(_centres(windows[n]), rel, "o-", color=colours[n], label=n)
    ax.set(xlabel="window centre (s)", ylabel="rms |Phi X~| / rms |Phi X|",
           title="what the estimate still gets wrong along the path")
    ax.legend(fontsize=8)
    paths.append(folder / "claim4_residual.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths
