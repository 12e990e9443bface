"""The schemas of the display topics: Foxglove's own protobuf types, and this project's plot messages.

Foxglove's well-known types (``foxglove.FrameTransforms``, ``foxglove.SceneUpdate``, ...) come from
the ``foxglove-schemas-protobuf`` package, Foxglove's compiled ``.proto`` files (the same types as
foxglove-sdk's ``get_schema()``); `foxglove_descriptor_set` writes one with every file it depends on
(``google/protobuf/timestamp.proto`` among them), dependencies first, as MCAP's protobuf profile
asks.

The project's own plot messages, ``scara_cosim.ImageError`` and ``scara_cosim.Estimates``, are built
here in code, as the instance channels' are (`instance_schema`): ``t`` (simulation time, s) first,
then one ``double`` per value or a packed ``repeated double`` per vector (so every message of a
channel has one width), each field's unit and description in the channel's metadata
(``scara_cosim.fields``, the instance channels' key and form).
"""

from __future__ import annotations

import importlib
import json

from google.protobuf import descriptor_pb2

from .instance_schema import METADATA_KEY

__all__ = ["FOXGLOVE_TYPES", "foxglove_descriptor_set", "PlotMessage", "IMAGE_ERROR", "estimates_type",
           "ENCODING"]

ENCODING = "protobuf"      # the display topics' message (and schema) encoding
FOXGLOVE_TYPES = ("foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.CompressedImage",
                  "foxglove.ImageAnnotations", "foxglove.CameraCalibration", "foxglove.Log")


def foxglove_descriptor_set(name: str) -> bytes:
    """The FileDescriptorSet of Foxglove's message type `name` (e.g. ``foxglove.FrameTransforms``) and
    of every file it imports, each file after its dependencies."""
    package, _, short = name.partition(".")
    if package != "foxglove" or not short.isidentifier():
        raise ValueError(f"not a Foxglove message type: {name!r}")
    module = importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2")
    files, seen = [], set()

    def add(fd) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        files.append(descriptor_pb2.FileDescriptorProto.FromString(fd.serialized_pb))
    add(module.DESCRIPTOR)
    return descriptor_pb2.FileDescriptorSet(file=files).SerializeToString(deterministic=True)


class PlotMessage:
    """One of the project's plot message types: `message_name` (``scara_cosim.X``) and its fields
    after ``t``, each (name, length or None for a scalar, unit or a vector's units, description)."""

    def __init__(self, name: str, fields: list[tuple]):
        self.message_name = name
        self.fields = [("t", None, "s", "simulation time")] + list(fields)

    def descriptor_set(self) -> bytes:
        """A FileDescriptorSet with the one message type (proto3): field k + 1 is the k-th of `fields`."""
        package, _, short = self.message_name.rpartition(".")
        file = descriptor_pb2.FileDescriptorProto(name=f"{self.message_name}.proto", package=package, syntax="proto3")
        message = file.message_type.add(name=short)
        label = descriptor_pb2.FieldDescriptorProto
        for number, (field, length, _, _) in enumerate(self.fields, start=1):
            message.field.add(name=field, number=number, type=label.TYPE_DOUBLE,
                              label=label.LABEL_OPTIONAL if length is None else label.LABEL_REPEATED)
        return descriptor_pb2.FileDescriptorSet(file=[file]).SerializeToString(deterministic=True)

    def channel_metadata(self) -> dict[str, str]:
        """Each field's unit and description (and a vector's length), as the instance channels carry them."""
        rows = []
        for field, length, unit, description in self.fields[1:]:
            units = list(unit) if isinstance(unit, tuple) else [unit] * (length or 1)
            row = {"name": field, "units": units, "descriptions": [description] * (length or 1)}
            if length is not None:
                row["length"] = length
            rows.append(row)
        return {METADATA_KEY: json.dumps(rows, separators=(",", ":"))}


IMAGE_ERROR = PlotMessage("scara_cosim.ImageError", [("norm", None, "px", "|e| of the visual controller")])

_VISION = [("theta_hat", None, "rad", "the visual controller's camera angle estimate"),
           ("theta", None, "rad", "the camera's true angle theta"),
           ("alpha_hat", None, "px", "the visual controller's focal length estimate"),
           ("alpha", None, "px", "the camera's true focal length alpha")]
_ROBOT = [("X_ratio", 6, "", "X_hat / X per robot parameter (d12, a2, a3, m3, a1, d3): 1 is the truth"),
          ("q_dot_err", 3, ("rad/s", "rad/s", "m/s"), "the compensator's velocity error q' - q'_d")]


def estimates_type(robot: bool) -> PlotMessage:
    """/cosim/estimates: the adaptive estimates beside the truth they estimate, for plotting; with
    `robot`, the compensator's estimates too."""
    return PlotMessage("scara_cosim.Estimates", _VISION + (_ROBOT if robot else []))
