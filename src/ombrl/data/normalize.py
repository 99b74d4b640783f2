"""Model inputs/targets and their standardization with training statistics only."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import numpy as np

from ombrl.data.transitions import Transitions

MIN_STD = 1e-6  # a constant column gets std 1 rather than a division by ~0


def model_inputs(t: Transitions) -> np.ndarray:
    """[N, ds + da] model input (s, a)."""
    return np.concatenate([t.obs, t.actions], axis=1)


def model_targets(t: Transitions, delta: bool = True) -> np.ndarray:
    """[N, ds + 1] model target (s' - s or s', r): observation dims then the reward, last."""
    state = t.next_obs - t.obs if delta else t.next_obs
    return np.concatenate([state, t.rewards[:, None]], axis=1)


@dataclass(frozen=True)
class Normalizer:
    """Per-column standardization x -> (x - mean) / std."""

    mean: np.ndarray
    """[dim] column means of the training data."""
    std: np.ndarray
    """[dim] column stds (1/N) of the training data; constant columns get 1."""

    @staticmethod
    def fit(x: np.ndarray) -> "Normalizer":
        x = np.asarray(x, dtype=np.float64)
        std = x.std(axis=0)
        return Normalizer(x.mean(axis=0).astype(np.float32), np.where(std < MIN_STD, 1.0,
                                                                      std).astype(np.float32))

    def apply(self, x):
        return (x - self.mean) / self.std

    def invert(self, z):
        return z * self.std + self.mean

    def to_dict(self) -> dict[str, np.ndarray]:
        return {"mean": np.asarray(self.mean), "std": np.asarray(self.std)}

    @staticmethod
    def from_dict(d: dict) -> "Normalizer":
        return Normalizer(np.asarray(d["mean"], np.float32), np.asarray(d["std"], np.float32))


# A pytree, so normalizers pass straight into jitted functions.
jax.tree_util.register_dataclass(Normalizer, data_fields=["mean", "std"], meta_fields=[])
