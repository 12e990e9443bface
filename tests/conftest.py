"""Shared fixtures: the component FMUs are built once per test session."""

from pathlib import Path

import pytest

from cosim import build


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
