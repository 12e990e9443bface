"""Camera FMU (docs/model.md section 2, section 6 row "camera") against the NumPy oracle."""

import os
import re
import sys

import fmpy
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import oracle as o  # noqa: E402
from fmu_driver import ERROR, FMICallException, FMUInstance  # noqa: E402

RNG = np.random.default_rng(2)

# Features are O(100-1000) px computed by the same formula: double round-off is ~1e-13 px;
# 1e-9 px (1e-12 relative) is far below any real error (a wrong sign or angle is >= 0.1 px).
S_TOL = 1e-9
# Feature rates are O(1-1000) px/s, same formula: same reasoning, 1e-9 px/s.
S_DOT_TOL = 1e-9
# Finite differences (s_k - s_{k-1}) / h: the 1e-13 px round-off of each s is divided by h.
def fd_tol(h):
    return 1e-12 / h


def camera(fmu_paths, name="camera", **params):
    return FMUInstance(fmu_paths["Camera"], name, params)


def random_point():
    """A tool point in the workspace (m), depth 1.4-1.8 m below the default camera."""
    return np.array([RNG.uniform(0.1, 0.9), RNG.uniform(-0.6, 0.4), RNG.uniform(0.2, 0.6)])


CAMERAS = [  # oracle keyword arguments; the FMU gets the same as parameters
    dict(),
    dict(theta=0.0),
    dict(theta=np.deg2rad(-25.0), alpha=500.0),
    dict(theta=1.0, o=(300.5, 251.0), t_c=(0.4, 0.1, 1.8), d_x=0.07),
    dict(theta=np.pi, alpha=1200.0, t_c=(0.6, -0.2, 2.5)),
]


def oracle_kwargs(cam):
    return {"theta": o.THETA, "alpha": o.ALPHA, "o": o.O, "t_c": o.T_C, "d_x": o.D_X, **cam}


def rate_kwargs(cam):
    kw = oracle_kwargs(cam)
    kw.pop("o")
    return kw


def test_defaults_are_the_spec_values(fmu_paths):
    with camera(fmu_paths) as c:
        assert c.get("theta") == pytest.approx(np.deg2rad(10.0), rel=1e-15)
        assert c.get("alpha") == o.ALPHA and c.get("d_x") == o.D_X
        np.testing.assert_array_equal(c.get("o"), o.O)
        np.testing.assert_array_equal(c.get("t_c"), o.T_C)
        assert (c.get("width"), c.get("height"), c.get("delay_frames")) == (640, 480, 0)
        assert c.get("clip") is False and c.get("rate_mode") == 0 and c.get("noise_std") == 0.0
        # a real sensor that never fails: a real field of view, holding, no drops, occlusions or outliers
        assert (c.get("field_of_view"), c.get("unmeasured"), c.get("drop_burst")) == (0, 0, 1)
        assert c.get("drop_probability") == c.get("outlier_probability") == c.get("outlier_px") == 0.0
        np.testing.assert_array_equal(c.get("occlusion_end"), 0.0)


@pytest.mark.parametrize("cam", CAMERAS, ids=range(len(CAMERAS)))
def test_projection_and_rate(fmu_paths, cam):
    """s = project(p) and s' = project_rate(p, p') with delay 0 (direct feedthrough), at t = 0
    and after steps; on the unbounded image plane, so that points outside the image are measured too
    (the field of view is tests/test_sensor_faults.py's)."""
    with camera(fmu_paths, field_of_view=1, **cam) as c:
        t, h = 0.0, 1e-3
        for k in range(8):
            p, pd = random_point(), RNG.normal(size=3) * 0.5
            c.set("p", p)
            c.set("p_dot", pd)
            np.testing.assert_allclose(c.get("s"), o.project(p, **oracle_kwargs(cam)), rtol=0, atol=S_TOL)
            np.testing.assert_allclose(c.get("s_dot"), o.project_rate(p, pd, **rate_kwargs(cam)),
                                       rtol=0, atol=S_DOT_TOL)
            tc = oracle_kwargs(cam)["t_c"]
            assert c.get("depth") == pytest.approx(tc[2] - p[2], rel=1e-15)
            if k % 2:
                c.step(t, h)
                t += h


@pytest.mark.parametrize("delay", [0, 2])
def test_rate_mode_finite_difference(fmu_paths, delay):
    """rate_mode = 1: s' = (s_k - s_{k-1}) / h of the delivered frames (0 at the first frame)."""
    hs = [2e-3] * 15 if delay else list(RNG.uniform(5e-4, 5e-3, size=15))
    with camera(fmu_paths, rate_mode=1, delay_frames=delay) as c:
        t, delivered = 0.0, []
        frames = []
        for k, h in enumerate(hs):
            p = np.array([0.5 + 0.2 * np.sin(20 * t), 0.1 * np.cos(15 * t), 0.4 + 0.1 * t])
            c.set("p", p)
            c.set("p_dot", [9.0, 9.0, 9.0])  # ignored in rate mode 1
            frames.append(o.project(p))
            expect = o.camera_delay_sequence(frames, delay)
            s = c.get("s")
            np.testing.assert_allclose(s, expect[k], rtol=0, atol=S_TOL)
            if k == 0:
                np.testing.assert_array_equal(c.get("s_dot"), 0.0)
            else:
                fd = (expect[k] - expect[k - 1]) / hs[k - 1]
                np.testing.assert_allclose(c.get("s_dot"), fd, rtol=0, atol=fd_tol(hs[k - 1]))
            delivered.append(s)
            c.step(t, h)
            t += h
        assert np.ptp(np.array(delivered)[:, 0]) > 10.0  # the point really moved in the image


@pytest.mark.parametrize("delay", [0, 1, 2, 5])
def test_frame_delay(fmu_paths, delay):
    """With delay N the frame delivered at step k is the projection of the input at max(k - N, 0),
    and s' and in_view belong to the same delivered frame."""
    with camera(fmu_paths, delay_frames=delay, theta=0.3) as c:
        t, h = 0.0, 5e-3
        frames, rates = [], []
        for k in range(20):
            p = np.array([0.55 + 0.25 * np.sin(9 * t), -0.05 + 0.3 * np.cos(7 * t), 0.35 + 0.5 * t])
            pd = np.array([0.25 * 9 * np.cos(9 * t), -0.3 * 7 * np.sin(7 * t), 0.5])
            c.set("p", p)
            c.set("p_dot", pd)
            frames.append(o.project(p, theta=0.3))
            rates.append(o.project_rate(p, pd, theta=0.3))
            np.testing.assert_allclose(c.get("s"), o.camera_delay_sequence(frames, delay)[k],
                                       rtol=0, atol=S_TOL, err_msg=f"step {k}")
            np.testing.assert_allclose(c.get("s_dot"), o.camera_delay_sequence(rates, delay)[k],
                                       rtol=0, atol=S_DOT_TOL, err_msg=f"step {k}")
            c.step(t, h)
            t += h
        # the sequence is not constant, so a wrong delay cannot pass by accident
        assert np.linalg.norm(frames[-1] - frames[-1 - max(delay, 1)]) > 1.0


def test_maximum_delay(fmu_paths):
    """delay_frames = 100 (the declared max) works: frame k - 100 is delivered at step k."""
    with camera(fmu_paths, delay_frames=100) as c:
        frames, t, h = [], 0.0, 1e-3
        for k in range(106):
            p = np.array([0.5 + 0.002 * k, 0.0, 0.4])
            c.set("p", p)
            frames.append(o.project(p))
            if k in (0, 1, 99, 100, 101, 105):
                np.testing.assert_allclose(c.get("s"), o.camera_delay_sequence(frames, 100)[k],
                                           rtol=0, atol=S_TOL, err_msg=f"step {k}")
            c.step(t, h)
            t += h


def test_in_view(fmu_paths):
    """in_view == both marks' projections lie in [0, width) x [0, height) (oracle projection); on the
    unbounded image plane the features are the projection wherever it lies."""
    points = [random_point() for _ in range(10)]
    points += [np.array([0.5, -0.15, 0.4]),          # below the camera: image centre
               np.array([0.71, 0.22, 0.4]),          # s about (150, 100) px: in both images
               np.array([0.5, 1.5, 0.4]),            # far +y: x1 < 0
               np.array([0.5, -1.8, 0.4]),           # far -y: x1 > 640
               np.array([2.0, -0.15, 0.4]),          # far +x: y1 < 0
               np.array([-1.0, -0.15, 0.4])]         # far -x: y1 > 480
    for width, height in [(640, 480), (320, 200)]:
        with camera(fmu_paths, width=width, height=height, field_of_view=1) as c:
            seen = set()
            for p in points:
                c.set("p", p)
                s = o.project(p)
                inside = o.marks_in_image(s, width=width, height=height)
                seen.add(inside)
                assert c.get("in_view") is inside, (p, s)
                np.testing.assert_allclose(c.get("s"), s, rtol=0, atol=S_TOL)  # not clipped
            assert seen == {True, False}


def test_clip(fmu_paths):
    """clip = true clamps x1 to [0, width] and y1 to [0, height]; d_I and in-image points unchanged."""
    points = [np.array([0.5, -0.15, 0.4]), np.array([0.5, 1.5, 0.4]), np.array([0.5, -1.8, 0.4]),
              np.array([2.0, -0.15, 0.4]), np.array([-1.0, -0.15, 0.4]), np.array([2.0, 1.5, 0.3])]
    with camera(fmu_paths, clip=True, field_of_view=1) as c:
        for p in points:
            c.set("p", p)
            s, got = o.project(p), c.get("s")
            assert c.get("in_view") is o.marks_in_image(s)  # of the true point
            assert 0.0 <= got[0] <= 640.0 and 0.0 <= got[1] <= 480.0
            for i, size in ((0, 640.0), (1, 480.0)):
                if s[i] < 0:
                    assert got[i] == 0.0
                elif s[i] > size:
                    # the spec does not fix the border convention: accept size or size - 1 px
                    assert size - 1.0 <= got[i] <= size
                else:
                    assert got[i] == pytest.approx(s[i], abs=S_TOL)
            assert got[2] == pytest.approx(s[2], abs=S_TOL)


# ---------------------------------------------------------------- noise
def noise_run(fmu_paths, n, seed, p=(0.5, -0.1, 0.4), **params):
    with camera(fmu_paths, noise_std=0.5, seed=seed, **params) as c:
        c.set("p", p)
        out, t, h = [], 0.0, 1e-3
        for _ in range(n):
            out.append(c.get("s"))
            np.testing.assert_array_equal(c.get("s_dot"), 0.0)  # exact rate: no noise on s'
            c.step(t, h)
            t += h
        return np.array(out) - o.project(p)


def test_noise_statistics(fmu_paths):
    n = 2000
    e = noise_run(fmu_paths, n, seed=7)
    # 5-sigma bounds for n Gaussian samples of std 0.5: mean 0.5/sqrt(n) = 0.011 px,
    # sample std 0.5/sqrt(2n) = 0.008 px, correlations 1/sqrt(n) = 0.022
    np.testing.assert_array_less(np.abs(e.mean(axis=0)), 5 * 0.5 / np.sqrt(n))
    np.testing.assert_array_less(np.abs(e.std(axis=0, ddof=1) - 0.5), 5 * 0.5 / np.sqrt(2 * n))
    for i in range(3):
        lag1 = np.corrcoef(e[1:, i], e[:-1, i])[0, 1]
        assert abs(lag1) < 5 / np.sqrt(n), (i, lag1)  # frames are independent
    cross = np.corrcoef(e.T)[np.triu_indices(3, 1)]
    np.testing.assert_array_less(np.abs(cross), 5 / np.sqrt(n))  # channels are independent
    # Gaussian, not e.g. uniform: kurtosis 3 with standard error sqrt(24/n) = 0.11 (uniform: 1.8)
    z = (e - e.mean(axis=0)) / e.std(axis=0)
    np.testing.assert_array_less(np.abs((z ** 4).mean(axis=0) - 3.0), 5 * np.sqrt(24 / n))


def test_noise_seed(fmu_paths):
    a, b, c = (noise_run(fmu_paths, 200, seed) for seed in (11, 11, 12))
    np.testing.assert_array_equal(a, b)  # same seed: identical sequence
    assert np.mean(a != c) > 0.99        # different seed: different samples
    assert np.all(a != 0.0)


def test_noise_with_delay(fmu_paths):
    """A delayed noisy frame is the same noisy frame, N steps later."""
    plain = noise_run(fmu_paths, 60, seed=5)
    late = noise_run(fmu_paths, 60, seed=5, delay_frames=3)
    np.testing.assert_allclose(late[3:], plain[:-3], rtol=0, atol=S_TOL)
    np.testing.assert_allclose(late[:4], np.repeat(plain[:1], 4, axis=0), rtol=0, atol=S_TOL)


# ---------------------------------------------------------------- instances
# the unbounded image plane: every point in front is measured, one behind is an error
CAM_A = dict(theta=0.4, alpha=700.0, delay_frames=2, noise_std=0.5, seed=3, field_of_view=1)
CAM_B = dict(theta=-0.2, t_c=(0.3, 0.0, 2.2), delay_frames=0, noise_std=0.5, seed=3, field_of_view=1)


def _interleave(a, b):
    """Step two cameras together; return each one's (delivered - oracle expectation)."""
    res = {id(a): [], id(b): []}
    frames = {id(a): [], id(b): []}
    t, h = 0.0, 2e-3
    for k in range(25):
        for cam, params, p in ((a, CAM_A, [0.5 + 0.01 * k, 0.1, 0.4]), (b, CAM_B, [0.4, -0.2 + 0.01 * k, 0.3])):
            kw = {key: params[key] for key in ("theta", "alpha", "t_c") if key in params}
            cam.set("p", p)
            frames[id(cam)].append(o.project(p, **kw))
            want = o.camera_delay_sequence(frames[id(cam)], params["delay_frames"])[k]
            res[id(cam)].append(cam.get("s") - want)
        a.step(t, h)
        b.step(t, h)
        t += h
    return np.array(res[id(a)]), np.array(res[id(b)])


@pytest.mark.parametrize("shared", [True, False], ids=["one-extraction", "two-extractions"])
def test_two_instances_are_independent(fmu_paths, tmp_path, shared):
    """Two cameras in one process with different parameters each match the oracle (up to their
    noise), and their noise streams equal those of a camera run alone with the same seed."""
    path = fmu_paths["Camera"]
    folder = fmpy.extract(str(path), unzipdir=str(tmp_path / "cam")) if shared else None
    with FMUInstance(path, "camA", CAM_A, unzipdir=folder) as a, \
         FMUInstance(path, "camB", CAM_B, unzipdir=folder) as b:
        ea, eb = _interleave(a, b)
        # noise of each: 25 frames, delay shifts A's stream by 2 frames (first frame held)
        solo = noise_run(fmu_paths, 25, seed=3)
        np.testing.assert_allclose(eb, solo, rtol=0, atol=1e-8)
        np.testing.assert_allclose(ea[2:], solo[:-2], rtol=0, atol=1e-8)
        # errors are reported by, and only by, the instance that has them
        b.set("p", [0.4, 0.0, 3.0])
        with pytest.raises(FMICallException):
            b.get("s")
        assert a.messages == [] and {m.instance for m in b.messages} == {"camB"}
        a.step(a.time, 2e-3)
        assert a.get("s").shape == (3,)


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize("name,value,pattern", [
    ("alpha", 0.0, r"\balpha = 0\b.*> 0"),
    ("alpha", -5.0, r"\balpha = -5\b"),
    ("delay_frames", -1, r"\bdelay_frames = -1\b.*>= 0"),
    ("delay_frames", 101, r"\bdelay_frames = 101\b.*<= 100"),
    ("noise_std", -0.1, r"\bnoise_std = -0\.1"),
    ("d_x", 0.0, r"\bd_x = 0\b"),
    ("width", 0, r"\bwidth = 0\b"),
])
def test_bad_parameter_rejected(any_fmu_paths, name, value, pattern):
    with FMUInstance(any_fmu_paths["Camera"], "camera", initialize=False) as c:
        with pytest.raises(FMICallException) as exc:
            c.set(name, value)
        assert exc.value.status == ERROR
        assert any(re.search(pattern, m) for m in c.texts(ERROR)), c.messages


@pytest.mark.parametrize("z", [2.5, 2.0])
@pytest.mark.parametrize("via", ["get", "step"])
def test_point_behind_camera(any_fmu_paths, z, via):
    """On the unbounded image plane p[3] >= t_c[3] (depth Z <= 0) is an error naming the depth, at get or
    at doStep (with the real field of view it is out of view: tests/test_sensor_faults.py)."""
    with camera(any_fmu_paths, field_of_view=1) as c:
        c.set("p", [0.5, 0.0, z])
        with pytest.raises(FMICallException) as exc:
            c.get("s") if via == "get" else c.step(0.0, 1e-3)
        assert exc.value.status == ERROR
        assert any("depth" in m for m in c.texts(ERROR)), c.messages
        assert c.raw_status("Terminate") in (0, ERROR)  # FMI forbids it after an error: no crash
    # the same point is fine for a camera placed higher
    with camera(any_fmu_paths, t_c=(0.5, -0.15, 3.0)) as c:
        c.set("p", [0.5, 0.0, z])
        np.testing.assert_allclose(c.get("s"), o.project([0.5, 0.0, z], t_c=(0.5, -0.15, 3.0)),
                                   rtol=0, atol=S_TOL)


def test_non_finite_input_rejected(any_fmu_paths):
    with camera(any_fmu_paths) as c:
        with pytest.raises(FMICallException) as exc:
            c.set("p_dot", [0.0, 0.0, float("nan")])
        assert exc.value.status == ERROR
        assert any("p_dot[3]" in m and "nan" in m for m in c.texts(ERROR))
