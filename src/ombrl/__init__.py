"""ombrl: offline model-based RL with calibrated dynamics models."""

__version__ = "0.1.0"
