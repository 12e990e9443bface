"""The display topics' protobuf, written by hand (cosim.record.protobuf_wire, cosim.record.messages),
against the protobuf library and Foxglove's own types: the library parses every message to the values
it was built from, independently computed, and writes the same bytes back (the hand-written form is
the library's canonical one wherever no template hole holds a zero); the descriptors are those
foxglove-sdk ships."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.timestamp_pb2 import Timestamp

from cosim.geometry import CameraModel
from cosim.record import display_schema as ds
from cosim.record import messages as fx
from cosim.record import protobuf_wire as pb
from cosim.record.protobuf_wire import Hole
from logread import descriptor_files

RNG = np.random.default_rng(5)
PLANT = fx.PlantGeometry(0.45, 0.35, 0.55)
CAMERA = CameraModel(theta=0.3, alpha=820.0, o=(320.0, 240.0), t_c=(0.5, 0.1, 1.6), d_x=0.1, width=640, height=480)


def _class(descriptor_set: bytes, name: str):
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(descriptor_set).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def _canonical(cls, raw: bytes) -> bool:
    return cls.FromString(raw).SerializeToString(deterministic=True) == raw


# -- the wire form ------------------------------------------------------------------------------------

def test_varints_and_timestamps_are_the_protobuf_librarys():
    for v in [0, 1, 127, 128, 300, 16383, 16384, 2**28 - 1, 2**28, 2**31 - 1, 2**35, 2**63 - 1]:
        assert pb.varint(v) == Timestamp(seconds=v).SerializeToString()[1:] or v == 0
        assert b"\x08" + pb.varint(v) == Timestamp(seconds=v).SerializeToString() or v == 0
    times = [0, 1, 999_999_999, 1_000_000_000, 20_000_000, 3_600 * 10**9 + 5] + RNG.integers(0, 10**13, 200).tolist()
    for t in times:
        assert pb.stamp(t) == Timestamp(seconds=t // 10**9, nanos=t % 10**9).SerializeToString(), t
    with pytest.raises(ValueError, match="before 0"):
        pb.stamp(-1)


def _template():
    """A message with a hole of every kind, one name in two places, constants between."""
    return pb.StampedTemplate(lambda stamp: (
        pb.message(1, [stamp]) + pb.double(2, Hole("a", "<f8")) + pb.string(3, "k") + pb.double(4, 0.5)
        + pb.doubles(5, Hole("v", "(3,)<f8")) + pb.data(6, Hole("raw", "V4")) + pb.message(7, [stamp])
        + pb.double(8, Hole("b", "<f8"))))


def test_templates_fill_small_and_large_batches_alike():
    """The struct path (small batches) and the NumPy path (large ones) give the same bytes, one message
    alone or in a batch, whatever the mix of timestamp widths."""
    template = _template()
    n = 3 * pb.Template.NUMPY_FROM
    times = [0, 5, 10**9, 10**9 + 128] + RNG.integers(0, 10**12, n - 4).tolist()
    columns = {"a": RNG.standard_normal(n), "b": RNG.standard_normal(n), "v": RNG.standard_normal((n, 3)),
               "raw": [bytes(RNG.integers(0, 256, 4, dtype=np.uint8)) for _ in range(n)]}
    whole = template.fill(times, columns)
    singles = [template.fill([t], {k: v[i:i + 1] for k, v in columns.items()})[0] for i, t in enumerate(times)]
    assert whole == singles
    for part in (slice(0, 5), slice(1, 6)):     # with t = 0 (a stamp of no bytes), and widths 1 to 7 without
        assert template.fill(times[part], {k: v[part] for k, v in columns.items()}) == whole[part]
    assert len({len(pb.stamp(t)) for t in times[1:6]}) >= 3
    # the form: what the pieces say, each field in place (checked against a parse by hand of field 6, 8)
    for i, raw in enumerate(whole[:8]):
        s = pb.stamp(times[i])
        head = b"\x0a" + pb.varint(len(s)) + s
        assert raw.startswith(head + b"\x11" + columns["a"][i].tobytes() + b"\x1a\x01k")
        assert raw.endswith(b"\x32\x04" + columns["raw"][i] + b"\x3a" + pb.varint(len(s)) + s + b"\x41"
                            + columns["b"][i].tobytes())


def test_columns_may_be_lists_of_floats_also_for_a_double_in_two_places():
    """As the annotations give them: a mark's coordinate stands at the mark and in an error vector."""
    template = pb.Template(pb.double(1, Hole("x", "<f8")) + pb.message(2, pb.double(1, Hole("x", "<f8")))
                           + pb.doubles(3, Hole("v", "(2,)<f8")))
    n = 2 * pb.Template.NUMPY_FROM
    x, v = RNG.standard_normal(n), RNG.standard_normal((n, 2))
    batch = template.fill(n, {"x": x.tolist(), "v": v.tolist()})
    assert batch == template.fill(n, {"x": x, "v": v})
    assert batch == [b"\x09" + a.tobytes() + b"\x12\x09\x09" + a.tobytes() + b"\x1a\x10" + w.tobytes()
                     for a, w in zip(x, v)]
    assert template.fill(1, {"x": x[:1].tolist(), "v": v[:1].tolist()}) == batch[:1]


def test_constant_defaults_are_left_out_and_holes_always_written():
    assert pb.double(1, 0.0) == [] and pb.double(1, -0.0) != [] and pb.integer(2, 0) == []
    assert pb.string(3, "") == [] and pb.doubles(4, []) == [] and pb.boolean(5, False) == []
    assert pb.message(6, []) == [b"\x32\x00"]
    t = pb.Template(pb.double(1, Hole("x", "<f8")))
    assert t.fill(1, {"x": [0.0]}) == [b"\x09" + bytes(8)]


# -- Foxglove's messages -------------------------------------------------------------------------------

def test_transforms_carry_the_chain_at_each_joint_position():
    n = 40
    q = np.column_stack([RNG.uniform(-3, 3, n), RNG.uniform(-3, 3, n), RNG.uniform(-0.3, 0.3, n)])
    x = RNG.uniform(-1, 1, (n, 3))
    times = (np.arange(n) * 20_000_000 + 980_000_000).tolist()
    for k in (3, n):
        for raw, t, qk, xk in zip(fx.FrameTransformsBatch(PLANT, [CAMERA.transform()])(times[:k], q[:k], x[:k]),
                                  times, q, x):
            assert _canonical(FrameTransforms, raw)
            msg = FrameTransforms.FromString(raw)
            by = {tf.child_frame_id: tf for tf in msg.transforms}
            assert [tf.parent_frame_id for tf in msg.transforms] == ["world", "base", "link1", "link2", "world",
                                                                      "world"]
            assert {(tf.timestamp.seconds, tf.timestamp.nanos) for tf in msg.transforms} == {divmod(t, 10**9)}
            for child, angle in (("link1", qk[0]), ("link2", qk[1]), ("tool", -(qk[0] + qk[1]))):
                r = by[child].rotation
                assert (r.x, r.y) == (0.0, 0.0)
                assert r.z == pytest.approx(np.sin(angle / 2), abs=1e-15)
                assert r.w == pytest.approx(np.cos(angle / 2), abs=1e-15)
            assert (by["link1"].translation.z, by["link2"].translation.x) == (PLANT.h, PLANT.l1)
            assert (by["tool"].translation.x, by["tool"].translation.z) == (PLANT.l2, qk[2])
            assert [by["target"].translation.x, by["target"].translation.y, by["target"].translation.z] == list(xk)


def test_the_desired_path_decodes_to_its_points_in_the_librarys_bytes():
    """The /scene's path line, laid out as one byte array (`messages._point3s`): every point as the
    library writes it, coordinates that are +0.0 left out and -0.0 kept."""
    points = RNG.normal(size=(500, 3))
    points[::3, 0] = 0.0
    points[::4, 2] = 0.0
    points[1] = (0.0, 0.0, 0.0)
    points[2] = (-0.0, 0.0, -0.0)
    (raw,) = fx.scene_updates([2_500_000_000], PLANT, CAMERA, points.tolist(), with_target=True)
    scene = SceneUpdate.FromString(raw)
    path = next(e for e in scene.entities if e.id == "desired_path")
    got = np.array([(p.x, p.y, p.z) for p in path.lines[0].points])
    assert got.tobytes() == points.tobytes()      # bit for bit: the sign of -0.0 too
    assert _canonical(SceneUpdate, raw)
    assert (path.timestamp.seconds, path.timestamp.nanos) == (2, 500_000_000)


def test_calibration_image_annotations_and_log_decode_to_what_they_say():
    c = CameraCalibration.FromString(fx.camera_calibration(1_500_000_000, CAMERA))
    assert (c.timestamp.seconds, c.timestamp.nanos, c.frame_id, c.width, c.height) == (1, 500_000_000, "camera",
                                                                                        640, 480)
    k = np.array(c.K).reshape(3, 3)
    np.testing.assert_array_equal(k, [[820.0, 0, 320.0], [0, 820.0, 240.0], [0, 0, 1]])
    assert list(c.D) == [0.0] * 5 and c.distortion_model == "plumb_bob"
    np.testing.assert_array_equal(np.array(c.P).reshape(3, 4)[:, :3], k)

    png = bytes(RNG.integers(0, 256, 3000, dtype=np.uint8))
    raw = fx.compressed_image(20_000_000, png, "png")
    image = CompressedImage.FromString(raw)
    assert (image.data, image.format, image.frame_id, image.timestamp.nanos) == (png, "png", "camera", 20_000_000)
    assert _canonical(CompressedImage, raw)

    measured, desired = [(100.25, 200.5), (110.0, 190.75)], [(300.5, 100.0), (310.0, 90.0)]
    for error in (12.3456, None):
        raw = fx.image_annotations(40_000_000, measured, desired, error)
        assert _canonical(ImageAnnotations, raw)
        a = ImageAnnotations.FromString(raw)
        assert [(c.position.x, c.position.y) for c in a.circles] == desired
        assert [(p.x, p.y) for p in a.points[0].points] == measured and a.points[0].type == 1
        assert [(p.x, p.y) for p in a.points[1].points] == [desired[0], measured[0], desired[1], measured[1]]
        assert [t.text for t in a.texts] == ([] if error is None else ["|e| = 12.35 px"])
        assert a.timestamp.nanos == 40_000_000
    assert len(ImageAnnotations.FromString(fx.image_annotations(0, [], [], None)).points) == 0

    for level, number in (("info", Log.INFO), ("warning", Log.WARNING), ("error", Log.ERROR)):
        raw = fx.log_message(2_250_000_000, level, f"a {level} line: ü")
        log = Log.FromString(raw)
        assert (log.level, log.message, log.name) == (number, f"a {level} line: ü", "scara-cosim")
        assert (log.timestamp.seconds, log.timestamp.nanos) == (2, 250_000_000)
        assert _canonical(Log, raw)
    with pytest.raises(ValueError, match="info, warning, error"):
        fx.log_message(0, "debug", "x")


# -- the schemas --------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ds.FOXGLOVE_TYPES)
def test_foxglove_descriptor_sets_are_foxglove_sdks(name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import foxglove.messages
    sdk = getattr(foxglove.messages, name.split(".")[1]).get_schema()
    mine = ds.foxglove_descriptor_set(name)
    assert descriptor_files(mine) == descriptor_files(sdk.data)
    assert _class(mine, name).DESCRIPTOR.full_name == name


def test_a_foreign_type_name_is_refused():
    for bad in ("scara_cosim.Plant", "foxglove.../x", "foxglove"):
        with pytest.raises(ValueError, match="not a Foxglove message type"):
            ds.foxglove_descriptor_set(bad)


def test_plot_types_carry_their_fields_units_and_values():
    """The plot messages: ``t`` then one double or packed vector per field, every message of one
    width, each field's units and description in the channel's metadata (the instance channels' key)."""
    import json
    from cosim.record.instance_schema import METADATA_KEY
    est = ds.estimates_type(True)
    cls = _class(est.descriptor_set(), est.message_name)
    repeated = (lambda f: f.is_repeated) if hasattr(cls.DESCRIPTOR.fields[0], "is_repeated") else \
        (lambda f: f.label == f.LABEL_REPEATED)        # protobuf 7 has no label
    assert [(f.name, f.number, f.type, repeated(f)) for f in cls.DESCRIPTOR.fields] == \
        [(name, k, 1, name in ("X_ratio", "q_dot_err")) for k, name in
         enumerate(["t", "theta_hat", "theta", "alpha_hat", "alpha", "X_ratio", "q_dot_err"], start=1)]
    meta = {row["name"]: row for row in json.loads(est.channel_metadata()[METADATA_KEY])}
    assert meta["q_dot_err"]["units"] == ["rad/s", "rad/s", "m/s"] and meta["q_dot_err"]["length"] == 3
    assert meta["theta"]["units"] == ["rad"] and "length" not in meta["theta"]
    n = 30
    times = (np.arange(n) * 20_000_000).tolist()
    vision, robot, x_true = RNG.uniform(0.1, 2, (n, 2)), RNG.uniform(-1, 1, (n, 9)), RNG.uniform(0.5, 2, 6)
    for k in (2, n):
        payloads = fx.estimates(times[:k], vision[:k], (0.3, 820.0), robot[:k], x_true)
        assert {len(p) for p in payloads} == {5 * 9 + 2 * 2 + 9 * 8}
        for p, t, v, r in zip(payloads, times, vision, robot):
            m = cls.FromString(p)
            assert (m.t, m.theta_hat, m.alpha_hat, m.theta, m.alpha) == (t / 1e9, v[0], v[1], 0.3, 820.0)
            assert list(m.X_ratio) == (r[:6] / x_true).tolist() and list(m.q_dot_err) == r[6:].tolist()
    plain = ds.estimates_type(False)
    assert [f.name for f in _class(plain.descriptor_set(), plain.message_name).DESCRIPTOR.fields] == \
        ["t", "theta_hat", "theta", "alpha_hat", "alpha"]
    assert len(fx.estimates([0], vision[:1], (0.3, 820.0))[0]) == 5 * 9
    err = ds.IMAGE_ERROR
    assert json.loads(err.channel_metadata()[METADATA_KEY]) == [
        {"name": "norm", "units": ["px"], "descriptions": ["|e| of the visual controller"]}]
