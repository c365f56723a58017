"""Bag analysis: step detection and metrics, plots, model validation (replay) and identification
(sysid)."""
