"""Loop analysis: the predicted stability limit against a closed form and against the co-simulation."""

import math

import numpy as np
import pytest

from cosim.analysis.loop import analyze_scenario, loop_model, max_stable_gain
from cosim.run import RunOptions, run_scenario
from cosim.system.scenario import load_scenario


def closed_form_limit(T, d):
    """z^d (z - 1) + lambda T = 0 has its roots on the unit circle first at lambda T = 2 sin(pi / (2 (2d + 1)))."""
    return 2.0 * math.sin(math.pi / (2 * (2 * d + 1))) / T


@pytest.mark.parametrize("T, d", [(0.001, 0), (0.005, 1), (0.005, 2), (0.001, 3), (0.01, 5)])
def test_largest_stable_gain_matches_the_closed_form(T, d):
    assert max_stable_gain(T, d) == pytest.approx(closed_form_limit(T, d), rel=1e-6)


def test_loop_model_is_the_delayed_integrator():
    G = loop_model(0.005, 2)
    # L(z) = T / (z^2 (z - 1)) evaluated at a point on the unit circle
    z = np.exp(0.3j)
    assert complex(G(z)) == pytest.approx(0.005 / (z ** 2 * (z - 1)))


def test_analysis_of_shipped_scenarios(fmu_dir):
    real = analyze_scenario(load_scenario("realistic-200fps", fmu_dir=fmu_dir))
    assert real.period_s == 0.005 and real.delay_periods == 1 and real.exact
    x1 = real.axes[0]
    assert x1.max_gain == pytest.approx(200.0, rel=1e-6) and x1.gain_margin == pytest.approx(5.0, rel=1e-6)
    # e[k+1] = e[k] - 0.2 e[k-1]: poles 0.2764 and 0.7236, convergence rate -ln(0.7236)/5 ms
    assert x1.pole_radius == pytest.approx((1 + math.sqrt(1 - 0.8)) / 2, rel=1e-9)
    assert x1.rate == pytest.approx(-math.log((1 + math.sqrt(0.2)) / 2) / 0.005, rel=1e-9)
    # the paper's compensated tracking gains: stable in Gauss-Seidel, lambda_y beyond the limit in Jacobi
    gs = analyze_scenario(load_scenario("tracking-compensated", fmu_dir=fmu_dir))
    jac = analyze_scenario(load_scenario("tracking-compensated", ["algorithm=jacobi"], fmu_dir=fmu_dir))
    assert gs.delay_periods == 0 and all(a.stable for a in gs.axes)
    assert jac.delay_periods == 3 and [a.stable for a in jac.axes] == [True, False, True]
    assert jac.axes[1].max_gain == pytest.approx(closed_form_limit(0.001, 3), rel=1e-6)


BOUNDARY = ["target.step=0.005", "target_camera.step=0.005", "plant.step=0.005", "camera.step=0.005",
            "visual_controller.step=0.005", "camera.delay_frames=1", "stop_time=3",
            # exact initial estimates and frozen adaptation: the loop is the analysed one
            "visual_controller.theta_hat0_deg=10", "visual_controller.alpha_hat0=820",
            "visual_controller.gamma=[1e16, 1e16, 1e16]"]


def _run_at(fraction, limit, fmu_dir, tmp_path):
    lam = fraction * limit
    scenario = load_scenario("positioning-kinematic", BOUNDARY + [f"visual_controller.lambda=[{lam}, {lam}, {lam}]"],
                             fmu_dir=fmu_dir)
    return run_scenario(scenario, RunOptions(output=tmp_path / f"run-{fraction}.mcap"))


def test_cosimulation_confirms_the_predicted_stability_limit(fmu_dir, tmp_path):
    analysis = analyze_scenario(load_scenario("positioning-kinematic", BOUNDARY, fmu_dir=fmu_dir))
    assert analysis.delay_periods == 1
    limit = analysis.axes[0].max_gain
    assert limit == pytest.approx(200.0, rel=1e-6)
    inside = _run_at(0.95, limit, fmu_dir, tmp_path)
    outside = _run_at(1.05, limit, fmu_dir, tmp_path)
    assert inside.outcome == "complete" and inside.final_error_px < 1e-3, inside.lines()
    # just outside the limit the error grows instead (or the robot leaves the camera's view and the run fails)
    assert outside.outcome == "failed" or outside.final_error_px > 100.0, outside.lines()
