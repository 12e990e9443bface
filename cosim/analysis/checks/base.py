"""The check registry (`CHECKS`, filled by `@check`) and the helpers the checks share to read logged signals."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ... import geometry
from ...errors import Skip
from ...record.reader import Log

__all__ = ["CHECKS", "Check", "Skip", "check", "REQUIRED", "REQUIRED_TEXT", "BLOCK_ROWS", "row_blocks"]

BLOCK_ROWS = 1 << 16
"""Samples a check computes per-sample arrays for at a time (`row_blocks`)."""


class _Required:
    """Marks a check parameter without a default; `kind` is the type its value must have."""

    def __init__(self, kind):
        self.kind = kind

    def __repr__(self):
        return f"REQUIRED({self.kind.__name__})"


REQUIRED = _Required(float)          # a number the rule must give
REQUIRED_TEXT = _Required(str)


@dataclass
class Check:
    name: str
    func: Callable
    params: dict          # parameter -> its default, REQUIRED / REQUIRED_TEXT, or None (optional, no default)
    doc: str


CHECKS: dict[str, Check] = {}


def check(name: str, **params):
    """Register a check function f(log, params, context) -> report.Result under `name`.

    `params` declares the parameters a rule of this check takes and their defaults: the only place
    a default is written (rules files set only what differs, or what has no default).
    """
    def register(func):
        CHECKS[name] = Check(name, func, params, (func.__doc__ or "").strip().splitlines()[0])
        return func
    return register


# ---------------------------------------------------------------------------------------------
# Helpers on logged signals


def times_s(log: Log, instance: str) -> np.ndarray:
    require(log, instance)
    return log.times_s(instance)


def require(log: Log, instance: str):
    """The instance's channel; Skip if it has no messages."""
    ch = log.channel(instance)
    if ch is None or len(ch) == 0:
        raise Skip(f"no /{instance} messages in the log")
    return ch


def held_index(src_times: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Zero-order hold as indices: the last source sample at or before each time in `at`."""
    idx = np.searchsorted(src_times, at, side="right") - 1
    if (idx < 0).any():
        raise ValueError("a target time precedes the first source sample")
    return idx


def held(src_times: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Zero-order hold: the value at the last source time <= each time in `at`."""
    return values[held_index(src_times, at)]


def row_blocks(n: int, rows: int | None = None) -> list[slice]:
    """`n` samples as slices of at most `rows` (default `BLOCK_ROWS`): a check that derives several
    arrays per sample (a projection, a Jacobian) derives them block by block, so that its memory is
    the columns it reads and not a multiple of them."""
    rows = rows or BLOCK_ROWS
    return [slice(a, min(a + rows, n)) for a in range(0, n, rows)]


def _field(name: str) -> tuple[str, int | None]:
    """"x[2]" -> ("x", 1); "t_f" -> ("t_f", None)."""
    key, _, rest = name.partition("[")
    return (key, int(rest[:-1]) - 1) if rest else (key, None)


def signal(log: Log, instance: str, name: str) -> np.ndarray:
    """One logged variable ("x[2]" or "t") of `instance`, every message."""
    key, idx = _field(name)
    values = require(log, instance).array(key)
    return values if idx is None else values[:, idx]


def source(log: Log, instance: str, inp: str) -> tuple[str, str]:
    """The (instance, output) that feeds `instance.inp`; Skip if nothing does."""
    found = log.source(instance, inp)
    if found is None:
        raise Skip(f"nothing is connected to {instance}.{inp}")
    return found


def camera_truth(log: Log, camera: str) -> geometry.CameraModel:
    return geometry.CameraModel.from_parameters(log.parameters(camera))


def error_norm(log: Log, instance: str) -> tuple[np.ndarray, np.ndarray]:
    """Times (s) and |e| (px) of the visual controller `instance`."""
    return times_s(log, instance), np.linalg.norm(require(log, instance).array("e"), axis=1)


def controller(log: Log) -> str:
    name = log.roles.visual_controller
    if name is None:
        raise Skip("no VisualController instance in the log")
    return name


def window(t: np.ndarray, window_s: float) -> np.ndarray:
    """The samples of the last window_s seconds; Skip if the log is not longer than the window."""
    if t[-1] - t[0] <= window_s:
        raise Skip(f"the log ({t[-1] - t[0]:.4g} s) is not longer than the {window_s:g} s window")
    return t >= t[-1] - window_s - 1e-12


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x ** 2)))
