"""Loosely coupled Kalman fusion: filter algebra, the paper's filters, the ESKF."""
