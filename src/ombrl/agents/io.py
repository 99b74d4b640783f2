"""Saving and loading a policy: the actor's parameters (flax msgpack) beside a JSON description.

Loading runs no code from the file (no pickle), so a shared policy is safe to open.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path

import flax.serialization
import jax
import numpy as np

from ombrl.agents.sac import SAC, SACConfig, act
from ombrl.atomic import atomic_write_bytes
from ombrl.checkpoint import tree_bytes
from ombrl.errors import DatasetError


def save_actor(path: str | os.PathLike, sac: SAC, actor, info: dict | None = None) -> Path:
    """Write `path` (.msgpack, the parameters) and `path` with .json (dims, SAC config, `info`)."""
    path = Path(path)
    atomic_write_bytes(path, tree_bytes(actor))
    meta = {"obs_dim": sac.obs_dim, "action_dim": sac.action_dim, "sac": asdict(sac.cfg), **(info or {})}
    atomic_write_bytes(path.with_suffix(".json"), json.dumps(meta, indent=2).encode())
    return path


def load_actor(path: str | os.PathLike) -> tuple[SAC, dict, dict]:
    """(SAC, actor parameters, the JSON description) of a policy saved by `save_actor`."""
    path = Path(path)
    meta_path = path.with_suffix(".json")
    if not path.is_file() or not meta_path.is_file():
        raise DatasetError(f"no policy at {path} (expected {path.name} and {meta_path.name})",
                           "pass a file written by `ombrl data train-behavior` or `ombrl mopo`")
    meta = json.loads(meta_path.read_text())
    sac = SAC(meta["obs_dim"], meta["action_dim"], SACConfig(**meta["sac"]))
    # the actor's tree structure only: eval_shape traces SAC's init without running it (running it, critics
    # and optimizers included, cost about 5 CPU s per load, most of `ombrl play`'s start)
    template = jax.eval_shape(sac.init, jax.random.PRNGKey(0)).actor
    try:
        actor = flax.serialization.from_bytes(template, path.read_bytes())
    except (ValueError, KeyError) as e:
        raise DatasetError(f"{path} does not hold this policy's parameters ({e})",
                           "re-export the policy") from None
    return sac, actor, meta


def batch_policy(sac: SAC, actor, deterministic: bool, seed: int = 0):
    """A numpy batch policy [n, ds] -> [n, da]; stochastic ones draw from a seeded key sequence."""
    key = [jax.random.PRNGKey(seed)]

    def policy(obs: np.ndarray) -> np.ndarray:
        key[0], k = jax.random.split(key[0])
        return np.asarray(act(sac, actor, np.asarray(obs, np.float32), k, deterministic))

    return policy
