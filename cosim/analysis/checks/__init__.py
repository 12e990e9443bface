"""The validation checks, one module per kind: integrity of the file, co-simulation semantics, physics, the paper's claims, the sensor.

Importing the package registers every check in `base.CHECKS`; a check computes
`Measurement`s (cosim.analysis.report) and never formats or judges them.
"""

from . import claims, integrity, physics, semantics, sensor
from .base import CHECKS, REQUIRED, REQUIRED_TEXT, Check, Skip, check
from .claims import settling_metrics

__all__ = ["CHECKS", "Check", "Skip", "check", "REQUIRED", "REQUIRED_TEXT", "settling_metrics",
           "integrity", "semantics", "physics", "claims", "sensor"]
