"""Read an FMU's model description, FMI 2.0 or 3.0, with one naming of value types.

fmpy names a variable's type as its FMI version does: ``Real``/``Integer`` in
FMI 2.0, ``Float64``/``Int32`` in FMI 3.0. The rest of the package (scenario
checks, the slave's readers, the log's JSON schemas) speaks FMI 2.0's names, so
FMI 3.0 names are mapped once here; `fmiVersion` still tells the versions apart.
FMI 3.0's independent variable (``time``, causality ``independent``) stays in
the list and is ignored by everything that filters on causality.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import fmpy
from fmpy.model_description import ModelDescription

from .file_version import file_version

__all__ = ["read", "shared", "has_feedthrough", "start_value", "FMI3_TO_FMI2_TYPES", "SUPPORTED_VERSIONS"]

FMI3_TO_FMI2_TYPES = {"Float64": "Real", "Int32": "Integer", "Boolean": "Boolean"}
SUPPORTED_VERSIONS = ("2.0", "3.0")


# per process: (path, stat of the file) -> the model description read from it, pickled; a study
# loads its scenario for every row, and parsing its four XML files was a quarter of a 0.3 s row
_READ: dict[tuple, bytes] = {}
_READ_MAX = 64


def read(path: str | Path) -> ModelDescription:
    """fmpy's model description of the FMU at `path`, FMI 3.0 types renamed as in FMI 2.0; a
    fresh object every call (the same file is parsed once per process, then unpickled: 0.25 ms
    instead of 1.5).

    Raises ValueError for an FMI version other than 2.0 or 3.0, or an FMI 3.0 type this
    package cannot exchange (e.g. Float32, String)."""
    key = file_version(Path(path).resolve())
    if key in _READ:
        return pickle.loads(_READ[key])
    md = _parse(path)
    if len(_READ) >= _READ_MAX:
        _READ.clear()
    _READ[key] = pickle.dumps(md)
    return md


_SHARED: dict[tuple, ModelDescription] = {}


def shared(path: str | Path) -> ModelDescription:
    """`read`'s model description of the FMU at `path`, one object per process and version of the
    file, for callers that only read it: a scenario's (a study loads one per row, and four copies
    were a fifth of a short row). Never to be modified: tests/test_unpack.py checks that runs of
    every kind, and the exports, leave it as parsed."""
    key = file_version(Path(path).resolve())
    md = _SHARED.get(key)
    if md is None:
        if len(_SHARED) >= _READ_MAX:
            _SHARED.clear()
        md = _SHARED[key] = read(path)
    return md


def _parse(path: str | Path) -> ModelDescription:
    md = fmpy.read_model_description(str(path))
    if md.fmiVersion not in SUPPORTED_VERSIONS:
        raise ValueError(f"FMI {md.fmiVersion} is not supported (supported: {', '.join(SUPPORTED_VERSIONS)})")
    if md.fmiVersion == "3.0":
        for v in md.modelVariables:
            if v.causality == "independent":
                continue
            if v.type not in FMI3_TO_FMI2_TYPES:
                raise ValueError(f"variable {v.name} is of type {v.type} (supported: "
                                 f"{', '.join(FMI3_TO_FMI2_TYPES)})")
            v.type = FMI3_TO_FMI2_TYPES[v.type]
    return md


def has_feedthrough(md: ModelDescription) -> bool:
    """Does some output depend directly on some input (ModelStructure; no list means it may)?"""
    return any(u.dependencies is None or len(u.dependencies) > 0 for u in md.outputs)


def start_value(v):
    """A variable's start value (fmpy keeps it as text) as a float, int or bool."""
    if v.type == "Real":
        return float(v.start)
    if v.type == "Integer":
        return int(v.start)
    return str(v.start).lower() in ("true", "1")
