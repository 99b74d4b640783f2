"""Dynamics models p(s', r | s, a): DMDN(D), DARMDN(D), ENS(K), their trainer and uncertainty heuristics."""

from ombrl.models.config import ModelConfig
from ombrl.models.fitted import FittedModel
from ombrl.models.mixture import Mixture
from ombrl.models.trainer import TrainConfig, fit
from ombrl.models.uncertainty import uncertainty

__all__ = ["ModelConfig", "FittedModel", "Mixture", "TrainConfig", "fit", "uncertainty"]
