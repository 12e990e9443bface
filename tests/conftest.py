"""Shared fixtures: the component FMUs are built once per test session."""

from pathlib import Path

import pytest

from cosim import build
from cosim.run import RunOptions, run_scenario
from cosim.scenario import load_scenario, shipped_scenarios
from logread import read_log


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    """A folder holding freshly built FMUs of every component."""
    out = tmp_path_factory.mktemp("fmus")
    build.build_all(out)
    return out


@pytest.fixture(scope="session")
def fmu_paths(fmu_dir) -> dict[str, Path]:
    """Model name -> FMU path, e.g. fmu_paths['Camera']."""
    return {p.stem: p for p in fmu_dir.glob("*.fmu")}


@pytest.fixture(scope="session")
def paper_logs(fmu_dir, tmp_path_factory):
    """Every shipped scenario run once, full length: name -> (scenario, summary, log as read by logread)."""
    out = tmp_path_factory.mktemp("logs")
    logs = {}
    for name in shipped_scenarios():
        scenario = load_scenario(name, fmu_dir=fmu_dir)
        summary = run_scenario(scenario, RunOptions(output=out / f"{name}.mcap"))
        logs[name] = (scenario, summary, read_log(summary.log_path))
    return logs
