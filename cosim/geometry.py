"""The spec's geometry in NumPy: SCARA kinematics (section 1) and the fixed camera (section 2).

Validation, figures and analysis compute the truth from logged values with these
functions; the FMUs compute the same equations in C. All functions take arrays
of shape (..., 3) so that a whole log is one call. Units: m, rad, s, px.
"""

from __future__ import annotations

import numpy as np

__all__ = ["R_IDEAL", "rz", "forward_kinematics", "tool_velocity", "image_jacobian", "project", "feature_rate",
           "true_p", "lyapunov_law_b"]

R_IDEAL = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def rz(theta: float) -> np.ndarray:
    """Rotation about z by `theta` (rad), 3 x 3."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def forward_kinematics(q: np.ndarray, l1: float, l2: float, h: float) -> np.ndarray:
    """Tool position x (m) from joints q = [q1 rad, q2 rad, q3 m] (spec eq. 1)."""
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
    """J(q, t_c, d_x) of spec section 2, shape (..., 3, 3): w = J q' with s' = alpha Rz(theta) R_ideal w."""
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


def _camera_frame(p, theta, t_c):
    p = np.asarray(p, dtype=float)
    rel = p - np.asarray(t_c, dtype=float)
    depth = -rel[..., 2]                       # Z = z_c - z
    return rel, depth


def project(p: np.ndarray, theta: float, alpha: float, o, t_c, d_x: float) -> np.ndarray:
    """Features s = [x1 px, y1 px, d_I px] of the tool point p (m) seen by the true camera."""
    rel, depth = _camera_frame(p, theta, t_c)
    cam = rel @ (rz(theta) @ R_IDEAL).T
    scale = alpha / depth
    return np.stack([scale * cam[..., 0] + o[0], scale * cam[..., 1] + o[1], scale * d_x], axis=-1)


def feature_rate(p: np.ndarray, p_dot: np.ndarray, theta: float, alpha: float, t_c, d_x: float) -> np.ndarray:
    """Feature rate s' (px/s) = alpha Rz(theta) R_ideal w for the point p (m) moving at p_dot (m/s)."""
    rel, depth = _camera_frame(p, theta, t_c)
    p_dot = np.asarray(p_dot, dtype=float)
    zd = p_dot[..., 2] / depth ** 2
    w = np.stack([p_dot[..., 0] / depth + rel[..., 0] * zd, p_dot[..., 1] / depth + rel[..., 1] * zd,
                  -d_x * zd], axis=-1)
    return alpha * w @ (rz(theta) @ R_IDEAL).T


def true_p(theta: float, alpha: float) -> np.ndarray:
    """The controller's unknown vision parameters p = [cos(theta)/alpha, sin(theta)/alpha, 1/alpha]."""
    return np.array([np.cos(theta) / alpha, np.sin(theta) / alpha, 1.0 / alpha])


def lyapunov_law_b(e: np.ndarray, p_hat: np.ndarray, theta: float, alpha: float, gamma) -> np.ndarray:
    """V = 1/2 e^T P e + 1/2 p~^T gamma p~ of spec section 3, P = diag(p1, p1, p3), per sample."""
    p = true_p(theta, alpha)
    P = np.array([p[0], p[0], p[2]])
    err = np.asarray(p_hat, dtype=float) - p
    return 0.5 * np.sum(P * np.asarray(e, dtype=float) ** 2, axis=-1) \
        + 0.5 * np.sum(np.asarray(gamma, dtype=float) * err ** 2, axis=-1)
