"""scara-cosim: adaptive 3-D visual servoing of a SCARA robot as an FMI co-simulation."""

__version__ = "0.1.0"
