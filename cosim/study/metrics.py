"""A run's study metrics, from an in-memory observer of the signals they need.

The observer keeps, per communication point, only what the metrics read: the
visual controller's e, theta_hat and alpha_hat, the plant's q', the
compensator's X_hat. No log is encoded or read back, so a short run costs what
its stepping costs. `metrics_from` turns those series (and the run's truth:
the camera's theta and alpha, the plant's X) into one flat dict; the same
function computes them from a log's arrays (`series_from_log`), which is how
the tests check the observer against a written log.
"""

from __future__ import annotations

import math

import numpy as np

from ..analysis.outcome import THRESHOLDS, classify
from ..roles import ROBOT_PARAMETERS
from ..system.scenario import Scenario, instance_parameters
from ..system.system import NS_PER_S

__all__ = ["SignalRecorder", "metrics_from", "series_from_log", "truth_of", "settings", "DEFAULTS", "METRIC_COLUMNS",
           "UNITS"]

DEFAULTS = {"window_s": None, **THRESHOLDS}
"""window_s: the RMS window at the run's end (s; None: the whole run); settle_px: the |e| bound of
time_to_px and of a converged run's RMS; diverge_px: |e| beyond this counts as divergence
(`cosim.analysis.outcome`, which classifies the run)."""

METRIC_COLUMNS = ["final_e_px", "rms_e_px", "max_e_px", "time_to_px_s", "convergence", "diverged", "diverged_at_s",
                  "max_joint_speed_rad_s", "max_q3_speed_m_s", "theta_hat_err_deg", "alpha_hat_rel_err",
                  "x_hat_max_rel_err"] + [f"x_hat_over_x_{p}" for p in ROBOT_PARAMETERS]

UNITS = {"final_e_px": "px", "rms_e_px": "px", "max_e_px": "px", "time_to_px_s": "s", "convergence": "",
         "diverged": "", "diverged_at_s": "s", "max_joint_speed_rad_s": "rad/s", "max_q3_speed_m_s": "m/s",
         "theta_hat_err_deg": "deg", "alpha_hat_rel_err": "1", "x_hat_max_rel_err": "1",
         **{f"x_hat_over_x_{p}": "1" for p in ROBOT_PARAMETERS}}
"""Each metric column's unit ("1": a ratio; "": a class or a flag)."""


def settings(options: dict | None) -> dict:
    """The metric settings a study's `[metrics]` table gives, with the defaults for the rest."""
    out = dict(DEFAULTS)
    out.update({k: v for k, v in (options or {}).items() if v is not None})
    return out


_SIGNALS = {  # role -> {series: logged names}
    "visual_controller": {"e": ["e[1]", "e[2]", "e[3]"], "theta_hat": ["theta_hat"], "alpha_hat": ["alpha_hat"]},
    "plant": {"q_dot": ["q_dot[1]", "q_dot[2]", "q_dot[3]"]},
    "compensator": {"X_hat": [f"X_hat[{k}]" for k in range(1, 7)]},
}


class SignalRecorder:
    """Observer (runtime.protocols.Observer): the study's signals of the run, kept in memory."""

    def __init__(self, components, system):
        roles = system.roles
        self.index, self.instances = {}, set()
        for i, c in enumerate(components):
            for role, series in _SIGNALS.items():
                if c.name == getattr(roles, role):
                    names = list(c.logged_names)
                    self.index[i] = {s: np.array([names.index(n) for n in ns]) for s, ns in series.items()}
                    self.instances.add(i)
        self.blocks: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}   # per series: (times, values)
        self.result = None

    def on_chunk(self, chunk):
        for i, series in self.index.items():
            if len(chunk.times[i]):
                for s, idx in series.items():
                    self.blocks.setdefault(s, []).append((chunk.times[i].copy(), chunk.values[i][:, idx]))

    def on_status(self, t_ns, level, message):
        pass

    def on_finish(self, result):
        self.result = result

    def series(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """{name: (times in s, values (n, k))}."""
        return {s: (np.concatenate([t for t, _ in b]).astype(float) / NS_PER_S,
                    np.concatenate([v for _, v in b]).astype(float))
                for s, b in self.blocks.items()}


def series_from_log(log) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The same series from a written log (cosim.record.reader.Log)."""
    out = {}
    for role, series in _SIGNALS.items():
        name = getattr(log.roles, role, None)
        ch = log.channels.get(f"/{name}") if name else None
        if ch is None or not len(ch):
            continue
        t = ch.times_ns.astype(float) / NS_PER_S
        for s, names in series.items():
            field = names[0].split("[")[0]
            v = ch.array(field)
            out[s] = (t, v.reshape(len(t), -1))
    return out


def truth_of(scenario: Scenario) -> dict:
    """What the estimates are compared with: the tool camera's theta and alpha, the plant's X."""
    roles = scenario.system.roles
    out = {}
    if roles.camera:
        cam = instance_parameters(scenario, roles.camera)
        out.update(theta=float(cam["theta"]), alpha=float(cam["alpha"]))
    if roles.plant:
        plant = instance_parameters(scenario, roles.plant)
        out["X"] = [float(plant[p]) for p in ROBOT_PARAMETERS]
    return out


def metrics_from(series: dict, truth: dict, outcome: str, end_s: float, options: dict | None = None) -> dict:
    """The study's metrics of one run; NaN where a run has no such signal (no compensator: no X_hat)."""
    opt = settings(options)
    nan = math.nan
    out = {c: nan for c in METRIC_COLUMNS}
    diverged_at = end_s if outcome != "complete" else nan
    if "e" in series:
        t, e = series["e"]
        norm = np.linalg.norm(e, axis=1)
        if len(norm):
            window = t >= (t[-1] - opt["window_s"]) if opt["window_s"] else np.ones(len(t), bool)
            finite = np.isfinite(norm)
            out["final_e_px"] = float(norm[-1])
            out["rms_e_px"] = float(np.sqrt(np.mean(norm[window] ** 2)))
            out["max_e_px"] = float(np.max(norm)) if finite.all() else math.inf
            above = norm >= opt["settle_px"]       # NaN compares False: handled by `bad` below
            bad = ~finite | (norm > opt["diverge_px"])
            if not above.any() and not bad.any():
                out["time_to_px_s"] = float(t[0])
            elif not bad.any() and not above[-1]:
                out["time_to_px_s"] = float(t[np.flatnonzero(above)[-1] + 1])
            if bad.any():
                first = float(t[np.flatnonzero(bad)[0]])
                diverged_at = first if math.isnan(diverged_at) else min(first, diverged_at)
    out["convergence"] = classify(outcome == "complete", out["rms_e_px"], out["max_e_px"], opt)
    out["diverged"] = not math.isnan(diverged_at)     # failed, or |e| past diverge_px: as before the classes
    out["diverged_at_s"] = diverged_at
    if "q_dot" in series and len(series["q_dot"][1]):
        qd = np.abs(series["q_dot"][1])
        out["max_joint_speed_rad_s"] = float(np.max(qd[:, :2]))
        out["max_q3_speed_m_s"] = float(np.max(qd[:, 2]))
    if "theta" in truth and "theta_hat" in series and len(series["theta_hat"][1]):
        out["theta_hat_err_deg"] = math.degrees(float(series["theta_hat"][1][-1, 0]) - truth["theta"])
        out["alpha_hat_rel_err"] = float(series["alpha_hat"][1][-1, 0]) / truth["alpha"] - 1.0
    if "X" in truth and "X_hat" in series and len(series["X_hat"][1]):
        ratio = series["X_hat"][1][-1] / np.array(truth["X"])
        for p, r in zip(ROBOT_PARAMETERS, ratio):
            out[f"x_hat_over_x_{p}"] = float(r)
        out["x_hat_max_rel_err"] = float(np.max(np.abs(ratio - 1.0)))
    return out
