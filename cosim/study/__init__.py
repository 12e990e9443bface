"""Studies: many runs of one scenario over factors (a grid or a sampled design), one table row per run.

`read_study` reads a study file, `run_study` runs it (in-process or on Dask) and returns its table,
`cosim.study.plot` draws a table (stability map, histograms). See docs/studies.md.

The names below are looked up on first use: the command line imports `cosim.study.cli` to build
its parser, and importing the runner (fmpy, the master) with it would slow every command.
"""

from importlib import import_module

__all__ = ["Study", "StudyOptions", "StudyResult", "read_study", "design_rows", "check_study", "run_study",
           "read_table"]

_MODULE = {"StudyOptions": "execute", "StudyResult": "execute", "check_study": "execute", "run_study": "execute",
           "read_table": "execute", "Study": "spec", "design_rows": "spec", "read_study": "spec"}


def __getattr__(name: str):
    if name not in _MODULE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f".{_MODULE[name]}", __name__), name)


def __dir__():
    return sorted(set(globals()) | set(__all__))
