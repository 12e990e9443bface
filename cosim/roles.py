"""Which instance plays which part of the paper's loop, and the names the parts share.

The one place that knows the loop's anatomy: a system (before a run) and a log
(after it) both describe their instances as (name, FMU model) and their
connections as (source, output, target, input); `find_roles` reads the parts
off those. Everything that needs "the camera" or "the plant" (the run's
summary, the Foxglove view, validation, figures, loop analysis) asks here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np

__all__ = ["Roles", "find_roles", "PLANT", "CAMERA", "TARGET", "VISUAL_CONTROLLER", "COMPENSATOR",
           "ROBOT_PARAMETERS", "captured_frames"]

# the component FMUs' model names
PLANT, CAMERA, TARGET, VISUAL_CONTROLLER, COMPENSATOR = "Plant", "Camera", "Target", "VisualController", "Compensator"

ROBOT_PARAMETERS = ("d12", "a2", "a3", "m3", "a1", "d3")
"""The robot's dynamic parameters X in the order of the compensator's estimate X_hat[1..6]
(docs/model.md section 1.1); each is a Plant parameter of the same name."""


@dataclass(frozen=True)
class Roles:
    """Instance names per part; None where the system has no such part."""

    plant: str | None = None
    camera: str | None = None            # the camera watching the plant's tool
    target: str | None = None
    target_camera: str | None = None     # the camera watching the target (desired features)
    visual_controller: str | None = None
    compensator: str | None = None


def find_roles(instances: Iterable[tuple[str, str]],
               connections: Iterable[tuple[str, str, str, str]]) -> Roles:
    """The parts of a loop from its instances (name, model) and scalar connections
    (source, output, target, input). The first instance of a model takes its part; a Camera is
    the tool's camera if the plant drives its point p, the target's camera if the target does."""
    instances, connections = list(instances), list(connections)

    def first(model: str) -> str | None:
        return next((name for name, fmu in instances if fmu == model), None)

    plant, target = first(PLANT), first(TARGET)
    camera = target_camera = None
    for name, fmu in instances:
        if fmu != CAMERA:
            continue
        sources = {src for src, _, dst, inp in connections if dst == name and inp.startswith("p[")}
        if plant is not None and plant in sources and camera is None:
            camera = name
        elif target is not None and target in sources and target_camera is None:
            target_camera = name
    return Roles(plant=plant, camera=camera, target=target, target_camera=target_camera,
                 visual_controller=first(VISUAL_CONTROLLER), compensator=first(COMPENSATOR))


def captured_frames(n_frames: int, delay_frames: int) -> np.ndarray:
    """Which capture each delivered frame shows: frame j shows capture max(j - d, 0), d the
    camera's delay in frames (docs/model.md section 6); captures and frames count from 0."""
    return np.maximum(np.arange(n_frames) - int(delay_frames), 0)
