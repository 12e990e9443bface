"""Integrity checks: the file is a finished, undamaged MCAP whose channels hold what the run recorded."""

from __future__ import annotations

import json
import math

import numpy as np

from ...record.reader import Log
from ...system.system import NS_PER_S
from ..report import Measurement, Result
from .base import Skip, check

__all__ = ["check_readable", "check_complete", "check_message_counts", "check_monotonic_time", "check_fields"]


@check("readable")
def check_readable(log: Log, p: dict, ctx: dict) -> Result:
    """CRCs valid and summary present: the file is a finished, undamaged MCAP."""
    problems = list(log.problems)
    if log.summary_counts is None and not problems:
        problems.append("no summary statistics")
    return Result([Measurement(len(problems), "problems", 0, "==")], "; ".join(problems))


@check("complete")
def check_complete(log: Log, p: dict, ctx: dict) -> Result:
    """The run reached its stop time: outcome 'complete' and not a .partial file.

    The verdict is the run's outcome (a word the master recorded, and the file's name), not a
    comparison of numbers: a run can fail at its last step. The time it reached is the measurement.
    """
    run = log.metadata.get("run", {})
    start, stop = int(run.get("start_ns", 0)), int(run.get("stop_ns", 0))
    end = int(log.metadata.get("outcome", {}).get("end_ns", max((int(c.times_ns[-1]) for c in log.channels.values()
                                                                 if len(c)), default=0)))
    reached = f"{log.outcome} at {(end - start) / NS_PER_S:.6g} of {(stop - start) / NS_PER_S:.6g} s"
    ok = log.outcome == "complete" and not log.partial
    detail = ""
    if not ok:
        error = log.metadata.get("outcome", {}).get("error", "")
        detail = (".partial log: " if log.partial else "") + reached + (f" ({error})" if error else "")
    measured = Measurement((end - start) / NS_PER_S, "s", (stop - start) / NS_PER_S, ">=",
                           name=log.outcome + (", .partial" if log.partial else ""))
    return Result([measured], detail, passed=ok)


@check("message_counts")
def check_message_counts(log: Log, p: dict, ctx: dict) -> Result:
    """Every instance channel has one message per communication point, also per the summary."""
    run = log.metadata.get("run", {})
    if not log.instances:
        raise Skip("the log records no instances (metadata 'run.instances')")
    start, stop = int(run["start_ns"]), int(run["stop_ns"])
    bad = []
    for inst in log.instances:
        topic = f"/{inst['name']}"
        expected = (stop - start) // inst["step_ns"] + 1
        got = len(log.channels.get(topic, ()))
        summary = (log.summary_counts or {}).get(topic, got)
        if got != expected or summary != got:
            bad.append(f"{topic}: {got} read, {summary} in summary, {expected} expected")
    # the display topics (Foxglove view) record their own expected counts
    for topic, text in log.metadata.get("foxglove", {}).items():
        if not topic.startswith("/"):
            continue
        expected = json.loads(text)["expected_count"]
        got = len(log.channels.get(topic, ()))
        if got != expected:
            bad.append(f"{topic}: {got} read, {expected} expected (foxglove record)")
    return Result([Measurement(len(bad), "topics wrong", 0, "==")], "; ".join(bad))


@check("monotonic_time")
def check_monotonic_time(log: Log, p: dict, ctx: dict) -> Result:
    """Log times strictly increase per instance channel (never decrease on others), and t matches log time."""
    epoch = int(log.metadata.get("run", {}).get("epoch_ns", 0))
    instances = {f"/{i['name']}" for i in log.instances}
    bad = []
    for topic, ch in log.channels.items():
        dt = np.diff(ch.times_ns)
        strict = topic in instances
        n = int((dt <= 0).sum() if strict else (dt < 0).sum())
        if n:
            k = int(np.argmax(dt <= 0 if strict else dt < 0))
            bad.append(f"{topic}: {n} times {'not increasing' if strict else 'decreasing'} "
                       f"(first at message {k + 1}, {ch.times_ns[k]} -> {ch.times_ns[k + 1]} ns)")
        if strict and len(ch) and "t" in ch.fields:
            try:
                t_field = np.round(ch.array("t") * NS_PER_S).astype(np.int64)
            except KeyError:
                continue   # the fields rule reports it
            off = np.abs(t_field - (ch.times_ns - epoch))
            if off.max() > 1:
                bad.append(f"{topic}: field t differs from log time by up to {int(off.max())} ns")
    return Result([Measurement(len(bad), "channels wrong", 0, "==")], "; ".join(bad))


def _message_problem(msg: dict, props: dict, required: list) -> str | None:
    missing = [k for k in required if k not in msg]
    if missing:
        return "missing " + ", ".join(missing)
    extra = [k for k in msg if k not in props]
    if extra:
        return "unexpected " + ", ".join(extra)
    for key, spec in props.items():
        v = msg.get(key)
        if spec.get("type") == "array":
            if not isinstance(v, list) or not (spec.get("minItems", 0) <= len(v) <= spec.get("maxItems", 1 << 30)):
                return f"{key} is not an array of the declared length"
            vals = v
        else:
            vals = [v]
        for x in vals:
            if isinstance(x, bool) or x is None:
                continue
            if not isinstance(x, (int, float)) or not math.isfinite(x):
                return f"{key} = {x!r} is not a finite number"
    return None


def _fields_problem(ch, props: dict, required: list) -> str | None:
    """The first problem with channel `ch`'s fields, or None: whole-array checks first, and a
    message-by-message scan only to name the culprit."""
    for key, spec in props.items():
        try:
            values = ch.array(key)
        except (KeyError, ValueError, TypeError):
            values = None
        want = (len(ch), spec["minItems"]) if spec.get("type") == "array" else (len(ch),)
        if values is None or values.shape != want or not np.isfinite(values).all() \
                or spec.get("maxItems", want[-1]) != want[-1]:
            for k, msg in enumerate(ch.iter_messages()):
                why = _message_problem(msg, props, required)
                if why:
                    return f"message {k + 1}: {why}"
            return f"{key}: not {want} finite values"
    wrong = [k for n, k in ch.field_counts().items() if n != len(props)]
    if wrong:
        k = min(wrong)
        return f"message {k + 1}: {_message_problem(ch.message(k), props, required)}"
    return None


@check("fields")
def check_fields(log: Log, p: dict, ctx: dict) -> Result:
    """Every instance message has exactly its schema's fields, arrays of the declared length, finite numbers."""
    bad = []
    for inst in log.instances:
        ch = log.channel(inst["name"])
        if ch is None or not len(ch):
            continue   # message_counts reports it
        if ch.schema is None:
            bad.append(f"/{inst['name']}: no jsonschema")
            continue
        why = _fields_problem(ch, ch.schema.get("properties", {}), ch.schema.get("required", []))
        if why:
            bad.append(f"/{inst['name']}: {why}")
    return Result([Measurement(len(bad), "channels wrong", 0, "==")], "; ".join(bad))
