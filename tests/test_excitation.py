"""The compensator's regressor, its Gram matrix and the averaged adaptation rates (cosim.analysis.excitation),
against the NumPy oracle of the spec, against the Compensator FMU's own output, and on trajectories whose
null space is known."""

import numpy as np
import pytest

import oracle
from cosim.analysis import excitation as ex
from cosim.analysis.excitation_report import main as report_main
from cosim.record.reader import read_log
from cosim.run import RunOptions, run_scenario
from cosim.system.scenario import load_scenario

RNG = np.random.default_rng(7)


def _random_rows(n):
    return (RNG.uniform(-2, 2, (n, 3)), RNG.uniform(-5, 5, (n, 3)), RNG.uniform(-5, 5, (n, 3)),
            RNG.uniform(-50, 50, (n, 3)))


def test_regressor_matches_the_oracle_row_by_row():
    q, qd, v, a = _random_rows(50)
    phi = ex.regressor(q, qd, v, a)
    expected = np.array([oracle.regressor(*r) for r in zip(q, qd, v, a)])
    np.testing.assert_allclose(phi, expected, rtol=1e-14, atol=1e-12)


def test_regressor_times_X_is_the_oracles_M_a_plus_C_v():
    q, qd, v, a = _random_rows(20)
    X = RNG.uniform(0.01, 2.0, 6)
    got = ex.regressor(q, qd, v, a) @ X
    want = [oracle.inertia(qq, X) @ aa + oracle.coriolis(qq, dd, X) @ vv for qq, dd, vv, aa in zip(q, qd, v, a)]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(ex.inertia(q, X), [oracle.inertia(qq, X) for qq in q], rtol=1e-14)
    np.testing.assert_allclose(ex.coriolis(q, qd, X), [oracle.coriolis(qq, dd, X) for qq, dd in zip(q, qd)],
                               rtol=1e-14)


def _spiral_joints(t):
    """Joint path, velocity and acceleration (by central differences of the oracle's IK) along the spiral."""
    q = np.array([oracle.ik(oracle.spiral(tt)[0]) for tt in t])
    h = t[1] - t[0]
    qd = np.gradient(q, h, axis=0)
    return q, qd, np.gradient(qd, h, axis=0)


def test_gram_is_the_sum_of_phi_transpose_phi_dt_along_the_spiral():
    t = np.arange(0.0, 2.0, 1e-3)
    q, qd, qdd = _spiral_joints(t)
    dt = np.full(len(t), 1e-3)
    want = sum(oracle.regressor(q[k], qd[k], qd[k], qdd[k]).T @ oracle.regressor(q[k], qd[k], qd[k], qdd[k]) * 1e-3
               for k in range(len(t)))
    got = ex.gram(ex.regressor(q, qd, qd, qdd), dt)
    np.testing.assert_allclose(got, want, rtol=1e-10)
    # the spiral excites all six directions, but the vertical pair (m3, d3) far less than the planar four
    w, V = np.linalg.eigh(got)
    assert w[0] > 0
    vertical = np.abs(V[[3, 5]][:, :2]).min()
    assert vertical > 0.05 and np.abs(V[[0, 1, 2, 4]][:, :2]).max() < 1e-6
    assert w[2] / w[1] > 1e3


def test_a_trajectory_without_vertical_motion_leaves_m3_and_d3_in_the_null_space():
    t = np.arange(0.0, 1.0, 1e-3)
    q, qd, qdd = _spiral_joints(t)
    q[:, 2], qd[:, 2], qdd[:, 2] = -0.15, 0.0, 0.0
    w, V = np.linalg.eigh(ex.gram(ex.regressor(q, qd, qd, qdd), np.full(len(t), 1e-3)))
    assert w[0] == pytest.approx(0.0, abs=1e-12) and w[1] == pytest.approx(0.0, abs=1e-12) and w[2] > 1e-3
    null = V[:, :2]
    np.testing.assert_allclose(np.abs(null[[0, 1, 2, 4]]), 0.0, atol=1e-12)     # spanned by the m3, d3 axes


@pytest.fixture(scope="module")
def compensated_log(fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("excitation") / "tc.mcap"
    scenario = load_scenario("tracking-compensated", ["stop_time=0.3", "log.foxglove=false"], fmu_dir=fmu_dir)
    run_scenario(scenario, RunOptions(output=out))
    return read_log(out)


def test_the_fmus_command_is_the_regressor_times_X_hat(compensated_log):
    s = ex.CompensatorSeries.from_log(compensated_log)
    q_dot_ref = compensated_log.channel("compensator").array("q_dot_ref")
    np.testing.assert_allclose(np.einsum("kij,kj->ki", s.phi("law"), s.X_hat), q_dot_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(s.q_dot_err, s.q_dot - s.q_dot_d, atol=1e-12)


def test_X_hat_steps_by_the_adaptation_law_with_this_regressor(compensated_log):
    s = ex.CompensatorSeries.from_log(compensated_log)
    step = np.einsum("kij,ki->kj", s.phi("law"), s.q_dot_err)[:-1] * (-s.gamma_dyn_inv) * s.dt()[:-1, None]
    np.testing.assert_allclose(np.diff(s.X_hat, axis=0), step, rtol=1e-8, atol=1e-15)


def test_averaged_rates_are_gamma_times_the_mean_of_phi_weighted_by_the_velocity_loop(compensated_log):
    s = ex.CompensatorSeries.from_log(compensated_log)
    sel = s.t >= 0.1
    rows = np.flatnonzero(sel)
    X = s.X
    mean = sum(oracle.regressor(s.q[k], s.q_dot[k], s.q_dot_d[k], s.nu[k]).T
               @ np.linalg.solve(200.0 * oracle.inertia(s.q[k], X) + oracle.coriolis(s.q[k], s.q_dot[k], X),
                                 oracle.regressor(s.q[k], s.q_dot[k], s.q_dot_d[k], s.nu[k])) * s.dt()[k]
               for k in rows) / s.dt()[rows].sum()
    np.testing.assert_allclose(ex.adaptation_matrix(s, sel), 1e-5 * mean, rtol=1e-9)
    (window,) = ex.excitation_windows(s, 1.0)
    assert window.rates[0] == pytest.approx(np.max(np.linalg.eigvals(ex.adaptation_matrix(s, s.t >= 0)).real))
    # relative units: the singular values are those of Phi diag(X)
    phi_rel = s.phi("path") * X
    want = np.sqrt(np.sort(np.linalg.eigvalsh(ex.gram(phi_rel, s.dt())))[::-1].clip(0))
    np.testing.assert_allclose(window.singular, want, rtol=1e-9)


def test_the_residual_is_phi_times_the_estimate_error(compensated_log):
    s = ex.CompensatorSeries.from_log(compensated_log)
    miss, full = ex.residual(s)
    k = len(s.t) // 2
    phi = oracle.regressor(s.q[k], s.q_dot[k], s.q_dot_d[k], s.q_ddot_d[k])
    assert miss[k] == pytest.approx(np.linalg.norm(phi @ (s.X_hat[k] - s.X)))
    assert full[k] == pytest.approx(np.linalg.norm(phi @ s.X))


def test_lyapunov_parts_use_the_true_inertia_and_gamma(compensated_log):
    s = ex.CompensatorSeries.from_log(compensated_log)
    kinetic, params = ex.lyapunov_parts(s)
    k = 5
    e = s.q_dot_err[k]
    assert kinetic[k] == pytest.approx(0.5 * e @ oracle.inertia(s.q[k]) @ e)
    assert params[k] == pytest.approx(0.5 * np.sum((s.X_hat[k] - oracle.X_TRUE) ** 2 / 1e-5))


def test_the_command_prints_the_windows_and_refuses_a_log_without_compensator(compensated_log, fmu_dir, tmp_path,
                                                                              capsys):
    assert report_main([str(compensated_log.path), "--window", "0.1"]) == 0
    out = capsys.readouterr().out
    assert out.count(" s  ") >= 6 and "final X_hat / X" in out
    # the Lyapunov block's first line is V's two parts at t = 0, from the log
    s = ex.CompensatorSeries.from_log(compensated_log)
    kinetic, params = ex.lyapunov_parts(s)
    row = out.split("Lyapunov parts")[1].splitlines()[1].split()
    assert float(row[1]) == pytest.approx(kinetic[0], rel=1e-3) and float(row[2]) == pytest.approx(params[0], rel=1e-4)
    assert report_main([str(compensated_log.path), "--window", "0.1", "--figures", str(tmp_path / "fig")]) == 0
    pngs = sorted((tmp_path / "fig").glob("*.png"))
    assert [p.name for p in pngs] == ["claim4_estimates.png", "claim4_excitation.png", "claim4_residual.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000 for p in pngs)
    capsys.readouterr()
    plain = tmp_path / "pk.mcap"
    run_scenario(load_scenario("positioning-kinematic", ["stop_time=0.01", "log.foxglove=false"], fmu_dir=fmu_dir),
                 RunOptions(output=plain))
    assert report_main([str(plain)]) == 2
    err = capsys.readouterr().err
    assert "no compensator" in err and len(err.strip().splitlines()) == 1


def test_window_change_is_the_measured_step_and_the_averaged_prediction(compensated_log):
    s = ex.CompensatorSeries.from_log(compensated_log)
    (window,) = ex.excitation_windows(s, 1.0)
    measured, predicted = ex.window_change(s, window)
    np.testing.assert_allclose(measured, (s.X_hat[-1] - s.X_hat[0]) / oracle.X_TRUE, rtol=1e-12)
    A = ex.adaptation_matrix(s, np.ones(len(s.t), bool))
    np.testing.assert_allclose(predicted, -(A @ (s.X_hat - oracle.X_TRUE).mean(0)) * (s.t[-1] - s.t[0]) / oracle.X_TRUE,
                               rtol=1e-12)
