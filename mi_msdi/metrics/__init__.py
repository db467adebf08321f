"""Metrics of motion quality."""
