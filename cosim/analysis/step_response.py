"""Step-response characteristics of a sampled signal (rise, settling, overshoot), in NumPy alone.

The same quantities, by the same definitions, as python-control's ``step_info`` for time-series
data with a given final value (tests/test_validate.py holds the two equal): validation measures
settling with it without importing python-control, scipy and matplotlib (~2 s and ~100 MB).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["step_info"]


def step_info(y, t, final: float = 1.0, settling_threshold: float = 0.02,
              rise_limits: tuple[float, float] = (0.1, 0.9)) -> dict[str, float]:
    """RiseTime, SettlingTime, SettlingMin/Max, Overshoot and Undershoot (% of `final`), Peak,
    PeakTime and SteadyStateValue of the response `y` sampled at times `t` (s), stepping to `final`.

    Rise time: from the first sample at or beyond rise_limits[0] x final to the first at or beyond
    rise_limits[1] x final. Settling time: the first sample after the last one whose relative
    distance to `final` is at least `settling_threshold` (NaN if the last sample is such one).
    IndexError if `y` never reaches a rise limit."""
    y = np.asarray(y, dtype=float)
    t = np.squeeze(np.asarray(t, dtype=float))
    final = np.float64(final)
    out = dict(RiseTime=math.nan, SettlingTime=math.nan, SettlingMin=math.nan, SettlingMax=math.nan,
               Overshoot=math.nan, Undershoot=math.nan, Peak=math.inf, PeakTime=math.inf,
               SteadyStateValue=math.nan)
    if not np.isfinite(final):
        return out
    sign = np.sign(final)
    lower = np.nonzero(sign * (y - rise_limits[0] * final) >= 0)[0][0]
    upper = np.nonzero(sign * (y - rise_limits[1] * final) >= 0)[0][0]
    outside = np.nonzero(np.abs(y / final - 1) >= settling_threshold)[0]
    settled = outside[-1] + 1 if outside.size else 0
    beyond = np.abs((sign * y).max()) - np.abs(final)
    lowest = y[(sign * y).argmin()]
    peak = np.abs(y).argmax()
    out.update(RiseTime=t[upper] - t[lower],
               SettlingTime=t[settled] if settled < len(t) else math.nan,
               SettlingMin=min(y[upper:].min(), final), SettlingMax=max(y[upper:].max(), final),
               Overshoot=np.abs(100.0 * beyond / final) if beyond > 0 else 0,
               Undershoot=-100.0 * lowest / final if sign * lowest < 0 else 0,
               Peak=np.abs(y[peak]), PeakTime=t[peak], SteadyStateValue=final)
    return {k: float(v) for k, v in out.items()}
