"""Independent NumPy reference of the model in docs/model.md (sections 1-4 and 6) for checking the FMUs."""

import numpy as np

__all__ = [
    "L1", "L2", "H", "THETA", "ALPHA", "O", "T_C", "D_X", "X_TRUE", "R_IDEAL",
    "fk", "fk_rate", "ik",
    "inertia", "coriolis", "regressor",
    "plant_accel", "plant_step_rk4", "plant_step_kinematic",
    "rot_z", "project", "project_rate", "image_jacobian", "true_p",
    "vc_phi", "vc_output", "vc_adapt_rate", "vc_lyapunov_B",
    "spiral",
    "compensator_output", "compensator_step",
    "camera_delay_sequence",
    "splitmix64_uniforms", "camera_noise_seed", "camera_fault_seed", "fault_draws", "drop_schedule",
    "dropped_fraction", "second_mark", "marks_in_image", "occluded", "camera_sensor_run",
    "vc_missing_output",
]

# ---------------------------------------------------------------- constants
L1 = 0.45                      # m, first link
L2 = 0.35                      # m, second link
H = 0.55                       # m, tool height at q3 = 0
THETA = np.deg2rad(10.0)       # rad, camera rotation about its optical axis
ALPHA = 820.0                  # px, focal length in pixels
O = (320.0, 240.0)             # px, image centre
T_C = (0.50, -0.15, 2.00)      # m, camera position in the world frame
D_X = 0.10                     # m, distance of the second mark along robot x

# [d12, a2, a3, m3, a1, d3]: d12, d3 dimensionless, a2, a3, m3, a1 in s (velocity-input model)
X_TRUE = np.array([1.73, 0.19, 0.09, 0.10, 0.92, 0.009])

R_IDEAL = np.array([[0.0, -1.0, 0.0],
                    [-1.0, 0.0, 0.0],
                    [0.0, 0.0, -1.0]])


def _vec(a):
    """Return a as a float 1-D array (any unit, unchanged)."""
    return np.asarray(a, dtype=float).reshape(-1)


def _diag(g):
    """Scalar, length-n diagonal or n x n matrix -> matrix (unit unchanged); scalars stay scalars."""
    g = np.asarray(g, dtype=float)
    if g.ndim == 1:
        return np.diag(g)
    return g


def _apply(g, v):
    """Multiply v by a gain given as scalar, diagonal entries or matrix (units: gain unit x v unit)."""
    g = _diag(g)
    return g * v if g.ndim == 0 else g @ v


# ---------------------------------------------------------------- kinematics
def fk(q, l1=L1, l2=L2, h=H):
    """Tool position [x, y, z] in m from joints q = [q1 (rad), q2 (rad), q3 (m)]; l1, l2, h in m."""
    q1, q2, q3 = _vec(q)
    return np.array([l1 * np.cos(q1) + l2 * np.cos(q1 + q2),
                     l1 * np.sin(q1) + l2 * np.sin(q1 + q2),
                     h + q3])


def fk_rate(q, q_dot, l1=L1, l2=L2, h=H):
    """Tool velocity [x', y', z'] in m/s from q (rad, rad, m) and q_dot (rad/s, rad/s, m/s); h unused (m)."""
    q1, q2, _ = _vec(q)
    d1, d2, d3 = _vec(q_dot)
    s1, c1 = np.sin(q1), np.cos(q1)
    s12, c12 = np.sin(q1 + q2), np.cos(q1 + q2)
    return np.array([-l1 * s1 * d1 - l2 * s12 * (d1 + d2),
                     l1 * c1 * d1 + l2 * c12 * (d1 + d2),
                     d3])


def ik(x, l1=L1, l2=L2, h=H):
    """Joints q (rad, rad, m) for tool position x (m), elbow branch q2 > 0, q3 = z - h; raises if unreachable."""
    px, py, pz = _vec(x)
    c2 = (px * px + py * py - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if abs(c2) > 1.0 + 1e-12:
        raise ValueError("tool position out of reach: cos q2 = %g" % c2)
    c2 = min(1.0, max(-1.0, c2))
    q2 = np.arccos(c2)                       # in [0, pi]: elbow branch q2 >= 0
    q1 = np.arctan2(py, px) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    q1 = (q1 + np.pi) % (2.0 * np.pi) - np.pi
    return np.array([q1, q2, pz - h])


# ---------------------------------------------------------------- dynamics
def inertia(q, X=X_TRUE):
    """Inertia-like matrix M(q) (entries in s; velocity-input model) for q (rad, rad, m), X = [d12,a2,a3,m3,a1,d3]."""
    d12, a2, a3, m3, a1, d3 = _vec(X)
    c = np.cos(_vec(q)[1])
    return np.array([[a1 + 2.0 * a2 * c, a3 + a2 * c, 0.0],
                     [a3 + a2 * c, a3, 0.0],
                     [0.0, 0.0, m3]])


def coriolis(q, q_dot, X=X_TRUE):
    """Damping/Coriolis matrix C(q, q') (dimensionless entries) for q (rad, rad, m), q_dot (rad/s, rad/s, m/s)."""
    d12, a2, a3, m3, a1, d3 = _vec(X)
    s = np.sin(_vec(q)[1])
    d1, d2, _ = _vec(q_dot)
    return np.array([[d12 - a2 * s * d2, -a2 * s * (d1 + d2), 0.0],
                     [a2 * s * d1, d12, 0.0],
                     [0.0, 0.0, d3]])


def regressor(q, q_dot, v, a):
    """Phi (3x6) with M(q) a + C(q, q') v = Phi X (rad/s, m/s); q (rad, rad, m), q_dot, v rates (/s), a accels (/s^2)."""
    s, c = np.sin(_vec(q)[1]), np.cos(_vec(q)[1])
    d1, d2, _ = _vec(q_dot)
    v1, v2, v3 = _vec(v)
    b1, b2, b3 = _vec(a)
    return np.array([
        # d12  a2                                          a3        m3   a1   d3
        [v1, 2 * c * b1 + c * b2 - s * (d2 * v1 + (d1 + d2) * v2), b2, 0.0, b1, 0.0],
        [v2, c * b1 + s * d1 * v1, b1 + b2, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, b3, 0.0, v3],
    ])


def plant_accel(q, q_dot, q_dot_ref, X=X_TRUE):
    """Joint acceleration q'' = M^-1 (q'_ref - C q') in rad/s^2 (m/s^2 for q3); rates in rad/s, m/s."""
    q_dot = _vec(q_dot)
    return np.linalg.solve(inertia(q, X), _vec(q_dot_ref) - coriolis(q, q_dot, X) @ q_dot)


def plant_step_rk4(q, q_dot, q_dot_ref, X, h, n_sub):
    """Advance (q, q') by h s with classic RK4 in n_sub equal sub-steps, q'_ref (rad/s, m/s) held; returns (q, q')."""
    q = _vec(q).copy()
    v = _vec(q_dot).copy()
    u = _vec(q_dot_ref)
    dt = h / n_sub

    def f(qq, vv):
        return vv, plant_accel(qq, vv, u, X)

    for _ in range(int(n_sub)):
        k1q, k1v = f(q, v)
        k2q, k2v = f(q + 0.5 * dt * k1q, v + 0.5 * dt * k1v)
        k3q, k3v = f(q + 0.5 * dt * k2q, v + 0.5 * dt * k2v)
        k4q, k4v = f(q + dt * k3q, v + dt * k3v)
        q = q + dt / 6.0 * (k1q + 2.0 * k2q + 2.0 * k3q + k4q)
        v = v + dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return q, v


def plant_step_kinematic(q, q_dot_ref, h):
    """Ideal servo over h s: q += h q'_ref, q' = q'_ref (rad, m; rad/s, m/s); returns (q, q')."""
    u = _vec(q_dot_ref).copy()
    return _vec(q) + h * u, u


# ---------------------------------------------------------------- camera
def rot_z(theta):
    """Rotation matrix (3x3) about z by theta rad."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def project(p, theta=THETA, alpha=ALPHA, o=O, t_c=T_C, d_x=D_X):
    """Features s = [x1, y1, d_I] in px of tool point p (m); theta rad, alpha px, o px, t_c m, d_x m; Z = z_c - z."""
    p = _vec(p)
    t_c = _vec(t_c)
    o = _vec(o)
    Z = t_c[2] - p[2]
    ap = alpha / Z
    r = rot_z(theta) @ R_IDEAL @ (p - t_c)
    return np.array([ap * r[0] + o[0], ap * r[1] + o[1], ap * d_x])


def project_rate(p, p_dot, theta=THETA, alpha=ALPHA, t_c=T_C, d_x=D_X):
    """Feature rate s' (px/s) = alpha Rz(theta) R_ideal w for p (m), p_dot (m/s); theta rad, alpha px, t_c, d_x m."""
    x, y, z = _vec(p)
    xd, yd, zd = _vec(p_dot)
    xc, yc, zc = _vec(t_c)
    Z = zc - z
    w = np.array([xd / Z + (x - xc) * zd / Z ** 2,
                  yd / Z + (y - yc) * zd / Z ** 2,
                  -d_x * zd / Z ** 2])
    return alpha * rot_z(theta) @ R_IDEAL @ w


def image_jacobian(q, t_c=T_C, d_x=D_X, l1=L1, l2=L2, h=H):
    """J (3x3) with w = J q' (w in 1/s); q (rad, rad, m), t_c m, d_x m, l1, l2, h m."""
    q1, q2, _ = _vec(q)
    x, y, z = fk(q, l1, l2, h)
    xc, yc, zc = _vec(t_c)
    Z = zc - z
    s1, c1 = np.sin(q1), np.cos(q1)
    s12, c12 = np.sin(q1 + q2), np.cos(q1 + q2)
    return np.array([[(-l1 * s1 - l2 * s12) / Z, -l2 * s12 / Z, (x - xc) / Z ** 2],
                     [(l1 * c1 + l2 * c12) / Z, l2 * c12 / Z, (y - yc) / Z ** 2],
                     [0.0, 0.0, -d_x / Z ** 2]])


def true_p(theta=THETA, alpha=ALPHA):
    """Camera parameter vector p = [cos(theta)/alpha, sin(theta)/alpha, 1/alpha] in 1/px; theta rad, alpha px."""
    return np.array([np.cos(theta) / alpha, np.sin(theta) / alpha, 1.0 / alpha])


# ---------------------------------------------------------------- visual controller
def vc_phi(rho, s_dot, law="A"):
    """Regressor phi_c (3x3, px/s) from reference rho (px/s) and measured s' (px/s, law B only); law "A" or "B"."""
    r1, r2, r3 = _vec(rho)
    if law == "A":
        return np.array([[r1, r2, 0.0], [r2, -r1, 0.0], [0.0, 0.0, r3]])
    if law == "B":
        x1d, y1d, _ = _vec(s_dot)
        return np.array([[r1, y1d, 0.0], [r2, -x1d, 0.0], [0.0, 0.0, r3]])
    raise ValueError("law must be 'A' or 'B', got %r" % (law,))


def vc_output(s, s_dot, s_d, s_d_dot, q, p_hat, lam, law="A", t_c=T_C, d_x=D_X, l1=L1, l2=L2, h=H):
    """Controller outputs: e (px), rho (px/s), phi (px/s), u_c (1/s), q_dot_d (rad/s, m/s), det_J (1/m); lam 1/s."""
    e = _vec(s) - _vec(s_d)
    rho = _vec(s_d_dot) - _apply(lam, e)
    phi = vc_phi(rho, s_dot, law)
    u_c = phi @ _vec(p_hat)
    J = image_jacobian(q, t_c, d_x, l1, l2, h)
    q_dot_d = np.linalg.solve(R_IDEAL @ J, u_c)
    return dict(e=e, rho=rho, phi=phi, u_c=u_c, q_dot_d=q_dot_d, det_J=np.linalg.det(J))


def vc_adapt_rate(phi, e, gamma):
    """p_hat' = -gamma^-1 phi^T e (1/(px s)); gamma = the table's gamma (scalar, diag entries or matrix)."""
    g = _diag(gamma)
    rhs = np.asarray(phi, dtype=float).T @ _vec(e)
    return -(rhs / g if g.ndim == 0 else np.linalg.solve(g, rhs))


def vc_lyapunov_B(e, p_hat, p_true, gamma, P=(1.0, 1.0, 1.0)):
    """V = 1/2 e^T P e + 1/2 p~^T gamma p~ with p~ = p_hat - p_true; e px, p 1/px, P and gamma diag entries or matrices."""
    e = _vec(e)
    pt = _vec(p_hat) - _vec(p_true)
    return 0.5 * e @ _apply(P, e) + 0.5 * pt @ _apply(gamma, pt)


# ---------------------------------------------------------------- target
def spiral(t):
    """Spiral target at t s: (x_d in m, x_d' in m/s), analytic derivative."""
    c24, s24 = np.cos(24.0 * t), np.sin(24.0 * t)
    c, s = np.cos(t), np.sin(t)
    x = np.array([0.15 * c24 * c + 0.540, 0.15 * s24 * c - 0.046, 0.1 * s + 0.423])
    xd = np.array([0.15 * (-24.0 * s24 * c - c24 * s),
                   0.15 * (24.0 * c24 * c - s24 * s),
                   0.1 * c])
    return x, xd


# ---------------------------------------------------------------- compensator
def compensator_output(q_dot_d, q, q_dot, w, X_hat, K, tau_f):
    """q_ddot_d (/s^2), q_dot_err (/s), nu (/s^2), q_dot_ref (/s); rates rad/s or m/s, K 1/s, tau_f s."""
    q_dot_d = _vec(q_dot_d)
    q_ddot_d = (q_dot_d - _vec(w)) / tau_f
    q_dot_err = _vec(q_dot) - q_dot_d
    nu = q_ddot_d - _apply(K, q_dot_err)
    q_dot_ref = regressor(q, q_dot, q_dot_d, nu) @ _vec(X_hat)
    return dict(q_ddot_d=q_ddot_d, q_dot_err=q_dot_err, nu=nu, q_dot_ref=q_dot_ref)


def compensator_step(q_dot_d, q, q_dot, w, X_hat, K, tau_f, gamma_dyn_inv, h):
    """Forward Euler over h s: w += h (q'_d - w)/tau_f, X_hat += -h gamma_dyn^-1 Phi^T q'~; returns (w, X_hat)."""
    out = compensator_output(q_dot_d, q, q_dot, w, X_hat, K, tau_f)
    Phi = regressor(q, q_dot, q_dot_d, out["nu"])
    X_hat_dot = -_apply(gamma_dyn_inv, Phi.T @ out["q_dot_err"])
    w_next = _vec(w) + h * out["q_ddot_d"]
    return w_next, _vec(X_hat) + h * X_hat_dot


# ---------------------------------------------------------------- co-simulation
def camera_delay_sequence(frames, delay):
    """Frame delivered at each step k (delay in steps): frames[max(k - delay, 0)]."""
    frames = list(frames)
    return [frames[max(k - int(delay), 0)] for k in range(len(frames))]


# ---------------------------------------------------------------- camera as a sensor (docs/model.md section 2.1)
_MASK64 = (1 << 64) - 1
_GOLDEN = 0x9E3779B97F4A7C15


def splitmix64_uniforms(state, n):
    """The first n draws in (0, 1) of splitmix64 from `state` (an int): draw k hashes state + (k+1) gamma.

    Vectorised over k (the generator is a counter hashed by a fixed mix), with uint64 arithmetic
    wrapping modulo 2^64; 53 bits per draw, offset by half a step so that 0 and 1 never occur."""
    k = np.arange(1, n + 1, dtype=np.uint64)
    with np.errstate(over="ignore"):
        z = np.uint64(state & _MASK64) + k * np.uint64(_GOLDEN)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return ((z >> np.uint64(11)).astype(np.float64) + 0.5) / 2.0 ** 53


def camera_noise_seed(seed):
    """Initial state of the Camera's pixel-noise generator for its `seed` parameter."""
    return (int(seed) * 0x2545F4914F6CDD1D + 1) & _MASK64


def camera_fault_seed(seed):
    """Initial state of the Camera's drop and outlier generator: the noise state xor a constant (sqrt 2's bits)."""
    return camera_noise_seed(seed) ^ 0x6A09E667F3BCC909


def fault_draws(seed, n_frames):
    """(n_frames, 3) draws in (0, 1) of frames 0, 1, ...: [drop, outlier, outlier direction / 2 pi]."""
    return splitmix64_uniforms(camera_fault_seed(seed), 3 * n_frames).reshape(n_frames, 3)


def drop_schedule(u_drop, probability, burst):
    """Which captured frames are lost: a frame outside a burst starts one if its draw is below
    `probability`; a burst is that frame and the next burst - 1. u_drop: the frames' drop draws."""
    lost = np.zeros(len(u_drop), dtype=bool)
    left = 0
    for j, u in enumerate(u_drop):
        if left > 0:
            lost[j], left = True, left - 1
        elif u < probability:
            lost[j], left = True, int(burst) - 1
    return lost


def dropped_fraction(probability, burst):
    """Long-run fraction of lost frames of drop_schedule: a renewal cycle is a burst of `burst`
    frames plus a geometric run of kept frames of mean (1 - p)/p, so burst p / (1 + (burst - 1) p)."""
    return burst * probability / (1.0 + (burst - 1) * probability)


def second_mark(s, theta=THETA):
    """Image point (px) of the second mark, d_x further along the robot's x axis, from features s = [x1, y1, d_I]:
    R_ideal turns world x into the camera's -y, so the offset is d_I Rz(theta) [0, -1]."""
    s = _vec(s)
    return np.array([s[0] + s[2] * np.sin(theta), s[1] - s[2] * np.cos(theta)])


def marks_in_image(s, theta=THETA, width=640, height=480):
    """Both marks of features s (px) inside [0, width) x [0, height)."""
    pts = [_vec(s)[:2], second_mark(s, theta)]
    return all(0.0 <= x < width and 0.0 <= y < height for x, y in pts)


def occluded(t, starts, ends):
    """A frame captured at t s lies in one of the windows [start, end)."""
    return any(a <= t < b for a, b in zip(starts, ends))


def camera_sensor_run(points, times, seed=0, theta=THETA, alpha=ALPHA, o=O, t_c=T_C, d_x=D_X, delay=0,
                      width=640, height=480, fov="image", unmeasured="hold", drop_probability=0.0, drop_burst=1,
                      occlusion=((), ()), outlier_probability=0.0, outlier_px=0.0):
    """The delivered camera outputs for tool points (m) captured at `times` (s), frame by frame, as
    docs/model.md section 2.1 describes them (noise-free). Returns a dict of arrays: s (px), s_valid,
    in_view, frame_dropped, marks_hidden, outlier."""
    n = len(points)
    u = fault_draws(seed, n)
    lost = drop_schedule(u[:, 0], drop_probability, drop_burst)
    frames = []
    for j, (p, t) in enumerate(zip(points, times)):
        p = _vec(p)
        front = t_c[2] - p[2] > 0
        s = project(p, theta, alpha, o, t_c, d_x) if front else np.zeros(3)
        out = not front or not marks_in_image(s, theta, width, height)
        hidden = occluded(t, *occlusion)
        measured = not lost[j] and not hidden and (not out or fov == "unbounded")
        outlier = measured and u[j, 1] < outlier_probability
        if outlier:
            s = s + outlier_px * np.array([np.cos(2 * np.pi * u[j, 2]), np.sin(2 * np.pi * u[j, 2]), 0.0])
        frames.append(dict(s=s, measured=measured, out=out, hidden=hidden, lost=bool(lost[j]), outlier=outlier))
    rows, held = [], None
    for k in range(n):
        due = frames[max(k - delay, 0)]
        shown = held if not due["measured"] and unmeasured == "hold" and held is not None else due
        rows.append(dict(s=shown["s"], s_valid=float(due["measured"]), in_view=not (due["out"] or due["hidden"]),
                         frame_dropped=due["lost"], marks_hidden=due["hidden"], outlier=shown["outlier"]))
        if due["measured"]:
            held = due
    return {key: np.array([r[key] for r in rows]) for key in rows[0]}


def vc_missing_output(mode, valid, s, s_dot, last_s, last_s_dot, last_q_dot_d, s_d, s_d_dot, q, p_hat, lam,
                      law="A", **nominal):
    """Controller outputs on a step whose features may be missing (docs/model.md section 3): valid
    features run the law; otherwise it runs on the last valid ones (last_s, last_s_dot), and mode
    "hold" replaces q'_d by last_q_dot_d, "stop" by zero ("continue" keeps it)."""
    if valid:
        return vc_output(s, s_dot, s_d, s_d_dot, q, p_hat, lam, law, **nominal)
    out = vc_output(last_s, last_s_dot, s_d, s_d_dot, q, p_hat, lam, law, **nominal)
    if mode == "hold":
        out["q_dot_d"] = _vec(last_q_dot_d).copy()
    elif mode == "stop":
        out["q_dot_d"] = np.zeros(3)
    elif mode != "continue":
        raise ValueError("mode must be 'continue', 'hold' or 'stop', got %r" % (mode,))
    return out
