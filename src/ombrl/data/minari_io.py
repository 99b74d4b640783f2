"""Minari local datasets: `<root>/<dataset_id>/data/main_data.hdf5`, one group per episode.

Read with h5py directly (the on-disk layout is Minari's documented format), so reading a local dataset
needs neither the `minari` package nor a registered dataset path.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ombrl.data.hdf5 import open_hdf5, read_array
from ombrl.data.transitions import Transitions
from ombrl.errors import DatasetError

EPISODE_KEYS = ("observations", "actions", "rewards", "terminations", "truncations")


def minari_file(path: str | os.PathLike) -> Path:
    """The main_data.hdf5 of a Minari dataset given the dataset directory, its data/ folder or the file."""
    p = Path(path)
    for candidate in (p, p / "data" / "main_data.hdf5", p / "main_data.hdf5"):
        if candidate.is_file():
            return candidate
    raise DatasetError(f"no Minari dataset at {p}: expected {p / 'data' / 'main_data.hdf5'}",
                       "pass the dataset directory, e.g. ~/.minari/datasets/mujoco/hopper/medium-v0")


def _episode_order(name: str) -> int:
    try:
        return int(name.rsplit("_", 1)[1])
    except (IndexError, ValueError):
        raise DatasetError(f"unexpected group '{name}' in a Minari file",
                           "episode groups are named episode_<k>") from None


def read_minari(path: str | os.PathLike) -> Transitions:
    """Read every episode of a local Minari dataset into Transitions (obs has T+1 rows per episode)."""
    file = minari_file(path)
    parts = {k: [] for k in ("obs", "actions", "rewards", "next_obs", "terminals", "timeouts", "ids")}
    with open_hdf5(file) as f:
        names = sorted((k for k in f.keys() if k.startswith("episode_")), key=_episode_order)
        if not names:
            raise DatasetError(f"{file}: no episode groups found",
                               "a Minari file has groups episode_0, episode_1, ...")
        for eid, name in enumerate(names):
            g = f[name]
            missing = [k for k in EPISODE_KEYS if k not in g]
            if missing:
                raise DatasetError(f"{file}: {name} lacks {missing}",
                                   f"each episode needs {list(EPISODE_KEYS)}")
            ep = {k: read_array(g, k) for k in EPISODE_KEYS}
            steps = len(ep["actions"])
            if len(ep["observations"]) != steps + 1 or any(len(ep[k]) != steps for k in EPISODE_KEYS[2:]):
                raise DatasetError(f"{file}: {name} has inconsistent lengths "
                                   f"{ {k: len(v) for k, v in ep.items()} }",
                                   "an episode of T steps stores T+1 observations and T of everything else")
            if steps == 0:
                continue
            parts["obs"].append(ep["observations"][:-1])
            parts["next_obs"].append(ep["observations"][1:])
            parts["actions"].append(ep["actions"])
            parts["rewards"].append(ep["rewards"])
            terminals = ep["terminations"].astype(bool)
            timeouts = ep["truncations"].astype(bool)
            timeouts[-1] |= not terminals[-1]  # an episode that stops without a flag was cut
            parts["terminals"].append(terminals)
            parts["timeouts"].append(timeouts)
            parts["ids"].append(np.full(steps, eid))
    if not parts["obs"]:
        raise DatasetError(f"{file}: the dataset is empty", "every episode has zero steps")
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return Transitions.from_arrays(cat["obs"], cat["actions"], cat["rewards"], cat["next_obs"],
                                   cat["terminals"],
                                   cat["timeouts"], cat["ids"], {"source": str(file), "layout": "minari"})
