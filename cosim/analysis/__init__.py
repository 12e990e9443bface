"""After a run: validation checks and report, figures, loop analysis."""
