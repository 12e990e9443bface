"""Compensator FMU (docs/model.md section 4, section 6 row "compensator") against the NumPy oracle."""

import os
import re
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import oracle as o  # noqa: E402
from fmu_driver import ERROR, FMICallException, FMUInstance  # noqa: E402

RNG = np.random.default_rng(4)

# Same regressor sums in C and NumPy. q_dot_ref ~ K |q'~| |X| ~ 1e2-1e3 with cancellation
# between terms of that size: 1e-13 relative to the largest term; after 30 forward-Euler steps
# the round-off of X_hat and w (1e-16 relative each step) is still < 1e-13 relative.
REL = 1e-12


def comp(fmu_paths, name="comp", **params):
    return FMUInstance(fmu_paths["Compensator"], name, params)


def random_state():
    q = np.array([RNG.uniform(-np.pi, np.pi), RNG.uniform(0.2, 2.8), RNG.uniform(-0.3, 0.0)])
    return q, RNG.normal(size=3), RNG.normal(size=3)  # q, q', q'_d


def random_params():
    return dict(K=RNG.uniform(50, 300, size=3), tau_f=RNG.uniform(5e-4, 5e-3),
                X_hat0=o.X_TRUE * RNG.uniform(0.5, 2.0, size=6),
                gamma_dyn_inv=RNG.uniform(1e-3, 1e-1, size=6))


def close(a, b, what=""):
    np.testing.assert_allclose(a, b, rtol=0, atol=REL * max(np.abs(b).max(), 1e-300), err_msg=what)


def test_defaults_are_the_spec_values(fmu_paths):
    """K = 200 I, gamma_dyn^-1 = 1e-5 I, tau_f = 1 ms, X_hat(0) = 1.5 X (docs/model.md section 4)."""
    with comp(fmu_paths) as c:
        np.testing.assert_array_equal(c.get("K"), 200.0)
        np.testing.assert_array_equal(c.get("gamma_dyn_inv"), 1e-5)
        assert c.get("tau_f") == 1e-3
        np.testing.assert_allclose(c.get("X_hat0"), 1.5 * o.X_TRUE, rtol=1e-15)
        np.testing.assert_allclose(c.get("X_hat"), 1.5 * o.X_TRUE, rtol=1e-15)


def test_output_at_start(fmu_paths):
    """At t = 0, w = q'_d(0): q''_d = 0, nu = -K q'~ and q'_ref = oracle.compensator_output."""
    for _ in range(8):
        params = random_params()
        q, qd, qd_d = random_state()
        with comp(fmu_paths, **params) as c:
            c.set("q", q)
            c.set("q_dot", qd)
            c.set("q_dot_d", qd_d)
            ref = o.compensator_output(qd_d, q, qd, qd_d, params["X_hat0"], params["K"], params["tau_f"])
            np.testing.assert_array_equal(c.get("q_ddot_d"), 0.0)
            close(c.get("q_dot_err"), ref["q_dot_err"], "q_dot_err")
            close(c.get("nu"), ref["nu"], "nu")
            close(c.get("q_dot_ref"), ref["q_dot_ref"], "q_dot_ref")
            # a master that sets q'_d again at t = 0 (Gauss-Seidel re-visit) still gets w(0) = q'_d(0)
            qd_d2 = qd_d + 0.5
            c.set("q_dot_d", qd_d2)
            np.testing.assert_array_equal(c.get("q_ddot_d"), 0.0)
            ref2 = o.compensator_output(qd_d2, q, qd, qd_d2, params["X_hat0"], params["K"], params["tau_f"])
            close(c.get("q_dot_ref"), ref2["q_dot_ref"], "q_dot_ref after re-set")


@pytest.mark.parametrize("h", [1e-3, 2.5e-4])
def test_steps_match_iterated_oracle(fmu_paths, h):
    """30 steps with changing q'_d, q, q': outputs and X_hat follow oracle.compensator_step."""
    params = random_params()
    K, tau_f, g = params["K"], params["tau_f"], params["gamma_dyn_inv"]
    X_hat = params["X_hat0"]
    with comp(fmu_paths, **params) as c:
        t, w = 0.0, None
        for k in range(30):
            qd_d = np.array([np.sin(40 * t), np.cos(30 * t), 0.2 * t]) * 2.0
            q = np.array([0.1 + t, 1.0 - 2 * t, -0.1])
            qd = qd_d + RNG.normal(size=3) * 0.3
            for name, value in (("q_dot_d", qd_d), ("q", q), ("q_dot", qd)):
                c.set(name, value)
            if w is None:
                w = qd_d.copy()  # w(0) = q'_d(0)
            ref = o.compensator_output(qd_d, q, qd, w, X_hat, K, tau_f)
            for name in ("q_ddot_d", "q_dot_err", "nu", "q_dot_ref"):
                close(c.get(name), ref[name], f"{name} at step {k}")
            close(c.get("X_hat"), X_hat, f"X_hat at step {k}")
            w, X_hat = o.compensator_step(qd_d, q, qd, w, X_hat, K, tau_f, g, h)
            c.step(t, h)
            t += h
        # guard: the filter and the adaptation really moved
        assert np.abs(ref["q_ddot_d"]).max() > 1.0
        assert np.abs(X_hat - params["X_hat0"]).max() > 1e-3 * np.abs(params["X_hat0"]).max()


def test_regressor_identity(fmu_paths):
    """The FMU's q'_ref equals M(q, X_hat) nu + C(q, q', X_hat) q'_d (docs/model.md eq. 30) with the FMU's
    own nu and X_hat, after some adaptation."""
    params = random_params()
    with comp(fmu_paths, **params) as c:
        t, h = 0.0, 1e-3
        for k in range(10):
            q, qd, qd_d = random_state()
            for name, value in (("q_dot_d", qd_d), ("q", q), ("q_dot", qd)):
                c.set(name, value)
            X_hat, nu = c.get("X_hat"), c.get("nu")
            expected = o.inertia(q, X_hat) @ nu + o.coriolis(q, qd, X_hat) @ qd_d
            close(c.get("q_dot_ref"), expected, f"step {k}")
            c.step(t, h)
            t += h
        assert np.abs(c.get("X_hat") - params["X_hat0"]).max() > 0  # X_hat was adapted


@pytest.mark.parametrize("name,value,pattern", [
    ("tau_f", 0.0, r"\btau_f = 0\b.*> 0"),
    ("tau_f", -1e-3, r"\btau_f = -0\.001\b"),
    ("K[2]", 0.0, r"K\[2\] = 0\b"),
    ("gamma_dyn_inv[4]", -1e-5, r"gamma_dyn_inv\[4\] = -1"),
    ("X_hat0[1]", float("inf"), r"X_hat0\[1\] = inf"),
])
def test_bad_parameter_rejected(any_fmu_paths, name, value, pattern):
    with FMUInstance(any_fmu_paths["Compensator"], "comp", initialize=False) as c:
        with pytest.raises(FMICallException) as exc:
            c.set(name, value)
        assert exc.value.status == ERROR
        assert any(re.search(pattern, m) for m in c.texts(ERROR)), c.messages
        c.initialize({})
        if name.startswith("tau_f"):
            assert c.get("tau_f") == 1e-3  # unchanged by the rejected call


def test_non_finite_input_rejected(any_fmu_paths):
    with comp(any_fmu_paths) as c:
        with pytest.raises(FMICallException) as exc:
            c.set("q_dot", [0.0, float("nan"), 0.0])
        assert exc.value.status == ERROR
        assert any(m.startswith("q_dot[2] = nan") for m in c.texts(ERROR)), c.messages
