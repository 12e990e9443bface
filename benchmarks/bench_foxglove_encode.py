"""Cost per message of encoding the display topics as protobuf, three ways side by side in one process.

    PYTHONPATH=. python benchmarks/bench_foxglove_encode.py [--repeat 7]

  sdk        foxglove-sdk's message classes (Rust) built per message, then ``encode()``
  pb2        foxglove-schemas-protobuf's generated classes (protobuf runtime) per message, then
             ``SerializeToString()`` (the plot types: classes made from `display_schema`'s descriptors)
  template   `cosim.record.messages`: one template per shape, a batch's numbers filled in with NumPy
             (`protobuf_wire`); the per-message builders where a message has no fixed shape

The display topics go out every 20 ms, so a flush of the log (0.1 s of simulated time) holds about 5
messages per topic and a chunk of the compiled executor can hold 50: the batch topics are timed at
batches of 1, 5 and 50. Prints the best of `--repeat` rounds (the candidates of a row timed in turn in
each round), in microseconds per message.
"""

from __future__ import annotations

import argparse
import math
import time
import warnings

import numpy as np

from cosim.geometry import CameraModel, Transform
from cosim.record import display_schema as ds
from cosim.record import messages as fx

PLANT = fx.PlantGeometry(0.45, 0.35, 0.55)
CAMERA = CameraModel(theta=0.3, alpha=820.0, o=(320.0, 240.0), t_c=(0.5, 0.1, 1.6), d_x=0.1, width=640, height=480)
RNG = np.random.default_rng(3)
PNG = bytes(RNG.integers(0, 256, 9000, dtype=np.uint8))   # about a frame's PNG


def _loops(fn) -> int:
    """Calls of `fn` that take about 20 ms."""
    loops = 1
    while True:
        start = time.perf_counter()
        for _ in range(loops):
            fn()
        if time.perf_counter() - start > 0.02:
            return loops
        loops *= 2


def _side_by_side(cases: dict, n_messages: int, repeat: int) -> dict[str, float]:
    """Best time per message (us) of each candidate, the candidates timed in turn in every round so
    that the machine's load hits all alike."""
    loops = {name: _loops(fn) for name, fn in cases.items()}
    best = dict.fromkeys(cases, math.inf)
    for _ in range(repeat):
        for name, fn in cases.items():
            start = time.perf_counter()
            for _ in range(loops[name]):
                fn()
            best[name] = min(best[name], (time.perf_counter() - start) / loops[name] / n_messages * 1e6)
    return best


def _tf_inputs(n: int):
    times = (np.arange(n, dtype=np.int64) * 20_000_000 + 1_000_000_000).tolist()
    return times, RNG.uniform(-1, 1, (n, 3)), RNG.uniform(-1, 1, (n, 3))


def _transforms(q, x):
    return fx.robot_transforms(q, PLANT) + [CAMERA.transform(), Transform("world", "target", tuple(x), (0, 0, 0, 1.0))]


def tf_sdk(times, q, x):
    import foxglove.messages as m
    out = []
    for t, qk, xk in zip(times, q.tolist(), x.tolist()):
        sec, nsec = divmod(t, 1_000_000_000)
        stamp = m.Timestamp(sec=sec, nsec=nsec)
        out.append(m.FrameTransforms(transforms=[
            m.FrameTransform(timestamp=stamp, parent_frame_id=tf.parent, child_frame_id=tf.child,
                             translation=m.Vector3(x=tf.translation[0], y=tf.translation[1], z=tf.translation[2]),
                             rotation=m.Quaternion(x=tf.rotation[0], y=tf.rotation[1], z=tf.rotation[2],
                                                   w=tf.rotation[3]))
            for tf in _transforms(qk, xk)]).encode())
    return out


def tf_pb2(times, q, x):
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    out = []
    for t, qk, xk in zip(times, q.tolist(), x.tolist()):
        msg = FrameTransforms()
        sec, nsec = divmod(t, 1_000_000_000)
        for tf in _transforms(qk, xk):
            f = msg.transforms.add(parent_frame_id=tf.parent, child_frame_id=tf.child)
            f.timestamp.seconds, f.timestamp.nanos = sec, nsec
            f.translation.x, f.translation.y, f.translation.z = tf.translation
            f.rotation.x, f.rotation.y, f.rotation.z, f.rotation.w = tf.rotation
        out.append(msg.SerializeToString())
    return out


def _plot_class(message: ds.PlotMessage):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(message.descriptor_set()).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(message.message_name))


def estimates_pb2(cls, times, vision, robot, x_true):
    out = []
    for t, v, r in zip(times, vision.tolist(), (robot / np.r_[x_true, 1, 1, 1]).tolist()):
        out.append(cls(t=t / 1e9, theta_hat=v[0], theta=0.3, alpha_hat=v[1], alpha=820.0, X_ratio=r[:6],
                       q_dot_err=r[6:]).SerializeToString())
    return out


def image_error_pb2(cls, times, e):
    return [cls(t=t / 1e9, norm=math.hypot(*ek)).SerializeToString() for t, ek in zip(times, e.tolist())]


def annotations_sdk(t, measured, desired, error):
    import foxglove.messages as m
    sec, nsec = divmod(t, 1_000_000_000)
    stamp = m.Timestamp(sec=sec, nsec=nsec)

    def color(c):
        return m.Color(r=c[0], g=c[1], b=c[2], a=c[3])
    return m.ImageAnnotations(
        circles=[m.CircleAnnotation(timestamp=stamp, position=m.Point2(x=x, y=y), diameter=16.0, thickness=2.0,
                                    fill_color=color((0, 0, 0, 0)), outline_color=color((0.95, 0.2, 0.15, 1)))
                 for x, y in desired],
        points=[m.PointsAnnotation(timestamp=stamp, type=m.PointsAnnotationType.Points,
                                   points=[m.Point2(x=x, y=y) for x, y in measured],
                                   outline_color=color((0.1, 0.9, 0.2, 1)), fill_color=color((0.1, 0.9, 0.2, 1)),
                                   thickness=6.0),
                m.PointsAnnotation(timestamp=stamp, type=m.PointsAnnotationType.LineList,
                                   points=[m.Point2(x=x, y=y) for d, mm in zip(desired, measured) for x, y in (d, mm)],
                                   outline_color=color((1, 1, 0.2, 1)), fill_color=color((1, 1, 0.2, 1)),
                                   thickness=2.0)],
        texts=[m.TextAnnotation(timestamp=stamp, position=m.Point2(x=8.0, y=24.0), text=f"|e| = {error:.2f} px",
                                font_size=16.0, text_color=color((1, 1, 1, 1)),
                                background_color=color((0, 0, 0, 0.6)))]).encode()


def annotations_pb2(t, measured, desired, error):
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    msg = ImageAnnotations()
    sec, nsec = divmod(t, 1_000_000_000)
    msg.timestamp.seconds, msg.timestamp.nanos = sec, nsec

    def color(c, rgba):
        c.r, c.g, c.b, c.a = rgba
    for x, y in desired:
        c = msg.circles.add(diameter=16.0, thickness=2.0)
        c.timestamp.CopyFrom(msg.timestamp)
        c.position.x, c.position.y = x, y
        color(c.fill_color, (0, 0, 0, 0))
        color(c.outline_color, (0.95, 0.2, 0.15, 1))
    for kind, points, rgba, thickness in ((1, measured, (0.1, 0.9, 0.2, 1), 6.0),
                                          (4, [p for d, mm in zip(desired, measured) for p in (d, mm)],
                                           (1, 1, 0.2, 1), 2.0)):
        p = msg.points.add(type=kind, thickness=thickness)
        p.timestamp.CopyFrom(msg.timestamp)
        for x, y in points:
            p.points.add(x=x, y=y)
        color(p.outline_color, rgba)
        color(p.fill_color, rgba)
    text = msg.texts.add(text=f"|e| = {error:.2f} px", font_size=16.0)
    text.timestamp.CopyFrom(msg.timestamp)
    text.position.x, text.position.y = 8.0, 24.0
    color(text.text_color, (1, 1, 1, 1))
    color(text.background_color, (0, 0, 0, 0.6))
    return msg.SerializeToString()


def image_sdk(t):
    import foxglove.messages as m
    sec, nsec = divmod(t, 1_000_000_000)
    return m.CompressedImage(timestamp=m.Timestamp(sec=sec, nsec=nsec), frame_id="camera", data=PNG,
                             format="png").encode()


def image_pb2(t):
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    msg = CompressedImage(frame_id="camera", data=PNG, format="png")
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(t, 1_000_000_000)
    return msg.SerializeToString()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=7)
    args = p.parse_args()
    warnings.simplefilter("ignore", DeprecationWarning)
    rows = []
    batch = fx.FrameTransformsBatch(PLANT, [CAMERA.transform()])
    est_cls, err_cls = _plot_class(ds.estimates_type(True)), _plot_class(ds.IMAGE_ERROR)
    x_true = np.array([0.1, 0.2, 0.3, 4.0, 0.5, 0.6])
    for n in (1, 5, 50):
        times, q, x = _tf_inputs(n)
        rows.append((f"/tf (7 transforms), batch {n}", _side_by_side({
            "sdk": lambda: tf_sdk(times, q, x), "pb2": lambda: tf_pb2(times, q, x),
            "template": lambda: batch(times, q, x)}, n, args.repeat)))
        vision, robot, e = RNG.uniform(0.1, 1, (n, 2)), RNG.uniform(0.1, 1, (n, 9)), RNG.uniform(-9, 9, (n, 3))
        rows.append((f"/cosim/estimates, batch {n}", _side_by_side({
            "pb2": lambda: estimates_pb2(est_cls, times, vision, robot, x_true),
            "template": lambda: fx.estimates(times, vision, (0.3, 820.0), robot, x_true)}, n, args.repeat)))
        rows.append((f"/cosim/image_error, batch {n}", _side_by_side({
            "pb2": lambda: image_error_pb2(err_cls, times, e),
            "template": lambda: fx.image_errors(times, e)}, n, args.repeat)))
    marks = ([(100.5, 200.25), (130.75, 190.5)], [(110.0, 210.0), (140.0, 200.0)], 12.345)
    t = 1_020_000_000
    rows.append(("/camera/annotations", _side_by_side({
        "sdk": lambda: annotations_sdk(t, *marks), "pb2": lambda: annotations_pb2(t, *marks),
        "template": lambda: fx.image_annotations(t, *marks)}, 1, args.repeat)))
    rows.append(("/camera/image (9 kB PNG)", _side_by_side({
        "sdk": lambda: image_sdk(t), "pb2": lambda: image_pb2(t),
        "template": lambda: fx.compressed_image(t, PNG, "png")}, 1, args.repeat)))
    path = RNG.uniform(-1, 1, (2000, 3)).tolist()
    rows.append(("/scene (2000-point path), 10 at once", _side_by_side({
        "template": lambda: fx.scene_updates(range(0, 10**10, 10**9), PLANT, CAMERA, path, True)}, 10,
        args.repeat)))
    names = ("sdk", "pb2", "template")
    print(f"{'us per message':40s}" + "".join(f"{n:>10s}" for n in names))
    for label, cells in rows:
        print(f"{label:40s}" + "".join(f"{cells[n]:10.2f}" if n in cells else f"{'-':>10s}" for n in names))


if __name__ == "__main__":
    main()
