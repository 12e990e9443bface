"""Studies: many runs of one scenario over factors (a grid or a sampled design), one table row per run.

`read_study` reads a study file, `run_study` runs it (in-process or on Dask) and returns its table,
`cosim.study.plot` draws a table (stability map, histograms). See docs/studies.md.
"""

from .execute import StudyOptions, StudyResult, check_study, read_table, run_study
from .spec import Study, design_rows, read_study

__all__ = ["Study", "StudyOptions", "StudyResult", "read_study", "design_rows", "check_study", "run_study",
           "read_table"]
