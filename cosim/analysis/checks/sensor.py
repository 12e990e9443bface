"""The camera as a sensor (docs/model.md section 2.1): exits from the field of view, and recovery after faults.

A fault is read off the camera's logged flags, frame by frame: a drop (`frame_dropped`), an
occlusion (`marks_hidden`), an outlier (`outlier`), an exit from the field of view (`in_view`
false while no mark is hidden). Consecutive faulty frames of one kind are one episode.
"""

from __future__ import annotations

import math

import numpy as np

from ...errors import RuleError
from ...record.reader import Log
from ...system.system import NS_PER_S
from ..report import Measurement, Result
from .base import REQUIRED, REQUIRED_TEXT, Skip, check, controller, error_norm, require, source

__all__ = ["measured_frames", "fault_flags", "episodes", "FAULTS", "check_fov_exits", "check_recovery"]

FAULTS = ("drop", "occlusion", "outlier", "fov")
"""The kinds of fault a rule can name, in the order figures and reports list them."""


def _flag(log: Log, camera: str, name: str) -> np.ndarray | None:
    """A logged Boolean of the camera as a bool array; None if the log has no such field (older logs)."""
    try:
        return require(log, camera).array(name) > 0.5
    except KeyError:
        return None


def measured_frames(log: Log, camera: str) -> np.ndarray:
    """Which of the camera's messages deliver the frame's own measurement, free of an outlier: the
    frames a projection check may compare (a held, flagged or displaced frame is not one).
    Every frame of a log written before the camera had faults."""
    valid = _flag(log, camera, "s_valid")
    outlier = _flag(log, camera, "outlier")
    mask = np.ones(len(require(log, camera)), dtype=bool)
    if valid is not None:
        mask &= valid
    if outlier is not None:
        mask &= ~outlier
    return mask


def fault_flags(log: Log, camera: str) -> dict[str, np.ndarray]:
    """Per kind of fault (FAULTS), a bool per camera message: the delivered frame has it (never, for a
    flag the log does not have)."""
    none = np.zeros(len(require(log, camera)), dtype=bool)
    flags = {kind: _flag(log, camera, name) for kind, name in
             (("drop", "frame_dropped"), ("occlusion", "marks_hidden"), ("outlier", "outlier"))}
    flags = {kind: none if f is None else f for kind, f in flags.items()}
    in_view = _flag(log, camera, "in_view")
    flags["fov"] = none if in_view is None else ~in_view & ~flags["occlusion"]
    return {kind: flags[kind] for kind in FAULTS}


def episodes(flags: np.ndarray) -> list[tuple[int, int]]:
    """Runs of True as (first index, one past the last index)."""
    edges = np.diff(np.concatenate(([0], flags.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


def _intervals(t: np.ndarray, flags: np.ndarray) -> list[tuple[float, float]]:
    """(start, end) in s of each episode: from its first frame to the frame after its last (or the log's end)."""
    return [(float(t[a]), float(t[b]) if b < len(t) else float(t[-1])) for a, b in episodes(flags)]


# The default limit is the whole run: the generic rule reports exits and passes (docs/validation.md).
@check("fov_exits", max_fraction=1.0)
def check_fov_exits(log: Log, p: dict, ctx: dict) -> Result:
    """Every camera's exits from the field of view (a mark outside the image, none hidden): the share of the run out of view.

    One measurement per camera, the time it was out of view as a fraction of the run, at most
    max_fraction (1 by default: reported, never failed); its name gives the time in s, the number of
    exits and the first one's start, and the detail lists every exit.
    """
    cams = log.instances_of("Camera")
    if not cams:
        raise Skip("no Camera instance")
    measurements, details = [], []
    for cam in cams:
        t = require(log, cam).times_ns / NS_PER_S
        spans = _intervals(t, fault_flags(log, cam)["fov"])
        total = sum(b - a for a, b in spans)
        name = f"{cam}: {total:.4g} s in {len(spans)} exit{'s' if len(spans) != 1 else ''}" + (
            f", first at {spans[0][0]:.4g} s" if spans else "")
        run = float(t[-1] - t[0])
        measurements.append(Measurement(total / run if run > 0 else 0.0, "x run", p["max_fraction"], "<=",
                                        name=name))
        if spans:
            details.append(f"{cam} out of view " + ", ".join(f"{a:.4g}-{b:.4g} s ({b - a:.4g} s)" for a, b in spans))
    return Result(measurements, "; ".join(details))


@check("recovery", fault=REQUIRED_TEXT, limit_px=REQUIRED, max_recovery_s=REQUIRED, after_s=0.0)
def check_recovery(log: Log, p: dict, ctx: dict) -> Result:
    """After each fault of kind `fault` that ends after after_s, |e| is back below limit_px within max_recovery_s.

    The recovery time of an episode is from its end (the first frame without the fault) to the first
    controller sample at or after it with |e| <= limit_px; the measurement is the longest over the
    episodes (infinite if |e| never comes back). The camera is the one feeding the controller's s.
    """
    if p["fault"] not in FAULTS:
        raise RuleError(f"recovery: fault {p['fault']!r} is not one of {', '.join(FAULTS)}")
    vc = controller(log)
    cam, _ = source(log, vc, "s")
    t_cam = require(log, cam).times_ns
    flags = fault_flags(log, cam)[p["fault"]]
    t, e = error_norm(log, vc)
    below = e <= p["limit_px"]
    ends = [t_cam[b] / NS_PER_S for a, b in episodes(flags)
            if b < len(t_cam) and t_cam[b] / NS_PER_S >= p["after_s"]]
    if not ends:
        raise Skip(f"no {p['fault']} fault ends after {p['after_s']:g} s (and before the log's end)")
    times = []
    for end in ends:
        later = np.flatnonzero(below & (t >= end - 1e-12))
        times.append(float(t[later[0]] - end) if later.size else math.inf)
    worst = int(np.argmax(times))
    return Result([Measurement(times[worst], "s", p["max_recovery_s"], "<=",
                               name=f"worst of {len(ends)} {p['fault']} episode{'s' if len(ends) != 1 else ''}",
                               condition=f"back to |e| <= {p['limit_px']:g} px")],
                  f"slowest: the {p['fault']} episode ending at {ends[worst]:.4g} s; "
                  f"median {float(np.median(times)):.3g} s")

