"""Physics consistency: the logged signals obey the spec's kinematics to round-off (the same equations in C and NumPy)."""

from __future__ import annotations

import numpy as np

from ... import geometry
from ...fmu.spec import parameter_enum
from ...record.reader import Log
from ...roles import captured_frames
from ..report import Measurement, Result
from .base import REQUIRED, Skip, camera_truth, check, held_index, require, row_blocks, source
from .sensor import measured_frames

__all__ = ["check_forward_kinematics", "check_image_jacobian"]


def _plant_geometry(log: Log, plant: str):
    return tuple(float(log.parameter(plant, k)) for k in ("l1", "l2", "h"))


# The tolerances of both physics checks are set in the generic rules file, the one place they are written.
@check("forward_kinematics", tolerance_m=REQUIRED, tolerance_m_s=REQUIRED)
def check_forward_kinematics(log: Log, p: dict, ctx: dict) -> Result:
    """The tool position is the forward kinematics of q, and its velocity the kinematic Jacobian times q'."""
    plants = log.instances_of("Plant")
    if not plants:
        raise Skip("no Plant instance")
    worst_x, worst_v = 0.0, 0.0
    for plant in plants:
        l1, l2, h = _plant_geometry(log, plant)
        ch = require(log, plant)
        q, q_dot = ch.array("q"), ch.array("q_dot")
        worst_x = max(worst_x, float(np.abs(ch.array("x") - geometry.forward_kinematics(q, l1, l2, h)).max()))
        worst_v = max(worst_v, float(np.abs(ch.array("x_dot") - geometry.tool_velocity(q, q_dot, l1, l2)).max()))
    return Result([Measurement(worst_x, "m", p["tolerance_m"], "<=", name="position"),
                   Measurement(worst_v, "m/s", p["tolerance_m_s"], "<=", name="velocity")])


@check("image_jacobian", tolerance_rel=REQUIRED, tolerance_px_s=REQUIRED)
def check_image_jacobian(log: Log, p: dict, ctx: dict) -> Result:
    """s' = alpha Rz(theta) R_ideal J(q, t_c, d_x) q' along the log, for cameras watching the plant.

    The tolerance differs per sample (tolerance_px_s + tolerance_rel |expected s'|), so the measurement
    is the largest |s' - expected| in units of its sample's tolerance, held to 1.
    """
    worst, checked, details = 0.0, 0, []
    for cam in log.instances_of("Camera"):
        src, _ = source(log, cam, "p")
        if log.instance(src) is None or log.instance(src)["fmu"] != "Plant":
            continue
        if int(log.parameter(cam, "rate_mode")) != parameter_enum("camera", "rate_mode").EXACT:
            details.append(f"{cam}: finite-difference rate mode, not checked")
            continue
        truth = camera_truth(log, cam)
        l1, l2, h = _plant_geometry(log, src)
        t_cam = require(log, cam).times_ns
        s_ch = require(log, src)
        at = held_index(s_ch.times_ns, t_cam)[captured_frames(len(t_cam), log.parameter(cam, "delay_frames"))]
        q, q_dot = s_ch.array("q"), s_ch.array("q_dot")
        D = truth.alpha * geometry.camera_rotation(truth.theta)
        s_dot = require(log, cam).array("s_dot")
        compared = measured_frames(log, cam)      # a held frame keeps its old s'
        largest = [0.0]
        for rows in row_blocks(len(t_cam)):      # the Jacobians a block at a time: memory of the columns
            J = geometry.image_jacobian(q[at[rows]], l1, l2, h, truth.t_c, truth.d_x)
            expected = np.einsum("ij,njk,nk->ni", D, J, q_dot[at[rows]])
            scale = p["tolerance_px_s"] + p["tolerance_rel"] * np.abs(expected)
            largest.append((np.abs(s_dot[rows] - expected) / scale)[compared[rows]].max(initial=0.0))
        worst = max(worst, float(np.max(largest)))     # NaN, as the whole array's maximum would be
        checked += 1
    if not checked:
        raise Skip("no camera with the exact rate watches a Plant" + (f" ({'; '.join(details)})" if details else ""))
    return Result([Measurement(worst, "x tolerance", 1.0, "<=", condition=f"(tolerance {p['tolerance_px_s']:g} px/s "
                               f"+ {p['tolerance_rel']:g} |s'|)")], "; ".join(details))
