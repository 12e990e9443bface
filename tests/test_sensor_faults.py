"""The Camera as a sensor (docs/model.md section 2.1): field of view, frame drops, occlusions, outliers,
against the NumPy oracle's independent re-implementation (tests/oracle.py), and their FMU state."""

import os
import struct
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import oracle as o  # noqa: E402
from fmu_driver import ERROR, FMICallException, FMUInstance  # noqa: E402
from test_fmu_state import HEADER, forged, refused, restore, serialized  # noqa: E402

# Features by the same formula in C and NumPy: round-off ~1e-13 px (test_camera.py's reasoning).
S_TOL = 1e-9
H = 5e-3   # s, frame period of the runs below (200 fps)


def path_in_view(n):
    """Tool points (m) that wander inside the image, 1.5-1.7 m below the default camera."""
    k = np.arange(n)
    return np.stack([0.5 + 0.12 * np.sin(0.05 * k), -0.15 + 0.15 * np.cos(0.031 * k), 0.4 + 0.05 * np.sin(0.02 * k)], 1)


def drive(fmu_paths, points, **params):
    """Step a Camera through `points` (one frame each, period H); every frame's outputs as arrays."""
    names = ("s", "s_valid", "in_view", "frame_dropped", "marks_hidden", "outlier", "s_dot")
    out = {n: [] for n in names}
    with FMUInstance(fmu_paths["Camera"], "camera", params) as c:
        for k, p in enumerate(points):
            c.set("p", p)
            for n in names:
                out[n].append(c.get(n))
            c.step(k * H, H)
    return {n: np.array(v) for n, v in out.items()}


def oracle_run(points, **params):
    return o.camera_sensor_run(points, H * np.arange(len(points)), **params)


def assert_same(got, want):
    for key in ("s_valid", "in_view", "frame_dropped", "marks_hidden", "outlier"):
        np.testing.assert_array_equal(got[key].astype(float), want[key].astype(float), err_msg=key)
    np.testing.assert_allclose(got["s"], want["s"], rtol=0, atol=S_TOL)


# ---------------------------------------------------------------- the oracle itself
def test_splitmix64_matches_its_published_first_output():
    """splitmix64 from state 0 gives 0xE220A8397B1DCDAF first (the reference C code's test value)."""
    assert o.splitmix64_uniforms(0, 1)[0] == ((0xE220A8397B1DCDAF >> 11) + 0.5) / 2.0 ** 53


def test_splitmix64_draws_are_uniform_and_independent():
    u = o.splitmix64_uniforms(o.camera_fault_seed(12345), 30000)
    assert 0.0 < u.min() and u.max() < 1.0
    # mean 1/2 and variance 1/12 within 5 standard errors; lag-1 correlation within 5 / sqrt(n)
    assert abs(u.mean() - 0.5) < 5 * np.sqrt(1 / 12 / u.size)
    assert abs(u.var() - 1 / 12) < 5 * np.sqrt(1 / 180 / u.size)
    assert abs(np.corrcoef(u[1:], u[:-1])[0, 1]) < 5 / np.sqrt(u.size)


@pytest.mark.parametrize("p,burst", [(0.01, 1), (0.05, 3), (0.2, 7)])
def test_drop_schedule_loses_the_renewal_fraction(p, burst):
    """Over 2e5 frames the lost fraction is burst p / (1 + (burst - 1) p), and every burst is burst frames
    long unless bursts touch (a new one may start right after one ends)."""
    n = 200_000
    lost = o.drop_schedule(np.random.default_rng(9).uniform(size=n), p, burst)
    f = o.dropped_fraction(p, burst)
    # bursts are renewal cycles: the count of lost frames has a standard deviation below burst sqrt(n f)
    assert abs(lost.mean() - f) < 5 * burst * np.sqrt(f / n)
    edges = np.diff(np.concatenate(([0], lost.astype(int), [0])))
    runs = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
    assert np.all(runs % burst == 0)


def test_second_mark_is_the_projection_of_the_point_d_x_further_along_x():
    rng = np.random.default_rng(4)
    for theta in (0.0, o.THETA, -0.7, 2.5):
        for _ in range(5):
            p = np.array([rng.uniform(0.2, 0.8), rng.uniform(-0.5, 0.3), rng.uniform(0.2, 0.6)])
            np.testing.assert_allclose(o.second_mark(o.project(p, theta), theta),
                                       o.project(p + [o.D_X, 0.0, 0.0], theta)[:2], rtol=0, atol=1e-9)


# ---------------------------------------------------------------- drops and outliers
@pytest.mark.parametrize("seed,p,burst,po,delay", [(1, 0.05, 1, 0.0, 0), (7, 0.03, 4, 0.02, 0),
                                                   (123456, 0.1, 2, 0.05, 2), (0, 0.0, 1, 0.08, 1)])
def test_drop_and_outlier_schedule_is_the_documented_generator(fmu_paths, seed, p, burst, po, delay):
    """Which frames are lost and which are outliers, and the outliers' displacement, frame by frame, equal
    the oracle's NumPy re-implementation of the seeded generator (docs/model.md section 2.1)."""
    points = path_in_view(600)
    params = dict(seed=seed, drop_probability=p, drop_burst=burst, outlier_probability=po, outlier_px=12.0)
    got = drive(fmu_paths, points, delay_frames=delay, **params)
    want = oracle_run(points, delay=delay, **params)
    assert_same(got, want)
    assert got["in_view"].all()
    if p:
        assert got["frame_dropped"].sum() >= 10           # the schedule really was exercised
    if po:
        assert got["outlier"].sum() >= 3


def test_outlier_displaces_the_tool_mark_by_its_magnitude(fmu_paths):
    points = path_in_view(400)
    got = drive(fmu_paths, points, seed=3, outlier_probability=0.1, outlier_px=15.0)
    clean = np.array([o.project(p) for p in points])
    d = got["s"] - clean
    hit = got["outlier"]
    assert hit.sum() > 20
    np.testing.assert_allclose(np.hypot(d[hit, 0], d[hit, 1]), 15.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(d[hit, 2], 0.0, rtol=0, atol=S_TOL)     # d_I is untouched
    np.testing.assert_allclose(d[~hit], 0.0, rtol=0, atol=S_TOL)
    angles = np.arctan2(d[hit, 1], d[hit, 0])
    assert np.ptp(angles) > 4.0                                        # directions spread round the circle


def test_same_seed_same_faults_other_seed_other_faults(fmu_paths):
    points = path_in_view(500)
    params = dict(drop_probability=0.05, drop_burst=2, outlier_probability=0.05, outlier_px=5.0)
    a, b, c = (drive(fmu_paths, points, seed=s, **params) for s in (5, 5, 6))
    np.testing.assert_array_equal(a["s"], b["s"])
    np.testing.assert_array_equal(a["frame_dropped"], b["frame_dropped"])
    assert (a["frame_dropped"] != c["frame_dropped"]).any()


def test_drops_leave_the_noise_stream_and_other_draws_alone(fmu_paths):
    """Faults draw from a stream of their own: measured frames carry the same noise as without faults,
    and changing the outlier probability leaves the drop schedule as it was."""
    points = path_in_view(300)
    plain = drive(fmu_paths, points, seed=11, noise_std=0.5)
    faulty = drive(fmu_paths, points, seed=11, noise_std=0.5, drop_probability=0.1)
    fresh = faulty["s_valid"] > 0.5
    assert 10 < (~fresh).sum() < 100
    np.testing.assert_array_equal(faulty["s"][fresh], plain["s"][fresh])
    more = drive(fmu_paths, points, seed=11, noise_std=0.5, drop_probability=0.1, outlier_probability=0.5,
                 outlier_px=3.0)
    np.testing.assert_array_equal(more["frame_dropped"], faulty["frame_dropped"])


# ---------------------------------------------------------------- holding and flagging
def test_unmeasured_frames_hold_the_last_measured_one_or_flag_their_own(fmu_paths):
    points = path_in_view(300)
    params = dict(seed=2, drop_probability=0.08, drop_burst=3)
    hold = drive(fmu_paths, points, delay_frames=1, **params)
    assert_same(hold, oracle_run(points, delay=1, **params))
    lost = hold["s_valid"] < 0.5
    first = int(np.argmax(~lost))            # before the first measured frame there is nothing to hold
    assert first > 0 and lost.sum() > 20
    for k in np.flatnonzero(lost[first:]) + first:
        j = max(i for i in range(k) if not lost[i])                     # the last measured delivery
        np.testing.assert_array_equal(hold["s"][k], hold["s"][j])
    flag = drive(fmu_paths, points, delay_frames=1, unmeasured=1, **params)
    assert_same(flag, oracle_run(points, delay=1, unmeasured="flag", **params))
    np.testing.assert_array_equal(flag["s_valid"], hold["s_valid"])


def test_difference_rate_of_held_frames_is_zero(fmu_paths):
    """rate_mode = difference: s' = (s_k - s_(k-1)) / h of what was delivered, so 0 while a frame is held."""
    points = path_in_view(200)
    got = drive(fmu_paths, points, seed=2, drop_probability=0.1, drop_burst=2, rate_mode=1)
    fd = np.vstack([np.zeros(3), np.diff(got["s"], axis=0) / H])
    np.testing.assert_allclose(got["s_dot"], fd, rtol=0, atol=1e-12 / H)
    held = np.flatnonzero(got["s_valid"][1:] < 0.5) + 1
    held = held[(got["s_valid"][held - 1] < 0.5) & (held > np.argmax(got["s_valid"]))]   # held twice running
    assert held.size and np.all(got["s_dot"][held] == 0.0)


# ---------------------------------------------------------------- occlusion
def test_occlusion_windows_hide_the_frames_captured_inside_them(fmu_paths):
    points = path_in_view(200)
    windows = dict(occlusion_start=[0.1, 0.5, 0.3, 0.0], occlusion_end=[0.15, 0.52, 0.3, 0.0])  # third: empty
    got = drive(fmu_paths, points, delay_frames=2, **windows)
    want = oracle_run(points, delay=2, occlusion=(windows["occlusion_start"], windows["occlusion_end"]))
    assert_same(got, want)
    # captured at 0.100 ... 0.145 s and 0.500 ... 0.515 s, delivered two frames later
    hidden = np.flatnonzero(got["marks_hidden"])
    np.testing.assert_array_equal(hidden, list(range(22, 32)) + list(range(102, 106)))
    assert not got["in_view"][hidden].any() and (got["s_valid"][hidden] == 0.0).all()


# ---------------------------------------------------------------- field of view
def leaving_path(n=240):
    """Tool points whose image crosses the x1 = 640 border and comes back (x1 up to about 700 px)."""
    k = np.arange(n)
    return np.stack([np.full(n, 0.5), -0.15 - 0.65 * np.sin(np.pi * k / (n - 1)), np.full(n, 0.4)], 1)


def test_a_mark_outside_the_image_is_not_measured(fmu_paths):
    points = leaving_path()
    got = drive(fmu_paths, points)
    want = oracle_run(points)
    assert_same(got, want)
    out = ~got["in_view"]
    assert 20 < out.sum() < 200 and np.array_equal(out, got["s_valid"] < 0.5)
    first = np.argmax(out)
    np.testing.assert_array_equal(got["s"][out], np.repeat(got["s"][first - 1:first], out.sum(), axis=0))
    # unbounded: the article's endless image plane, measured everywhere; in_view still says where
    free = drive(fmu_paths, points, field_of_view=1)
    assert_same(free, oracle_run(points, fov="unbounded"))
    np.testing.assert_array_equal(free["in_view"], got["in_view"])
    assert (free["s_valid"] == 1.0).all()
    np.testing.assert_allclose(free["s"], [o.project(p) for p in points], rtol=0, atol=S_TOL)


def test_in_view_needs_both_marks(fmu_paths):
    """A tool point inside the image whose second mark (d_I further, towards -y1 at theta ~ 0) is not."""
    p = np.array([0.5 + 1.6 * 235.0 / 820.0, -0.15, 0.4])     # y1 about 5 px, second mark about 45 px above
    s = o.project(p, theta=0.0)
    assert 0 <= s[1] < 480 and o.second_mark(s, 0.0)[1] < 0
    got = drive(fmu_paths, [p, p], theta=0.0)
    assert not got["in_view"].any() and (got["s_valid"] == 0.0).all()
    inside = drive(fmu_paths, [p - [0.1, 0, 0]] * 2, theta=0.0)
    assert inside["in_view"].all()


def test_a_point_behind_the_camera_is_out_of_view_not_an_error(fmu_paths):
    points = [np.array([0.5, -0.1, 0.4]), np.array([0.5, -0.1, 2.3]), np.array([0.5, -0.1, 0.4])]
    got = drive(fmu_paths, points)
    assert list(got["in_view"]) == [True, False, True] and list(got["s_valid"]) == [1.0, 0.0, 1.0]
    np.testing.assert_array_equal(got["s"][1], got["s"][0])
    with pytest.raises(FMICallException):
        drive(fmu_paths, points, field_of_view=1)


# ---------------------------------------------------------------- FMU state
def _camera_at(fmu_paths, n, **params):
    c = FMUInstance(fmu_paths["Camera"], "camera", params)
    for k, p in enumerate(path_in_view(n)):
        c.set("p", p)
        c.step(k * H, H)
    return c


def test_state_round_trip_replays_drops_bursts_and_held_frames(any_fmu_paths):
    """A state taken inside a drop burst restores the generators, the burst counter and the held frame."""
    params = dict(seed=4, drop_probability=0.2, drop_burst=5, outlier_probability=0.1, outlier_px=4.0,
                  delay_frames=2, noise_std=0.3)
    later = path_in_view(80)[40:]
    with _camera_at(any_fmu_paths, 40, **params) as c:
        data = serialized(c)
        runs = []
        for _ in range(2):
            seen = []
            for k, p in enumerate(later):
                c.set("p", p)
                seen.append(np.concatenate([c.get("s"), [c.get("s_valid"), c.get("frame_dropped")]]))
                c.step((40 + k) * H, H)
            runs.append(np.array(seen))
            restore(c, data)
        np.testing.assert_array_equal(runs[0], runs[1])
        assert 0 < (runs[0][:, 3] == 0).sum() < len(later)


def _offsets(fmu_paths):
    """Byte offsets in a serialized Camera state of `steps` (found as in test_fmu_state) and, from the
    layout of components/camera/config.h (all 8-byte fields, a Frame = 7 doubles' room), the fields after it."""
    with _camera_at(fmu_paths, 3) as a, _camera_at(fmu_paths, 4) as b:
        sa, sb = serialized(a), serialized(b)
    at = next(i for i in range(HEADER, len(sa) - 8, 8)
              if struct.unpack_from("<q", sa, i)[0] == 3 and struct.unpack_from("<q", sb, i)[0] == 4)
    frame = 56
    line = at - frame * 101
    return dict(steps=at, fault_u=at + 8 + 24 + 8 + 8 + 8, drop_left=at + 8 + 24 + 8 + 8 + 8 + 24,
                line_status=line + 48)


@pytest.mark.parametrize("field,value,fmt,text", [
    ("drop_left", 5, "<i", "drop_left = 5 frames left in the burst"),
    ("drop_left", -1, "<i", "drop_left = -1"),
    ("fault_u", 1.0, "<d", "fault draw 0 = 1"),
    ("fault_u", float("nan"), "<d", "fault draw 0 = nan"),
    ("line_status", 16, "<i", "has status 16"),
])
def test_forged_sensor_state_refused(any_fmu_paths, field, value, fmt, text):
    offsets = _offsets(any_fmu_paths)
    with _camera_at(any_fmu_paths, 3, drop_burst=5) as c:
        data = serialized(c)
        assert struct.unpack_from("<i", data, offsets["line_status"])[0] in range(16)
        assert 0.0 < struct.unpack_from("<d", data, offsets["fault_u"])[0] < 1.0
        refused(c, forged(data, offsets[field], value, fmt), text)
        c.set("p", [0.5, -0.1, 0.4])
        assert c.get("s").shape == (3,)                                  # still usable


@pytest.mark.parametrize("name,value", [("drop_probability", 1.5), ("drop_probability", -0.1), ("drop_burst", 0),
                                        ("outlier_probability", 2.0), ("outlier_px", -1.0), ("field_of_view", 2),
                                        ("unmeasured", -1), ("occlusion_start[2]", -3.0)])
def test_bad_sensor_parameter_rejected(any_fmu_paths, name, value):
    with FMUInstance(any_fmu_paths["Camera"], "camera", initialize=False) as c:
        with pytest.raises(FMICallException) as exc:
            c.set(name, value)
        assert exc.value.status == ERROR
        assert any(name in m and "range" in m or name in m for m in c.texts(ERROR)), c.messages


# ---------------------------------------------------------------- the shipped runs
def test_realistic_faults_loses_the_frames_its_seed_schedules(paper_logs):
    """In the shipped run the camera's lost frames and outliers are the oracle's schedule for the seed
    the log recorded, one frame late (its delay), about 1 % of the frames lost."""
    log = paper_logs["realistic-faults"].log
    params = log.parameters("camera")
    ch = log.channel("camera")
    n = len(ch)
    u = o.fault_draws(params["seed"], n)
    lost = o.drop_schedule(u[:, 0], params["drop_probability"], params["drop_burst"])
    delayed = lambda a: a[np.maximum(np.arange(n) - int(params["delay_frames"]), 0)]  # noqa: E731
    np.testing.assert_array_equal(ch.array("frame_dropped") > 0.5, delayed(lost))
    assert abs(lost.mean() - o.dropped_fraction(0.005, 2)) < 0.005
    hidden = ch.array("marks_hidden") > 0.5
    outliers = ch.array("outlier") > 0.5
    candidates = delayed((u[:, 1] < params["outlier_probability"]) & ~lost)
    # an outlier needs a measured frame: not lost (above), not hidden, in view (the run never leaves it)
    np.testing.assert_array_equal(outliers, candidates & ~hidden)
    assert outliers.sum() >= 5 and (ch.array("in_view") > 0.5).sum() == n - hidden.sum()


def test_fov_exits_are_where_the_oracle_sees_a_mark_outside(paper_logs):
    """positioning-dynamic: the rule's time out of view = the samples at which the oracle's projection of
    the logged tool point puts a mark outside the 640 x 480 image (its cameras measure noise-free)."""
    from cosim.analysis.checks.sensor import check_fov_exits
    log = paper_logs["positioning-dynamic"].log
    x = log.channel("plant").array("x")
    outside = np.array([not o.marks_in_image(o.project(p)) for p in x])
    result = check_fov_exits(log, {"max_fraction": 1.0}, {})
    camera = next(m for m in result.measurements if m.name.startswith("camera:"))
    assert camera.name == "camera: 0.941 s in 2 exits, first at 0.327 s" and camera.unit == "x run"
    # within two 1 ms samples of the oracle's count, over the 60 s run
    assert camera.value == pytest.approx(outside.sum() * 1e-3 / 60.0, abs=2e-3 / 60.0)
    assert camera.holds and "0.327-0.959 s" in result.detail and "2.059-2.368 s" in result.detail
