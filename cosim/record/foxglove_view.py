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
from .mcap_log import McapLog, row_bytes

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


class FoxgloveView:
    """Observer writing the Foxglove topics of one run into `log`.

    Per tick it only keeps the raw values of the instances it watches; /tf and /cosim/image_error,
    written every tick, are queued in the log as those values and encoded a batch at a time
    (`messages.FrameTransformsBatch`, `messages.image_errors`) when the log flushes. Under the
    compiled executor it takes a chunk's values as blocks and stages the chunk's topics in the log
    at once (`on_blocks_end`), each with the place `on_values` would have written it at."""

    def __init__(self, log: McapLog, system: System, components, roles: Roles,
                 parameters: dict[str, dict], options: LogSettings = LogSettings()):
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
        self._width = {role: len(names[name]) for name, (role, _) in wanted.items() if name is not None}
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
        self._blocks: list[tuple[int, np.ndarray, list]] = []   # a chunk's (instance, times, raw rows)
        if log.live:
            self.on_values_block = None     # the log takes rows then, and so must the view

    def _register(self) -> dict[str, int]:
        """Register the topics and record them in the ``foxglove`` metadata record."""
        plan = {"/tf": ("foxglove.FrameTransforms", self.tf_step, self.roles.plant, self._encode_tf),
                "/scene": ("foxglove.SceneUpdate", self.scene_step, None, None)}
        if self.image:
            for topic, schema in _IMAGE_TOPICS.items():
                plan[topic] = (schema, self.image_step, self.roles.camera, None)
        if self.camera is not None:
            plan["/camera/calibration"] = ("foxglove.CameraCalibration", self.scene_step, self.roles.camera, None)
        if self.roles.visual_controller:
            plan["/cosim/image_error"] = ("scara_cosim.ImageError", self.error_step,
                                          self.roles.visual_controller, self._encode_image_error)
        if self.estimates:
            plan["/cosim/estimates"] = ("scara_cosim.Estimates", self.error_step, self.roles.visual_controller,
                                        self._encode_estimates)
        topics, record = {}, {}
        span = self.system.stop_ns - self.system.start_ns
        plots = {"scara_cosim.ImageError": display_schema.IMAGE_ERROR,
                 "scara_cosim.Estimates": display_schema.estimates_type("compensator" in self._pick)}
        for topic, (schema, step_ns, source, encoder) in plan.items():
            plot = plots.get(schema)
            data = plot.descriptor_set() if plot else display_schema.foxglove_descriptor_set(schema)
            topics[topic] = self.log.add_topic(topic, schema, data, encoder, live_thinned=topic in _IMAGE_TOPICS,
                                               encoding=display_schema.ENCODING,
                                               metadata=plot.channel_metadata() if plot else None)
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
            self._keep_path([latest[role][1]])

    def _keep_path(self, rows: list[bytes]) -> None:
        """Keep every n-th of the target's positions (at most about 2000 points; repeats are dropped
        in `_desired_path`), counting from the run's first."""
        skip = -self._path_seen % self._path_every
        self._path_rows += rows[skip::self._path_every]
        self._path_seen += len(rows)

    def on_values_block(self, instance: int, t_ns: np.ndarray, values: np.ndarray) -> None:
        """`runtime.protocols.BlockObserver`: kept until the chunk's blocks are all in."""
        self._blocks.append((instance, t_ns.copy(), row_bytes(values)))     # the rows' bytes: a copy

    def on_blocks_end(self) -> None:
        """The topics of the chunk's completed ticks, staged in the log (`McapLog.stage`) at the
        points where `on_values` would have written them; then the state `on_values` would have left."""
        blocks, self._blocks = self._blocks, []
        if not blocks:
            return
        # the chunk's ticks, each with the first instance this view watches that is due there: where
        # the tick before it is written
        t_all = np.concatenate([t for _, t, _ in blocks])
        i_all = np.concatenate([np.full(len(t), i) for i, t, _ in blocks])
        order = np.lexsort((i_all, t_all))
        t_all, i_all = t_all[order], i_all[order]
        first = np.concatenate(([True], t_all[1:] != t_all[:-1]))
        ticks, at_instance = t_all[first], i_all[first]
        if self._tick is None:
            done, at_ns, at_instance = ticks[:-1], ticks[1:], at_instance[1:]
        else:
            done, at_ns = np.concatenate(([self._tick], ticks[:-1])), ticks
        self._tick = int(ticks[-1])
        # per role: its points up to the chunk's end (its last one before, then the chunk's), raw rows
        history = {role: (np.array([t], dtype=np.int64), [raw]) for role, (t, raw) in self._latest.items()}
        for instance, t_ns, rows in blocks:
            role = self._role[instance]
            times, raws = history.get(role, (np.empty(0, dtype=np.int64), []))
            history[role] = (np.concatenate((times, t_ns)), raws + rows)
            if role == "target":
                self._keep_path(rows)
        self._stage(done, at_ns, at_instance, history)
        for role, (times, raws) in history.items():
            self._previous[role] = (int(times[-2]), raws[-2]) if len(raws) > 1 else self._previous.get(role)
            self._latest[role] = (int(times[-1]), raws[-1])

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

    def _topics_due(self, since, due) -> dict:
        """When each topic is written, the one rule for both ways of writing: per topic (in the
        order they are written at a tick; the annotations go with the image), whether it is due at
        ticks `since` ns after the start, given `due(role)`: whether that role has a new point there.
        `since` and what `due` gives are both numbers (`_emit`, one tick) or both arrays (`_stage`)."""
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

    def _emit(self, t_ns: int) -> None:
        """Write (or queue) every topic due at the completed tick `t_ns`."""
        since = t_ns - self._start
        latest = self._latest
        due = self._topics_due(since, lambda role: self._due(role, t_ns))
        if due["/tf"]:
            target = latest.get("target")
            self.log.write(self._topics["/tf"], t_ns, (latest["plant"][1], target[1] if target else None))
        if due.get("/camera/calibration"):
            self._write("/camera/calibration", t_ns, fx.camera_calibration(t_ns, self.camera))
        if self.log.live and since % self.scene_step == 0:   # a live view only (`_stage` never is)
            self.log.preview(self._topics["/scene"], t_ns, self._scenes([t_ns], self._desired_path())[0])
        if due.get("/camera/image"):
            self._write_camera(t_ns)
        if due.get("/cosim/image_error"):
            self.log.write(self._topics["/cosim/image_error"], t_ns, latest["visual_controller"][1])
        if due.get("/cosim/estimates"):
            self.log.write(self._topics["/cosim/estimates"], t_ns, (latest["visual_controller"][1],
                                                                    self._raw("compensator")))

    def _stage(self, done: np.ndarray, at_ns: np.ndarray, at_instance: np.ndarray, history: dict) -> None:
        """`_emit` of every tick in `done` (ns) at once, into `McapLog.stage`: tick k's messages as
        made where `on_values` of instance ``at_instance[k]`` at ``at_ns[k]`` would have made them,
        from `history` (per role: times and raw rows up to the chunk's end)."""
        if not len(done):
            return
        found = {}    # per role: the index of its latest point at each tick, and whether it is due there
        for role, (times, _) in history.items():
            k = np.searchsorted(times, done, side="right") - 1
            found[role] = (k, (k >= 0) & (times[np.maximum(k, 0)] == done))
        none = (np.full(len(done), -1), np.zeros(len(done), dtype=bool))
        since = done - self._start

        def stage(topic: str, rank: int, which: np.ndarray, items: list) -> None:
            self.log.stage(self._topics[topic], done[which], items, at_ns[which], at_instance[which], rank)

        def raws(role: str, which: np.ndarray) -> list:
            """The role's latest raw row at each tick of `which` (None where it has none yet)."""
            rows = history[role][1] if role in history else []
            return [rows[j] if j >= 0 else None for j in found.get(role, none)[0][which].tolist()]

        # ranks: the order in which `_emit` writes the topics
        due = self._topics_due(since, lambda role: found.get(role, none)[1])
        which = due["/tf"]
        stage("/tf", 0, which, list(zip(raws("plant", which), raws("target", which))))
        if "/camera/calibration" in due:
            which = due["/camera/calibration"]
            stage("/camera/calibration", 1, which,
                  [fx.camera_calibration(t, self.camera) for t in done[which].tolist()])
        if "/camera/image" in due:
            which = due["/camera/image"]
            frames = [self._camera_messages(t, camera, target) for t, camera, target in
                      zip(done[which].tolist(), raws("camera", which), raws("target_camera", which))]
            stage("/camera/image", 2, which, [image for image, _ in frames])
            stage("/camera/annotations", 3, which, [notes for _, notes in frames])
        if "/cosim/image_error" in due:
            which = due["/cosim/image_error"]
            stage("/cosim/image_error", 4, which, raws("visual_controller", which))
        if "/cosim/estimates" in due:
            which = due["/cosim/estimates"]
            stage("/cosim/estimates", 5, which, list(zip(raws("visual_controller", which), raws("compensator", which))))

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
        return fx.image_errors(times_ns, self._block(items, "visual_controller")[:, :3])

    def _encode_estimates(self, times_ns: list[int], items: list[tuple[bytes, bytes | None]]) -> list[bytes]:
        """/cosim/estimates payloads from queued (controller values, compensator values or None)."""
        vc, comp = zip(*items)
        vision = self._block(vc, "visual_controller")[:, 3:5]
        truth = (self.camera.theta, self.camera.alpha)
        if "compensator" not in self._pick:
            return fx.estimates(times_ns, vision, truth)
        if any(c is None for c in comp):     # no compensator value yet: not at these ticks
            return [self._encode_estimates([t], [item])[0] if item[1] is not None else
                    fx.estimates([t], vision[k:k + 1], truth, np.full((1, 9), np.nan), self.x_true)[0]
                    for k, (t, item) in enumerate(zip(times_ns, items))]
        return fx.estimates(times_ns, vision, truth, self._block(comp, "compensator"), self.x_true)

    def _write(self, topic: str, t_ns: int, payload: bytes) -> None:
        self.log.write(self._topics[topic], t_ns, payload)

    def _raw(self, role: str) -> bytes | None:
        latest = self._latest.get(role)
        return None if latest is None else latest[1]

    def _marks(self, s: list[float] | None) -> list[tuple[float, float]]:
        """Both marks' image points (px) from a camera's delivered features (None: no marks)."""
        if s is None:
            return []
        return [(float(s[0]), float(s[1])), self.camera.second_mark(s)]

    def _camera_messages(self, t_ns: int, camera: bytes, target_camera: bytes | None) -> tuple:
        """The /camera/image and /camera/annotations payloads from the two cameras' raw rows."""
        s = self._picked(camera, "camera")
        s_d = None if target_camera is None else self._picked(target_camera, "target_camera")
        measured, desired = self._marks(s), self._marks(s_d)
        enc = self._encoder
        image = fx.compressed_image(t_ns, enc.png(measured, desired), enc.format)
        error = math.dist(s, s_d) if s_d is not None else None
        return image, fx.image_annotations(t_ns, measured, desired, error)

    def _write_camera(self, t_ns: int) -> None:
        image, annotations = self._camera_messages(t_ns, self._raw("camera"), self._raw("target_camera"))
        self._write("/camera/image", t_ns, image)
        self._write("/camera/annotations", t_ns, annotations)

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
