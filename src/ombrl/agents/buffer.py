"""A fixed-size FIFO replay buffer of transitions on the host (numpy), sampled with a seeded generator."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ombrl.agents.sac import Batch
from ombrl.atomic import temp_path

FIELDS = ("obs", "actions", "rewards", "next_obs", "dones")


class ReplayBuffer:
    """Ring buffer of (s, a, r, s', done) with capacity `size`."""

    def __init__(self, size: int, obs_dim: int, action_dim: int) -> None:
        self.size, self.ptr, self.full = size, 0, False
        self.data = {"obs": np.zeros((size, obs_dim), np.float32), "actions": np.zeros((size, action_dim),
                                                                                       np.float32),
                     "rewards": np.zeros(size, np.float32), "next_obs": np.zeros((size, obs_dim), np.float32),
                     "dones": np.zeros(size, np.float32)}

    def __len__(self) -> int:
        return self.size if self.full else self.ptr

    def add(self, obs, action, reward, next_obs, done) -> None:
        for k, v in zip(FIELDS, (obs, action, reward, next_obs, done)):
            self.data[k][self.ptr] = v
        self.ptr = (self.ptr + 1) % self.size
        self.full |= self.ptr == 0

    def sample(self, rng: np.random.Generator, batch: int) -> Batch:
        idx = rng.integers(0, len(self), size=batch)
        return Batch(*(self.data[k][idx] for k in FIELDS))

    def save(self, path: Path) -> None:
        tmp = temp_path(path)
        with open(tmp, "wb") as f:
            np.savez(f, ptr=self.ptr, full=self.full, **{k: v[: len(self)] for k, v in self.data.items()})
        tmp.replace(path)

    def load(self, path: Path) -> None:
        with np.load(path) as z:
            n = len(z["rewards"])
            for k in FIELDS:
                self.data[k][:n] = z[k]
            self.ptr, self.full = int(z["ptr"]), bool(z["full"])
