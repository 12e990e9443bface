"""Validate a run from its MCAP log alone: integrity, co-simulation semantics, physics, the paper's claims.

Rules are data. A rule is a named table with a `check` (one of `CHECKS`) and
that check's parameters, e.g.

    [validation.converged]
    check = "error_below"
    limit_px = 1.0
    after_s = 5.0

The generic rules (integrity, semantics, physics) live in
``cosim/scenarios/_rules.toml``, which every shipped scenario extends; each
scenario file adds its own claims. The rules a run used are recorded in its log
(the scenario as run), so `validate` needs nothing but the log; `--rules FILE`
adds or replaces rules by name, for logs from elsewhere or to tighten a limit.

Every check returns a `Finding`: pass, fail, or skip (does not apply to this
log, e.g. the Lyapunov rule of law B on a law-A run), with the measured value
and the limit it was held to.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .. import config, geometry
from ..errors import RuleError, ScenarioError
from ..record.reader import Log
from ..roles import ROBOT_PARAMETERS, captured_frames
from ..system.scenario import SCENARIO_DIR
from ..system.system import NS_PER_S

__all__ = ["CHECKS", "Finding", "Report", "RuleError", "validate_log", "check_rules", "check_scenario_rules", "rules_for", "load_rules_file",
           "RULES_FILE"]

RULES_FILE = SCENARIO_DIR / "_rules.toml"
"""The generic rules, for a log that recorded none (e.g. one written by another tool)."""


class _Required:
    """Marks a check parameter without a default; `kind` is the type its value must have."""

    def __init__(self, kind):
        self.kind = kind


REQUIRED = _Required(float)          # a number the rule must give
REQUIRED_TEXT = _Required(str)



@dataclass
class Finding:
    rule: str
    check: str
    status: str                 # "pass" | "fail" | "skip"
    measured: str
    limit: str
    detail: str = ""

    def as_dict(self) -> dict:
        return {"rule": self.rule, "check": self.check, "status": self.status, "measured": self.measured,
                "limit": self.limit, "detail": self.detail}


@dataclass
class Report:
    log: str
    scenario: str
    outcome: str
    findings: list[Finding] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(f.status != "fail" for f in self.findings)

    def as_dict(self) -> dict:
        return {"log": self.log, "scenario": self.scenario, "outcome": self.outcome, "passed": self.passed,
                "findings": [f.as_dict() for f in self.findings]}

    def table(self) -> str:
        rows = [("rule", "check", "measured", "limit", "result")]
        rows += [(f.rule, f.check, f.measured, f.limit, f.status.upper()) for f in self.findings]
        widths = [max(len(r[k]) for r in rows) for k in range(4)]
        lines = [f"log {self.log} (scenario {self.scenario}, outcome {self.outcome})"]
        for k, r in enumerate(rows):
            lines.append("  ".join(c.ljust(w) for c, w in zip(r, widths)) + "  " + r[4])
            if k == 0:
                lines.append("-" * (sum(widths) + 2 * len(widths) + 6))
        for f in self.findings:
            if f.detail and f.status != "pass":
                lines.append(f"  {f.rule}: {f.detail}")
        n_fail = sum(f.status == "fail" for f in self.findings)
        n_skip = sum(f.status == "skip" for f in self.findings)
        lines.append(f"{len(self.findings) - n_fail - n_skip} passed, {n_fail} failed, {n_skip} skipped")
        return "\n".join(lines)


class Skip(Exception):
    """Raised by a check that does not apply to this log; the message says why."""


@dataclass
class Check:
    name: str
    func: Callable
    params: dict
    doc: str


CHECKS: dict[str, Check] = {}


def check(name: str, **params):
    """Register a check function f(log, params, context) -> (ok, measured, limit, detail)."""
    def register(func):
        CHECKS[name] = Check(name, func, params, (func.__doc__ or "").strip().splitlines()[0])
        return func
    return register


def check_rules(rules: dict, where: str = "validation") -> dict[str, dict]:
    """Rule tables with every parameter filled in from the check's defaults; RuleError if malformed."""
    if not isinstance(rules, dict):
        raise RuleError(f"{where}: must be a table of named rules")
    out = {}
    for name, rule in rules.items():
        if not isinstance(rule, dict):
            raise RuleError(f"{where}.{name}: must be a table with a 'check' key")
        kind = rule.get("check")
        if kind is None:
            raise RuleError(f"{where}.{name}.check: missing (which check the rule runs)")
        if kind not in CHECKS:
            raise RuleError(f"{where}.{name}.check: unknown check {kind!r}; known: {', '.join(sorted(CHECKS))}")
        spec = CHECKS[kind].params
        unknown = set(rule) - set(spec) - {"check", "description", "enabled"}
        if unknown:
            raise RuleError(f"{where}.{name}: unknown parameter(s) {', '.join(sorted(unknown))} for check "
                            f"{kind!r}; it takes: {', '.join(spec) or 'none'}")
        filled = {k: rule.get(k, v) for k, v in spec.items()}
        missing = [k for k, v in filled.items() if isinstance(v, _Required)]
        if missing:
            raise RuleError(f"{where}.{name}: check {kind!r} needs {', '.join(missing)}")
        for k, v in filled.items():
            text = isinstance(spec[k], str) or (isinstance(spec[k], _Required) and spec[k].kind is str)
            if v is None:
                continue
            if text and not isinstance(v, str):
                raise RuleError(f"{where}.{name}.{k}: expected a string, got {v!r}")
            if not text and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
                raise RuleError(f"{where}.{name}.{k}: expected a finite number, got {v!r}")
        if not isinstance(rule.get("enabled", True), bool):
            raise RuleError(f"{where}.{name}.enabled: expected true or false, got {rule['enabled']!r}")
        out[name] = {"check": kind, "enabled": bool(rule.get("enabled", True)),
                     "description": rule.get("description", ""), **filled}
    return out


def check_scenario_rules(scenario) -> None:
    """Check a loaded scenario's [validation] tables; ScenarioError naming the file and key if one is malformed."""
    try:
        check_rules(scenario.data.get("validation", {}))
    except RuleError as exc:
        key, _, reason = str(exc).partition(": ")
        raise ScenarioError(scenario.path, key, reason) from None


def rules_for(log: Log, files=(), overrides=()) -> dict[str, dict]:
    """The rules to hold `log` to: those its run recorded (the generic file if it recorded none), then
    the rule tables of `files` merged in by name, then `overrides` ("RULE.PARAM=VALUE"), checked."""
    rules = dict(log.scenario.get("validation") or load_rules_file(RULES_FILE))
    for path in files:
        for name, rule in load_rules_file(path).items():
            rules[name] = {**rules.get(name, {}), **rule}
    for text in overrides:
        try:
            keys, value = config.parse_override(text)
        except ValueError as exc:
            raise RuleError(str(exc)) from None
        if len(keys) != 2:
            raise RuleError(f"--set {text}: expected RULE.PARAMETER=VALUE")
        rules.setdefault(keys[0], {})[keys[1]] = value
    return check_rules(rules)


def load_rules_file(path: str | Path) -> dict:
    """The `[validation]` tables of a TOML file (a scenario file or a rules file)."""
    from ..system.scenario import read_scenario_file
    data = read_scenario_file(Path(path))
    return data.get("validation", {})


# ---------------------------------------------------------------------------------------------
# Helpers on logged signals


def _times_s(log: Log, instance: str) -> np.ndarray:
    _require(log, instance)
    return log.times_s(instance)


def _require(log: Log, instance: str):
    ch = log.channel(instance)
    if ch is None or len(ch) == 0:
        raise Skip(f"no /{instance} messages in the log")
    return ch


def _held(src_times: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Zero-order hold: the value at the last source time <= each time in `at`."""
    idx = np.searchsorted(src_times, at, side="right") - 1
    if (idx < 0).any():
        raise ValueError("a target time precedes the first source sample")
    return values[idx]


def _field(name: str) -> tuple[str, int | None]:
    """"x[2]" -> ("x", 1); "t_f" -> ("t_f", None)."""
    key, _, rest = name.partition("[")
    return (key, int(rest[:-1]) - 1) if rest else (key, None)


def _signal(log: Log, instance: str, name: str) -> np.ndarray:
    key, idx = _field(name)
    values = _require(log, instance).array(key)
    return values if idx is None else values[:, idx]


def _source(log: Log, instance: str, inp: str) -> tuple[str, str]:
    """The (instance, output) that feeds `instance.inp`; Skip if nothing does."""
    found = log.source(instance, inp)
    if found is None:
        raise Skip(f"nothing is connected to {instance}.{inp}")
    return found


def _camera_truth(log: Log, camera: str) -> geometry.CameraModel:
    return geometry.CameraModel.from_parameters(log.parameters(camera))


def _error_norm(log: Log, instance: str) -> tuple[np.ndarray, np.ndarray]:
    return _times_s(log, instance), np.linalg.norm(_require(log, instance).array("e"), axis=1)


def _controller(log: Log) -> str:
    name = log.roles.visual_controller
    if name is None:
        raise Skip("no VisualController instance in the log")
    return name


def _window(t: np.ndarray, window_s: float) -> np.ndarray:
    """The samples of the last window_s seconds; Skip if the log is not longer than the window."""
    if t[-1] - t[0] <= window_s:
        raise Skip(f"the log ({t[-1] - t[0]:.4g} s) is not longer than the {window_s:g} s window")
    return t >= t[-1] - window_s - 1e-12


def _fmt(x: float, unit: str = "") -> str:
    return f"{x:.4g}{' ' + unit if unit else ''}"


# ---------------------------------------------------------------------------------------------
# 1. Integrity


@check("readable")
def check_readable(log: Log, p: dict, ctx: dict):
    """CRCs valid and summary present: the file is a finished, undamaged MCAP."""
    ok = not log.problems and log.summary_counts is not None
    return ok, "ok" if ok else "damaged", "no damage", "; ".join(log.problems)


@check("complete")
def check_complete(log: Log, p: dict, ctx: dict):
    """The run reached its stop time: outcome 'complete' and not a .partial file."""
    run = log.metadata.get("run", {})
    start, stop = int(run.get("start_ns", 0)), int(run.get("stop_ns", 0))
    end = int(log.metadata.get("outcome", {}).get("end_ns", max((c.log_times[-1] for c in log.channels.values()
                                                                 if c.log_times), default=0)))
    reached = f"{log.outcome} at {(end - start) / NS_PER_S:.6g} of {(stop - start) / NS_PER_S:.6g} s"
    ok = log.outcome == "complete" and not log.partial
    detail = ""
    if not ok:
        error = log.metadata.get("outcome", {}).get("error", "")
        detail = (".partial log: " if log.partial else "") + reached + (f" ({error})" if error else "")
    return ok, reached, "complete", detail


@check("message_counts")
def check_message_counts(log: Log, p: dict, ctx: dict):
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
    return not bad, f"{len(bad)} wrong", "0 wrong", "; ".join(bad)


@check("monotonic_time")
def check_monotonic_time(log: Log, p: dict, ctx: dict):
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
                       f"(first at message {k + 1}, {ch.log_times[k]} -> {ch.log_times[k + 1]} ns)")
        if strict and ch.messages and "t" in ch.messages[0]:
            try:
                t_field = np.round(ch.array("t") * NS_PER_S).astype(np.int64)
            except KeyError:
                continue   # the fields rule reports it
            off = np.abs(t_field - (ch.times_ns - epoch))
            if off.max() > 1:
                bad.append(f"{topic}: field t differs from log time by up to {int(off.max())} ns")
    return not bad, f"{len(bad)} channels wrong", "0", "; ".join(bad)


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
            for k, msg in enumerate(ch.messages):
                why = _message_problem(msg, props, required)
                if why:
                    return f"message {k + 1}: {why}"
            return f"{key}: not {want} finite values"
    if any(len(m) != len(props) for m in ch.messages):
        k = next(k for k, m in enumerate(ch.messages) if len(m) != len(props))
        return f"message {k + 1}: {_message_problem(ch.messages[k], props, required)}"
    return None


@check("fields")
def check_fields(log: Log, p: dict, ctx: dict):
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
    return not bad, f"{len(bad)} channels wrong", "0", "; ".join(bad)


# ---------------------------------------------------------------------------------------------
# 2. Co-simulation semantics


@check("step_rate")
def check_step_rate(log: Log, p: dict, ctx: dict):
    """Each instance was observed exactly at start + k * its configured step."""
    start = int(log.metadata.get("run", {}).get("start_ns", 0))
    epoch = int(log.metadata.get("run", {}).get("epoch_ns", 0))
    worst, bad = 0, []
    for inst in log.instances:
        ch = log.channel(inst["name"])
        if ch is None or not len(ch):
            continue
        expected = start + epoch + inst["step_ns"] * np.arange(len(ch), dtype=np.int64)
        dev = int(np.abs(ch.times_ns - expected).max())
        worst = max(worst, dev)
        if dev:
            bad.append(f"/{inst['name']}: times off the {inst['step_ns']} ns grid by up to {dev} ns")
    return worst == 0, f"{worst} ns", "0 ns", "; ".join(bad)


@check("camera_delay", noise_sigmas=6.0, tolerance_px=1e-6)
def check_camera_delay(log: Log, p: dict, ctx: dict):
    """Camera output = projection (true parameters) of its source point, delayed exactly delay_frames frames."""
    cams = log.instances_of("Camera")
    if not cams:
        raise Skip("no Camera instance")
    worst, details, limit_all = 0.0, [], []
    for cam in cams:
        src, out = _source(log, cam, "p")
        truth = _camera_truth(log, cam)
        delay = int(log.parameter(cam, "delay_frames"))
        noise = float(log.parameter(cam, "noise_std"))
        t_cam = _require(log, cam).times_ns
        p_src = _held(_require(log, src).times_ns, _require(log, src).array(out), t_cam)
        captured = captured_frames(len(t_cam), delay)
        expected = geometry.project(p_src[captured], truth.theta, truth.alpha, truth.o, truth.t_c,
                                    truth.d_x)
        s = _require(log, cam).array("s")
        resid = np.abs(s - expected)
        if bool(log.parameter(cam, "clip")):
            resid = resid[_require(log, cam).array("in_view") > 0.5]
        limit = p["tolerance_px"] + p["noise_sigmas"] * noise
        limit_all.append(limit)
        m = float(resid.max()) if resid.size else 0.0
        worst = max(worst, m / limit)
        if m > limit:
            k = int(np.argmax(np.abs(s - expected).max(axis=1)))
            details.append(f"{cam}: |s - projection of {src}.{out} {delay} frame(s) earlier| up to {m:.3g} px "
                           f"(first worst at t = {t_cam[k] / NS_PER_S:.6g} s)")
        else:
            details.append(f"{cam}: max {m:.3g} px")
    ok = worst <= 1.0
    return ok, f"{worst:.3g} x limit", f"<= 1 x ({', '.join(f'{x:.3g} px' for x in limit_all)})", "; ".join(details)


@check("held_inputs", tolerance=0.0)
def check_held_inputs(log: Log, p: dict, ctx: dict):
    """Each connected input equals its source's output held from the source's last communication point."""
    jacobi = log.metadata.get("run", {}).get("algorithm") == "jacobi"
    ft = {i["name"]: i.get("feedthrough", True) for i in log.instances}
    worst, bad, skipped, n = 0.0, [], 0, 0
    for src, out, dst, inp in log.connections:
        if jacobi and ft.get(src, True):
            skipped += 1   # Jacobi reads a feedthrough source before its own inputs change: not in the log
            continue
        s_ch, d_ch = log.channel(src), log.channel(dst)
        if s_ch is None or d_ch is None or not len(s_ch) or not len(d_ch):
            continue
        expected = _held(s_ch.times_ns, _signal(log, src, out), d_ch.times_ns)
        diff = float(np.abs(_signal(log, dst, inp) - expected).max())
        n += 1
        worst = max(worst, diff)
        if diff > p["tolerance"]:
            bad.append(f"{src}.{out} -> {dst}.{inp}: differs by up to {diff:.3g}")
    detail = "; ".join(bad) + (f" ({skipped} connections from feedthrough sources not checkable in Jacobi)"
                               if skipped else "")
    if not n:
        raise Skip("no connection to check" + (f" ({skipped} skipped in Jacobi)" if skipped else ""))
    return not bad, f"{worst:.3g} over {n} inputs", f"<= {p['tolerance']:g}", detail


# ---------------------------------------------------------------------------------------------
# 3. Physics consistency


def _plant_geometry(log: Log, plant: str):
    return tuple(float(log.parameter(plant, k)) for k in ("l1", "l2", "h"))


@check("forward_kinematics", tolerance_m=1e-9, tolerance_m_s=1e-9)
def check_forward_kinematics(log: Log, p: dict, ctx: dict):
    """The tool position is the forward kinematics of q, and its velocity the kinematic Jacobian times q'."""
    plants = log.instances_of("Plant")
    if not plants:
        raise Skip("no Plant instance")
    worst_x, worst_v = 0.0, 0.0
    for plant in plants:
        l1, l2, h = _plant_geometry(log, plant)
        ch = _require(log, plant)
        q, q_dot = ch.array("q"), ch.array("q_dot")
        worst_x = max(worst_x, float(np.abs(ch.array("x") - geometry.forward_kinematics(q, l1, l2, h)).max()))
        worst_v = max(worst_v, float(np.abs(ch.array("x_dot") - geometry.tool_velocity(q, q_dot, l1, l2)).max()))
    ok = worst_x <= p["tolerance_m"] and worst_v <= p["tolerance_m_s"]
    return ok, f"{worst_x:.3g} m, {worst_v:.3g} m/s", f"{p['tolerance_m']:g} m, {p['tolerance_m_s']:g} m/s", ""


@check("image_jacobian", tolerance_rel=1e-9, tolerance_px_s=1e-6)
def check_image_jacobian(log: Log, p: dict, ctx: dict):
    """s' = alpha Rz(theta) R_ideal J(q, t_c, d_x) q' along the log, for cameras watching the plant."""
    worst, checked, details = 0.0, 0, []
    for cam in log.instances_of("Camera"):
        src, _ = _source(log, cam, "p")
        if log.instance(src) is None or log.instance(src)["fmu"] != "Plant":
            continue
        if int(log.parameter(cam, "rate_mode")) != 0:
            details.append(f"{cam}: finite-difference rate mode, not checked")
            continue
        truth = _camera_truth(log, cam)
        l1, l2, h = _plant_geometry(log, src)
        t_cam = _require(log, cam).times_ns
        s_ch = _require(log, src)
        q = _held(s_ch.times_ns, s_ch.array("q"), t_cam)
        q_dot = _held(s_ch.times_ns, s_ch.array("q_dot"), t_cam)
        captured = captured_frames(len(t_cam), log.parameter(cam, "delay_frames"))
        J = geometry.image_jacobian(q[captured], l1, l2, h, truth.t_c, truth.d_x)
        D = truth.alpha * geometry.camera_rotation(truth.theta)
        expected = np.einsum("ij,njk,nk->ni", D, J, q_dot[captured])
        s_dot = _require(log, cam).array("s_dot")
        scale = p["tolerance_px_s"] + p["tolerance_rel"] * np.abs(expected)
        worst = max(worst, float((np.abs(s_dot - expected) / scale).max()))
        checked += 1
    if not checked:
        raise Skip("no camera with the exact rate watches a Plant" + (f" ({'; '.join(details)})" if details else ""))
    return worst <= 1.0, f"{worst:.3g} x tolerance", "<= 1", "; ".join(details)


# ---------------------------------------------------------------------------------------------
# 4. The paper's claims (docs/model.md section 5)


@check("error_below", limit_px=REQUIRED, after_s=REQUIRED)
def check_error_below(log: Log, p: dict, ctx: dict):
    """The image error norm |e| stays below limit_px from after_s on."""
    t, e = _error_norm(log, _controller(log))
    sel = t >= p["after_s"] - 1e-12
    if not sel.any():
        raise Skip(f"the log ends before {p['after_s']} s")
    m = float(e[sel].max())
    first = t[np.argmax(e < p["limit_px"])] if (e < p["limit_px"]).any() else math.nan
    return m <= p["limit_px"], _fmt(m, "px"), f"<= {p['limit_px']:g} px after {p['after_s']:g} s", \
        f"|e| first below the limit at {first:.4g} s"


@check("rms_error", window_s=REQUIRED, max_px=None, min_px=None)
def check_rms_error(log: Log, p: dict, ctx: dict):
    """RMS of |e| over the last window_s is at most max_px (good tracking) or at least min_px (poor tracking)."""
    t, e = _error_norm(log, _controller(log))
    rms = float(np.sqrt(np.mean(e[_window(t, p["window_s"])] ** 2)))
    ok, limits = True, []
    if p["max_px"] is not None:
        ok &= rms <= p["max_px"]
        limits.append(f"<= {p['max_px']:g} px")
    if p["min_px"] is not None:
        ok &= rms >= p["min_px"]
        limits.append(f">= {p['min_px']:g} px")
    if not limits:
        raise RuleError("rms_error needs max_px or min_px")
    return ok, _fmt(rms, "px"), " and ".join(limits) + f" over the last {p['window_s']:g} s", ""


def _vision_estimates(log: Log):
    vc = _controller(log)
    cam, _ = _source(log, vc, "s")
    truth = _camera_truth(log, cam)
    ch = _require(log, vc)
    return vc, truth, ch.array("theta_hat"), ch.array("alpha_hat")


@check("estimates_settled", window_s=REQUIRED, limit_rel=REQUIRED)
def check_estimates_settled(log: Log, p: dict, ctx: dict):
    """theta_hat and alpha_hat each vary by at most limit_rel of their final value over the last window_s."""
    vc, truth, th, al = _vision_estimates(log)
    sel = _window(_times_s(log, vc), p["window_s"])
    drift_th = float(np.ptp(th[sel])) / max(abs(th[-1]), 1e-300)
    drift_al = float(np.ptp(al[sel])) / max(abs(al[-1]), 1e-300)
    m = max(drift_th, drift_al)
    return m <= p["limit_rel"], f"{drift_th:.3g} (theta), {drift_al:.3g} (alpha)", \
        f"<= {p['limit_rel']:g} over the last {p['window_s']:g} s", \
        f"final theta_hat {math.degrees(th[-1]):.4g} deg, alpha_hat {al[-1]:.4g} px"


@check("estimates_converge", max_fraction=REQUIRED)
def check_estimates_converge(log: Log, p: dict, ctx: dict):
    """The final estimate errors |theta_hat - theta|, |alpha_hat - alpha| are at most max_fraction of the initial ones."""
    vc, truth, th, al = _vision_estimates(log)
    f_th = abs(th[-1] - truth.theta) / max(abs(th[0] - truth.theta), 1e-300)
    f_al = abs(al[-1] - truth.alpha) / max(abs(al[0] - truth.alpha), 1e-300)
    return max(f_th, f_al) <= p["max_fraction"], f"{f_th:.3g} (theta), {f_al:.3g} (alpha)", \
        f"<= {p['max_fraction']:g} of the initial error", \
        f"theta_hat {math.degrees(th[0]):.4g} -> {math.degrees(th[-1]):.4g} deg (true {math.degrees(truth.theta):.4g}); " \
        f"alpha_hat {al[0]:.4g} -> {al[-1]:.4g} px (true {truth.alpha:.4g})"


@check("estimates_bounded", max_rel_error=REQUIRED)
def check_estimates_bounded(log: Log, p: dict, ctx: dict):
    """Every estimate (theta_hat, alpha_hat, the compensator's X_hat) stays within max_rel_error x |truth| of its truth."""
    vc, truth, th, al = _vision_estimates(log)
    errors = {"theta_hat": np.abs(th / truth.theta - 1.0), "alpha_hat": np.abs(al / truth.alpha - 1.0)}
    for comp in log.instances_of("Compensator"):
        plant, _ = _source(log, comp, "q")
        X = np.array([float(log.parameter(plant, k)) for k in ROBOT_PARAMETERS])
        rel = np.abs(_require(log, comp).array("X_hat") / X - 1.0)
        for k, name in enumerate(ROBOT_PARAMETERS):
            errors[f"X_hat[{name}]"] = rel[:, k]
    worst_name = max(errors, key=lambda n: float(errors[n].max()))
    worst = float(errors[worst_name].max())
    return worst <= p["max_rel_error"], f"{worst:.3g} ({worst_name})", \
        f"|estimate - truth| <= {p['max_rel_error']:g} |truth|", \
        "; ".join(f"{n} {float(v.max()):.3g}" for n, v in errors.items())


@check("velocity_error", window_s=REQUIRED, max_rad_s=REQUIRED)
def check_velocity_error(log: Log, p: dict, ctx: dict):
    """The compensator's velocity error |q' - q'_d| has RMS at most max_rad_s over the last window_s."""
    comp = log.roles.compensator
    if comp is None:
        raise Skip("no Compensator instance")
    t = _times_s(log, comp)
    err = np.linalg.norm(_require(log, comp).array("q_dot_err"), axis=1)
    sel = _window(t, p["window_s"])
    rms = float(np.sqrt(np.mean(err[sel] ** 2)))
    return rms <= p["max_rad_s"], _fmt(rms, "rad/s"), f"<= {p['max_rad_s']:g} rad/s over the last {p['window_s']:g} s", \
        f"RMS over the first {p['window_s']:g} s: {float(np.sqrt(np.mean(err[t <= t[0] + p['window_s']] ** 2))):.4g} rad/s"


@check("lyapunov", tolerance_rel=REQUIRED)
def check_lyapunov(log: Log, p: dict, ctx: dict):
    """Law B: V = 1/2 e'Pe + 1/2 p~' gamma p~ (true parameters) never rises by more than tolerance_rel of V(0)."""
    vc = _controller(log)
    if int(log.parameter(vc, "law")) != 1:
        raise Skip("the controller runs law A (the Lyapunov function of docs/model.md section 3 is law B's)")
    cam, _ = _source(log, vc, "s")
    truth = _camera_truth(log, cam)
    ch = _require(log, vc)
    V = geometry.lyapunov_law_b(ch.array("e"), ch.array("p_hat"), truth.theta, truth.alpha,
                                log.parameter(vc, "gamma"))
    rise = float(np.max(np.diff(V), initial=0.0)) / V[0]
    return rise <= p["tolerance_rel"], f"{rise:.3g} of V(0)", f"<= {p['tolerance_rel']:g}", \
        f"V from {V[0]:.4g} to {V[-1]:.4g}"


@check("compare_rms", against=REQUIRED_TEXT, factor=REQUIRED, window_s=REQUIRED)
def check_compare_rms(log: Log, p: dict, ctx: dict):
    """Across two logs (validate A --compare B): RMS |e| of B over the last window_s is at least factor x A's."""
    others = [o for o in ctx.get("compare", []) if o.name == p["against"]]
    if not others:
        raise Skip(f"needs --compare with a log of scenario {p['against']!r}")
    t, e = _error_norm(log, _controller(log))
    mine = float(np.sqrt(np.mean(e[_window(t, p["window_s"])] ** 2)))
    t2, e2 = _error_norm(others[0], _controller(others[0]))
    theirs = float(np.sqrt(np.mean(e2[_window(t2, p["window_s"])] ** 2)))
    ratio = theirs / mine if mine > 0 else math.inf
    return ratio >= p["factor"], f"{ratio:.3g}x ({theirs:.4g} vs {mine:.4g} px)", f">= {p['factor']:g}x", \
        f"against {others[0].path}"


# ---------------------------------------------------------------------------------------------
# 5. Settling metrics


def settling_metrics(log: Log, threshold: float = 0.02, min_step_px: float = 5.0) -> dict[str, dict]:
    """control.step_info of each feature axis, normalised from its start to the desired (final) value.

    Returns {axis: step_info dict} for the axes whose step is at least min_step_px.
    """
    import control
    vc = _controller(log)
    t = _times_s(log, vc)
    ch = _require(log, vc)
    s, s_d = ch.array("s"), ch.array("s_d")
    out = {}
    for k, axis in enumerate(("x1", "y1", "d_I")):
        step = s_d[-1, k] - s[0, k]
        if abs(step) < min_step_px:
            continue
        y = (s[:, k] - s[0, k]) / step
        out[axis] = control.step_info(y, T=t - t[0], SettlingTimeThreshold=threshold, yfinal=1.0)
    return out


@check("settling", max_settling_s=REQUIRED, max_overshoot_pct=REQUIRED, threshold=0.02, min_step_px=5.0)
def check_settling(log: Log, p: dict, ctx: dict):
    """Per feature axis (control.step_info): settling time within max_settling_s, overshoot within max_overshoot_pct."""
    metrics = settling_metrics(log, p["threshold"], p["min_step_px"])
    if not metrics:
        raise Skip(f"no feature axis moves by {p['min_step_px']:g} px or more")
    settle = max(m["SettlingTime"] for m in metrics.values())
    over = max(m["Overshoot"] for m in metrics.values())
    detail = "; ".join(f"{a}: rise {m['RiseTime']:.3g} s, settling {m['SettlingTime']:.3g} s, "
                       f"overshoot {m['Overshoot']:.3g} %" for a, m in metrics.items())
    ok = settle <= p["max_settling_s"] and over <= p["max_overshoot_pct"]
    return ok, f"{settle:.3g} s, {over:.3g} %", f"<= {p['max_settling_s']:g} s, <= {p['max_overshoot_pct']:g} %", detail


# ---------------------------------------------------------------------------------------------


def validate_log(log: Log, rules: dict, compare: list[Log] = ()) -> Report:
    """Run every enabled rule of `rules` (already checked by check_rules) on `log`."""
    report = Report(str(log.path), log.name, log.outcome)
    ctx = {"compare": list(compare)}
    for name, rule in rules.items():
        if not rule.get("enabled", True):
            continue
        kind = rule["check"]
        params = {k: v for k, v in rule.items() if k not in ("check", "enabled", "description")}
        try:
            ok, measured, limit, detail = CHECKS[kind].func(log, params, ctx)
            status = "pass" if ok else "fail"
        except Skip as why:
            status, measured, limit, detail = "skip", "-", "-", str(why)
        except RuleError:
            raise
        except (KeyError, ValueError, IndexError) as exc:   # the log lacks what the rule needs
            status, measured, limit, detail = "fail", "-", "-", f"cannot evaluate: {type(exc).__name__}: {exc}"
        report.findings.append(Finding(name, kind, status, measured, limit, detail))
    return report
