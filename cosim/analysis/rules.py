"""Rules as data: which checks a log is held to, with what parameters, checked before anything is measured.

A rule is a named table with a `check` (one of `CHECKS`) and that check's
parameters, e.g.

    [validation.converged]
    check = "error_below"
    limit_px = 1.0
    after_s = 5.0

A parameter's default is written once, in the check's declaration (`@check`);
a rules file sets only what has no default or differs from it.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

from .. import config
from ..errors import LogError, RuleError, ScenarioError
from ..record.reader import Log
from .checks import CHECKS
from .checks.base import _Required

__all__ = ["CHECKS", "RULES_FILE", "check_rules", "check_scenario_rules", "rules_for", "load_rules_file"]

# the shipped scenarios' folder, named without importing cosim.system.scenario (and the FMU build
# and fmpy with it): validating a log needs neither
RULES_FILE = Path(str(resources.files("cosim.scenarios") / "_rules.toml"))
"""The generic rules, for a log that recorded none (e.g. one written by another tool)."""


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
        if not isinstance(kind, str) or kind not in CHECKS:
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
    try:
        recorded = log.scenario
    except ValueError as exc:
        raise LogError(f"{log.path}: metadata scenario.as_run is not JSON ({exc})") from None
    recorded = recorded.get("validation") if isinstance(recorded, dict) else None
    if recorded is not None and not isinstance(recorded, dict):
        raise LogError(f"{log.path}: metadata scenario.as_run: 'validation' is not a table of rules")
    rules = dict(recorded or load_rules_file(RULES_FILE))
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
        if not isinstance(rules.setdefault(keys[0], {}), dict):   # a damaged log's recorded rule
            raise RuleError(f"--set {text}: rule {keys[0]!r} is not a table here ({rules[keys[0]]!r:.40})")
        rules[keys[0]] = {**rules[keys[0]], keys[1]: value}
    return check_rules(rules)


def load_rules_file(path: str | Path) -> dict:
    """The `[validation]` tables of a TOML file (a scenario file or a rules file)."""
    from ..system.scenario import read_scenario_file
    data = read_scenario_file(Path(path))
    return data.get("validation", {})
