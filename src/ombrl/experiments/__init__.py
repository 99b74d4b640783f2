"""Experiments: run folders, presets, the demo pipeline and reports."""
