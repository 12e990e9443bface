"""Shared fixtures: the component FMUs are built once per test session."""

import functools
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from cosim.fmu import build

from cosim.record import reader as log_reader
from cosim.fmu.spec import COMPONENT_FOLDERS
from cosim.run import RunOptions, run_scenario
from cosim.system.scenario import load_scenario, shipped_scenarios


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    """A folder holding freshly built FMI 2.0 FMUs of every component."""
    out = tmp_path_factory.mktemp("fmus")
    build.build_all(out)
    return out


@pytest.fixture(scope="session")
def fmu_paths(fmu_dir) -> dict[str, Path]:
    """Model name -> FMI 2.0 FMU path, e.g. fmu_paths['Camera']."""
    return {p.stem: p for p in fmu_dir.glob("*.fmu")}


class PaperRun:
    """One shipped scenario's run: (scenario, summary, log) with the log read (by cosim.log_reader) once,
    when first asked for; several test modules look at the same logs."""

    def __init__(self, scenario, summary):
        self.scenario, self.summary = scenario, summary

    @functools.cached_property
    def log(self):
        return log_reader.read_log(self.summary.log_path)

    def __getitem__(self, i):
        return (self.scenario, self.summary)[i] if i in (0, 1) else self.log

    def __iter__(self):
        return iter((self.scenario, self.summary, self.log))


@pytest.fixture(scope="session")
def paper_logs(fmu_dir, tmp_path_factory) -> dict[str, PaperRun]:
    """Every shipped scenario run once, full length."""
    out = tmp_path_factory.mktemp("logs")
    logs = {}
    for name in shipped_scenarios():
        scenario = load_scenario(name, fmu_dir=fmu_dir)
        logs[name] = PaperRun(scenario, run_scenario(scenario, RunOptions(output=out / f"{name}.mcap")))
    return logs


@pytest.fixture(scope="session")
def fmi3_fmu_paths(fmu_dir) -> dict[str, Path]:
    """Model name -> FMI 3.0 FMU path (built into fmu_dir/fmi3 from the same sources). Two
    compilers at a time (each runs in a subprocess) halve the ~10 s this adds to a session."""
    with ThreadPoolExecutor(max_workers=2) as pool:
        built = list(pool.map(lambda f: build.build_component(f, fmu_dir, fmi_version=3), COMPONENT_FOLDERS))
    return {b.name: b.path for b in built}


@pytest.fixture(params=[2, 3], ids=["fmi2", "fmi3"])
def any_fmu_paths(request, fmu_paths, fmi3_fmu_paths) -> dict[str, Path]:
    """The FMI 2.0 and then the FMI 3.0 builds: a test using it runs against both."""
    return fmu_paths if request.param == 2 else fmi3_fmu_paths


AGREEMENT: list[str] = []


@pytest.fixture
def agreement():
    """Record one line of cross-engine agreement figures; the terminal summary prints them all."""
    return AGREEMENT.append


def pytest_terminal_summary(terminalreporter):
    if AGREEMENT:
        terminalreporter.section("cross-run agreement with our master (max |difference| per signal)")
        for line in AGREEMENT:
            terminalreporter.write_line(line)
