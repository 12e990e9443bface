"""What a log records about its run: the scenario, every parameter, the FMUs' checksums, the system.

MCAP metadata records are string maps; structured values are JSON text. The
validation and figure code reads them back (`record.reader.Log`), so a log is
self-contained: no scenario file or FMU is needed to check it.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import subprocess
from pathlib import Path

from .. import __version__
from ..fmu.model_description import has_feedthrough
from ..system.scenario import Scenario, instance_parameters

__all__ = ["run_metadata"]


def _git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                             text=True, timeout=5)
        return out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def run_metadata(scenario: Scenario) -> dict[str, dict[str, str]]:
    """What the log records about the run, as MCAP metadata records (string maps)."""
    system = scenario.system
    params = {name: json.dumps(instance_parameters(scenario, name)) for name in scenario.model_descriptions}
    return {
        "scenario": {"name": scenario.name, "file": str(scenario.path),
                     "overrides": json.dumps(scenario.overrides), "as_run": json.dumps(scenario.data)},
        "parameters": params,
        "fmus": {name: f"{Path(p).name} sha256:{_sha256(p)}" for name, p in scenario.fmu_paths.items()},
        "run": {"package": "scara-cosim", "version": __version__, "git_commit": _git_commit(),
                "algorithm": system.algorithm, "base_step_ns": str(system.base_step_ns),
                "fmi_version": str(scenario.data.get("fmi_version", 2)),
                "start_ns": str(system.start_ns), "stop_ns": str(system.stop_ns), "epoch_ns": "0",
                "seed": str(scenario.data.get("seed", 0)),
                "instances": json.dumps([{"name": i.name, "fmu": i.fmu, "step_ns": i.step_ns,
                                          "feedthrough": has_feedthrough(scenario.model_descriptions[i.name])}
                                         for i in system.instances]),
                "connections": json.dumps([str(c) for c in system.connections]),
                "created_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")},
    }
