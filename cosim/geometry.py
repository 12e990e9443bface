"""The system's geometry for display: SR800 link frames, the camera's mounting and image rays (spec 1-2).

The FMUs compute the physics; this module is the one Python implementation of
the same spec equations that the Foxglove view needs to draw the robot and the
camera from logged values and the run's true parameters. Lengths in m, angles
in rad, image coordinates in px with the origin at the top-left corner of the
image (the image centre o = (320, 240) of a 640 x 480 image).

Frames (child in parent):

    world -> base     the robot base at the world origin (forward kinematics is in world coordinates)
    base  -> link1    at height h on the base axis, turned by q1 about z
    link1 -> link2    at the end of link 1 (l1 along x), turned by q2 about z
    link2 -> tool     at the end of link 2 (l2 along x), q3 along z; turned back by -(q1 + q2),
                      so the tool frame keeps the base's orientation: the spec's second mark
                      lies d_x along the base x axis at any q
    world -> camera   at t_c; its axes are the rows of R = Rz(theta) R_ideal (x right and y down
                      in the image, z along the optical axis), the optical convention Foxglove uses
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["R_IDEAL", "rot_z", "quat_z", "quat_from_matrix", "Transform", "link_transforms",
           "CameraModel", "camera_rotation"]

R_IDEAL = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def rot_z(a: float) -> np.ndarray:
    """Rotation by `a` rad about z."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_z(a: float) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w) of a rotation by `a` rad about z."""
    return (0.0, 0.0, math.sin(a / 2), math.cos(a / 2))


def quat_from_matrix(r: np.ndarray) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w) of a proper rotation matrix, w >= 0.

    Uses the largest of the four squared components as the pivot, so the result
    stays accurate for rotations near 180 degrees (the camera's is one)."""
    t = np.trace(r)
    candidates = [t, r[0, 0], r[1, 1], r[2, 2]]
    k = int(np.argmax(candidates))
    if k == 0:
        w = math.sqrt(1.0 + t) / 2
        x, y, z = (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w)
    elif k == 1:
        x = math.sqrt(1.0 + 2 * r[0, 0] - t) / 2
        w, y, z = (r[2, 1] - r[1, 2]) / (4 * x), (r[0, 1] + r[1, 0]) / (4 * x), (r[0, 2] + r[2, 0]) / (4 * x)
    elif k == 2:
        y = math.sqrt(1.0 + 2 * r[1, 1] - t) / 2
        w, x, z = (r[0, 2] - r[2, 0]) / (4 * y), (r[0, 1] + r[1, 0]) / (4 * y), (r[1, 2] + r[2, 1]) / (4 * y)
    else:
        z = math.sqrt(1.0 + 2 * r[2, 2] - t) / 2
        w, x, y = (r[1, 0] - r[0, 1]) / (4 * z), (r[0, 2] + r[2, 0]) / (4 * z), (r[1, 2] + r[2, 1]) / (4 * z)
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    return (float(x), float(y), float(z), float(w))


@dataclass(frozen=True)
class Transform:
    """The pose of frame `child` in frame `parent`: p_parent = rotation p_child + translation (m)."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]     # unit quaternion (x, y, z, w)


def link_transforms(q, l1: float, l2: float, h: float) -> list[Transform]:
    """The robot's chain base -> link1 -> link2 -> tool at joint positions q = [q1 rad, q2 rad, q3 m]."""
    q1, q2, q3 = (float(v) for v in q)
    return [Transform("base", "link1", (0.0, 0.0, h), quat_z(q1)),
            Transform("link1", "link2", (l1, 0.0, 0.0), quat_z(q2)),
            Transform("link2", "tool", (l2, 0.0, q3), quat_z(-(q1 + q2)))]


def camera_rotation(theta: float) -> np.ndarray:
    """R = Rz(theta) R_ideal: maps world vectors to camera coordinates, p_cam = R (p - t_c)."""
    return rot_z(theta) @ R_IDEAL


@dataclass(frozen=True)
class CameraModel:
    """The true camera of a run (spec section 2): mounting, focal length, image size."""

    theta: float                           # rad, about the optical axis
    alpha: float                           # px, focal length
    o: tuple[float, float]                 # px, image centre
    t_c: tuple[float, float, float]        # m, position in the world
    d_x: float                             # m, second mark along the base x axis
    width: int                             # px
    height: int                            # px

    @classmethod
    def from_parameters(cls, p: dict) -> "CameraModel":
        """From a Camera instance's parameter values as the run metadata records them."""
        return cls(theta=float(p["theta"]), alpha=float(p["alpha"]), o=(float(p["o[1]"]), float(p["o[2]"])),
                   t_c=(float(p["t_c[1]"]), float(p["t_c[2]"]), float(p["t_c[3]"])), d_x=float(p["d_x"]),
                   width=int(p["width"]), height=int(p["height"]))

    def transform(self) -> Transform:
        """The camera frame in the world: its rotation is R^T (camera axes in world coordinates)."""
        return Transform("world", "camera", self.t_c, quat_from_matrix(camera_rotation(self.theta).T))

    def second_mark(self, s) -> tuple[float, float]:
        """Image position (px) of the second mark, from delivered features s = [x1, y1, d_I].

        The marks p and p + d_x e_x have the same depth Z, so their image points
        differ by alpha/Z R (d_x e_x) = d_I [sin theta, -cos theta]."""
        x1, y1, d_i = (float(v) for v in s)
        return (x1 + d_i * math.sin(self.theta), y1 - d_i * math.cos(self.theta))

    def ray(self, u: float, v: float, depth: float) -> tuple[float, float, float]:
        """The point in camera coordinates (m) seen at image point (u, v) px at `depth` m."""
        return ((u - self.o[0]) * depth / self.alpha, (v - self.o[1]) * depth / self.alpha, depth)
