"""The text report and command of the compensator's excitation analysis (cosim.analysis.excitation).

    python -m cosim.analysis.excitation_report LOG [LOG ...] [--window S] [--figures DIR]

Per log: the final X_hat / X; per window the relative path Gram's singular values, its condition and
rms |Phi X~| / |Phi X|; the averaged adaptation rates; the measured change of X_hat / X next to the
averaged model's; the least excited directions of the last window. --figures adds the three PNGs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ..errors import LogError
from ..record.reader import read_log
from ..roles import ROBOT_PARAMETERS
from .excitation import (CompensatorSeries, Excitation, excitation_windows, lyapunov_parts, residual_ratio,
                         window_change)
from .excitation_plot import excitation_figures

__all__ = ["report_lines", "main"]


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.3g}" for x in v) + "]"


def report_lines(name: str, series: CompensatorSeries, windows: list[Excitation]) -> list[str]:
    ratio = series.X_hat[-1] / series.X
    names = " ".join(f"{p:>8s}" for p in ROBOT_PARAMETERS)
    out = [f"log {name}: compensator gamma_dyn^-1 = {series.gamma_dyn_inv.tolist()}, K = {series.K.tolist()}",
           f"final X_hat / X        {' '.join(f'{r:8.4f}' for r in ratio)}   ({names.strip()})",
           "window            singular values of the relative path Gram (rad/s s^0.5)    condition  "
           "rms |Phi X~| / |Phi X|"]
    for w in windows:
        out.append(f"{w.t0:6.2f}-{w.t1:6.2f} s  " + " ".join(f"{s:9.3g}" for s in w.singular)
                   + f"  {w.condition:9.3g}  {residual_ratio(series, w):8.3f}")
    out.append("window            averaged adaptation rates (1/s), fastest first")
    out += [f"{w.t0:6.2f}-{w.t1:6.2f} s  " + " ".join(f"{r:9.3g}" for r in w.rates) for w in windows]
    out.append(f"window            change of X_hat / X, measured | averaged model   ({names.strip()})")
    for w in windows:
        measured, predicted = window_change(series, w)
        out.append(f"{w.t0:6.2f}-{w.t1:6.2f} s  " + " ".join(f"{m:8.3g}" for m in measured) + "  | "
                   + " ".join(f"{m:8.3g}" for m in predicted))
    after = series.t >= windows[0].t1
    if after.any():
        rms = {k: np.sqrt(np.mean(getattr(series, k)[after] ** 2, axis=0)) for k in ("q_dot_d", "q_ddot_d", "nu")}
        out.append(f"rms after {windows[0].t1:g} s, joints 1-3: q'_d {_fmt(rms['q_dot_d'])}  "
                   f"q''_d {_fmt(rms['q_ddot_d'])}  nu {_fmt(rms['nu'])}")
    if (series.gamma_dyn_inv > 0).all():
        kinetic, params = lyapunov_parts(series)
        out.append("Lyapunov parts   t (s)      1/2 q'~^T M q'~   1/2 X~^T gamma_dyn X~")
        for t in (0.0, 0.002, 0.01, 1.0, series.t[-1]):
            k = min(int(np.searchsorted(series.t, t - 1e-12)), len(series.t) - 1)
            out.append(f"                 {series.t[k]:<10.4g} {kinetic[k]:<17.4g} {params[k]:.5g}")
    last = windows[-1]
    out.append("least excited relative directions of the last window (columns: smallest singular value first):")
    for k, p in enumerate(ROBOT_PARAMETERS):
        out.append(f"  {p:4s} " + " ".join(f"{last.directions[k, j]:7.3f}" for j in range(5, 2, -1)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cosim.analysis.excitation_report",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="+", help="MCAP logs of runs with a Compensator")
    ap.add_argument("--window", type=float, default=2.0, help="window length in s (default 2)")
    ap.add_argument("--figures", help="folder for the figures (PNG)")
    args = ap.parse_args(argv)
    if not args.window > 0:
        ap.error("--window must be positive")
    runs = {}
    try:
        for path in args.logs:
            runs[Path(path).stem] = CompensatorSeries.from_log(read_log(path))
    except LogError as exc:
        print(f"{ap.prog}: error: {exc}", file=sys.stderr)
        return 2
    for name, series in runs.items():
        print("\n".join(report_lines(name, series, excitation_windows(series, args.window))) + "\n")
    if args.figures:
        for path in excitation_figures(runs, args.window, Path(args.figures)):
            print(f"figure {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
