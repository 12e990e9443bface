"""Co-simulation semantics: each instance stepped on its own grid, cameras delayed as declared, inputs held."""

from __future__ import annotations

import numpy as np

from ... import geometry
from ...record.reader import Log
from ...roles import captured_frames
from ...system.system import NS_PER_S
from ..report import Measurement, Result
from .base import REQUIRED, Skip, camera_truth, check, held, require, signal, source
from .sensor import measured_frames

__all__ = ["check_step_rate", "check_camera_delay", "check_held_inputs"]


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
        p_src = held(require(log, src).times_ns, require(log, src).array(out), t_cam)
        captured = captured_frames(len(t_cam), delay)
        expected = geometry.project(p_src[captured], truth.theta, truth.alpha, truth.o, truth.t_c,
                                    truth.d_x)
        s = require(log, cam).array("s")
        resid = np.abs(s - expected)[measured_frames(log, cam)]   # held, flagged or outlier frames are not
        if bool(log.parameter(cam, "clip")):
            resid = resid[require(log, cam).array("in_view")[measured_frames(log, cam)] > 0.5]
        resid = resid[np.isfinite(resid)]
        limit = p["tolerance_px"] + p["noise_sigmas"] * noise
        m = float(resid.max()) if resid.size else 0.0
        measurements.append(Measurement(m, "px", limit, "<=", name=cam))
        if m > limit:
            k = int(np.nanargmax(np.abs(s - expected).max(axis=1)))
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
