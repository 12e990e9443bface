"""Foxglove messages: pure functions from logged values and the run's true parameters to protobuf bytes.

Each builder returns messages of a Foxglove well-known type (``foxglove.FrameTransforms``,
``foxglove.SceneUpdate``, ``foxglove.CompressedImage``, ``foxglove.ImageAnnotations``,
``foxglove.CameraCalibration``, ``foxglove.Log``) or of the project's plot types
(``scara_cosim.ImageError``, ``scara_cosim.Estimates``) in the protobuf wire form, as the protobuf
library would write them (`protobuf_wire`: fields in number order, defaults of constant fields left
out); `display_schema` gives their descriptors. The messages written every display step are built a
batch at a time from one template per shape, their numbers filled in with NumPy.
Lengths in m, image coordinates in px, times in integer ns of simulation time (>= 0).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import lru_cache
from typing import Sequence

import numpy as np

from ..geometry import CameraModel, Transform, link_transforms
from . import protobuf_wire as pb
from .protobuf_wire import Hole, Piece

__all__ = ["PlantGeometry", "frame_transforms", "robot_transforms", "scene_update", "scene_entities",
           "camera_calibration", "compressed_image", "image_annotations", "image_annotations_batch", "image_error", "FrameTransformsBatch",
           "image_errors", "scene_updates", "estimates", "log_message", "LOG_LEVELS"]

_IDENTITY = (0.0, 0.0, 0.0, 1.0)
_GREY = (0.55, 0.57, 0.6, 1.0)
_DARK = (0.3, 0.32, 0.36, 1.0)
_TOOL = (0.1, 0.9, 0.2, 1.0)
_TARGET = (0.95, 0.2, 0.15, 1.0)
_CAMERA = (0.2, 0.45, 0.95, 1.0)
_PATH = (0.95, 0.6, 0.1, 1.0)
_MARK_DIAMETER_M = 0.03
_F8 = "<f8"


_DOUBLE_KEYS = (b"\x09", b"\x11", b"\x19", b"\x21")     # fields 1-4, 64-bit


def _doubles(values) -> list[Piece]:
    """A message of doubles numbered 1, 2, ...: Vector3 / Point3 (x, y, z), Quaternion (x, y, z, w),
    Color (r, g, b, a), Point2 (x, y); each value a float or a `Hole`."""
    if any(isinstance(v, Hole) for v in values):
        return [p for number, v in enumerate(values, start=1) for p in pb.double(number, v)]
    raw = struct.pack(f"<{len(values)}d", *values)      # constants (the desired path's 2000 points): at once
    return [b"".join(key + raw[8 * k:8 * k + 8] for k, key in enumerate(_DOUBLE_KEYS[:len(values)])
                     if raw[8 * k:8 * k + 8] != bytes(8))]


def _vec(number: int, v) -> list[Piece]:
    return pb.message(number, _doubles(v))


def _pose(number: int, position=(0.0, 0.0, 0.0), orientation=_IDENTITY) -> list[Piece]:
    return pb.message(number, _vec(1, position) + _vec(2, orientation))


def _stamp(number: int, stamp: bytes | Hole) -> list[Piece]:
    """A Timestamp field from `protobuf_wire.stamp` bytes or a stamp hole."""
    return pb.message(number, [stamp])


# -- /tf ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PlantGeometry:
    """The robot's true link lengths and column height, m (docs/model.md section 1)."""

    l1: float
    l2: float
    h: float

    @classmethod
    def from_parameters(cls, p: dict) -> "PlantGeometry":
        return cls(float(p["l1"]), float(p["l2"]), float(p["h"]))


def robot_transforms(q, plant: PlantGeometry) -> list[Transform]:
    """world -> base -> link1 -> link2 -> tool at joint positions q."""
    return [Transform("world", "base", (0.0, 0.0, 0.0), _IDENTITY)] + link_transforms(q, plant.l1, plant.l2, plant.h)


def _transforms(stamp, transforms: Sequence[Transform]) -> list[Piece]:
    """The pieces of a ``foxglove.FrameTransforms``; translations and rotations may hold holes."""
    return [p for tf in transforms for p in pb.message(
        1, _stamp(1, stamp) + pb.string(2, tf.parent) + pb.string(3, tf.child) + _vec(4, tf.translation)
        + _vec(5, tf.rotation))]


def frame_transforms(t_ns: int, transforms: Sequence[Transform]) -> bytes:
    """A ``foxglove.FrameTransforms`` message."""
    return pb.joined(_transforms(pb.stamp(t_ns), transforms))


class FrameTransformsBatch:
    """Many /tf messages at once: ``frame_transforms(t, robot_transforms(q, plant) + static [+ target])``
    for each time, joint position q and (if given) target position (m) in a batch, the same values
    (a zero the template writes where the single builder leaves it out: the same message).

    The robot's chain turns about z only (`geometry.link_transforms`): link1 by q1, link2 by q2, the
    tool by -(q1 + q2), and the tool hangs at q3; everything else in the message is constant."""

    _ANGLES = ("link1", "link2", "tool")

    def __init__(self, plant: PlantGeometry, static: Sequence[Transform]):
        chain = robot_transforms((0.0, 0.0, 0.0), plant)
        assert [tf.child for tf in chain[1:]] == list(self._ANGLES)

        def layout(with_target: bool):
            def pieces(stamp: Hole):
                tfs = [chain[0]]
                for k, tf in enumerate(chain[1:]):
                    rotation = (0.0, 0.0, Hole(f"z{k}", _F8), Hole(f"w{k}", _F8))
                    translation = (tf.translation[0], tf.translation[1], Hole("q3", _F8)) if tf.child == "tool" \
                        else tf.translation
                    tfs.append(Transform(tf.parent, tf.child, translation, rotation))
                tfs += list(static)
                if with_target:
                    tfs.append(Transform("world", "target", tuple(Hole(a, _F8) for a in "xyz"), _IDENTITY))
                return _transforms(stamp, tfs)
            return pieces
        self._templates = {False: pb.StampedTemplate(layout(False)), True: pb.StampedTemplate(layout(True))}

    def __call__(self, times_ns, q: np.ndarray, target: np.ndarray | None = None) -> list[bytes]:
        """`q`: n x 3 joint positions (rad, rad, m); `target`: n x 3 target positions (m) or None."""
        q = np.asarray(q, dtype=np.float64)
        half = (np.column_stack((q[:, 0], q[:, 1], -(q[:, 0] + q[:, 1]))) / 2).ravel().tolist()
        sin, cos = list(map(math.sin, half)), list(map(math.cos, half))   # what `geometry.quat_z` gives, bit for bit
        columns = {"q3": q[:, 2].tolist()}
        for k in range(3):
            columns[f"z{k}"], columns[f"w{k}"] = sin[k::3], cos[k::3]
        if target is not None:
            target = np.asarray(target, dtype=np.float64)
            for k, axis in enumerate("xyz"):
                columns[axis] = target[:, k].tolist()
        return self._templates[target is not None].fill(times_ns, columns)


# -- /scene ------------------------------------------------------------------------------------

def _entity(stamp, frame: str, eid: str, cubes=(), spheres=(), cylinders=(), lines=()) -> list[Piece]:
    """A SceneEntity, frame-locked, with a zero lifetime (it stays until replaced)."""
    out = _stamp(1, stamp) + pb.string(2, frame) + pb.string(3, eid) + pb.message(4, []) + pb.boolean(5, True)
    for number, primitives in ((8, cubes), (9, spheres), (10, cylinders), (11, lines)):
        for body in primitives:
            out += pb.message(number, body)
    return out


def _solid(position, size, color) -> list[Piece]:
    """A cube or sphere primitive: centre (m) in its entity's frame, extents (m), colour."""
    return _pose(1, position) + _vec(2, size) + _vec(3, color)


def _cylinder(position, diameter, length, color) -> list[Piece]:
    return (_pose(1, position) + _vec(2, (diameter, diameter, length)) + pb.double(3, 1.0) + pb.double(4, 1.0)
            + _vec(5, color))


def _point3s(points) -> bytes:
    """LinePrimitive's repeated Point3 field 5 of constant points (n x 3, m), as `_doubles` writes each (a coordinate
    that is +0.0 left out), a whole array at once: each point is its key, a one-byte length (at most
    27) and its fields, 9 bytes each (key and double), the kept ones moved to the front."""
    xyz = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(xyz)
    fields = np.empty((n, 3, 9), dtype=np.uint8)
    fields[:, :, 0] = np.frombuffer(b"".join(_DOUBLE_KEYS[:3]), dtype=np.uint8)
    fields[:, :, 1:] = np.ascontiguousarray(xyz).view(np.uint8).reshape(n, 3, 8)
    kept = xyz.view(np.uint64) != 0            # +0.0 alone has every bit clear
    count = kept.sum(axis=1)
    out = np.zeros((n, 29), dtype=np.uint8)
    out[:, 0] = 0x2A                            # field 5, length-delimited
    out[:, 1] = 9 * count
    slot = np.cumsum(kept, axis=1) - 1          # where each kept field goes among its point's
    rows, cols = np.nonzero(kept)
    start = 2 + 9 * slot[rows, cols]
    out[rows[:, None], start[:, None] + np.arange(9)] = fields[rows, cols]
    return out[np.arange(29) < (2 + 9 * count)[:, None]].tobytes()


def _line(kind: int, points, color, thickness=0.005) -> list[Piece]:
    """kind: 0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST; thickness in m."""
    return (pb.integer(1, kind) + _pose(2) + pb.double(3, thickness)
            + ([_point3s(points)] if len(points) else []) + _vec(6, color))


def _marks(d_x: float, color) -> list[list[Piece]]:
    """The tool point and the second mark d_x along x, as spheres."""
    size = (_MARK_DIAMETER_M,) * 3
    return [_solid((0.0, 0.0, 0.0), size, color), _solid((d_x, 0.0, 0.0), size, color)]


def scene_entities(stamp, plant: PlantGeometry, camera: CameraModel | None,
                   desired_path: Sequence[Sequence[float]] = (), with_target: bool = False) -> list[list[Piece]]:
    """The robot's links, the tool marks, the camera body and view frustum, the target marks and
    the desired path (world points, m), each attached to its frame; `stamp`: `protobuf_wire.stamp`
    bytes or a stamp hole."""
    d_x = camera.d_x if camera else 0.1
    quill = 0.3     # the SR800's vertical spline, drawn at a fixed length sliding through link 2
    out = [
        _entity(stamp, "base", "robot/base", cylinders=[_cylinder((0, 0, plant.h / 2), 0.16, plant.h, _DARK)]),
        _entity(stamp, "link1", "robot/link1", cubes=[_solid((plant.l1 / 2, 0, 0), (plant.l1, 0.1, 0.06), _GREY)],
                cylinders=[_cylinder((0, 0, 0), 0.12, 0.08, _DARK)]),
        _entity(stamp, "link2", "robot/link2", cubes=[_solid((plant.l2 / 2, 0, 0), (plant.l2, 0.08, 0.05), _GREY)],
                cylinders=[_cylinder((0, 0, 0), 0.1, 0.07, _DARK)]),
        _entity(stamp, "tool", "robot/tool", cylinders=[_cylinder((0, 0, quill / 2), 0.025, quill, _DARK)],
                spheres=_marks(d_x, _TOOL), lines=[_line(2, [(0, 0, 0), (d_x, 0, 0)], _TOOL)]),
    ]
    if camera is not None:
        frustum = []
        if camera.alpha > 0:   # a run whose camera rejected its focal length still gets its scene
            depth = camera.t_c[2]      # down to the floor, z = 0
            corners = [camera.ray(u, v, depth) for u, v in
                       ((0, 0), (camera.width, 0), (camera.width, camera.height), (0, camera.height))]
            rays = [p for c in corners for p in ((0.0, 0.0, 0.0), c)]
            frustum = [_line(2, rays, _CAMERA, 0.004), _line(1, corners, _CAMERA, 0.004)]
        out.append(_entity(stamp, "camera", "camera", cubes=[_solid((0, 0, -0.06), (0.08, 0.08, 0.12), _CAMERA)],
                           lines=frustum))
    if with_target:
        out.append(_entity(stamp, "target", "target", spheres=_marks(d_x, _TARGET)))
    if len(desired_path):
        out.append(_entity(stamp, "world", "desired_path", lines=[_line(0, desired_path, _PATH, 0.003)]))
    return out


def scene_update(entities: Sequence[list[Piece]]) -> list[Piece]:
    """The pieces of a ``foxglove.SceneUpdate`` adding or replacing `entities` (by id), no deletions."""
    return [p for entity in entities for p in pb.message(2, entity)]


def scene_updates(times_ns, plant: PlantGeometry, camera: CameraModel | None,
                  desired_path: Sequence[Sequence[float]] = (), with_target: bool = False) -> list[bytes]:
    """``scene_update(scene_entities(stamp(t), ...))`` for each of `times_ns`: each entity is laid out
    once, after its timestamp field, and only the timestamps differ (each message carries the whole
    desired path)."""
    times = list(times_ns)
    if not times:
        return []
    empty = Hole("stamp", "V0")         # a stamp of no bytes: the entity's constant part comes after it
    rests = [pb.joined(entity[len(_stamp(1, empty)):])
             for entity in scene_entities(empty, plant, camera, desired_path, with_target)]
    out = []
    for t in times:
        stamp = pb.joined(_stamp(1, pb.stamp(t)))
        out.append(b"".join(b"\x12" + pb.varint(len(stamp) + len(rest)) + stamp + rest for rest in rests))
    return out


# -- /camera/image, /camera/annotations, /camera/calibration -------------------------------------

def camera_calibration(t_ns: int, camera: CameraModel) -> bytes:
    """A ``foxglove.CameraCalibration`` message: the true pinhole (focal length alpha px, centre o px,
    no distortion) in the camera frame, so Foxglove can place the image and project the scene into it."""
    a, (ox, oy) = camera.alpha, camera.o
    return pb.joined(_stamp(1, pb.stamp(t_ns)) + pb.fixed32(2, camera.width) + pb.fixed32(3, camera.height)
                     + pb.string(4, "plumb_bob") + pb.doubles(5, [0.0] * 5)
                     + pb.doubles(6, [a, 0.0, ox, 0.0, a, oy, 0.0, 0.0, 1.0])
                     + pb.doubles(7, [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
                     + pb.doubles(8, [a, 0.0, ox, 0.0, 0.0, a, oy, 0.0, 0.0, 0.0, 1.0, 0.0]) + pb.string(9, "camera"))


def compressed_image(t_ns: int, data: bytes, image_format: str) -> bytes:
    """A ``foxglove.CompressedImage`` message in the camera frame: the image file `data` (e.g. PNG, as
    `image_format` names it)."""
    stamp = pb.stamp(t_ns)
    return b"".join((b"\x0a", pb.varint(len(stamp)), stamp, b"\x12", pb.varint(len(data)), data,
                     _image_tail(image_format)))


@lru_cache(maxsize=8)
def _image_tail(image_format: str) -> bytes:
    """The fields of a CompressedImage after its data: the format and the frame."""
    return pb.joined(pb.string(3, image_format) + pb.string(4, "camera"))


def _points(stamp, kind: int, points, color, thickness: float) -> list[Piece]:
    """A PointsAnnotation; kind: 1 POINTS, 2 LINE_LOOP, 3 LINE_STRIP, 4 LINE_LIST."""
    return (_stamp(1, stamp) + pb.integer(2, kind) + [p for point in points for p in _vec(3, point)]
            + _vec(4, color) + _vec(6, color) + pb.double(7, thickness))


_DESIRED_RING_PX = 16.0      # the desired marks' rings: wider than the measured dots, which stay visible inside


def _annotations(stamp, measured, desired, text) -> list[Piece]:
    """The pieces of `image_annotations`: points (x, y) and the text (None: none) may be holes."""
    out: list[Piece] = []
    for point in desired:
        out += pb.message(1, _stamp(1, stamp) + _vec(2, point) + pb.double(3, _DESIRED_RING_PX)
                          + pb.double(4, 2.0) + _vec(5, (0.0, 0.0, 0.0, 0.0)) + _vec(6, _TARGET))
    if measured:
        out += pb.message(2, _points(stamp, 1, measured, _TOOL, 6.0))
    pairs = [p for d, m in zip(desired, measured) for p in (d, m)]
    if pairs:
        out += pb.message(2, _points(stamp, 4, pairs, (1.0, 1.0, 0.2, 1.0), 2.0))
    if text is not None:
        out += pb.message(3, _stamp(1, stamp) + _vec(2, (8.0, 24.0)) + pb.string(3, text) + pb.double(4, 16.0)
                          + _vec(5, (1.0, 1.0, 1.0, 1.0)) + _vec(6, (0.0, 0.0, 0.0, 0.6)))
    return out + _stamp(5, stamp)


_ANNOTATION_SHAPES: dict[tuple, pb.StampedTemplate] = {}


def _annotation_shape(n_measured: int, n_desired: int, text_width: int | None) -> pb.StampedTemplate:
    """The template of the annotations with so many marks and a text of so many bytes (None: none)."""
    key = (n_measured, n_desired, text_width)
    if key not in _ANNOTATION_SHAPES:
        def marks(prefix, n):
            return [(Hole(f"{prefix}{k}x", _F8), Hole(f"{prefix}{k}y", _F8)) for k in range(n)]
        text = None if text_width is None else Hole("text", f"V{text_width}")
        _ANNOTATION_SHAPES[key] = pb.StampedTemplate(
            lambda stamp: _annotations(stamp, marks("m", n_measured), marks("d", n_desired), text))
    return _ANNOTATION_SHAPES[key]


def image_annotations(t_ns: int, measured: Sequence[tuple[float, float]],
                      desired: Sequence[tuple[float, float]], error_px: float | None) -> bytes:
    """A ``foxglove.ImageAnnotations`` message: measured feature points (green dots, 6 px), desired
    ones (red rings, 16 px across, so that a measured dot inside one stays visible as |e| goes to 0),
    the error vectors from each desired mark to its measured mark, and |e| as text (px)."""
    return image_annotations_batch([t_ns], [measured], [desired], [error_px])[0]


def image_annotations_batch(times_ns: Sequence[int], measured: Sequence, desired: Sequence,
                            errors_px: Sequence[float | None]) -> list[bytes]:
    """`image_annotations` of each time, measured and desired marks and |e| of a batch: one template
    fill per shape (number of marks, width of the text) among them."""
    texts = [None if e is None else f"|e| = {e:.2f} px".encode() for e in errors_px]
    groups: dict[tuple, list[int]] = {}
    for k, (m, d, text) in enumerate(zip(measured, desired, texts)):
        groups.setdefault((len(m), len(d), None if text is None else len(text)), []).append(k)
    out: list = [None] * len(texts)
    for key, members in groups.items():
        columns = {}
        for prefix, points, count in (("m", measured, key[0]), ("d", desired, key[1])):
            for j in range(count):
                for a, axis in enumerate("xy"):
                    columns[f"{prefix}{j}{axis}"] = [float(points[k][j][a]) for k in members]
        if key[2] is not None:
            columns["text"] = [texts[k] for k in members]
        for k, payload in zip(members, _annotation_shape(*key).fill([times_ns[k] for k in members], columns)):
            out[k] = payload
    return out


# -- /cosim/image_error, /cosim/estimates (display_schema's plot types) ----------------------------

_IMAGE_ERROR = pb.Template(pb.double(1, Hole("t", _F8)) + pb.double(2, Hole("norm", _F8)))


def image_error(t_ns: int, e) -> bytes:
    """A ``scara_cosim.ImageError``: the norm of the visual controller's image error e = s - s_d (px)."""
    return image_errors([t_ns], np.array([e], dtype=np.float64))[0]


def image_errors(times_ns, e: np.ndarray) -> list[bytes]:
    """`image_error` for each time (ns) and row of `e` (n x 3, px)."""
    norms = list(map(math.hypot, *np.asarray(e, dtype=np.float64).T.tolist()))
    return _IMAGE_ERROR.fill(len(norms), {"t": [int(t) / 1e9 for t in times_ns], "norm": norms})


def _estimates_template(robot: bool) -> pb.Template:
    names = ["t", "theta_hat", "theta", "alpha_hat", "alpha"]
    pieces = [p for number, name in enumerate(names, start=1) for p in pb.double(number, Hole(name, _F8))]
    if robot:
        pieces += pb.doubles(6, Hole("X_ratio", "(6,)<f8")) + pb.doubles(7, Hole("q_dot_err", "(3,)<f8"))
    return pb.Template(pieces)


_ESTIMATES = {False: _estimates_template(False), True: _estimates_template(True)}


def estimates(times_ns, vision: np.ndarray, truth: tuple[float, float], robot: np.ndarray | None = None,
              x_true: np.ndarray | None = None) -> list[bytes]:
    """``scara_cosim.Estimates`` for each time (ns): `vision` n x 2 (theta_hat rad, alpha_hat px), `truth`
    (theta rad, alpha px); `robot` n x 9 (X_hat[1..6], q_dot_err[1..3]) with `x_true` (6,), or None."""
    vision = np.asarray(vision, dtype=np.float64)
    n = len(vision)
    columns = {"t": np.asarray(times_ns, dtype=np.int64) / 1e9, "theta_hat": vision[:, 0], "alpha_hat": vision[:, 1],
               "theta": np.full(n, float(truth[0])), "alpha": np.full(n, float(truth[1]))}
    if robot is not None:
        robot = np.asarray(robot, dtype=np.float64)
        columns["X_ratio"] = robot[:, :6] / np.asarray(x_true, dtype=np.float64)
        columns["q_dot_err"] = robot[:, 6:9]
    return _ESTIMATES[robot is not None].fill(n, columns)


# -- /cosim/status as foxglove.Log -----------------------------------------------------------------

LOG_LEVELS = {"info": 2, "warning": 3, "error": 4}      # foxglove.Log.Level: INFO, WARNING, ERROR


def log_message(t_ns: int, level: str, text: str) -> bytes:
    """A ``foxglove.Log`` message from the run (name ``scara-cosim``): `level` info, warning or error."""
    if level not in LOG_LEVELS:
        raise ValueError(f"a log level is one of {', '.join(LOG_LEVELS)}, not {level!r}")
    return pb.joined(_stamp(1, pb.stamp(t_ns)) + pb.integer(2, LOG_LEVELS[level]) + pb.string(3, text)
                     + pb.string(4, "scara-cosim"))
