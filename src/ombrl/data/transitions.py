"""The in-memory dataset: a frozen bundle of aligned transition arrays."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ombrl.errors import DatasetError


@dataclass(frozen=True)
class Transitions:
    """N transitions (s, a, r, s') with episode bookkeeping. All arrays share the leading axis N."""

    obs: np.ndarray
    """[N, ds] float32 states s_t."""
    actions: np.ndarray
    """[N, da] float32 actions a_t."""
    rewards: np.ndarray
    """[N] float32 rewards r_t."""
    next_obs: np.ndarray
    """[N, ds] float32 next states s_{t+1}."""
    terminals: np.ndarray
    """[N] bool: s_{t+1} is terminal (the env's termination, not a time limit)."""
    timeouts: np.ndarray
    """[N] bool: the episode was truncated after this step (time limit or end of collection)."""
    episode_ids: np.ndarray
    """[N] int64 episode index, non-decreasing; rows of one episode are contiguous and in time order."""
    meta: dict = field(default_factory=dict, compare=False)
    """Free-form provenance (env name, source file, generator settings)."""

    def __post_init__(self) -> None:
        n = len(self.obs)
        names = ("obs", "actions", "rewards", "next_obs", "terminals", "timeouts", "episode_ids")
        bad = [f"{k} has {len(getattr(self, k))} rows" for k in names if len(getattr(self, k)) != n]
        if bad:
            raise DatasetError(f"transition arrays have mismatched lengths: obs has {n} rows, "
                               + ", ".join(bad),
                               "every array must have one row per transition")
        if self.obs.ndim != 2 or self.next_obs.shape != self.obs.shape:
            raise DatasetError(f"obs {self.obs.shape} and next_obs {self.next_obs.shape} must both be [N, "
                               "ds]")
        if self.actions.ndim != 2:
            raise DatasetError(f"actions must be [N, da], got shape {self.actions.shape}")
        if self.rewards.ndim != 1:
            raise DatasetError(f"rewards must be [N], got shape {self.rewards.shape}")

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def obs_dim(self) -> int:
        return self.obs.shape[1]

    @property
    def action_dim(self) -> int:
        return self.actions.shape[1]

    @property
    def n_episodes(self) -> int:
        return len(np.unique(self.episode_ids))

    def episode_returns(self) -> np.ndarray:
        """[n_episodes] undiscounted return of each episode, in episode order."""
        _, inverse = np.unique(self.episode_ids, return_inverse=True)
        return np.bincount(inverse, weights=self.rewards.astype(np.float64))

    def episode_lengths(self) -> np.ndarray:
        """[n_episodes] number of transitions of each episode."""
        return np.unique(self.episode_ids, return_counts=True)[1]

    def select(self, index: np.ndarray) -> "Transitions":
        """The rows at `index` (indices or a boolean mask), keeping their order."""
        return Transitions(self.obs[index], self.actions[index], self.rewards[index], self.next_obs[index],
                           self.terminals[index], self.timeouts[index], self.episode_ids[index],
                           dict(self.meta))

    @staticmethod
    def from_arrays(obs, actions, rewards, next_obs, terminals, timeouts, episode_ids,
                    meta=None) -> "Transitions":
        """Build with canonical dtypes (float32 arrays, bool flags, int64 ids)."""
        def f32(x):
            return np.asarray(x, dtype=np.float32)
        return Transitions(f32(obs), f32(actions), f32(rewards).reshape(-1), f32(next_obs),
                           np.asarray(terminals, dtype=bool).reshape(-1), np.asarray(timeouts,
                                                                                     dtype=bool).reshape(-1),
                           np.asarray(episode_ids, dtype=np.int64).reshape(-1), dict(meta or {}))

    @staticmethod
    def concatenate(parts: list["Transitions"]) -> "Transitions":
        """Stack datasets; episode ids are renumbered so episodes of different parts never merge."""
        ids, offset = [], 0
        for p in parts:
            _, inv = np.unique(p.episode_ids, return_inverse=True)
            ids.append(inv + offset)
            offset += int(inv.max()) + 1 if len(inv) else 0
        def cat(k):
            return np.concatenate([getattr(p, k) for p in parts])
        return Transitions(cat("obs"), cat("actions"), cat("rewards"), cat("next_obs"), cat("terminals"),
                           cat("timeouts"), np.concatenate(ids).astype(np.int64), dict(parts[0].meta))


def episode_ids_from_ends(ends: np.ndarray) -> np.ndarray:
    """[N] episode index of each row, given [N] bool 'episode ends after this row'."""
    ends = np.asarray(ends, dtype=bool)
    if not len(ends):
        return np.zeros(0, np.int64)
    return np.concatenate([[0], np.cumsum(ends[:-1])]).astype(np.int64)
