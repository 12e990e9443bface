"""Shared fixtures: the component FMUs are built once per test session, and so are the shipped scenarios'
full-length runs (`paper_logs`), in two other processes while the tests that do not need them run:
the modules that use them are run last. Under pytest-xdist the workers of one session share both
(one build, each run made once): see `_session_folder`."""

import contextlib
import fcntl
import functools
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from cosim.fmu import build

from cosim.record import reader as log_reader
from cosim.fmu.spec import COMPONENT_FOLDERS
from cosim.system.scenario import load_scenario
from paperruns import PaperRuns


def _session_folder(tmp_path_factory, name: str) -> Path:
    """Folder `name` of this test session, the same for all its xdist workers: their base folders
    (``popen-gw0``, ...) have one parent, fresh for each session."""
    base = tmp_path_factory.getbasetemp()
    folder = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / name
    folder.mkdir(exist_ok=True)
    return folder


@contextlib.contextmanager
def _locked(folder: Path):
    """Hold `folder`'s lock (an flock on ``<folder>.lock``) across the session's workers."""
    with open(folder.with_name(folder.name + ".lock"), "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        yield


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    """A folder holding freshly built FMI 2.0 FMUs of every component, the tick executor and the
    camera image's encoder (which a run with this folder loads from it; the encoder when it is also
    $SCARA_COSIM_FMU_DIR): the first worker builds them, the others find them up to date."""
    out = _session_folder(tmp_path_factory, "fmus")
    with _locked(out), ThreadPoolExecutor(max_workers=2) as pool:   # two compilers: both cores busy
        libraries = [pool.submit(build.build_executor, out), pool.submit(build.build_image_encoder, out)]
        list(pool.map(lambda f: build.build_component(f, out), COMPONENT_FOLDERS))
        for library in libraries:
            library.result()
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
        log = log_reader.read_log(self.summary.log_path)
        # every instance's channel decoded in the first pass: each channel asked for later would
        # cost a pass of its own over the file (its images decompressed again)
        log.load([inst.name for inst in self.scenario.system.instances])
        return log

    def __getitem__(self, i):
        return (self.scenario, self.summary)[i] if i in (0, 1) else self.log

    def __iter__(self):
        return iter((self.scenario, self.summary, self.log))


def _uses_paper_logs(item) -> bool:
    return "paper_logs" in getattr(item, "fixturenames", ())


def pytest_collection_modifyitems(session, config, items):
    """Modules with a test on the full-length logs go last, each kept whole (module fixtures are set up
    once), in their order: the runs started by `_paper_runs_ahead` then have the most time to finish."""
    late = {getattr(item, "module", None) for item in items if _uses_paper_logs(item)}
    items[:] = ([i for i in items if getattr(i, "module", None) not in late]
                + [i for i in items if getattr(i, "module", None) in late])
    config.stash[_WANTED] = bool(late)


_WANTED = pytest.StashKey[bool]()


@pytest.fixture(scope="session", autouse=True)
def _paper_runs_ahead(request, tmp_path_factory):
    """If a selected test wants `paper_logs`: start its runs now, in the background."""
    if not request.config.stash.get(_WANTED, False):
        yield None
        return
    # under pytest-xdist the workers split the runs: one process each, not two
    workers = 1 if os.environ.get("PYTEST_XDIST_WORKER") else 2
    runs = PaperRuns(request.getfixturevalue("fmu_dir"), _session_folder(tmp_path_factory, "logs"), workers=workers)
    yield runs
    runs.close()


@pytest.fixture(scope="session")
def paper_logs(fmu_dir, _paper_runs_ahead) -> dict[str, PaperRun]:
    """Every shipped scenario run once, full length (in other processes: see `_paper_runs_ahead`)."""
    summaries = _paper_runs_ahead.summaries()
    return {name: PaperRun(load_scenario(name, fmu_dir=fmu_dir), summary) for name, summary in summaries.items()}


@pytest.fixture(scope="session")
def fmi3_fmu_paths(fmu_dir) -> dict[str, Path]:
    """Model name -> FMI 3.0 FMU path (built into fmu_dir/fmi3 from the same sources). Two
    compilers at a time (each runs in a subprocess) halve the ~10 s this adds to a session."""
    with _locked(fmu_dir), ThreadPoolExecutor(max_workers=2) as pool:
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


@pytest.fixture
def kept(monkeypatch):
    """The figures the code under test saves, kept open (in saving order) instead of closed: pyplot's
    (held back from `close`) and the log figures' (`plot._Figures.save`, which draw without pyplot)."""
    import matplotlib.pyplot as plt
    from cosim.analysis.plot import _Figures
    figures = []
    monkeypatch.setattr(plt, "close", lambda fig=None: figures.append(fig))
    save = _Figures.save
    monkeypatch.setattr(_Figures, "save", lambda self, fig, stem: (figures.append(fig), save(self, fig, stem))[1])
    yield figures
    monkeypatch.undo()
    for fig in figures:
        plt.close(fig)
