"""Shipped study files (docs/studies.md); data only."""
