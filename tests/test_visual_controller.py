"""VisualController FMU (docs/model.md section 3, section 6 row "visual controller") against the oracle."""

import os
import re
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import oracle as o  # noqa: E402
from fmu_driver import ERROR, WARNING, FMICallException, FMUInstance  # noqa: E402

RNG = np.random.default_rng(3)
LAWS = {0: "A", 1: "B"}

# e, rho, u_c: the same few products and sums on O(1e2-1e4) values: 1e-13 relative.
REL = 1e-13
# q'_d: the C solves (R_ideal J) q'_d = u_c by Cramer's rule, the oracle by LU. Both are
# backward stable here, so the difference is bounded by cond(R_ideal J) * eps relative; cond <= 200
# for q2 in [0.3, 2.8] rad, i.e. <= 5e-14. 1e-12 relative to |q'_d| leaves a factor 20.
QD_REL = 1e-12
# p_hat ~ 1e-3 1/px, one forward-Euler update of same-formula terms: 1e-13 relative.
P_REL = 1e-13


def vc(fmu_paths, name="vc", **params):
    return FMUInstance(fmu_paths["VisualController"], name, params)


def random_inputs(q2_range=(0.3, 2.8)):
    q = np.array([RNG.uniform(-np.pi, np.pi), RNG.uniform(*q2_range), RNG.uniform(-0.3, 0.0)])
    return dict(s=RNG.uniform([0, 0, 40], [640, 480, 60]), s_dot=RNG.normal(size=3) * 50,
                s_d=RNG.uniform([0, 0, 40], [640, 480, 60]), s_d_dot=RNG.normal(size=3) * 50, q=q)


def random_params(law):
    return dict(law=law, **{"lambda": RNG.uniform(1, 100, size=3)}, gamma=RNG.uniform(1e4, 1e5, size=3),
                theta_hat0=RNG.uniform(-0.5, 0.5), alpha_hat0=RNG.uniform(500, 1200))


def set_inputs(v, inputs):
    for name, value in inputs.items():
        v.set(name, value)


def expect(inputs, params, p_hat, **nominal):
    return o.vc_output(inputs["s"], inputs["s_dot"], inputs["s_d"], inputs["s_d_dot"], inputs["q"],
                       p_hat, params["lambda"], LAWS[params["law"]], **nominal)


def check_outputs(v, ref):
    scale = lambda a: np.abs(a).max()  # noqa: E731
    for name in ("e", "rho", "u_c"):
        np.testing.assert_allclose(v.get(name), ref[name], rtol=0, atol=REL * scale(ref[name]), err_msg=name)
    np.testing.assert_allclose(v.get("q_dot_d"), ref["q_dot_d"], rtol=0,
                               atol=QD_REL * scale(ref["q_dot_d"]), err_msg="q_dot_d")
    assert v.get("abs_det_J") == pytest.approx(abs(ref["det_J"]), rel=REL)
    assert v.get("singular") is False


def test_defaults_are_the_spec_values(fmu_paths):
    """law A, lambda and gamma of positioning-kinematic, theta_hat0 = 1.2 theta, alpha_hat0 = 1.1 alpha."""
    with vc(fmu_paths) as v:
        assert v.get("law") == 0
        np.testing.assert_array_equal(v.get("lambda"), [10.0, 10.0, 10.0])
        np.testing.assert_allclose(v.get("gamma"), 1e5 * np.array([800, 0.02, 0.08]), rtol=1e-15)
        assert v.get("theta_hat0") == pytest.approx(1.2 * o.THETA, rel=1e-15)
        assert v.get("alpha_hat0") == pytest.approx(1.1 * o.ALPHA, rel=1e-15)
        np.testing.assert_allclose(v.get("p_hat"), o.true_p(1.2 * o.THETA, 1.1 * o.ALPHA), rtol=1e-15)
        assert (v.get("l1"), v.get("l2"), v.get("h"), v.get("d_x")) == (o.L1, o.L2, o.H, o.D_X)
        np.testing.assert_array_equal(v.get("t_c"), o.T_C)
        assert v.get("missing") == 0 and v.get("s_valid") == 1.0   # unconnected: every frame valid


@pytest.mark.parametrize("law", [0, 1], ids=["A", "B"])
def test_outputs_match_oracle(fmu_paths, law):
    """e, rho, u_c, q'_d and |det J| for random inputs, p_hat = p(theta_hat0, alpha_hat0)."""
    for _ in range(8):
        params, inputs = random_params(law), random_inputs()
        with vc(fmu_paths, **params) as v:
            set_inputs(v, inputs)
            p_hat = o.true_p(params["theta_hat0"], params["alpha_hat0"])
            check_outputs(v, expect(inputs, params, p_hat))
            np.testing.assert_allclose(v.get("p_hat"), p_hat, rtol=1e-15)
            assert v.get("theta_hat") == pytest.approx(params["theta_hat0"], rel=1e-14, abs=1e-15)
            assert v.get("alpha_hat") == pytest.approx(params["alpha_hat0"], rel=1e-14)


def test_laws_differ_only_through_s_dot(fmu_paths):
    """Law A ignores the measured s'; law B uses it (guards a law switch that does nothing)."""
    inputs = random_inputs()
    out = {}
    for law in (0, 1):
        with vc(fmu_paths, law=law) as v:
            set_inputs(v, inputs)
            a = v.get("q_dot_d")
            v.set("s_dot", inputs["s_dot"] + 100.0)
            out[law] = (a, v.get("q_dot_d"))
    np.testing.assert_array_equal(out[0][0], out[0][1])
    assert np.abs(out[1][0] - out[1][1]).max() > 1e-6


def test_nominal_camera_and_kinematics(fmu_paths):
    """The controller's own t_c, d_x, l1, l2, h enter J (their error can be studied)."""
    nominal = dict(t_c=(0.45, -0.1, 2.1), d_x=0.12, l1=0.44, l2=0.36, h=0.54)
    for law in (0, 1):
        params, inputs = random_params(law), random_inputs()
        with vc(fmu_paths, **params, **nominal) as v:
            set_inputs(v, inputs)
            check_outputs(v, expect(inputs, params, o.true_p(params["theta_hat0"], params["alpha_hat0"]),
                                    **nominal))


@pytest.mark.parametrize("law", [0, 1], ids=["A", "B"])
def test_adaptation_steps(fmu_paths, law):
    """p_hat(t + h) = p_hat(t) + h oracle.vc_adapt_rate(phi(t), e(t), gamma); the outputs at t + h
    use the new p_hat; theta_hat = atan2(p2, p1) and alpha_hat = 1 / p3 follow p_hat."""
    params = random_params(law)
    with vc(fmu_paths, **params) as v:
        p_hat = o.true_p(params["theta_hat0"], params["alpha_hat0"])
        t = 0.0
        for k in range(6):
            inputs = random_inputs()
            set_inputs(v, inputs)
            ref = expect(inputs, params, p_hat)
            check_outputs(v, ref)
            h = [1e-3, 5e-4, 2e-3][k % 3]
            v.step(t, h)
            t += h
            rate = o.vc_adapt_rate(ref["phi"], ref["e"], params["gamma"])
            new = p_hat + h * rate
            assert np.abs(new - p_hat).max() > 1e-3 * np.abs(p_hat).max()  # the step is visible
            p_hat = new
            np.testing.assert_allclose(v.get("p_hat"), p_hat, rtol=0, atol=P_REL * np.abs(p_hat).max())
            assert v.get("theta_hat") == pytest.approx(np.arctan2(p_hat[1], p_hat[0]), rel=1e-12, abs=1e-14)
            assert v.get("alpha_hat") == pytest.approx(1.0 / p_hat[2], rel=1e-12)
        assert v.messages == []


# ---------------------------------------------------------------- missing features
MISSING = {0: "continue", 1: "hold", 2: "stop"}


@pytest.mark.parametrize("law", [0, 1], ids=["A", "B"])
@pytest.mark.parametrize("mode", sorted(MISSING), ids=MISSING.values())
def test_missing_features(fmu_paths, mode, law):
    """Steps with s_valid = 0 run the law on the last valid features (with the current s_d, s_d', q),
    then keep that q'_d (continue), the last command from valid features (hold) or zero (stop), against
    oracle.vc_missing_output; p_hat does not move on them; features_valid and missing_steps say so."""
    params = dict(random_params(law), missing=mode)
    pattern = [1, 1, 0, 0, 0, 1, 0, 1, 1]
    with vc(fmu_paths, **params) as v:
        p_hat = o.true_p(params["theta_hat0"], params["alpha_hat0"])
        last, count, t, h = None, 0, 0.0, 1e-3
        for valid in pattern:
            inputs = random_inputs()
            set_inputs(v, inputs)
            v.set("s_valid", float(valid))
            kept = last or (inputs["s"], inputs["s_dot"], np.zeros(3))
            ref = o.vc_missing_output(MISSING[mode], valid, inputs["s"], inputs["s_dot"], *kept, inputs["s_d"],
                                      inputs["s_d_dot"], inputs["q"], p_hat, params["lambda"], LAWS[law])
            check_outputs(v, ref)
            count = 0 if valid else count + 1
            assert v.get("features_valid") is bool(valid) and v.get("missing_steps") == count
            before = v.get("p_hat")
            v.step(t, h)
            t += h
            if valid:
                p_hat = p_hat + h * o.vc_adapt_rate(ref["phi"], ref["e"], params["gamma"])
                last = (inputs["s"], inputs["s_dot"], ref["q_dot_d"])
                np.testing.assert_allclose(v.get("p_hat"), p_hat, rtol=0, atol=P_REL * np.abs(p_hat).max())
            else:
                np.testing.assert_array_equal(v.get("p_hat"), before)
        if mode == 2:
            v.set("s_valid", 0.0)
            np.testing.assert_array_equal(v.get("q_dot_d"), 0.0)


def test_missing_modes_differ_and_valid_features_ignore_the_mode(fmu_paths):
    """With valid features the three modes give the same q'_d; without, three different ones."""
    first, second = random_inputs(), random_inputs()
    out = {}
    for mode in MISSING:
        with vc(fmu_paths, missing=mode) as v:
            set_inputs(v, first)
            valid = v.get("q_dot_d")
            v.step(0.0, 1e-3)
            set_inputs(v, second)
            v.set("s_valid", 0.0)
            out[mode] = (valid, v.get("q_dot_d"))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][0], out[2][0])
    np.testing.assert_array_equal(out[1][1], out[1][0])            # hold: the command of the valid step
    assert np.abs(out[0][1] - out[1][1]).min() > 1e-9 and np.abs(out[0][1]).min() > 1e-9


def test_missing_before_any_valid_features(fmu_paths):
    """Nothing valid yet: continue runs on what arrives, hold and stop command zero."""
    inputs = random_inputs()
    for mode in MISSING:
        with vc(fmu_paths, missing=mode) as v:
            set_inputs(v, inputs)
            v.set("s_valid", 0.0)
            if mode == 0:
                np.testing.assert_array_equal(v.get("e"), inputs["s"] - inputs["s_d"])
                assert np.abs(v.get("q_dot_d")).max() > 0
            else:
                np.testing.assert_array_equal(v.get("q_dot_d"), 0.0)


def test_singular_flag_threshold(fmu_paths):
    """singular == |det J| (oracle) < det_min, for det_min just above and just below |det J|."""
    inputs = random_inputs()
    det = abs(np.linalg.det(o.image_jacobian(inputs["q"])))
    for factor, singular in ((1.01, True), (0.99, False)):
        with vc(fmu_paths, det_min=det * factor) as v:
            set_inputs(v, inputs)
            assert v.get("singular") is singular


def test_singularity(any_fmu_paths):
    """At q2 = 1e-6 rad: flag set, q'_d finite, bounded by |u_c| / (2 mu) (damped least squares),
    equal to A^T (A A^T + mu^2 I)^-1 u_c with A = R_ideal J, and a warning at the step."""
    inputs = random_inputs()
    inputs["q"][1] = 1e-6
    mu = 1e-2
    with vc(any_fmu_paths, damping=mu) as v:
        set_inputs(v, inputs)
        assert v.get("singular") is True
        assert v.get("abs_det_J") == pytest.approx(abs(np.linalg.det(o.image_jacobian(inputs["q"]))), rel=1e-6)
        u_c, qd = v.get("u_c"), v.get("q_dot_d")
        assert np.all(np.isfinite(qd))
        assert np.linalg.norm(qd) <= np.linalg.norm(u_c) / (2 * mu) * (1 + 1e-12)
        A = o.R_IDEAL @ o.image_jacobian(inputs["q"])
        dls = A.T @ np.linalg.solve(A @ A.T + mu ** 2 * np.eye(3), u_c)
        # A A^T + mu^2 I has cond ~ |A|^2 / mu^2 ~ 1e3: 1e-10 relative is ample
        np.testing.assert_allclose(qd, dls, rtol=0, atol=1e-10 * np.abs(dls).max())
        # the undamped inverse would be huge: the damping really acts
        assert np.linalg.norm(np.linalg.solve(A, u_c)) > 100 * np.linalg.norm(qd)
        assert v.texts(WARNING) == []  # nothing before the step
        v.step(0.0, 1e-3)
        warnings = v.texts(WARNING)
        assert len(warnings) >= 1 and any(re.search(r"det", m) for m in warnings), v.messages
        assert v.texts(ERROR) == []
        # leaving the singularity clears the flag and the exact solve returns
        inputs["q"][1] = 1.0
        v.set("q", inputs["q"])
        assert v.get("singular") is False


@pytest.mark.parametrize("name,index", [("s", 2), ("s_dot", 1), ("s_d", 3), ("s_d_dot", 2), ("q", 2)])
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_input_rejected(any_fmu_paths, name, index, bad):
    with vc(any_fmu_paths) as v:
        value = np.zeros(3)
        value[index - 1] = bad
        with pytest.raises(FMICallException) as exc:
            v.set(name, value)
        assert exc.value.status == ERROR
        assert any(m.startswith(f"{name}[{index}] = ") and re.search(r"nan|inf", m)
                   for m in v.texts(ERROR)), v.messages


@pytest.mark.parametrize("name,value", [("lambda[1]", 0.0), ("gamma[3]", -1.0), ("alpha_hat0", 0.0),
                                        ("law", 2), ("damping", 0.0), ("det_min", -1e-6), ("missing", 3),
                                        ("missing", -1)])
def test_bad_parameter_rejected(any_fmu_paths, name, value):
    with FMUInstance(any_fmu_paths["VisualController"], "vc", initialize=False) as v:
        with pytest.raises(FMICallException) as exc:
            v.set(name, value)
        assert exc.value.status == ERROR
        assert any(m.startswith(f"{name} = ") for m in v.texts(ERROR)), v.messages
