"""Self-consistency tests of tests/oracle.py by independent means (finite differences, identities, convergence order)."""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import oracle as o  # noqa: E402

RNG = np.random.default_rng(20210127)


def random_q(n=20):
    """Random reachable joint configurations (rad, rad, m) with q2 in (0.2, 2.8) rad, q3 in [-0.3, 0]."""
    return [np.array([RNG.uniform(-np.pi, np.pi), RNG.uniform(0.2, 2.8), RNG.uniform(-0.3, 0.0)])
            for _ in range(n)]


def random_vec(scale=1.0):
    """Random length-3 vector (any unit)."""
    return RNG.normal(size=3) * scale


# ---------------------------------------------------------------- dynamics
def test_regressor_matches_M_a_plus_C_v():
    """M a + C v == Phi X for random q, q', v, a and a random X."""
    for q in random_q():
        qd, v, a = random_vec(), random_vec(), random_vec(5.0)
        X = o.X_TRUE * RNG.uniform(0.5, 2.0, size=6)
        lhs = o.inertia(q, X) @ a + o.coriolis(q, qd, X) @ v
        rhs = o.regressor(q, qd, v, a) @ X
        np.testing.assert_allclose(lhs, rhs, rtol=1e-12, atol=1e-12)


def test_regressor_columns_are_linear_in_X():
    """Each column of Phi equals (M a + C v) evaluated with X = unit vector e_j."""
    q, qd, v, a = random_q(1)[0], random_vec(), random_vec(), random_vec()
    Phi = o.regressor(q, qd, v, a)
    for j in range(6):
        X = np.zeros(6)
        X[j] = 1.0
        np.testing.assert_allclose(Phi[:, j], o.inertia(q, X) @ a + o.coriolis(q, qd, X) @ v, atol=1e-14)


def test_inertia_symmetric_positive_definite():
    """M(q) is symmetric with strictly positive eigenvalues over the whole q2 range."""
    for q2 in np.linspace(-np.pi, np.pi, 61):
        M = o.inertia([0.1, q2, -0.1], o.X_TRUE)
        np.testing.assert_allclose(M, M.T, atol=0)
        assert np.linalg.eigvalsh(M).min() > 0.0


def test_skew_symmetry_of_Mdot_minus_2C():
    """M' - 2 (C - diag(d12, d12, d3)) is skew-symmetric, M' by central finite difference along q'."""
    d12, d3 = o.X_TRUE[0], o.X_TRUE[5]
    D = np.diag([d12, d12, d3])
    eps = 1e-6
    for q in random_q():
        qd = random_vec()
        Mdot = (o.inertia(q + eps * qd) - o.inertia(q - eps * qd)) / (2 * eps)
        N = Mdot - 2.0 * (o.coriolis(q, qd) - D)
        np.testing.assert_allclose(N + N.T, 0.0, atol=1e-8)
        assert np.abs(N).max() > 1e-4 or abs(np.sin(q[1])) < 1e-3  # not trivially zero


def test_plant_accel_solves_model():
    """M q'' + C q' == q'_ref for the returned acceleration."""
    q, qd, u = random_q(1)[0], random_vec(), random_vec()
    acc = o.plant_accel(q, qd, u, o.X_TRUE)
    np.testing.assert_allclose(o.inertia(q) @ acc + o.coriolis(q, qd) @ qd, u, atol=1e-12)


def test_rk4_fourth_order():
    """Halving the RK4 sub-step divides the error against a fine reference by about 16."""
    q = np.array([0.3, 1.2, -0.1])
    v = np.array([0.5, -0.3, 0.01])
    u = np.array([1.0, -0.5, 0.02])
    T = 0.02
    ref = np.concatenate(o.plant_step_rk4(q, v, u, o.X_TRUE, T, 2000))
    e8 = np.linalg.norm(np.concatenate(o.plant_step_rk4(q, v, u, o.X_TRUE, T, 8)) - ref)
    e16 = np.linalg.norm(np.concatenate(o.plant_step_rk4(q, v, u, o.X_TRUE, T, 16)) - ref)
    assert e16 > 1e-13
    assert 1.0 / 20.0 < e16 / e8 < 1.0 / 12.0


def test_rk4_steady_state():
    """With q' at the DC equilibrium C q' = q'_ref (q2' = 0 so C is constant), q' stays put and q moves linearly."""
    q = np.array([0.3, 1.2, -0.1])
    qd = np.array([0.0, 0.0, 0.0])
    qd_ss = np.array([0.0, 0.0, 0.05])
    u = o.coriolis(q, qd_ss) @ qd_ss
    q1, v1 = o.plant_step_rk4(q, qd_ss, u, o.X_TRUE, 0.01, 5)
    np.testing.assert_allclose(v1, qd_ss, atol=1e-14)
    np.testing.assert_allclose(q1, q + 0.01 * qd_ss, atol=1e-14)
    assert np.all(qd == 0.0)


def test_plant_step_kinematic():
    """Kinematic plant: q advances by h q'_ref and reports q' = q'_ref."""
    q, u = np.array([0.1, 0.5, -0.2]), np.array([1.0, -2.0, 0.3])
    q1, v1 = o.plant_step_kinematic(q, u, 0.001)
    np.testing.assert_allclose(q1, q + 0.001 * u)
    np.testing.assert_allclose(v1, u)


# ---------------------------------------------------------------- kinematics
def test_fk_rate_vs_finite_difference():
    """fk_rate equals the central finite difference of fk along q'."""
    eps = 1e-6
    for q in random_q():
        qd = random_vec()
        fd = (o.fk(q + eps * qd) - o.fk(q - eps * qd)) / (2 * eps)
        np.testing.assert_allclose(o.fk_rate(q, qd), fd, atol=1e-9)


def test_ik_inverts_fk():
    """ik(fk(q)) == q on the q2 > 0 branch."""
    for q in random_q():
        np.testing.assert_allclose(o.ik(o.fk(q)), q, atol=1e-10)


def test_ik_task_points_elbow_positive():
    """The initial positions of docs/model.md are reachable, give q2 > 0 and q3 <= 0, and map back through fk."""
    for x in ([0.63, 0.22, 0.35], [0.31, -0.61, 0.45], [0.523, 0.278, 0.423]):
        q = o.ik(x)
        assert q[1] > 0.0 and q[2] <= 0.0
        np.testing.assert_allclose(o.fk(q), x, atol=1e-12)


def test_ik_unreachable_raises():
    """A point beyond l1 + l2 is rejected."""
    with pytest.raises(ValueError):
        o.ik([0.9, 0.0, 0.4])


# ---------------------------------------------------------------- camera
def test_project_known_point():
    """A point straight below the camera maps to the image centre and d_I = alpha d_x / Z."""
    tc = np.array(o.T_C)
    s = o.project([tc[0], tc[1], 0.4])
    np.testing.assert_allclose(s, [320.0, 240.0, 820.0 * 0.1 / 1.6], atol=1e-12)


def test_project_rate_vs_finite_difference():
    """project_rate equals the central finite difference of project along p'."""
    eps = 1e-7
    for q in random_q():
        p, pd = o.fk(q), random_vec(0.5)
        th, al = RNG.uniform(-0.5, 0.5), RNG.uniform(500, 1000)
        fd = (o.project(p + eps * pd, th, al) - o.project(p - eps * pd, th, al)) / (2 * eps)
        np.testing.assert_allclose(o.project_rate(p, pd, th, al), fd, rtol=1e-6, atol=1e-6)


def test_image_jacobian_chain_rule():
    """project_rate(fk(q), fk_rate(q, q')) == alpha Rz(theta) R_ideal J q'."""
    for q in random_q():
        qd = random_vec()
        lhs = o.project_rate(o.fk(q), o.fk_rate(q, qd))
        rhs = o.ALPHA * o.rot_z(o.THETA) @ o.R_IDEAL @ o.image_jacobian(q) @ qd
        np.testing.assert_allclose(lhs, rhs, rtol=1e-10, atol=1e-9)


def test_image_jacobian_determinant():
    """det J == -d_x l1 l2 sin(q2) / Z^4."""
    for q in random_q():
        Z = o.T_C[2] - o.fk(q)[2]
        expected = -o.D_X * o.L1 * o.L2 * np.sin(q[1]) / Z ** 4
        np.testing.assert_allclose(np.linalg.det(o.image_jacobian(q)), expected, rtol=1e-10)


def test_rot_z_and_R_ideal():
    """rot_z is a proper rotation composing additively; R_ideal (p - t_c) = [-(y - y_c), -(x - x_c), Z]."""
    a, b = 0.3, -1.1
    np.testing.assert_allclose(o.rot_z(a) @ o.rot_z(b), o.rot_z(a + b), atol=1e-15)
    np.testing.assert_allclose(np.linalg.det(o.rot_z(a)), 1.0)
    p, tc = np.array([0.6, 0.2, 0.4]), np.array(o.T_C)
    np.testing.assert_allclose(o.R_IDEAL @ (p - tc), [-(p[1] - tc[1]), -(p[0] - tc[0]), tc[2] - p[2]])


# ---------------------------------------------------------------- visual controller
def _vc_inputs():
    """A random but plausible controller input set: s, s', s_d, s_d' (px, px/s), q (rad, rad, m)."""
    q = random_q(1)[0]
    xd = np.array([0.5, 0.0, 0.42]) + random_vec(0.05)
    s_d, s_d_dot = o.project(xd), random_vec(50.0)
    s = o.project(o.fk(q))
    return s, random_vec(30.0), s_d, s_d_dot, q


def test_law_A_with_true_p_is_inverse_camera_rotation():
    """With p_hat = p, law A gives u_c = (1/alpha) Rz(-theta) rho (rows 1-2) and rho3/alpha (row 3)."""
    lam = np.array([10.0, 20.0, 5.0])
    for _ in range(10):
        s, s_dot, s_d, s_d_dot, q = _vc_inputs()
        out = o.vc_output(s, s_dot, s_d, s_d_dot, q, o.true_p(), lam, "A")
        rho = out["rho"]
        np.testing.assert_allclose(rho, s_d_dot - lam * (s - s_d))
        expected = o.rot_z(-o.THETA)[:2, :2] @ rho[:2] / o.ALPHA
        np.testing.assert_allclose(out["u_c"][:2], expected, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(out["u_c"][2], rho[2] / o.ALPHA, rtol=1e-12)
        # and then the ideal robot reproduces rho exactly in the image
        s_rate = o.project_rate(o.fk(q), o.fk_rate(q, out["q_dot_d"]))
        np.testing.assert_allclose(s_rate, rho, rtol=1e-9, atol=1e-8)


def test_vc_output_solves_R_ideal_J():
    """q_dot_d satisfies R_ideal J q_dot_d = u_c and det_J matches det(J)."""
    s, s_dot, s_d, s_d_dot, q = _vc_inputs()
    p_hat = o.true_p(1.2 * o.THETA, 1.1 * o.ALPHA)
    for law in ("A", "B"):
        out = o.vc_output(s, s_dot, s_d, s_d_dot, q, p_hat, np.diag([3.0, 4.0, 5.0]), law)
        J = o.image_jacobian(q)
        np.testing.assert_allclose(o.R_IDEAL @ J @ out["q_dot_d"], out["u_c"], atol=1e-12)
        np.testing.assert_allclose(out["det_J"], np.linalg.det(J))
        np.testing.assert_allclose(out["u_c"], out["phi"] @ p_hat)


def test_vc_phi_law_B_layout():
    """Law B uses measured y1', -x1' in the second column; law A uses rho2, -rho1."""
    rho, sd = np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0])
    np.testing.assert_array_equal(o.vc_phi(rho, sd, "B"), [[1, 5, 0], [2, -4, 0], [0, 0, 3]])
    np.testing.assert_array_equal(o.vc_phi(rho, sd, "A"), [[1, 2, 0], [2, -1, 0], [0, 0, 3]])
    with pytest.raises(ValueError):
        o.vc_phi(rho, sd, "C")


def test_adapt_rate_uses_gamma_inverse():
    """gamma p_hat' == -phi^T e, for diagonal entries and for the full matrix form."""
    phi, e = RNG.normal(size=(3, 3)), random_vec()
    g = np.array([8e7, 2e3, 8e3])
    for gamma in (g, np.diag(g)):
        np.testing.assert_allclose(g * o.vc_adapt_rate(phi, e, gamma), -phi.T @ e, rtol=1e-12)


def test_law_B_lyapunov_derivative():
    """Law B on an ideal robot (s' = alpha Rz u_c, s' measured = s' produced): dV/dt == -e^T P lambda e.

    The cancellation needs P = diag(cos(theta)/alpha, cos(theta)/alpha, 1/alpha); V' is taken by a
    central finite difference of vc_lyapunov_B along (e', p_hat').
    """
    th, al = o.THETA, o.ALPHA
    D = al * o.rot_z(th)
    p = o.true_p()
    P = np.array([np.cos(th) / al, np.cos(th) / al, 1.0 / al])
    gamma = np.array([1e5 * 200, 1e5 * 200, 1e5 * 0.008])
    lam = np.array([20.0, 40.0, 2.0])
    for _ in range(10):
        e, s_d_dot = random_vec(20.0), random_vec(50.0)
        p_hat = p * RNG.uniform(0.7, 1.3, size=3)
        rho = s_d_dot - lam * e
        # u_c = phi_c(rho, s') p_hat is affine in s': u_c = A s' + b; s' = D u_c
        A = np.array([[0.0, p_hat[1], 0.0], [-p_hat[1], 0.0, 0.0], [0.0, 0.0, 0.0]])
        b = np.array([rho[0] * p_hat[0], rho[1] * p_hat[0], rho[2] * p_hat[2]])
        s_dot = np.linalg.solve(np.eye(3) - D @ A, D @ b)
        phi = o.vc_phi(rho, s_dot, "B")
        np.testing.assert_allclose(D @ (phi @ p_hat), s_dot, rtol=1e-10)
        e_dot = s_dot - s_d_dot
        p_hat_dot = o.vc_adapt_rate(phi, e, gamma)
        eps = 1e-6
        Vp = o.vc_lyapunov_B(e + eps * e_dot, p_hat + eps * p_hat_dot, p, gamma, P)
        Vm = o.vc_lyapunov_B(e - eps * e_dot, p_hat - eps * p_hat_dot, p, gamma, P)
        V_dot = (Vp - Vm) / (2 * eps)
        expected = -e @ (P * lam * e)
        np.testing.assert_allclose(V_dot, expected, rtol=1e-5)


def test_lyapunov_B_value():
    """V is zero at the truth and equals the hand-computed quadratic form otherwise."""
    p = o.true_p()
    assert o.vc_lyapunov_B(np.zeros(3), p, p, [1.0, 1.0, 1.0]) == 0.0
    v = o.vc_lyapunov_B([1.0, 2.0, 3.0], p + [1e-3, 0, 0], p, [2e6, 1.0, 1.0], P=(1.0, 1.0, 2.0))
    np.testing.assert_allclose(v, 0.5 * (1 + 4 + 18) + 0.5 * 2e6 * 1e-6)


# ---------------------------------------------------------------- target
def test_spiral_derivative_vs_finite_difference():
    """spiral's analytic derivative equals the central finite difference of its position."""
    eps = 1e-6
    for t in np.linspace(0.0, 4 * np.pi, 37):
        x, xd = o.spiral(t)
        fd = (o.spiral(t + eps)[0] - o.spiral(t - eps)[0]) / (2 * eps)
        np.testing.assert_allclose(xd, fd, atol=1e-8)
    np.testing.assert_allclose(o.spiral(0.0)[0], [0.69, -0.046, 0.423])


def test_spiral_reachable_and_visible():
    """The spiral stays in the arm's reach (q2 > 0 branch exists) and inside the 640 x 480 image."""
    for t in np.linspace(0.0, 4 * np.pi, 200):
        x = o.spiral(t)[0]
        o.ik(x)
        s = o.project(x)
        assert 0.0 <= s[0] <= 640.0 and 0.0 <= s[1] <= 480.0


# ---------------------------------------------------------------- compensator
def test_compensator_output_definitions():
    """nu = q''_d - K q'~ and q'_ref = M_hat nu + C_hat(q, q') q'_d (paper eq. 30)."""
    q, qd, qdd_d, w = random_q(1)[0], random_vec(), random_vec(), random_vec()
    X_hat = 1.5 * o.X_TRUE
    out = o.compensator_output(qdd_d, q, qd, w, X_hat, 200.0, 1e-3)
    np.testing.assert_allclose(out["q_ddot_d"], (qdd_d - w) / 1e-3)
    np.testing.assert_allclose(out["q_dot_err"], qd - qdd_d)
    np.testing.assert_allclose(out["nu"], out["q_ddot_d"] - 200.0 * (qd - qdd_d))
    expected = o.inertia(q, X_hat) @ out["nu"] + o.coriolis(q, qd, X_hat) @ qdd_d
    np.testing.assert_allclose(out["q_dot_ref"], expected, rtol=1e-12, atol=1e-9)
    out_m = o.compensator_output(qdd_d, q, qd, w, X_hat, 200.0 * np.eye(3), 1e-3)
    np.testing.assert_allclose(out_m["q_dot_ref"], out["q_dot_ref"])


def test_compensator_perfect_model_gives_desired_acceleration():
    """With X_hat = X and q' = q'_d the plant accelerates exactly at q''_d."""
    q, qdd_d, w = random_q(1)[0], random_vec(), random_vec()
    out = o.compensator_output(qdd_d, q, qdd_d, w, o.X_TRUE, 200.0, 1e-3)
    acc = o.plant_accel(q, qdd_d, out["q_dot_ref"], o.X_TRUE)
    np.testing.assert_allclose(acc, out["q_ddot_d"], rtol=1e-10, atol=1e-9)


def test_compensator_step_euler():
    """w and X_hat advance by forward Euler; X_hat does not move when q'~ = 0; the filter w tracks q'_d."""
    q, qdd_d, w = random_q(1)[0], random_vec(), random_vec()
    X_hat = 1.5 * o.X_TRUE
    w1, X1 = o.compensator_step(qdd_d, q, qdd_d, w, X_hat, 200.0, 1e-3, 1e-5, 1e-3)
    np.testing.assert_allclose(w1, qdd_d)          # h = tau_f: one Euler step lands on q'_d
    np.testing.assert_array_equal(X1, X_hat)
    qd = qdd_d + random_vec(0.1)
    w2, X2 = o.compensator_step(qdd_d, q, qd, w, X_hat, 200.0, 1e-3, 1e-5, 1e-4)
    nu = (qdd_d - w) / 1e-3 - 200.0 * (qd - qdd_d)
    Phi = o.regressor(q, qd, qdd_d, nu)
    np.testing.assert_allclose(X2, X_hat - 1e-4 * 1e-5 * Phi.T @ (qd - qdd_d), rtol=1e-12)
    np.testing.assert_allclose(w2, w + 0.1 * (qdd_d - w))


def test_compensator_lyapunov_derivative():
    """Closed loop with the dynamic plant: dV/dt == -q'~^T (M K + diag(d12, d12, d3)) q'~ <= 0.

    V = 1/2 q'~^T M q'~ + 1/2 X~^T gamma_dyn X~, with q''_d taken as the compensator's q''_d,
    M' by finite difference along q', X_hat' from one Euler step of length 1 with gamma_dyn^-1 = 1.
    """
    D = np.diag([o.X_TRUE[0], o.X_TRUE[0], o.X_TRUE[5]])
    K = 200.0
    for q in random_q(10):
        qd_d, w, qd = random_vec(), random_vec(), random_vec()
        X_hat = o.X_TRUE * RNG.uniform(0.5, 1.5, size=6)
        out = o.compensator_output(qd_d, q, qd, w, X_hat, K, 1e-3)
        qt = out["q_dot_err"]
        qt_dot = o.plant_accel(q, qd, out["q_dot_ref"], o.X_TRUE) - out["q_ddot_d"]
        _, X1 = o.compensator_step(qd_d, q, qd, w, X_hat, K, 1e-3, 1.0, 1.0)
        Xt, Xt_dot = X_hat - o.X_TRUE, X1 - X_hat
        eps = 1e-6
        M = o.inertia(q)
        Mdot = (o.inertia(q + eps * qd) - o.inertia(q - eps * qd)) / (2 * eps)
        V_dot = qt @ M @ qt_dot + 0.5 * qt @ Mdot @ qt + Xt @ Xt_dot
        expected = -qt @ (K * M + D) @ qt
        assert expected < 0.0
        np.testing.assert_allclose(V_dot, expected, rtol=1e-7)


# ---------------------------------------------------------------- co-simulation
@pytest.mark.parametrize("delay", [0, 1, 3])
def test_camera_delay_sequence(delay):
    """Frame k is delivered at step k + delay; earlier steps repeat the first frame."""
    frames = [10 * k for k in range(8)]
    out = o.camera_delay_sequence(frames, delay)
    assert len(out) == len(frames)
    for k in range(len(frames)):
        if k >= delay:
            assert out[k] == frames[k - delay]
        else:
            assert out[k] == frames[0]
