"""The model's geometry (docs/model.md) in NumPy: SCARA kinematics (section 1) and the fixed camera (section 2).

The FMUs compute the physics in C; this module is the one Python implementation
of the same equations, for what is computed from a log afterwards: validation
and figures recompute the truth from logged values (functions take arrays of
shape (..., 3), so a whole log is one call), and the Foxglove view draws the
robot and the camera. Lengths in m, angles in rad, image coordinates in px with
the origin at the top-left corner of the image (the image centre o = (320, 240)
of a 640 x 480 image).

Frames for display (child in parent):

    world -> base     the robot base at the world origin (forward kinematics is in world coordinates)
    base  -> link1    at height h on the base axis, turned by q1 about z
    link1 -> link2    at the end of link 1 (l1 along x), turned by q2 about z
    link2 -> tool     at the end of link 2 (l2 along x), q3 along z; turned back by -(q1 + q2),
                      so the tool frame keeps the base's orientation: the second mark of docs/model.md
                      lies d_x along the base x axis at any q
    world -> camera   at t_c; its axes are the rows of R = Rz(theta) R_ideal (x right and y down
                      in the image, z along the optical axis), the optical convention Foxglove uses
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["R_IDEAL", "rot_z", "quat_z", "quat_from_matrix", "Transform", "link_transforms",
           "CameraModel", "camera_rotation", "forward_kinematics", "tool_velocity", "image_jacobian", "project",
           "feature_rate", "true_p", "lyapunov_law_b"]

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
    """The true camera of a run (docs/model.md section 2): mounting, focal length, image size."""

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
        """Image position (px) of the second mark, from delivered features s = [x1, y1, d_I]."""
        x, y = self.second_marks(np.array([s], dtype=np.float64))[0].tolist()
        return (x, y)

    def second_marks(self, s: np.ndarray) -> np.ndarray:
        """`second_mark` of each row of s (n x 3 features: x1, y1, d_I, px), n x 2 px.

        The marks p and p + d_x e_x have the same depth Z, so their image points
        differ by alpha/Z R (d_x e_x) = d_I [sin theta, -cos theta]."""
        return np.column_stack((s[:, 0] + s[:, 2] * math.sin(self.theta), s[:, 1] - s[:, 2] * math.cos(self.theta)))

    def ray(self, u: float, v: float, depth: float) -> tuple[float, float, float]:
        """The point in camera coordinates (m) seen at image point (u, v) px at `depth` m."""
        return ((u - self.o[0]) * depth / self.alpha, (v - self.o[1]) * depth / self.alpha, depth)


# -- on whole logs: the truth that validation and figures compare with ---------------------------


def forward_kinematics(q: np.ndarray, l1: float, l2: float, h: float) -> np.ndarray:
    """Tool position x (m) from joints q = [q1 rad, q2 rad, q3 m] (docs/model.md eq. 1)."""
    q = np.asarray(q, dtype=float)
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    return np.stack([l1 * np.cos(q1) + l2 * np.cos(q12), l1 * np.sin(q1) + l2 * np.sin(q12), h + q[..., 2]],
                    axis=-1)


def tool_velocity(q: np.ndarray, q_dot: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Tool velocity x' (m/s) = d/dt forward_kinematics at joints q moving at q_dot."""
    q, q_dot = np.asarray(q, dtype=float), np.asarray(q_dot, dtype=float)
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    w1, w12 = q_dot[..., 0], q_dot[..., 0] + q_dot[..., 1]
    return np.stack([-l1 * np.sin(q1) * w1 - l2 * np.sin(q12) * w12,
                     l1 * np.cos(q1) * w1 + l2 * np.cos(q12) * w12, q_dot[..., 2]], axis=-1)


def image_jacobian(q: np.ndarray, l1: float, l2: float, h: float, t_c, d_x: float) -> np.ndarray:
    """J(q, t_c, d_x) of docs/model.md section 2, shape (..., 3, 3): w = J q' with s' = alpha Rz(theta) R_ideal w."""
    q = np.asarray(q, dtype=float)
    x = forward_kinematics(q, l1, l2, h)
    depth = t_c[2] - x[..., 2]
    s1, s12 = np.sin(q[..., 0]), np.sin(q[..., 0] + q[..., 1])
    c1, c12 = np.cos(q[..., 0]), np.cos(q[..., 0] + q[..., 1])
    zero = np.zeros_like(depth)
    return np.stack([
        np.stack([(-l1 * s1 - l2 * s12) / depth, -l2 * s12 / depth, (x[..., 0] - t_c[0]) / depth ** 2], -1),
        np.stack([(l1 * c1 + l2 * c12) / depth, l2 * c12 / depth, (x[..., 1] - t_c[1]) / depth ** 2], -1),
        np.stack([zero, zero, -d_x / depth ** 2], -1)], axis=-2)


def _camera_frame(p, t_c):
    p = np.asarray(p, dtype=float)
    rel = p - np.asarray(t_c, dtype=float)
    depth = -rel[..., 2]                       # Z = z_c - z
    return rel, depth


def project(p: np.ndarray, theta: float, alpha: float, o, t_c, d_x: float) -> np.ndarray:
    """Features s = [x1 px, y1 px, d_I px] of the tool point p (m) seen by the true camera."""
    rel, depth = _camera_frame(p, t_c)
    cam = rel @ (camera_rotation(theta)).T
    scale = alpha / depth
    return np.stack([scale * cam[..., 0] + o[0], scale * cam[..., 1] + o[1], scale * d_x], axis=-1)


def feature_rate(p: np.ndarray, p_dot: np.ndarray, theta: float, alpha: float, t_c, d_x: float) -> np.ndarray:
    """Feature rate s' (px/s) = alpha Rz(theta) R_ideal w for the point p (m) moving at p_dot (m/s)."""
    rel, depth = _camera_frame(p, t_c)
    p_dot = np.asarray(p_dot, dtype=float)
    zd = p_dot[..., 2] / depth ** 2
    w = np.stack([p_dot[..., 0] / depth + rel[..., 0] * zd, p_dot[..., 1] / depth + rel[..., 1] * zd,
                  -d_x * zd], axis=-1)
    return alpha * w @ (camera_rotation(theta)).T


def true_p(theta: float, alpha: float) -> np.ndarray:
    """The controller's unknown vision parameters p = [cos(theta)/alpha, sin(theta)/alpha, 1/alpha]."""
    return np.array([np.cos(theta) / alpha, np.sin(theta) / alpha, 1.0 / alpha])


def lyapunov_law_b(e: np.ndarray, p_hat: np.ndarray, theta: float, alpha: float, gamma) -> np.ndarray:
    """V = 1/2 e^T P e + 1/2 p~^T gamma p~ of docs/model.md section 3, P = diag(p1, p1, p3), per sample."""
    p = true_p(theta, alpha)
    P = np.array([p[0], p[0], p[2]])
    err = np.asarray(p_hat, dtype=float) - p
    return 0.5 * np.sum(P * np.asarray(e, dtype=float) ** 2, axis=-1) \
        + 0.5 * np.sum(np.asarray(gamma, dtype=float) * err ** 2, axis=-1)
