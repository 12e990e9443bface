"""Handing a scenario to other FMI tools: an SSP archive, one closed-loop FMU."""
