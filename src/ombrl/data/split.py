"""Episode-wise train/validation split and seeded subsampling."""

from __future__ import annotations

import numpy as np

from ombrl.data.transitions import Transitions
from ombrl.errors import ConfigError


def split_episodes(t: Transitions, val_fraction: float = 0.1, seed: int = 0) -> tuple[Transitions,
                                                                                      Transitions]:
    """Hold out whole episodes (about `val_fraction` of the transitions), chosen by a seeded shuffle.

    Splitting by episode keeps validation transitions out of the episodes the model trained on, so the
    validation score is not inflated by near-duplicate neighbouring steps.
    """
    if not 0.0 < val_fraction < 1.0:
        raise ConfigError(f"val_fraction must be in (0, 1), got {val_fraction}")
    episodes, lengths = np.unique(t.episode_ids, return_counts=True)
    if len(episodes) < 2:
        raise ConfigError(f"cannot split {len(episodes)} episode(s) into train and validation",
                          "a dataset needs at least two episodes for an episode-wise split")
    order = np.random.default_rng(seed).permutation(len(episodes))
    # Take shuffled episodes until the validation share is reached; keep at least one on each side.
    n_val = int(np.searchsorted(np.cumsum(lengths[order]), val_fraction * len(t))) + 1
    val_eps = episodes[order[: min(n_val, len(episodes) - 1)]]
    is_val = np.isin(t.episode_ids, val_eps)
    return t.select(~is_val), t.select(is_val)


def subsample(t: Transitions, n: int, seed: int = 0) -> Transitions:
    """A seeded random subset of `n` transitions (order kept), e.g. the paper's 50K-point HPO subset."""
    if n >= len(t):
        return t
    idx = np.sort(np.random.default_rng(seed).choice(len(t), size=n, replace=False))
    return t.select(idx)
