"""The Foxglove topics: Foxglove's own protobuf schemas, transforms against the plant, the rendered image against the
camera's features, counts read by the official TypeScript reader, the layout, the on/off switches."""

import base64
import io
import json
import math
import os
import re
import shutil
import struct
import subprocess
import zlib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import oracle
from cosim.record.reader import read_run_log
from cosim.record.image import ImageEncoder
from cosim.cli import main as cli_main
from pngfile import png_chunks
from cosim.geometry import CameraModel, quat_from_matrix
from cosim.run import RunOptions, run_scenario
from cosim.errors import ScenarioError
from cosim.system.scenario import load_scenario
from logread import as_dict, counted_messages, descriptor_files, outcome_record, read_log
from mcap.reader import make_reader

REPO = Path(__file__).resolve().parent.parent
NODE_DIR = REPO / "tests" / "node"
FOXGLOVE_TOPICS = {"/tf": "foxglove.FrameTransforms", "/scene": "foxglove.SceneUpdate",
                   "/camera/image": "foxglove.CompressedImage", "/camera/annotations": "foxglove.ImageAnnotations",
                   "/camera/calibration": "foxglove.CameraCalibration"}
# a 200 fps camera that lags one frame and adds pixel noise, a 1 ms plant: the image must show what the
# camera reports, not the truth, and each topic keeps its own instance's rate
SCENARIO = "realistic-200fps"
CAMERA_SETTINGS = ["camera.noise_std=0.5", "log.image_step=0.005", "log.scene_step=0.05", "stop_time=0.3"]


def _run(tmp_path, name, overrides, fmu_dir):
    scenario = load_scenario(SCENARIO, overrides, fmu_dir=fmu_dir)
    summary = run_scenario(scenario, RunOptions(output=tmp_path / f"{name}.mcap"))
    assert summary.outcome == "complete"
    return scenario, read_log(summary.log_path)


@pytest.fixture(scope="module")
def logs(fmu_dir, tmp_path_factory):
    """The same short run twice with the Foxglove topics, once without them."""
    out = tmp_path_factory.mktemp("foxglove")
    scenario, log = _run(out, "a", CAMERA_SETTINGS, fmu_dir)
    _, again = _run(out, "b", CAMERA_SETTINGS, fmu_dir)
    _, plain = _run(out, "plain", CAMERA_SETTINGS + ["log.foxglove=false"], fmu_dir)
    return {"scenario": scenario, "log": log, "again": again, "plain": plain, "path": out / "a.mcap"}


def _by_time(log, topic):
    return {t: m for t, m in log["messages"][topic]}


def _params(log, instance):
    return json.loads(log["metadata"]["parameters"][instance])


# -- schemas ------------------------------------------------------------------------------------

def _sdk_class(name: str):
    """Foxglove's message class of `name`, made from foxglove-sdk's own descriptor set (its
    ``get_schema()``), independently of the package's."""
    from google.protobuf import descriptor_pool, message_factory
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_files(_sdk_schema(name).data).values():
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def _sdk_schema(name: str):
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import foxglove.messages
    return getattr(foxglove.messages, name.split(".")[1]).get_schema()


def test_foxglove_topics_carry_foxglove_sdk_s_descriptors(logs):
    """Each Foxglove topic is a protobuf channel whose schema record holds the message types foxglove-sdk
    ships, every file they import included (google/protobuf/timestamp.proto), dependencies first."""
    with open(logs["path"], "rb") as f:
        summary = make_reader(f).get_summary()
    channels = {c.topic: c for c in summary.channels.values()}
    for topic, name in FOXGLOVE_TOPICS.items():
        channel, schema = channels[topic], summary.schemas[channels[topic].schema_id]
        assert (channel.message_encoding, schema.encoding, schema.name) == ("protobuf", "protobuf", name)
        sdk = _sdk_schema(name)
        assert (sdk.name, sdk.encoding) == (name, "protobuf")
        mine, theirs = descriptor_files(schema.data), descriptor_files(sdk.data)
        assert mine == theirs, topic
        assert "google/protobuf/timestamp.proto" in mine
        seen = set()
        for f in mine.values():
            assert set(f.dependency) <= seen, f.name
            seen.add(f.name)


def _unset_submessages(message, where="") -> list[str]:
    """The singular message fields left unset anywhere in a decoded protobuf message (Foxglove's
    schemas require them: a timestamp, a pose, a colour)."""
    out = []
    for fd in message.DESCRIPTOR.fields:
        if fd.message_type is None:
            continue
        if fd.label == fd.LABEL_REPEATED if not hasattr(fd, "is_repeated") else fd.is_repeated:
            for k, item in enumerate(getattr(message, fd.name)):
                out += _unset_submessages(item, f"{where}.{fd.name}[{k}]")
        elif not message.HasField(fd.name):
            out.append(f"{where}.{fd.name}")
        else:
            out += _unset_submessages(getattr(message, fd.name), f"{where}.{fd.name}")
    return out


@pytest.mark.parametrize("topic", list(FOXGLOVE_TOPICS))
def test_messages_decode_with_the_official_types_and_set_every_part(logs, topic):
    """Every message parses with foxglove-sdk's type, has no field that type lacks, and sets every
    sub-message at every level; the same values as the file's own descriptors give."""
    from google.protobuf.unknown_fields import UnknownFieldSet
    cls = _sdk_class(FOXGLOVE_TOPICS[topic])
    raws = [d for tp, _, d in logs["log"]["raw"] if tp == topic]
    assert raws
    for raw, (_, decoded) in zip(raws, logs["log"]["messages"][topic]):
        message = cls.FromString(raw)
        assert not len(UnknownFieldSet(message)), topic
        assert _unset_submessages(message) == [], topic
        assert as_dict(message) == decoded


def test_every_kind_of_scene_primitive_is_drawn(logs):
    scene = logs["log"]["messages"]["/scene"][-1][1]
    kinds = set()
    for entity in scene["entities"]:
        kinds |= {k for k in ("cubes", "spheres", "cylinders", "lines") if entity[k]}
        assert entity["frame_locked"] and entity["lifetime"] == {"seconds": 0, "nanos": 0}
    assert kinds == {"cubes", "spheres", "cylinders", "lines"}
    ids = {e["id"] for e in scene["entities"]}
    assert {"robot/link1", "robot/link2", "robot/tool", "camera", "target", "desired_path"} <= ids


def test_timestamps_are_the_log_times(logs):
    """Every Foxglove timestamp inside a message is its log time (simulation time, ns)."""
    def stamps(value):
        if isinstance(value, dict):
            if set(value) == {"seconds", "nanos"}:
                yield value["seconds"] * 1_000_000_000 + value["nanos"]
            else:
                for k, v in value.items():
                    if k != "lifetime":
                        yield from stamps(v)
        elif isinstance(value, list):
            for v in value:
                yield from stamps(v)
    for topic in FOXGLOVE_TOPICS:
        for t, msg in logs["log"]["messages"][topic][::7]:
            found = set(stamps(msg))
            assert found == {t}, (topic, t, found)


def _frame(msg) -> np.ndarray:
    """The pixels of a /camera/image message, decoded by Pillow (height x width uint8)."""
    image = Image.open(io.BytesIO(msg["data"]))
    assert (image.format, image.mode) == ("PNG", "L")
    return np.array(image)


def test_image_data_is_a_640x480_grey_png(logs):
    for _, msg in logs["log"]["messages"]["/camera/image"][::10]:
        assert msg["format"] == "png" and msg["frame_id"] == "camera"
        assert _frame(msg).shape == (480, 640)
        data = msg["data"]
        # not 307 kB of raw pixels: the background's rows deflated, the rows under the marks stored
        assert len(data) < 100_000
        zlib.decompress(data[33 + 8:-12 - 4])                         # the IDAT's zlib stream: its Adler-32 holds


# -- counts and metadata ------------------------------------------------------------------------

def test_foxglove_metadata_predicts_the_counts_and_times(logs):
    log, system = logs["log"], logs["scenario"].system
    record = log["metadata"]["foxglove"]
    outcome_counts = json.loads(log["metadata"]["outcome"]["message_counts"])
    for topic in list(FOXGLOVE_TOPICS) + ["/cosim/image_error"]:
        info = json.loads(record[topic])
        assert info["schema"] == FOXGLOVE_TOPICS.get(topic, "scara_cosim.ImageError")
        times = [t for t, _ in log["messages"][topic]]
        assert len(times) == info["expected_count"] == log["counts"][topic] == outcome_counts[topic], topic
        assert times == [system.start_ns + k * info["step_ns"] for k in range(len(times))], topic
    assert json.loads(record["/scene"])["step_ns"] == 50_000_000
    assert "camera.s" in record["image_source"]


def test_per_instance_channels_are_unchanged_by_the_foxglove_topics(logs):
    on, off = logs["log"], logs["plain"]
    assert not set(FOXGLOVE_TOPICS) & set(off["counts"])
    assert "foxglove" not in off["metadata"]
    for topic in off["counts"]:
        if topic != "/cosim/status":
            raw_on = [(t, d) for tp, t, d in on["raw"] if tp == topic]
            raw_off = [(t, d) for tp, t, d in off["raw"] if tp == topic]
            assert raw_on == raw_off, topic
    assert on["schemas"]["/plant"] == off["schemas"]["/plant"]


def test_foxglove_topics_are_deterministic(logs):
    for topic in FOXGLOVE_TOPICS:
        a = [(t, d) for tp, t, d in logs["log"]["raw"] if tp == topic]
        b = [(t, d) for tp, t, d in logs["again"]["raw"] if tp == topic]
        assert a == b, topic


def test_image_is_on_by_default_at_50_fps_and_the_flag_turns_it_off(fmu_dir, tmp_path):
    counts = {}
    for name, flags in (("default", []), ("no-image", ["--no-image"]), ("image", ["--set", "log.image_step=0.01"]),
                        ("full", ["--no-image", "--set", "log.display_step=0.001"])):
        out = tmp_path / f"{name}.mcap"
        assert cli_main(["run", "positioning-kinematic", "--set", "stop_time=0.05", "--quiet", "--out", str(out),
                         "--fmu-dir", str(fmu_dir)] + flags) == 0
        log = read_log(out)
        counts[name] = log["counts"]
        assert log["points"]["/plant"] == 51
    assert "/camera/image" not in counts["no-image"] and "/camera/annotations" not in counts["no-image"]
    # the display topics at 50 Hz by default (t = 0, 20, 40 ms), every step when asked for
    assert counts["full"]["/tf"] == counts["full"]["/cosim/image_error"] == 51
    assert counts["no-image"]["/plant"] == 3 and counts["full"]["/plant"] == 51    # blocks of a display step
    assert counts["no-image"]["/tf"] == counts["no-image"]["/cosim/image_error"] == 3
    assert counts["no-image"]["/scene"] == 1
    # by default every 20 ms (every 20th of the 1 ms camera's frames): t = 0, 20, 40 ms
    assert counts["default"]["/camera/image"] == counts["default"]["/camera/annotations"] == 3
    # every 10th: t = 0, 10, ..., 50 ms
    assert counts["image"]["/camera/image"] == counts["image"]["/camera/annotations"] == 6
    for name in ("default", "image"):
        assert {t: n for t, n in counts[name].items() if not t.startswith("/camera/")} == \
            {t: n for t, n in counts["no-image"].items() if not t.startswith("/camera/")}


def test_an_image_encoder_failing_mid_run_fails_the_run_and_the_log_still_closes(fmu_dir, tmp_path, monkeypatch):
    """The PNGs are made in the log's thread: an error there (here a MemoryError at the third batch)
    fails the run with that error; the log is finished as .partial, and what it says it holds
    (the outcome's counts) is what it holds: the frames never made are in neither."""
    batches = []
    pngs = ImageEncoder.pngs

    def failing(self, frames):
        batches.append(len(frames))
        if len(batches) == 3:
            raise MemoryError("no memory for the frames (test)")
        return pngs(self, frames)
    monkeypatch.setattr(ImageEncoder, "pngs", failing)
    out = tmp_path / "img.mcap"
    scenario = load_scenario("tracking-compensated", ["stop_time=2"], fmu_dir=fmu_dir)
    summary = run_scenario(scenario, RunOptions(output=out))
    assert summary.outcome == "failed" and "MemoryError: no memory for the frames (test)" in summary.result.error
    partial = tmp_path / "img.mcap.partial"
    assert summary.log_path == partial and not out.exists()
    outcome = outcome_record(partial)
    claimed = {t: n for t, n in json.loads(outcome["message_counts"]).items() if n}
    assert claimed == counted_messages(partial)
    assert 0 < claimed["/camera/image"] < claimed["/camera/annotations"]


def test_bad_log_settings_are_one_line_errors(fmu_dir, capsys):
    for setting, reason in (("log.display_step=0.0015", "not a multiple of plant's step"),
                            ("log.scene_step=-1", "must be positive"),
                            ("log.image_step=0.0025", "not a multiple of target_camera.s step"),
                            ("log.image=yes please", "expected a bool"),
                            ("log.colour=1", "unknown key")):
        with pytest.raises(ScenarioError, match=reason):
            load_scenario("tracking-compensated", [setting], fmu_dir=fmu_dir)
    assert cli_main(["run", "tracking-compensated", "--set", "log.display_step=0.0015",
                     "--fmu-dir", str(fmu_dir)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "log.display_step" in err[0]


# -- geometry ---------------------------------------------------------------------------------------

def _rotation(q):
    """Rotation matrix of a unit quaternion given as a Foxglove {x, y, z, w} dict."""
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _pose_in_world(transforms, frame):
    """(R, t) of `frame` in world, composing the parent chain of one FrameTransforms message."""
    by_child = {tf["child_frame_id"]: tf for tf in transforms}
    rot, trans = np.eye(3), np.zeros(3)
    while frame != "world":
        tf = by_child[frame]
        r, t = _rotation(tf["rotation"]), np.array([tf["translation"][k] for k in "xyz"])
        rot, trans = r @ rot, r @ trans + t
        frame = tf["parent_frame_id"]
    return rot, trans


def test_transforms_reproduce_the_tool_position_of_the_plant(logs):
    log = logs["log"]
    plant, tf = _by_time(log, "/plant"), _by_time(log, "/tf")
    times = sorted(tf)
    # every 20 ms of the plant's points (the display step's default)
    assert times == [t for t in sorted(plant) if (t - times[0]) % 20_000_000 == 0] and len(times) > 10
    for t in times[:: len(times) // 6] + [times[-1]]:
        rot, tool = _pose_in_world(tf[t]["transforms"], "tool")
        np.testing.assert_allclose(tool, plant[t]["x"], rtol=0, atol=1e-9)
        # the tool frame keeps the base's orientation, so the second mark is d_x along world x
        np.testing.assert_allclose(rot, np.eye(3), atol=1e-12)
        _, target = _pose_in_world(tf[t]["transforms"], "target")
        np.testing.assert_allclose(target, _by_time(log, "/target")[t]["x_d"], rtol=0, atol=1e-12)


def test_camera_frame_and_calibration_project_the_tool_like_the_spec(logs):
    """The true tool point through /tf's camera pose and /camera/calibration's K lands where the
    oracle's camera model (docs/model.md section 2, theta included) puts it."""
    log = logs["log"]
    cam = _params(log, "camera")
    calib = log["messages"]["/camera/calibration"][0][1]
    k = np.array(calib["K"]).reshape(3, 3)
    plant, tf = _by_time(log, "/plant"), _by_time(log, "/tf")
    for t in sorted(tf)[::40]:
        rot, origin = _pose_in_world(tf[t]["transforms"], "camera")
        x = np.array(plant[t]["x"])
        p_cam = rot.T @ (x - origin)
        u, v, w = k @ p_cam
        expected = oracle.project(x, theta=cam["theta"], alpha=cam["alpha"], o=(cam["o[1]"], cam["o[2]"]),
                                  t_c=(cam["t_c[1]"], cam["t_c[2]"], cam["t_c[3]"]), d_x=cam["d_x"])
        np.testing.assert_allclose([u / w, v / w], expected[:2], rtol=0, atol=1e-8)


@pytest.mark.parametrize("angle", [0.0, 0.3, -2.0, math.pi - 1e-9, math.pi])
def test_quaternions_round_trip(angle):
    """quat_from_matrix against the quaternion-to-matrix formula, for a z turn and the camera's
    near-180-degree rotation (the hard case for the trace formula)."""
    c, s = math.cos(angle), math.sin(angle)
    for r in (np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
              np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ oracle.R_IDEAL.T):
        x, y, z, w = quat_from_matrix(r)
        assert abs(x * x + y * y + z * z + w * w - 1) < 1e-12
        np.testing.assert_allclose(_rotation({"x": x, "y": y, "z": z, "w": w}), r, atol=1e-12)


def test_second_mark_matches_projecting_the_second_point():
    cam = CameraModel(theta=oracle.THETA, alpha=oracle.ALPHA, o=oracle.O, t_c=oracle.T_C, d_x=oracle.D_X,
                      width=640, height=480)
    for p in ([0.63, 0.22, 0.35], [0.31, -0.61, 0.45], [0.54, -0.046, 0.423]):
        s = oracle.project(np.array(p))
        np.testing.assert_allclose(cam.second_mark(s), oracle.project(np.array(p) + [oracle.D_X, 0, 0])[:2],
                                   atol=1e-9)


# -- the rendered image -----------------------------------------------------------------------------

def _centroid(img, x, y, threshold, reach=9):
    """Intensity centroid (px, image coordinates) of the pixels above `threshold` within `reach` px of
    (x, y), and their summed weight."""
    x0, x1 = max(int(x - reach), 0), min(int(x + reach) + 1, img.shape[1])
    y0, y1 = max(int(y - reach), 0), min(int(y + reach) + 1, img.shape[0])
    w = np.clip(img[y0:y1, x0:x1].astype(float) - threshold, 0, None)
    cols, rows = np.meshgrid(np.arange(x0, x1) + 0.5, np.arange(y0, y1) + 0.5)
    return (float((w * cols).sum() / w.sum()), float((w * rows).sum() / w.sum())), float(w.sum())


def test_image_shows_the_tool_marks_where_the_camera_reports_them(logs):
    log = logs["log"]
    theta = _params(log, "camera")["theta"]
    camera, plant = _by_time(log, "/camera"), _by_time(log, "/plant")
    images = log["messages"]["/camera/image"]
    checked = 0
    assert len(images) == 61 and len(_by_time(log, "/plant")) == 301
    for t, msg in images[2::6]:
        img = _frame(msg)
        x1, y1, d_i = camera[t]["s"]
        marks = [(x1, y1), (x1 + d_i * math.sin(theta), y1 - d_i * math.cos(theta))]
        for mx, my in marks:
            if not (10 < mx < 630 and 10 < my < 470):
                continue
            (cx, cy), weight = _centroid(img, mx, my, threshold=128)
            assert math.hypot(cx - mx, cy - my) < 1.0, (t, (cx, cy), (mx, my))
            assert weight > 0.5 * math.pi * 5 ** 2 * 127          # a whole disc, not a fringe
            checked += 1
        # the image is the delayed, noisy report: the true projection of x is elsewhere
        truth = oracle.project(np.array(plant[t]["x"]))
        assert math.hypot(truth[0] - x1, truth[1] - y1) > 1e-3
    assert checked >= 10


def test_image_shows_the_target_marks(logs):
    log = logs["log"]
    camera, target_camera = _by_time(log, "/camera"), _by_time(log, "/target_camera")
    # early frames: the tool is still > 20 px from the target, so a ring (radius 9 px) and a disc
    # (5.5 px) do not touch
    for t, msg in log["messages"]["/camera/image"][:8:2]:
        img = _frame(msg)
        x1, y1, _ = target_camera[t]["s"]
        assert math.hypot(x1 - camera[t]["s"][0], y1 - camera[t]["s"][1]) > 20
        (cx, cy), _ = _centroid(img, x1, y1, threshold=45, reach=11)
        assert math.hypot(cx - x1, cy - y1) < 1.0


def test_annotations_carry_the_reported_features_and_the_error(logs):
    log = logs["log"]
    camera, target_camera = _by_time(log, "/camera"), _by_time(log, "/target_camera")
    for t, msg in log["messages"]["/camera/annotations"][::50]:
        measured, vectors = msg["points"]
        desired = msg["circles"]
        assert measured["points"][0] == {"x": camera[t]["s"][0], "y": camera[t]["s"][1]}
        assert desired[0]["position"] == {"x": target_camera[t]["s"][0], "y": target_camera[t]["s"][1]}
        # the desired marks are rings wider than the measured dots: a dot inside stays visible
        assert len(desired) == 2 and all(c["diameter"] > 2 * measured["thickness"] for c in desired)
        assert all(c["fill_color"]["a"] == 0 for c in desired)
        assert vectors["type"] == 4 and vectors["points"][:2] == [desired[0]["position"], measured["points"][0]]
        norm = float(np.linalg.norm(np.subtract(camera[t]["s"], target_camera[t]["s"])))
        assert msg["texts"][0]["text"] == f"|e| = {norm:.2f} px"
    vc = _by_time(log, "/visual_controller")
    for t, msg in log["messages"]["/cosim/image_error"][::40]:
        assert msg["norm"] == pytest.approx(float(np.linalg.norm(vc[t]["e"])), rel=1e-12)




def test_the_png_of_a_frame_is_the_frame_it_renders():
    """Compressing only the rows under the marks (and correcting the background's Adler-32) gives a
    PNG whose pixels are the whole frame's, also for marks at and beyond the borders, overlapping,
    on one row, and for odd sizes; its checksums hold and Pillow reads it."""
    rng = np.random.default_rng(7)
    for width, height in ((640, 480), (641, 479), (7, 5), (1, 1)):
        enc = ImageEncoder(width, height)
        cases = [([(100.3, 200.7), (3.2, 1.1)], [(101.0, 205.0), (width - 0.5, height - 0.2)]),
                 ([(-2.0, -2.0), (width + 1.0, height - 1.0)], [(width / 2, height / 2)]), ([], []),
                 ([(width / 3, height / 2), (width / 3 + 4, height / 2)], [(width / 3 + 2, height / 2 + 1)])]
        cases += [([tuple(rng.uniform(-10, [width + 10, height + 10])) for _ in range(2)],
                   [tuple(rng.uniform(-10, [width + 10, height + 10])) for _ in range(2)]) for _ in range(20)]
        for tool, target in cases:
            data = enc.png(tool, target)
            chunks = png_chunks(data)
            assert [kind for kind, _ in chunks] == [b"IHDR", b"IDAT", b"IEND"]
            assert chunks[0][1] == struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)   # 8-bit grey
            raw = zlib.decompress(chunks[1][1])          # checks the stream's Adler-32
            scanlines = np.frombuffer(raw, dtype=np.uint8).reshape(height, width + 1)
            frame = enc.render(tool, target)
            assert (scanlines[:, 0] == 0).all() and (scanlines[:, 1:] == frame).all()
            assert (np.array(Image.open(io.BytesIO(data))) == frame).all()
        assert (enc.render([], []) == enc.render([], [])).all()


# -- the official TypeScript reader ---------------------------------------------------------------

def _node():
    """The node executable and installed reader, or a skip/fail: fail when CI requires them."""
    node = shutil.which("node")
    ready = node and (NODE_DIR / "node_modules" / "@mcap" / "core").is_dir()
    if not ready:
        message = ("node and tests/node/node_modules are needed (cd tests/node && npm ci); "
                   f"node: {node or 'missing'}")
        if os.environ.get("SCARA_COSIM_CI"):
            pytest.fail(message)
        pytest.skip(message)
    return node


def test_official_typescript_reader_counts_match_the_python_reader(logs):
    node = _node()
    out = subprocess.run([node, str(NODE_DIR / "read_counts.mjs"), str(logs["path"])], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    python_counts = {}
    for topic, _, _ in logs["log"]["raw"]:
        python_counts[topic] = python_counts.get(topic, 0) + 1
    assert report["topics"] == python_counts
    assert report["statistics"] == logs["log"]["counts"]
    assert set(FOXGLOVE_TOPICS) <= set(report["topics"])
    assert report["metadata"] == list(logs["log"]["metadata"])


def test_official_typescript_reader_decodes_the_instance_channels_to_the_python_readers_values(logs):
    """@mcap/core with protobufjs, from the descriptors in the file, gives every field of every
    instance block message exactly what the package's reader gives of its points, put end to end
    (JSON numbers round-trip doubles; JSON writes JavaScript's -0 as 0, so zeros are compared by
    value)."""
    node = _node()
    topics = ["/plant", "/camera", "/target_camera", "/visual_controller", "/compensator"]
    out = subprocess.run([node, str(NODE_DIR / "read_values.mjs"), str(logs["path"]), *topics], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    decoded = json.loads(out.stdout)
    log = read_run_log(logs["path"])
    for topic in topics:
        ch = log.channels[topic]
        assert set(decoded[topic]) == set(ch.schema["properties"]) - {"t"} | {"t_ns"}, topic
        t_ns = np.concatenate([np.array(v, dtype=np.int64) for v in decoded[topic]["t_ns"]])
        assert np.array_equal(t_ns / 1e9, ch.array("t")) and np.array_equal(t_ns, ch.times_ns), topic
        for name, per_message in decoded[topic].items():
            if name != "t_ns":
                want = ch.array(name)
                got = np.concatenate([np.array(v, dtype=float) for v in per_message])
                assert got.size == want.size and np.array_equal(got.reshape(want.shape), want), (topic, name)


def _json_form(value):
    """A decoded protobuf value as protobufjs's toObject writes it in JSON: bytes as base64."""
    if isinstance(value, dict):
        return {k: _json_form(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_form(v) for v in value]
    if isinstance(value, bytes):
        return base64.b64encode(value).decode()
    return value


def test_official_typescript_reader_decodes_every_display_topic_to_the_python_readers_values(logs):
    """@mcap/core with protobufjs decodes the Foxglove topics and the plot topics from the descriptors
    in the file to exactly what mcap-protobuf-support gives (every field, nested, defaults included)."""
    node = _node()
    topics = list(FOXGLOVE_TOPICS) + ["/cosim/image_error", "/cosim/estimates"]
    out = subprocess.run([node, str(NODE_DIR / "read_values.mjs"), str(logs["path"]), *topics], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    decoded = json.loads(out.stdout)
    for topic in topics:
        messages = [_json_form(m) for _, m in logs["log"]["messages"][topic]]
        assert messages, topic
        assert set(decoded[topic]) == set(messages[0]), topic
        for name, values in decoded[topic].items():
            assert values == [m[name] for m in messages], (topic, name)


def test_typescript_reader_rejects_a_damaged_file(logs, tmp_path):
    node = _node()
    data = bytearray(logs["path"].read_bytes())
    data[len(data) // 2: len(data) // 2 + 64] = bytes(64)     # zero a run in the middle of the chunks
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(data)
    out = subprocess.run([node, str(NODE_DIR / "read_counts.mjs"), str(bad)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 1 and "read_counts:" in out.stderr


# -- the layout -------------------------------------------------------------------------------------

def _panels(node):
    return [node] if isinstance(node, str) else _panels(node["first"]) + _panels(node["second"])


def test_layout_panels_refer_to_logged_topics_and_fields(logs):
    layout = json.loads((resources.files("cosim.record") / "layout.json").read_text())
    log = logs["log"]
    panels = _panels(layout["layout"])
    assert sorted(panels) == sorted(layout["configById"])
    kinds = {p.split("!")[0] for p in panels}
    assert kinds == {"3D", "Image", "Plot", "RawMessages"}
    paths = []
    for pid, cfg in layout["configById"].items():
        if pid.startswith("Plot!"):
            paths += [p["value"] for p in cfg["paths"]]
        elif pid.startswith("Image!"):
            mode = cfg["imageMode"]
            assert mode["imageTopic"] in log["counts"] and mode["calibrationTopic"] in log["counts"]
            assert all(topic in log["counts"] for topic in mode["annotations"])
        elif pid.startswith("RawMessages!"):
            assert cfg["topicPath"] == "/cosim/status"
        elif pid.startswith("3D!"):
            assert all(topic in log["counts"] for topic in cfg["topics"])
    for path in paths:
        m = re.fullmatch(r"(/[\w/]+)\.(\w+)(?:\[(\d+)\])?", path)
        assert m, path
        topic, field, index = m.groups()
        value = log["messages"][topic][0][1][field]     # as decoded: JSON, or protobuf with every field
        if index is not None:
            assert isinstance(value, list) and int(index) < len(value), path
        else:
            assert isinstance(value, float), path
    # what the layout plots: display-rate topics only (no 1 kHz channel), estimates beside their truth
    for wanted in ("/cosim/image_error.norm", "/cosim/estimates.theta_hat", "/cosim/estimates.theta",
                   "/cosim/estimates.alpha_hat", "/cosim/estimates.alpha", "/cosim/estimates.X_ratio[5]",
                   "/cosim/estimates.q_dot_err[2]"):
        assert wanted in paths
    assert all(p.startswith("/cosim/") for p in paths)


def test_estimates_topic_holds_the_estimates_and_their_truth_at_display_rate(logs):
    """/cosim/estimates: the controller's and the compensator's estimates at the controller's points
    every 20 ms, the true theta and alpha of the camera, X_hat over the plant's true X."""
    log = logs["log"]
    est, vc, comp = (_by_time(log, t) for t in ("/cosim/estimates", "/visual_controller", "/compensator"))
    camera, plant = _params(log, "camera"), _params(log, "plant")
    x_true = np.array([plant[k] for k in ("d12", "a2", "a3", "m3", "a1", "d3")])
    times = sorted(est)
    assert times == [t for t in sorted(vc) if (t - times[0]) % 20_000_000 == 0] and len(times) > 10
    for t in times:
        m = est[t]
        assert (m["theta_hat"], m["alpha_hat"]) == (vc[t]["theta_hat"], vc[t]["alpha_hat"])
        assert (m["theta"], m["alpha"]) == (camera["theta"], camera["alpha"])
        np.testing.assert_allclose(m["X_ratio"], np.array(comp[t]["X_hat"]) / x_true, rtol=1e-15, atol=0)
        assert m["q_dot_err"] == comp[t]["q_dot_err"]
