"""Running a system: component and observer protocols, exchange algorithms, the master, FMU slaves."""
