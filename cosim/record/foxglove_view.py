"""The Foxglove view: an observer adding 3-D, camera-image and plot topics to the MCAP log.

Topics (protobuf: Foxglove's own schemas and the project's plot types, `display_schema`;
`cosim.record.messages` builds the messages):

    /tf                   foxglove.FrameTransforms  world, base, link1, link2, tool, camera, target;
                                                    every `display_step` (default 20 ms, whole plant steps)
    /scene                foxglove.SceneUpdate      robot links, tool marks, camera body and frustum,
                                                    target marks, desired path; every `scene_step`
    /camera/image         foxglove.CompressedImage  8-bit grey PNG, every `image_step` (default: 20 ms
                                                    rounded up to whole camera frames); unless
                                                    ``log.image = false``
    /camera/annotations   foxglove.ImageAnnotations measured and desired marks, error vectors, |e|
    /camera/calibration   foxglove.CameraCalibration the true pinhole; every `scene_step`
    /cosim/image_error    scara_cosim.ImageError    |e| of the visual controller, every `display_step`
                                                    (whole controller steps)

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
from ..roles import ROBOT_PARAMETERS, Roles
from ..system.scenario import DEFAULT_DISPLAY_STEP_NS, DEFAULT_IMAGE_STEP_NS, LogSettings
from ..system.system import System
from . import display_schema
from . import messages as fx
from .image import ImageEncoder
from .mcap_log import McapLog

__all__ = ["FoxgloveView"]

_MAX_PATH_POINTS = 2000
_VISION = [("theta_hat", None), ("alpha_hat", None)]        # the controller's estimates, /cosim/estimates
_ROBOT = [("X_hat", 6), ("q_dot_err", 3)]                    # the compensator's
# the camera's topics, at the image rate; live, at most every --live-image-step (the file: every frame)
_IMAGE_TOPICS = {"/camera/image": "foxglove.CompressedImage", "/camera/annotations": "foxglove.ImageAnnotations"}


def _whole(step_ns: int, of_ns: int) -> int:
    """`step_ns` rounded up to a whole number of steps `of_ns`."""
    return -(-step_ns // of_ns) * of_ns


def _picker(names, keys) -> np.ndarray | None:
    """Positions among an instance's logged names of each (key, size) of `keys`: ``key[1]`` ..
    ``key[size]``, or the scalar ``key`` for size None; None if a name is missing."""
    names = list(names)
    wanted = [name for key, size in keys
              for name in ([key] if size is None else [f"{key}[{k}]" for k in range(1, size + 1)])]
    if not set(wanted) <= set(names):
        return None
    return np.array([names.index(name) for name in wanted])


class _Frame:
    """A /camera/image message, one of a batch being made in the log's thread (`_images`)."""

    __slots__ = ("batch", "k")

    def __init__(self, batch, k: int):
        self.batch, self.k = batch, k

    def result(self) -> bytes:
        return self.batch.result()[self.k]


def _images(encoder: ImageEncoder, times: list[int], marks: list) -> list[bytes]:
    """The /camera/image messages at `times` of frames with these (tool, target) marks: the PNGs in
    one C call, each in its ``foxglove.CompressedImage``."""
    return [fx.compressed_image(t, png, encoder.format) for t, png in zip(times, encoder.pngs(marks))]


class FoxgloveView:
    """Observer writing the Foxglove topics of one run into `log`.

    It watches the instances it draws and keeps each one's last point; from a chunk's points it
    works out which topics are due at which of the chunk's ticks and writes them all, a topic at a
    time (the log orders a window's messages by time), from the values each instance had then."""

    def __init__(self, log: McapLog, system: System, components, roles: Roles,
                 parameters: dict[str, dict], options: LogSettings = LogSettings(), fmu_dir=None):
        """`fmu_dir`: the folder whose lib/ holds the compiled image encoder (None: the default)."""
        self.log, self.system, self.roles = log, system, roles
        index = {c.name: i for i, c in enumerate(components)}
        step = {i.name: i.step_ns for i in system.instances}
        self.plant = fx.PlantGeometry.from_parameters(parameters[roles.plant])
        self.camera = CameraModel.from_parameters(parameters[roles.camera]) if roles.camera else None
        self.image = options.image and self.camera is not None
        display = options.display_step_ns or DEFAULT_DISPLAY_STEP_NS
        self.tf_step = _whole(display, step[roles.plant])
        self.error_step = _whole(display, step[roles.visual_controller]) if roles.visual_controller else None
        frame = step[roles.camera] if roles.camera else None
        self.image_step = options.image_step_ns or (_whole(DEFAULT_IMAGE_STEP_NS, frame) if frame else None)
        self.scene_step = options.scene_step_ns
        # per watched instance: its role, and per role the positions of the values it contributes
        # (the controller's and the compensator's estimates only where their FMUs log them)
        wanted = {roles.plant: ("plant", [("q", 3)]), roles.camera: ("camera", [("s", 3)]),
                  roles.target: ("target", [("x_d", 3)]), roles.target_camera: ("target_camera", [("s", 3)]),
                  roles.visual_controller: ("visual_controller", [("e", 3)])}
        names = {c.name: c.logged_names for c in components}
        vc, comp = roles.visual_controller, roles.compensator
        self.estimates = bool(vc and self.camera and _picker(names[vc], _VISION) is not None)
        if self.estimates:
            wanted[vc] = ("visual_controller", [("e", 3)] + _VISION)
            self.x_true = np.array([float(parameters[roles.plant].get(k, 0.0)) for k in ROBOT_PARAMETERS])
            if comp and _picker(names[comp], _ROBOT) is not None and np.all(self.x_true != 0):
                wanted[comp] = ("compensator", _ROBOT)
        self._role = {index[name]: role for name, (role, _) in wanted.items() if name is not None}
        self._pick = {role: _picker(names[name], keys) for name, (role, keys) in wanted.items() if name is not None}
        missing = [f"{name} ({', '.join(k for k, _ in keys)})" for name, (role, keys) in wanted.items()
                   if name is not None and self._pick[role] is None]
        if missing:     # what the view draws, from FMUs that do not log it (a user's replacement)
            raise ValueError(f"the Foxglove view needs variables these instances do not log: {'; '.join(missing)}")
        self.instances = set(self._role)
        # per role: (t_ns, the values the view reads) of its last communication point whose values
        # are finite (a point that is not is refused by the log: the run ends there)
        self._latest: dict[str, tuple[int, np.ndarray]] = {}
        self._start = system.start_ns
        self._base = system.base_step_ns
        self._path_every = max(1, ((system.stop_ns - system.start_ns) // step[roles.target] + 1) // _MAX_PATH_POINTS
                               ) if roles.target else 1
        self._path_seen = 0
        self._path_rows: list[np.ndarray] = []     # every `_path_every`-th target point's values
        self._static = [self.camera.transform()] if self.camera else []     # the camera does not move
        self._transforms = fx.FrameTransformsBatch(self.plant, self._static)
        self._encoder = ImageEncoder(self.camera.width, self.camera.height, fmu_dir=fmu_dir) if self.image else None
        self._topics = self._register()

    def _register(self) -> dict[str, int]:
        """Register the topics and record them in the ``foxglove`` metadata record."""
        plan = {"/tf": ("foxglove.FrameTransforms", self.tf_step, self.roles.plant, None),
                "/scene": ("foxglove.SceneUpdate", self.scene_step, None, None)}
        if self.image:
            for topic, schema in _IMAGE_TOPICS.items():
                plan[topic] = (schema, self.image_step, self.roles.camera, None)
        if self.camera is not None:
            plan["/camera/calibration"] = ("foxglove.CameraCalibration", self.scene_step, self.roles.camera, None)
        if self.roles.visual_controller:
            plan["/cosim/image_error"] = ("scara_cosim.ImageError", self.error_step,
                                          self.roles.visual_controller, None)
        if self.estimates:
            plan["/cosim/estimates"] = ("scara_cosim.Estimates", self.error_step, self.roles.visual_controller,
                                        None)
        topics, record = {}, {}
        span = self.system.stop_ns - self.system.start_ns
        plots = {"scara_cosim.ImageError": display_schema.IMAGE_ERROR,
                 "scara_cosim.Estimates": display_schema.estimates_type("compensator" in self._pick)}
        for topic, (schema, step_ns, source, encoder) in plan.items():
            plot = plots.get(schema)
            data = plot.descriptor_set() if plot else display_schema.foxglove_descriptor_set(schema)
            topics[topic] = self.log.add_topic(topic, schema, data, live_thinned=topic in _IMAGE_TOPICS,
                                               encoding=display_schema.ENCODING,
                                               metadata=plot.channel_metadata() if plot else None)
            record[topic] = json.dumps({"schema": schema, "step_ns": step_ns, "first_ns": self.system.start_ns,
                                        "expected_count": span // step_ns + 1, "source": source or ""})
        record["image_source"] = (f"{self.roles.camera}.s (as delivered: delay and noise included) and "
                                  f"{self.roles.target_camera}.s" if self.image else "off")
        self.log.add_metadata("foxglove", record)
        return topics

    # -- observer -----------------------------------------------------------------------------

    def on_chunk(self, chunk) -> None:
        """Write every topic due at the chunk's ticks."""
        # per role: its points up to the chunk's end (times, and the values the view reads); the chunk's times
        history, new = {}, {}
        for i, role in self._role.items():
            times, values = chunk.times[i], chunk.values[i][:, self._pick[role]]
            if len(times):
                finite = np.isfinite(values).all(axis=1)
                if not finite.all():
                    times, values = times[finite], values[finite]
            new[role] = times
            last = self._latest.get(role)
            if last is not None:
                times = np.concatenate(([last[0]], times))
                values = np.concatenate((last[1][np.newaxis, :], values))
            history[role] = (times, values)
            if len(times):
                self._latest[role] = (int(times[-1]), values[-1].copy())
            if role == "target" and len(new[role]):
                self._keep_path(values[-len(new[role]):])
        # the ticks where some watched instance has a new point, and which ones have: on the chunk's
        # grid of base steps (every instance's step is a whole number of them)
        span = (chunk.last_ns - chunk.first_ns) // self._base + 1
        places = {role: (times - chunk.first_ns) // self._base for role, times in new.items()}
        grid = np.zeros(span, dtype=bool)
        for at in places.values():
            grid[at] = True
        where = np.flatnonzero(grid)
        if len(where):
            def has(role: str) -> np.ndarray:
                mine = np.zeros(span, dtype=bool)
                mine[places[role]] = True
                return mine[where]
            self._write_due(chunk.first_ns + where * self._base, history, {role: has(role) for role in new})

    def _keep_path(self, rows: np.ndarray) -> None:
        """Keep every n-th of the target's positions (at most about 2000 points; repeats are dropped
        in `_desired_path`), counting from the run's first."""
        skip = -self._path_seen % self._path_every
        self._path_rows += list(rows[skip::self._path_every])
        self._path_seen += len(rows)

    def on_status(self, t_ns: int, level: str, message: str) -> None:
        pass

    def on_finish(self, result) -> None:
        self._write_scene(result.end_ns)

    # -- values -------------------------------------------------------------------------------

    def _desired_path(self) -> list[tuple[float, float, float]]:
        """The sampled target positions, each differing from the one before (a fixed target only once)."""
        if not self._path_rows:
            return []
        points = np.array(self._path_rows)
        keep = np.concatenate(([True], (points[1:] != points[:-1]).any(axis=1)))
        return [tuple(p) for p in points[keep].tolist()]

    # -- messages -----------------------------------------------------------------------------

    def _topics_due(self, since: np.ndarray, due) -> dict:
        """Per topic, in the order they are written at a tick (the annotations go with the image):
        whether it is due at the ticks `since` ns after the start, given `due(role)`: whether that
        role has a new point there (both boolean arrays)."""
        out = {"/tf": due("plant") & (since % self.tf_step == 0)}
        if self.camera is not None:
            out["/camera/calibration"] = since % self.scene_step == 0
        if self.image:
            out["/camera/image"] = due("camera") & (since % self.image_step == 0)
        if self.roles.visual_controller:
            out["/cosim/image_error"] = due("visual_controller") & (since % self.error_step == 0)
        if self.estimates:
            out["/cosim/estimates"] = out["/cosim/image_error"]
        return out

    def _write_due(self, ticks: np.ndarray, history: dict, new: dict) -> None:
        """The topics due at `ticks` (ns: where some watched instance has a point in the chunk), from
        `history` (per role: times and values up to the chunk's end) and `new` (per role: whether
        it has a point at each of `ticks`)."""
        since = ticks - self._start
        none = np.zeros(len(ticks), dtype=bool)
        due = self._topics_due(since, lambda role: new.get(role, none))

        def values(role: str, at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """The values the view reads of the role's latest point at each of the times `at` (NaN
            where it has none yet), and where it has one."""
            times, rows = history.get(role, ((), None))
            width = len(self._pick[role]) if role in self._pick else 0
            if not len(times):
                return np.full((len(at), width), np.nan), np.zeros(len(at), dtype=bool)
            k = np.searchsorted(times, at, side="right") - 1
            return np.where((k >= 0)[:, None], rows[np.maximum(k, 0)], np.nan), k >= 0

        log, topics = self.log, self._topics
        if "/camera/image" in due:      # first: the PNGs are drawn in the log's thread meanwhile
            at = ticks[due["/camera/image"]]
            if len(at):
                self._write_camera(at, values("camera", at)[0], *values("target_camera", at))
        at = ticks[due["/tf"]]
        if len(at):
            q, _ = values("plant", at)
            target, have = values("target", at)
            self._write_tf(at[~have], q[~have], None)      # before the target's first point
            self._write_tf(at[have], q[have], target[have])
        if "/camera/calibration" in due:
            at = ticks[due["/camera/calibration"]].tolist()
            log.write_many(topics["/camera/calibration"], at, [fx.camera_calibration(t, self.camera) for t in at])
        if log.live:   # a live view only: the file's /scene is written at the end, with the whole path
            for t in ticks[since % self.scene_step == 0].tolist():
                log.preview(topics["/scene"], t, self._scenes([t], self._desired_path())[0])
        if "/cosim/image_error" in due:
            at = ticks[due["/cosim/image_error"]]
            if len(at):
                vc, _ = values("visual_controller", at)
                log.write_many(topics["/cosim/image_error"], at.tolist(), fx.image_errors(at, vc[:, :3]))
        if "/cosim/estimates" in due:
            at = ticks[due["/cosim/estimates"]]
            if len(at):
                vision = values("visual_controller", at)[0][:, 3:5]
                truth = (self.camera.theta, self.camera.alpha)
                payloads = (fx.estimates(at, vision, truth, values("compensator", at)[0], self.x_true)
                            if "compensator" in self._pick else fx.estimates(at, vision, truth))
                log.write_many(topics["/cosim/estimates"], at.tolist(), payloads)

    def _write_tf(self, at: np.ndarray, q: np.ndarray, target: np.ndarray | None) -> None:
        if len(at):
            times = at.tolist()
            self.log.write_many(self._topics["/tf"], times, self._transforms(times, q, target))

    def _marks(self, s: np.ndarray) -> list[list[tuple[float, float]]]:
        """Both marks' image points (px) of each of a camera's delivered features s (n x 3:
        x1, y1, d_I), the second from `CameraModel.second_marks`."""
        second = self.camera.second_marks(s)
        return [[(a, b), (c, d)] for (a, b), (c, d) in zip(s[:, :2].tolist(), second.tolist())]

    def _write_camera(self, at: np.ndarray, cams: np.ndarray, targets: np.ndarray, have: np.ndarray) -> None:
        """The /camera/image and /camera/annotations messages at the times `at` from the two cameras'
        features (`have`: whether the target camera has reported yet); the PNGs are encoded in the
        log's thread (`McapLog.background`), a batch per window of the log, while the observers go on."""
        times = at.tolist()
        measured = self._marks(cams)
        known = have.tolist()
        desired = [m if k else [] for m, k in zip(self._marks(np.where(have[:, None], targets, 0.0)), known)]
        marks = list(zip(measured, desired))
        frames = []     # a batch per window of the log: it writes the first while the next are drawn
        for a, b in self.log.window_runs(at):
            batch = self.log.background(_images, self._encoder, times[a:b], marks[a:b])
            frames += [_Frame(batch, k) for k in range(b - a)]
        errors = [math.dist(s, s_d) for s, s_d in zip(cams.tolist(), targets.tolist())]
        self.log.write_many(self._topics["/camera/image"], times, frames)
        self.log.write_many(self._topics["/camera/annotations"], times, fx.image_annotations_batch(
            times, measured, desired, [e if k else None for e, k in zip(errors, known)]))

    def _write_scene(self, end_ns: int) -> None:
        """The /scene messages from the start to `end_ns`, each with the whole scene (so any seek shows it)."""
        start = self.system.start_ns
        path = self._desired_path()
        if self.log.live and (end_ns - start) % self.scene_step:    # else `on_chunk` just sent it, path whole
            self.log.preview(self._topics["/scene"], end_ns, self._scenes([end_ns], path)[0])
        times = range(start, end_ns + 1, self.scene_step)
        for t_ns, payload in zip(times, self._scenes(times, path)):
            self.log.write(self._topics["/scene"], t_ns, payload, live=False)

    def _scenes(self, times, path) -> list[bytes]:
        return fx.scene_updates(times, self.plant, self.camera, path, with_target=self.roles.target is not None)
