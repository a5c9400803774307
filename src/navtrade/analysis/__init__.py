"""Metrics, critical values and fits on simulation results."""
