"""Target FMU (docs/model.md section 5, section 6 row "target") against the NumPy oracle."""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import oracle as o  # noqa: E402
from fmu_driver import ERROR, FMICallException, FMUInstance  # noqa: E402

CENTRE = np.array([0.540, -0.046, 0.423])  # m, docs/model.md section 5
# Same closed form in C and NumPy, values O(1) m and O(4) m/s, arguments 24 t <= 100 rad:
# round-off of sin/cos of the same double argument is a few ulp, so 1e-13 absolute.
TOL = 1e-13
STEPS = [1e-3, 7e-3, 0.013, 0.05, 2.5e-4, 0.1]  # s, cycled: varying communication steps


def walk(fmu_paths, n, start_time=0.0, **params):
    """(t, x_d, x_d') at each communication point of n varying steps from start_time."""
    out = []
    with FMUInstance(fmu_paths["Target"], "target", params, start_time=start_time) as tg:
        t = start_time
        for k in range(n):
            out.append((t, tg.get("x_d"), tg.get("x_d_dot")))
            h = STEPS[k % len(STEPS)]
            tg.step(t, h)
            t += h
        out.append((t, tg.get("x_d"), tg.get("x_d_dot")))
    return out


def test_defaults_are_the_spec_spiral(fmu_paths):
    with FMUInstance(fmu_paths["Target"], "target") as tg:
        assert tg.get("shape") == 1
        np.testing.assert_array_equal(tg.get("centre"), CENTRE)
        assert (tg.get("radius"), tg.get("omega_spin"), tg.get("omega_mod"),
                tg.get("z_amplitude"), tg.get("omega_z")) == (0.15, 24.0, 1.0, 0.1, 1.0)


@pytest.mark.parametrize("start_time", [0.0, 2.5])
def test_spiral_matches_oracle(fmu_paths, start_time):
    """Outputs at every communication point equal oracle.spiral(t), steps of varying length."""
    points = walk(fmu_paths, 40, start_time)
    assert points[-1][0] > start_time + 1.0  # covers more than a full 24 rad/s turn
    for t, x, xd in points:
        x_ref, xd_ref = o.spiral(t)
        np.testing.assert_allclose(x, x_ref, rtol=0, atol=TOL, err_msg=f"t = {t}")
        np.testing.assert_allclose(xd, xd_ref, rtol=0, atol=TOL, err_msg=f"t = {t}")


def test_spiral_derivative_is_consistent(fmu_paths):
    """x_d' is the time derivative of x_d: central difference of the FMU's own x_d (independent
    of the oracle's derivative formula). h = 1e-5 s: truncation |x'''| h^2 / 6 ~ 1e-7 m/s."""
    h = 1e-5
    with FMUInstance(fmu_paths["Target"], "target") as tg:
        t, xs, xds = 0.0, [], []
        for _ in range(3):
            xs.append(tg.get("x_d"))
            xds.append(tg.get("x_d_dot"))
            tg.step(t, h)
            t += h
    np.testing.assert_allclose((xs[2] - xs[0]) / (2 * h), xds[1], rtol=0, atol=1e-6)


def test_spiral_parameters(fmu_paths):
    """centre shifts and radius scales the oracle spiral: x_d = c' + 2 (spiral - c) in x, y."""
    c2 = np.array([0.3, 0.1, 0.5])
    for t, x, xd in walk(fmu_paths, 12, centre=c2, radius=0.30):
        x_ref, xd_ref = o.spiral(t)
        np.testing.assert_allclose(x[:2], c2[:2] + 2 * (x_ref[:2] - CENTRE[:2]), rtol=0, atol=TOL)
        np.testing.assert_allclose(x[2], c2[2] + (x_ref[2] - CENTRE[2]), rtol=0, atol=TOL)
        np.testing.assert_allclose(xd[:2], 2 * xd_ref[:2], rtol=0, atol=TOL)
        np.testing.assert_allclose(xd[2], xd_ref[2], rtol=0, atol=TOL)


def test_spiral_rates_and_height(fmu_paths):
    """Scaling every rate by k and a_z by 2: x_d(t) = spiral(k t) with doubled z swing, and
    x_d'(t) = k spiral'(k t) (z part doubled): the oracle spiral in rescaled time."""
    k = 1.7
    params = dict(omega_spin=24.0 * k, omega_mod=k, omega_z=k, z_amplitude=0.2)
    for t, x, xd in walk(fmu_paths, 12, **params):
        x_ref, xd_ref = o.spiral(k * t)
        np.testing.assert_allclose(x[:2], x_ref[:2], rtol=0, atol=TOL)
        np.testing.assert_allclose(x[2], CENTRE[2] + 2 * (x_ref[2] - CENTRE[2]), rtol=0, atol=TOL)
        # k * spiral'(k t): the same products in another order, 1e-12 for values up to ~6 m/s
        np.testing.assert_allclose(xd[:2], k * xd_ref[:2], rtol=0, atol=1e-12)
        np.testing.assert_allclose(xd[2], 2 * k * xd_ref[2], rtol=0, atol=1e-12)


def test_fixed_point(fmu_paths):
    """shape = 0: x_d = centre and x_d' = 0 at every time."""
    c2 = [0.31, -0.61, 0.45]  # the positioning target of docs/model.md section 5
    for _, x, xd in walk(fmu_paths, 10, shape=0, centre=c2):
        np.testing.assert_array_equal(x, c2)
        np.testing.assert_array_equal(xd, 0.0)


@pytest.mark.parametrize("name,value", [("shape", 2), ("shape", -1), ("radius", -0.1),
                                        ("centre[1]", float("nan"))])
def test_bad_parameter_rejected(any_fmu_paths, name, value):
    with FMUInstance(any_fmu_paths["Target"], "target", initialize=False) as tg:
        with pytest.raises(FMICallException) as exc:
            tg.set(name, value)
        assert exc.value.status == ERROR
        assert any(m.startswith(name + " = ") for m in tg.texts(ERROR)), tg.messages


def test_final_values_after_terminate(any_fmu_paths):
    """FMI 2.0 (2.1.6): after fmi2Terminate the final values can be read: x_d(t_end)."""
    with FMUInstance(any_fmu_paths["Target"], "target") as tg:
        tg.step(0.0, 0.5)
        tg.terminate()
        x_ref, xd_ref = o.spiral(0.5)
        np.testing.assert_allclose(tg.get("x_d"), x_ref, rtol=0, atol=TOL)
        np.testing.assert_allclose(tg.get("x_d_dot"), xd_ref, rtol=0, atol=TOL)
