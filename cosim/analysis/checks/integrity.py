"""Integrity checks: the file is a finished, undamaged MCAP whose channels hold what the run recorded."""

from __future__ import annotations

import json
import math

import numpy as np

from ...config import shorten
from ...record.reader import Log
from ...system.system import NS_PER_S
from ..report import Measurement, Result
from .base import Skip, check

__all__ = ["check_readable", "check_run_record", "check_complete", "check_message_counts", "check_monotonic_time",
           "check_fields", "RUN_SYSTEM"]

RUN_SYSTEM = ("algorithm", "base_step_ns", "start_ns", "stop_ns", "epoch_ns", "instances", "connections")
"""The run record's keys that say what system ran (cosim.record.metadata writes them)."""


@check("readable")
def check_readable(log: Log, p: dict, ctx: dict) -> Result:
    """CRCs present and valid, summary present: the file is a finished, undamaged MCAP.

    A CRC the writer left out (0) is a problem too: every log this package writes has both, and
    without the data section's nothing would see a changed metadata record (the run's system)."""
    problems = list(log.problems)
    if log.summary_counts is None and not problems:
        problems.append("no summary statistics")
    problems += [f"the {section} has no CRC (0): damage to it cannot be seen" for section in log.crcs_absent]
    return Result([Measurement(len(problems), "problems", 0, "==")], "; ".join(problems))


def _run_record_problems(log: Log) -> list[str]:
    run = log.metadata.get("run", {})
    missing = [k for k in RUN_SYSTEM if k not in run]
    if missing:
        return [f"no {', '.join(missing)}"]
    out = []
    try:
        base, start, stop, epoch = (int(run[k]) for k in ("base_step_ns", "start_ns", "stop_ns", "epoch_ns"))
    except ValueError as exc:
        return [f"a time that is not a whole number of ns ({exc})"]
    if base <= 0 or start < 0 or epoch < 0 or stop <= start:
        out.append(f"times out of order: base step {base}, start {start}, stop {stop}, epoch {epoch} ns")
    if run["algorithm"] not in ("gauss-seidel", "jacobi"):
        out.append(f"algorithm {shorten(repr(run['algorithm']))} is not gauss-seidel or jacobi")
    instances, connections = json.loads(run["instances"]), json.loads(run["connections"])
    if not isinstance(instances, list) or not isinstance(connections, list):
        return out + ["instances and connections are not lists"]
    names = set()
    scenario_instances = log.scenario.get("instances") if isinstance(log.scenario, dict) else None
    if not isinstance(scenario_instances, dict):
        scenario_instances = {}
    for inst in instances:
        if not (isinstance(inst, dict) and isinstance(inst.get("name"), str) and isinstance(inst.get("fmu"), str)
                and type(inst.get("step_ns")) is int and isinstance(inst.get("feedthrough"), bool)):
            out.append(f"an instance that is not {{name, fmu, step_ns, feedthrough}}: {shorten(repr(inst))}")
            continue
        if inst["name"] in names:
            out.append(f"instance {inst['name']} recorded twice")
        names.add(inst["name"])
        ref = scenario_instances.get(inst["name"], {}).get("fmu")
        if isinstance(ref, str) and not ref.endswith(".fmu") and ref != inst["fmu"]:
            # a shipped component is named by its model: the two records must agree (the roles come from it)
            out.append(f"{inst['name']}: model {inst['fmu']!r}, but the scenario as run names {ref!r}")
        if base > 0 and (inst["step_ns"] <= 0 or inst["step_ns"] % base):
            out.append(f"{inst['name']}: step {inst['step_ns']} ns is not a positive multiple of {base} ns")
    for text in connections:
        why = _connection_problem(log, text, names)
        if why:
            out.append(f"connection {shorten(repr(text))}: {why}")
    return out


def _connection_problem(log: Log, text, names: set[str]) -> str | None:
    """Why `text` is not "instance.variable -> instance.variable" between recorded instances, each
    variable a field of its instance's channel (an array's index within its length), or None."""
    if not isinstance(text, str) or text.count("->") != 1:
        return "not 'source -> target'"
    for end in text.split("->"):
        name, dot, var = end.strip().partition(".")
        if name not in names or not dot:
            return f"{name!r} is not a recorded instance"
        ch = log.channel(name)
        props = (ch.schema or {}).get("properties", {}) if ch is not None else None
        if props is None:
            continue   # no messages: message_counts reports it
        key, bracket, index = var.partition("[")
        spec = props.get(key)
        if spec is None:
            return f"{name} has no field {key!r}"
        if bracket:
            if spec.get("type") != "array" or not index.endswith("]") or not index[:-1].isdigit() \
                    or not 1 <= int(index[:-1]) <= spec.get("maxItems", 0):
                return f"{var!r} is not an element of {name}.{key}"
        elif spec.get("type") == "array":
            return f"{var!r} names an array without an index"
    return None


@check("run_record")
def check_run_record(log: Log, p: dict, ctx: dict) -> Result:
    """The run record names one consistent system: every key there, times in whole ns with start < stop,
    each instance once on a positive multiple of the base step and of the model the scenario record names,
    each connection between two recorded instances and naming a field of each one's channel (other
    checks read these without questioning them)."""
    problems = _run_record_problems(log)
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
        ch = log.channels.get(topic)
        got = len(ch) if ch is not None else 0
        records = getattr(ch, "message_count", got) if ch is not None else 0    # a block channel's: fewer
        summary = (log.summary_counts or {}).get(topic, records)
        if got != expected or summary != records:
            bad.append(f"{topic}: {got} read ({records} messages, {summary} in summary), {expected} expected")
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
