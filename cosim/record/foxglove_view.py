"""The Foxglove view: an observer adding 3-D, camera-image and plot topics to the MCAP log.

Topics (JSON, official Foxglove schemas; `cosim.record.messages` builds the messages):

    /tf                   foxglove.FrameTransforms  world, base, link1, link2, tool, camera, target;
                                                    every `display_step` (default: the plant's step)
    /scene                foxglove.SceneUpdate      robot links, tool marks, camera body and frustum,
                                                    target marks, desired path; every `scene_step`
    /camera/image         foxglove.RawImage         mono8, every `image_step` (default: 20 ms rounded up
                                                    to whole camera frames); unless ``log.image = false``
    /camera/annotations   foxglove.ImageAnnotations measured and desired marks, error vectors, |e|
    /camera/calibration   foxglove.CameraCalibration the true pinhole; every `scene_step`
    /cosim/image_error    scara_cosim.ImageError    |e| of the visual controller, at its step

The image shows what the camera FMU reports (its output s, so frame delay and
pixel noise are included) and what the target camera reports (the desired
marks); the robot and camera geometry come from `cosim.geometry` with the
parameter values the run metadata records. The /scene messages carry the whole
desired path as the target produced it, so they are written when the run ends
(at their own simulation times, from the run's start): a killed run has none.
With a live server (``run --live``) the server instead gets, every `scene_step`
while the run goes on, a /scene with the desired path so far, and one with the
whole path at the end (`McapLog.preview`): the clients are past the times of the
file's /scene messages when they are written.

It writes through the `McapLog` it is given and must be listed before it among
the observers, so that its last messages precede the log's end.
"""

from __future__ import annotations

import json
import math

import numpy as np

from ..geometry import CameraModel
from ..roles import Roles
from ..system.scenario import DEFAULT_IMAGE_STEP_NS, LogSettings
from ..system.system import System
from . import messages as fx
from .image import ImageEncoder
from .mcap_log import McapLog, dumps

__all__ = ["FoxgloveView"]

_MAX_PATH_POINTS = 2000
# the camera's topics, at the image rate; live, at most every --live-image-step (the file: every frame)
_IMAGE_TOPICS = {"/camera/image": "foxglove.RawImage", "/camera/annotations": "foxglove.ImageAnnotations"}


def _picker(names, key: str, size: int) -> np.ndarray:
    """Positions of ``key[1]`` .. ``key[size]`` among an instance's logged names."""
    names = list(names)
    return np.array([names.index(f"{key}[{k}]") for k in range(1, size + 1)])


class FoxgloveView:
    """Observer writing the Foxglove topics of one run into `log`.

    Per tick it only keeps the raw values of the instances it watches; /tf and /cosim/image_error,
    written every tick, are queued in the log as those values and encoded a batch at a time
    (`messages.FrameTransformsBatch`, `messages.image_errors`) when the log flushes."""

    def __init__(self, log: McapLog, system: System, components, roles: Roles,
                 parameters: dict[str, dict], options: LogSettings = LogSettings()):
        self.log, self.system, self.roles = log, system, roles
        index = {c.name: i for i, c in enumerate(components)}
        step = {i.name: i.step_ns for i in system.instances}
        self.plant = fx.PlantGeometry.from_parameters(parameters[roles.plant])
        self.camera = CameraModel.from_parameters(parameters[roles.camera]) if roles.camera else None
        self.image = options.image and self.camera is not None
        self.tf_step = options.display_step_ns or step[roles.plant]
        frame = step[roles.camera] if roles.camera else None
        self.image_step = options.image_step_ns or (-(-DEFAULT_IMAGE_STEP_NS // frame) * frame if frame else None)
        self.scene_step = options.scene_step_ns
        # per watched instance: its role, and per role the positions of the values it contributes
        wanted = {roles.plant: ("plant", "q", 3), roles.camera: ("camera", "s", 3),
                  roles.target: ("target", "x_d", 3), roles.target_camera: ("target_camera", "s", 3),
                  roles.visual_controller: ("visual_controller", "e", 3)}
        self._role = {index[name]: role for name, (role, _, _) in wanted.items() if name is not None}
        self._pick = {role: _picker(components[index[name]].logged_names, key, n)
                      for name, (role, key, n) in wanted.items() if name is not None}
        self._width = {role: len(components[index[name]].logged_names)
                       for name, (role, _, _) in wanted.items() if name is not None}
        self.instances = set(self._role)
        # per role: (t_ns, raw float64 values) of its last communication point and of the one before;
        # the last may hold a non-finite value (the log refuses it and the run ends): see `_settle`
        self._latest: dict[str, tuple[int, bytes]] = {}
        self._previous: dict[str, tuple[int, bytes] | None] = {}
        self._tick: int | None = None
        self._start = system.start_ns
        self._path_every = max(1, ((system.stop_ns - system.start_ns) // step[roles.target] + 1) // _MAX_PATH_POINTS
                               ) if roles.target else 1
        self._path_seen = 0
        self._path_rows: list[bytes] = []     # every `_path_every`-th target value
        self._static = [self.camera.transform()] if self.camera else []     # the camera does not move
        self._transforms = fx.FrameTransformsBatch(self.plant, self._static)
        self._encoder = ImageEncoder(self.camera.width, self.camera.height) if self.image else None
        self._topics = self._register()

    def _register(self) -> dict[str, int]:
        """Register the topics and record them in the ``foxglove`` metadata record."""
        step = {i.name: i.step_ns for i in self.system.instances}
        plan = {"/tf": ("foxglove.FrameTransforms", self.tf_step, self.roles.plant, self._encode_tf),
                "/scene": ("foxglove.SceneUpdate", self.scene_step, None, None)}
        if self.image:
            for topic, schema in _IMAGE_TOPICS.items():
                plan[topic] = (schema, self.image_step, self.roles.camera, None)
        if self.camera is not None:
            plan["/camera/calibration"] = ("foxglove.CameraCalibration", self.scene_step, self.roles.camera, None)
        if self.roles.visual_controller:
            plan["/cosim/image_error"] = ("scara_cosim.ImageError", step[self.roles.visual_controller],
                                          self.roles.visual_controller, self._encode_image_error)
        topics, record = {}, {}
        span = self.system.stop_ns - self.system.start_ns
        for topic, (schema, step_ns, source, encoder) in plan.items():
            data = (json.dumps(fx.IMAGE_ERROR_SCHEMA).encode() if schema == "scara_cosim.ImageError"
                    else fx.schema_bytes(schema))
            topics[topic] = self.log.add_topic(topic, schema, data, encoder, live_thinned=topic in _IMAGE_TOPICS)
            record[topic] = json.dumps({"schema": schema, "step_ns": step_ns, "first_ns": self.system.start_ns,
                                        "expected_count": span // step_ns + 1, "source": source or ""})
        record["image_source"] = (f"{self.roles.camera}.s (as delivered: delay and noise included) and "
                                  f"{self.roles.target_camera}.s" if self.image else "off")
        self.log.add_metadata("foxglove", record)
        return topics

    # -- observer -----------------------------------------------------------------------------

    def on_values(self, instance: int, t_ns: int, values: np.ndarray) -> None:
        if t_ns != self._tick:
            if self._tick is not None:
                self._emit(self._tick)
            self._tick = t_ns
        role = self._role[instance]
        latest = self._latest
        self._previous[role] = latest.get(role)
        latest[role] = (t_ns, values.tobytes())
        if role == "target":
            # every n-th position (at most about 2000 points); repeats are dropped in `_desired_path`
            if self._path_seen % self._path_every == 0:
                self._path_rows.append(latest[role][1])
            self._path_seen += 1

    def on_status(self, t_ns: int, level: str, message: str) -> None:
        pass

    def on_finish(self, result) -> None:
        self._settle()
        if self._tick is not None:
            self._emit(self._tick)
        self._write_scene(result.end_ns)

    # -- values -------------------------------------------------------------------------------

    def _picked(self, raw: bytes, role: str) -> list[float]:
        return np.frombuffer(raw, dtype=np.float64).take(self._pick[role]).tolist()

    def _settle(self) -> None:
        """Forget a last value that is not finite where this view reads it: the log refused it and the
        run ended there, and the view shows the last finite one (the role was not updated then)."""
        for role, (_, raw) in list(self._latest.items()):
            if not all(map(math.isfinite, self._picked(raw, role))):
                previous = self._previous.get(role)
                if previous is None:
                    del self._latest[role]
                else:
                    self._latest[role] = previous
                if role == "target" and self._path_rows and self._path_rows[-1] is raw:
                    self._path_rows.pop()

    def _block(self, rows, role: str) -> np.ndarray:
        """The values this view reads from raw rows of `role`'s instance: n x 3."""
        values = np.frombuffer(b"".join(rows), dtype=np.float64).reshape(len(rows), self._width[role])
        return values[:, self._pick[role]]

    def _desired_path(self) -> list[tuple[float, float, float]]:
        """The sampled target positions, each differing from the one before (a fixed target only once)."""
        if not self._path_rows:
            return []
        points = self._block(self._path_rows, "target")
        keep = np.concatenate(([True], (points[1:] != points[:-1]).any(axis=1)))
        return [tuple(p) for p in points[keep].tolist()]

    # -- messages -----------------------------------------------------------------------------

    def _due(self, role: str, t_ns: int) -> bool:
        latest = self._latest.get(role)
        return latest is not None and latest[0] == t_ns

    def _emit(self, t_ns: int) -> None:
        """Write (or queue) every topic due at the completed tick `t_ns`."""
        since = t_ns - self._start
        latest = self._latest
        if self._due("plant", t_ns) and since % self.tf_step == 0:
            target = latest.get("target")
            self.log.write(self._topics["/tf"], t_ns, (latest["plant"][1], target[1] if target else None))
        if since % self.scene_step == 0:
            if self.camera is not None:
                self._write("/camera/calibration", t_ns, dumps(fx.camera_calibration(t_ns, self.camera)))
            if self.log.live:
                self.log.preview(self._topics["/scene"], t_ns, self._scenes([t_ns], self._desired_path())[0])
        if self.image and self._due("camera", t_ns) and since % self.image_step == 0:
            self._write_camera(t_ns)
        if self.roles.visual_controller and self._due("visual_controller", t_ns):
            self.log.write(self._topics["/cosim/image_error"], t_ns, latest["visual_controller"][1])

    def _encode_tf(self, times_ns: list[int], items: list[tuple[bytes, bytes | None]]) -> list[bytes]:
        """/tf payloads from queued (plant values, target values or None)."""
        plant, target = zip(*items)
        q = self._block(plant, "plant")
        with_target = [x is not None for x in target]
        if all(with_target):
            return self._transforms(times_ns, q, self._block(target, "target"))
        if not any(with_target):
            return self._transforms(times_ns, q)
        return [self._encode_tf([t], [item])[0] for t, item in zip(times_ns, items)]   # the target's first tick

    def _encode_image_error(self, times_ns: list[int], items: list[bytes]) -> list[bytes]:
        return fx.image_errors(times_ns, self._block(items, "visual_controller"))

    def _write(self, topic: str, t_ns: int, payload: bytes) -> None:
        self.log.write(self._topics[topic], t_ns, payload)

    def _values(self, role: str) -> list[float] | None:
        latest = self._latest.get(role)
        return None if latest is None else self._picked(latest[1], role)

    def _marks(self, role: str) -> list[tuple[float, float]]:
        """Both marks' image points (px) from a camera's delivered features."""
        s = self._values(role)
        if s is None:
            return []
        return [(float(s[0]), float(s[1])), self.camera.second_mark(s)]

    def _write_camera(self, t_ns: int) -> None:
        measured, desired = self._marks("camera"), self._marks("target_camera")
        enc = self._encoder
        self._write("/camera/image", t_ns, fx.raw_image(t_ns, enc.width, enc.height, enc.encoding, enc.step,
                                                          enc.pieces(measured, desired)))
        target_camera = self._values("target_camera")
        error = math.dist(self._values("camera"), target_camera) if target_camera is not None else None
        self._write("/camera/annotations", t_ns, dumps(fx.image_annotations(t_ns, measured, desired, error)))

    def _write_scene(self, end_ns: int) -> None:
        """The /scene messages from the start to `end_ns`, each with the whole scene (so any seek shows it)."""
        start = self.system.start_ns
        path = self._desired_path()
        if self.log.live and (end_ns - start) % self.scene_step:    # else `_emit` just sent it, path whole
            self.log.preview(self._topics["/scene"], end_ns, self._scenes([end_ns], path)[0])
        times = range(start, end_ns + 1, self.scene_step)
        for t_ns, payload in zip(times, self._scenes(times, path)):
            self.log.write(self._topics["/scene"], t_ns, payload, live=False)

    def _scenes(self, times, path) -> list[bytes]:
        return fx.scene_updates(times, self.plant, self.camera, path, with_target=self.roles.target is not None)
