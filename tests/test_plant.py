"""Plant FMU (docs/model.md section 1, section 6 row "plant") against the NumPy oracle."""

import os
import re
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import oracle as o  # noqa: E402
from fmu_driver import ERROR, FMICallException, FMUInstance  # noqa: E402

X_NAMES = ["d12", "a2", "a3", "m3", "a1", "d3"]  # spec order of X
RNG = np.random.default_rng(1)

# Same formula in C and NumPy on O(1) values (m, rad, rad/s): round-off is a few ulp per
# operation, so 1e-13 absolute leaves a factor of ~100 over what double precision produces.
FK_TOL = 1e-13
# RK4 trajectories: same scheme, but the C solves M with Cramer's rule and NumPy with LU;
# per-evaluation differences ~1e-16 relative accumulate over 4 * n_sub * steps evaluations.
RK4_RTOL = RK4_ATOL = 1e-12


def plant(fmu_paths, name="plant", **params):
    return FMUInstance(fmu_paths["Plant"], name, params)


def random_q():
    """Joints (rad, rad, m) with q2 in (0.2, 2.8) rad, q3 in [-0.3, 0] m."""
    return np.array([RNG.uniform(-np.pi, np.pi), RNG.uniform(0.2, 2.8), RNG.uniform(-0.3, 0.0)])


def params_X(X):
    return dict(zip(X_NAMES, map(float, X)))


# ---------------------------------------------------------------- defaults
def test_defaults_are_the_spec_values(fmu_paths):
    """l1, l2, h, X and q0 = ik(positioning start, elbow q2 > 0) as in docs/model.md sections 1 and 5."""
    with plant(fmu_paths) as p:
        assert (p.get("l1"), p.get("l2"), p.get("h")) == (o.L1, o.L2, o.H)
        np.testing.assert_array_equal([p.get(n) for n in X_NAMES], o.X_TRUE)
        assert p.get("mode") == 1 and p.get("n_sub") == 5
        q0 = o.ik([0.63, 0.22, 0.35])
        # q0 in variables.toml is a 15-16 digit decimal of ik(): 1e-12 rad covers its rounding.
        np.testing.assert_allclose(p.get("q0"), q0, atol=1e-12)
        np.testing.assert_allclose(p.get("x"), [0.63, 0.22, 0.35], atol=1e-12)
        np.testing.assert_array_equal(p.get("q_dot"), 0.0)


# ---------------------------------------------------------------- kinematics
@pytest.mark.parametrize("geometry", [dict(), dict(l1=0.5, l2=0.25, h=0.6)])
def test_outputs_are_forward_kinematics(fmu_paths, geometry):
    """x = fk(q), x' = fk_rate(q, q') at t = 0 and after a kinematic step that sets q'."""
    geo = {"l1": o.L1, "l2": o.L2, "h": o.H, **geometry}
    for _ in range(6):
        q0, qd, h = random_q(), RNG.normal(size=3), RNG.uniform(1e-3, 0.05)
        with plant(fmu_paths, mode=0, q0=q0, **geometry) as p:
            np.testing.assert_allclose(p.get("x"), o.fk(q0, **geo), rtol=0, atol=FK_TOL)
            np.testing.assert_array_equal(p.get("x_dot"), 0.0)  # q'(0) = 0 is state, not input
            p.set("q_dot_ref", qd)
            # no feedthrough: setting the input does not move the outputs before the step
            np.testing.assert_allclose(p.get("x"), o.fk(q0, **geo), rtol=0, atol=FK_TOL)
            np.testing.assert_array_equal(p.get("x_dot"), 0.0)
            p.step(0.0, h)
            q, v = o.plant_step_kinematic(q0, qd, h)
            np.testing.assert_allclose(p.get("q"), q, rtol=0, atol=FK_TOL)
            np.testing.assert_array_equal(p.get("q_dot"), v)  # q' = q'_ref is a copy
            np.testing.assert_allclose(p.get("x"), o.fk(q, **geo), rtol=0, atol=FK_TOL)
            np.testing.assert_allclose(p.get("x_dot"), o.fk_rate(q, v, geo["l1"], geo["l2"]),
                                       rtol=0, atol=FK_TOL)


def test_kinematic_steps_match_oracle(fmu_paths):
    """Kinematic mode over 30 steps of varying h with a new q'_ref each step."""
    q = random_q()
    with plant(fmu_paths, mode=0, q0=q) as p:
        t = 0.0
        for _ in range(30):
            u, h = RNG.normal(size=3), RNG.uniform(1e-4, 2e-2)
            p.set("q_dot_ref", u)
            p.step(t, h)
            t += h
            q, v = o.plant_step_kinematic(q, u, h)
            # 30 steps of the same additions: 1e-13 still holds (errors add, ~1e-15 each)
            np.testing.assert_allclose(p.get("q"), q, rtol=0, atol=FK_TOL)
            np.testing.assert_array_equal(p.get("q_dot"), v)
            np.testing.assert_allclose(p.get("x_dot"), o.fk_rate(q, v), rtol=0, atol=FK_TOL)


# ---------------------------------------------------------------- dynamics
@pytest.mark.parametrize("n_sub,h", [(5, 1e-3), (3, 7e-3)])
def test_dynamic_trajectory_matches_rk4(fmu_paths, n_sub, h):
    """Dynamic mode, perturbed X, q'_ref held over each step and changed between steps."""
    X = o.X_TRUE * RNG.uniform(0.8, 1.2, size=6)
    q0 = random_q()
    q, v = q0, np.zeros(3)
    with plant(fmu_paths, q0=q0, n_sub=n_sub, **params_X(X)) as p:
        t = 0.0
        for k in range(40):
            u = np.array([2.0 * np.sin(7 * t), -1.5 * np.cos(5 * t), 0.3]) + RNG.normal(size=3) * 0.2
            p.set("q_dot_ref", u)
            p.step(t, h)
            t += h
            q, v = o.plant_step_rk4(q, v, u, X, h, n_sub)
            np.testing.assert_allclose(p.get("q"), q, rtol=RK4_RTOL, atol=RK4_ATOL)
            np.testing.assert_allclose(p.get("q_dot"), v, rtol=RK4_RTOL, atol=RK4_ATOL)
        np.testing.assert_allclose(p.get("x"), o.fk(q), rtol=0, atol=RK4_ATOL)
        np.testing.assert_allclose(p.get("x_dot"), o.fk_rate(q, v), rtol=0, atol=RK4_ATOL)
        assert np.linalg.norm(v) > 0.1  # the trajectory really moved (guards a vacuous pass)


@pytest.mark.parametrize("h", [0.01, 0.02])
def test_rk4_is_fourth_order(fmu_paths, h):
    """Halving the sub-step divides the error (vs n_sub = 400) by about 16."""
    u = np.array([1.0, -0.8, 0.3])

    def run(n_sub):
        with plant(fmu_paths, n_sub=n_sub) as p:
            p.set("q_dot_ref", u)
            p.step(0.0, h)
            return np.r_[p.get("q"), p.get("q_dot")]

    ref = run(400)
    e5, e10 = (np.linalg.norm(run(n) - ref) for n in (5, 10))
    # errors are 1e-9..1e-7 here, far above round-off (1e-15), so the ratio is truncation only
    assert e10 > 1e-12
    assert 1 / 22 < e10 / e5 < 1 / 11, (e5, e10, e10 / e5)
    # and the reference itself agrees with the oracle's RK4 at n_sub = 400
    q0 = o.ik([0.63, 0.22, 0.35])
    qr, vr = o.plant_step_rk4(q0, np.zeros(3), u, o.X_TRUE, h, 400)
    np.testing.assert_allclose(ref, np.r_[qr, vr], rtol=0, atol=1e-11)  # q0 decimal rounding


@pytest.mark.parametrize("a2", [0.27, 0.28])
def test_positive_definiteness_check_matches_inertia(any_fmu_paths, a2):
    """exitInitializationMode accepts X iff M(q) (oracle) is positive definite for every q2."""
    X = o.X_TRUE.copy()
    X[1] = a2
    pd = all(np.linalg.eigvalsh(o.inertia([0.0, q2, 0.0], X)).min() > 0
             for q2 in np.linspace(-np.pi, np.pi, 721))
    with FMUInstance(any_fmu_paths["Plant"], "plant", initialize=False) as p:
        if pd:
            p.initialize(params_X(X))
            assert p.get("a2") == a2
        else:
            with pytest.raises(FMICallException) as exc:
                p.initialize(params_X(X))
            assert exc.value.status == ERROR
            assert any("positive definite" in m and "a2 = 0.28" in m for m in p.texts(ERROR)), p.messages


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize("name,value,pattern", [
    ("l1", 0.0, r"\bl1 = 0\b.*> 0"),
    ("l1", -0.25, r"\bl1 = -0\.25\b"),
    ("l2", 0.0, r"\bl2 = 0\b"),
    ("mode", 2, r"\bmode = 2\b.*<= 1"),
    ("mode", -1, r"\bmode = -1\b"),
    ("n_sub", 0, r"\bn_sub = 0\b.*>= 1"),
    ("m3", 0.0, r"\bm3 = 0\b"),
    ("q0[2]", float("nan"), r"q0\[2\] = nan"),
])
def test_bad_parameter_rejected_on_set(any_fmu_paths, name, value, pattern):
    """Out-of-range parameters fail at fmi2Set* with a message naming variable and value."""
    with FMUInstance(any_fmu_paths["Plant"], "plant", initialize=False) as p:
        with pytest.raises(FMICallException) as exc:
            p.set(name, value)
        assert exc.value.status == ERROR
        assert any(re.search(pattern, m) for m in p.texts(ERROR)), p.messages
        # the rejected call changed nothing: initialization proceeds with the default
        p.initialize({})
        default = {"l1": o.L1, "l2": o.L2, "mode": 1, "n_sub": 5, "m3": 0.10}.get(name)
        if default is not None:
            assert p.get(name) == default


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_input_rejected(any_fmu_paths, bad):
    """A non-finite q'_ref element is rejected, named, and the whole call changes nothing."""
    q0 = random_q()
    with plant(any_fmu_paths, mode=0, q0=q0) as p:
        good = np.array([0.1, 0.2, 0.3])
        p.set("q_dot_ref", good)
        with pytest.raises(FMICallException) as exc:
            p.set("q_dot_ref", [0.5, bad, 0.5])
        assert exc.value.status == ERROR
        assert any("q_dot_ref[2]" in m and re.search(r"\b-?(nan|inf)\b", m) for m in p.texts(ERROR))
        p.step(0.0, 0.01)
        np.testing.assert_array_equal(p.get("q_dot"), good)


def test_doStep_communication_point_mismatch(any_fmu_paths):
    with plant(any_fmu_paths) as p:
        p.step(0.0, 0.1)
        p.step(0.1, 0.2)  # FMU time is now 0.1 + 0.2 = 0.30000000000000004 s
        p.step(0.3, 1e-3)  # a master counting ticks passes 0.3: accepted (float rounding)
        with pytest.raises(FMICallException) as exc:
            p.step(0.5, 1e-3)
        assert exc.value.status == ERROR
        assert any("communication point" in m and "0.5" in m for m in p.texts(ERROR)), p.messages
        n = len(p.messages)
        with pytest.raises(FMICallException):
            p.step(0.301 + 1e-6, 1e-3)  # off by 1 us: still a mismatch
        assert len(p.messages) == n + 1


@pytest.mark.parametrize("h", [0.0, -1e-3, float("nan")])
def test_doStep_non_positive_step(any_fmu_paths, h):
    with plant(any_fmu_paths) as p:
        with pytest.raises(FMICallException) as exc:
            p.step(0.0, h)
        assert exc.value.status == ERROR
        assert any("step size" in m for m in p.texts(ERROR)), p.messages
        np.testing.assert_allclose(p.get("x"), [0.63, 0.22, 0.35], atol=1e-12)  # state untouched


def test_non_finite_state_reported(any_fmu_paths):
    """A step that overflows q makes the next get fail, naming the non-finite output."""
    with plant(any_fmu_paths, mode=0) as p:
        p.set("q_dot_ref", [1e308, 0.0, 0.0])
        p.step(0.0, 10.0)
        with pytest.raises(FMICallException) as exc:
            p.get("q")
        assert exc.value.status == ERROR
        assert any(re.search(r"q\[1\] = inf.*not finite", m) for m in p.texts(ERROR)), p.messages


def _error_then(any_fmu_paths, kind):
    """Create a plant and drive it into error `kind`; returns the instance."""
    init = kind != "bad parameter" and kind != "exitInitializationMode"
    p = FMUInstance(any_fmu_paths["Plant"], "broken", {} if init else None, initialize=init)
    try:
        if kind == "bad parameter":
            p.set("l1", 0.0)
        elif kind == "exitInitializationMode":
            p.initialize({"a2": 1.0})
        elif kind == "bad input":
            p.set("q_dot_ref[1]", float("nan"))
        elif kind == "bad step":
            p.step(0.0, -1.0)
        elif kind == "bad time":
            p.step(1.0, 1e-3)
    except FMICallException as exc:
        assert exc.status == ERROR
        return p
    p.free()
    raise AssertionError(f"{kind}: no error")


@pytest.mark.parametrize("kind", ["bad parameter", "exitInitializationMode", "bad input",
                                  "bad step", "bad time"])
def test_terminate_and_free_after_error(any_fmu_paths, kind):
    """After an error fmi2Terminate returns (OK, or Error since FMI forbids it) and fmi2FreeInstance
    does not crash; a second instance of the same FMU keeps working."""
    with plant(any_fmu_paths, "healthy", mode=0) as other, _error_then(any_fmu_paths, kind) as p:
        # FMI 2.0 (2.1.6) does not allow fmi2Terminate after an fmi2Error, so the FMU may refuse it
        # (Error, with a reason logged); what it must not do is crash or return Fatal/garbage.
        n = len(p.messages)
        status = p.raw_status("Terminate")
        assert status in (0, ERROR), status
        if status == ERROR:
            assert len(p.texts(ERROR)) > n, p.messages
        if kind == "bad parameter":
            # still 'instantiated', where fmi2Terminate is never allowed
            assert status == ERROR and any("not allowed" in m for m in p.texts(ERROR))
        p.free()
        p.free()  # idempotent in the driver: no double fmi2FreeInstance
        with pytest.raises(RuntimeError):
            p.get("x")  # the driver refuses calls into the unloaded library
        other.set("q_dot_ref", [1.0, 2.0, 3.0])
        other.step(0.0, 0.5)
        np.testing.assert_array_equal(other.get("q_dot"), [1.0, 2.0, 3.0])
        assert other.messages == []


def test_final_values_after_terminate(any_fmu_paths):
    """FMI 2.0 (2.1.6): after fmi2Terminate "the final values of all variables can be inquired
    with the fmi2GetXXX functions": x must be fk of the final q, not the value before the step."""
    q0 = random_q()
    with plant(any_fmu_paths, mode=0, q0=q0) as p:
        u, h = np.array([1.0, -0.5, 0.1]), 0.2
        p.set("q_dot_ref", u)
        p.step(0.0, h)
        p.terminate()
        q, v = o.plant_step_kinematic(q0, u, h)
        np.testing.assert_allclose(p.get("q"), q, rtol=0, atol=FK_TOL)
        np.testing.assert_allclose(p.get("x"), o.fk(q), rtol=0, atol=FK_TOL)
        np.testing.assert_allclose(p.get("x_dot"), o.fk_rate(q, v), rtol=0, atol=FK_TOL)
