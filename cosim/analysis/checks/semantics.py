"""Co-simulation semantics: each instance stepped on its own grid, cameras delayed as declared, inputs held."""

from __future__ import annotations

import numpy as np

from ... import geometry
from ...record.reader import Log
from ...roles import captured_frames
from ...system.system import NS_PER_S
from ..report import Measurement, Result
from .base import REQUIRED, Skip, camera_truth, check, held, held_index, require, row_blocks, signal, source
from .sensor import measured_frames

__all__ = ["check_step_rate", "check_camera_delay", "check_held_inputs"]


class _FirstLargest:
    """Where the largest value of a sequence given block by block first is, NaN left out: what
    np.nanargmax of the whole sequence gives (ValueError, as there, if every value is NaN)."""

    def __init__(self):
        self._value, self._at = None, None

    def add(self, values: np.ndarray, start: int) -> None:
        if np.isnan(values).all():
            return
        k = int(np.nanargmax(values))
        if self._value is None or values[k] > self._value:
            self._value, self._at = values[k], start + k

    def index(self) -> int:
        if self._at is None:
            raise ValueError("All-NaN slice encountered")
        return self._at


@check("step_rate")
def check_step_rate(log: Log, p: dict, ctx: dict) -> Result:
    """Each instance was observed exactly at start + k * its configured step."""
    start = int(log.metadata.get("run", {}).get("start_ns", 0))
    epoch = int(log.metadata.get("run", {}).get("epoch_ns", 0))
    worst, bad = 0, []
    for inst in log.instances:
        ch = log.channel(inst["name"])
        if ch is None or not len(ch):
            continue
        expected = start + epoch + inst["step_ns"] * np.arange(len(ch), dtype=np.int64)
        dev = int(np.abs(ch.times_ns - expected).max())
        worst = max(worst, dev)
        if dev:
            bad.append(f"/{inst['name']}: times off the {inst['step_ns']} ns grid by up to {dev} ns")
    return Result([Measurement(worst, "ns", 0, "==")], "; ".join(bad))


# The generic rules file sets both limits (a noise-free camera matches to round-off, a noisy one
# within a number of its noise sigmas): no default here, so that they are written in one place.
@check("camera_delay", noise_sigmas=REQUIRED, tolerance_px=REQUIRED)
def check_camera_delay(log: Log, p: dict, ctx: dict) -> Result:
    """Camera output = projection (true parameters) of its source point, delayed exactly delay_frames frames.

    One measurement per camera: the largest |s - projection| (px), held to tolerance_px +
    noise_sigmas x the camera's noise_std. Samples that are not numbers are left to the fields rule.
    """
    cams = log.instances_of("Camera")
    if not cams:
        raise Skip("no Camera instance")
    measurements, details = [], []
    for cam in cams:
        src, out = source(log, cam, "p")
        truth = camera_truth(log, cam)
        delay = int(log.parameter(cam, "delay_frames"))
        noise = float(log.parameter(cam, "noise_std"))
        t_cam = require(log, cam).times_ns
        source_at = held_index(require(log, src).times_ns, t_cam)[captured_frames(len(t_cam), delay)]
        p_src = require(log, src).array(out)
        s = require(log, cam).array("s")
        compared = measured_frames(log, cam)           # held, flagged or outlier frames are not
        if bool(log.parameter(cam, "clip")):
            compared = compared & (require(log, cam).array("in_view") > 0.5)
        m, worst_row = 0.0, _FirstLargest()
        for rows in row_blocks(len(t_cam)):      # the projection a block at a time: memory of the columns
            expected = geometry.project(p_src[source_at[rows]], truth.theta, truth.alpha, truth.o, truth.t_c,
                                        truth.d_x)
            off = np.abs(s[rows] - expected)
            resid = off[compared[rows]]
            resid = resid[np.isfinite(resid)]
            if resid.size:
                m = max(m, float(resid.max()))
            worst_row.add(off.max(axis=1), rows.start)
        limit = p["tolerance_px"] + p["noise_sigmas"] * noise
        measurements.append(Measurement(m, "px", limit, "<=", name=cam))
        if m > limit:
            k = worst_row.index()
            details.append(f"{cam}: |s - projection of {src}.{out} {delay} frame(s) earlier| up to {m:.3g} px "
                           f"(first worst at t = {t_cam[k] / NS_PER_S:.6g} s)")
        else:
            details.append(f"{cam}: max {m:.3g} px")
    return Result(measurements, "; ".join(details))


# The generic rules file sets the tolerance (0: an input is a copy of a logged output).
@check("held_inputs", tolerance=REQUIRED)
def check_held_inputs(log: Log, p: dict, ctx: dict) -> Result:
    """Each connected input equals its source's output held from the source's last communication point.

    The measurement is the largest difference over the inputs checked; a difference that is not a
    number is left to the fields rule.
    """
    jacobi = log.metadata.get("run", {}).get("algorithm") == "jacobi"
    ft = {i["name"]: i.get("feedthrough", True) for i in log.instances}
    worst, bad, skipped, n = 0.0, [], 0, 0
    for src, out, dst, inp in log.connections:
        if jacobi and ft.get(src, True):
            skipped += 1   # Jacobi reads a feedthrough source before its own inputs change: not in the log
            continue
        s_ch, d_ch = log.channel(src), log.channel(dst)
        if s_ch is None or d_ch is None or not len(s_ch) or not len(d_ch):
            continue
        expected = held(s_ch.times_ns, signal(log, src, out), d_ch.times_ns)
        diff = float(np.abs(signal(log, dst, inp) - expected).max())
        n += 1
        if diff > worst:
            worst = diff
        if diff > p["tolerance"]:
            bad.append(f"{src}.{out} -> {dst}.{inp}: differs by up to {diff:.3g}")
    detail = "; ".join(bad) + (f" ({skipped} connections from feedthrough sources not checkable in Jacobi)"
                               if skipped else "")
    if not n:
        raise Skip("no connection to check" + (f" ({skipped} skipped in Jacobi)" if skipped else ""))
    return Result([Measurement(worst, "", p["tolerance"], "<=", name=f"over {n} inputs")], detail)
