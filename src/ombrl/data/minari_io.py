"""Minari local datasets: `<root>/<dataset_id>/data/main_data.hdf5`, one group per episode, beside
`data/metadata.json` (env spec, reference scores).

Read with h5py directly (the on-disk layout is Minari's documented format), so reading a local dataset
needs no `minari` package. A dataset is named by its path or by its Minari id (`mujoco/hopper/medium-v0`,
or `minari:mujoco/hopper/medium-v0`), resolved as Minari does: under $MINARI_DATASETS_PATH, else
~/.minari/datasets. Writing goes through the `minari` package itself (`write_minari`), so what ombrl writes
is what `minari.load_dataset` opens.
"""

from __future__ import annotations

import json
import os
import re
import warnings
from pathlib import Path

import numpy as np

from ombrl.data.hdf5 import open_hdf5, read_array
from ombrl.data.transitions import Transitions
from ombrl.data.validate import flags
from ombrl.errors import DatasetError

EPISODE_KEYS = ("observations", "actions", "rewards", "terminations", "truncations")
PREFIX = "minari:"
_ID = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*-v\d+$")


def minari_root() -> Path:
    """Where Minari keeps local datasets: $MINARI_DATASETS_PATH, else ~/.minari/datasets."""
    return Path(os.environ.get("MINARI_DATASETS_PATH", Path.home() / ".minari" / "datasets")).expanduser()


def resolve_minari_id(name: str | os.PathLike) -> Path | None:
    """The dataset folder of a Minari id (`minari:ID`, or an ID such as mujoco/hopper/medium-v0 that is not
    an existing path); None when `name` is not an id. A missing id says where it looked."""
    text = str(name)
    explicit = text.startswith(PREFIX)
    dataset_id = text[len(PREFIX):] if explicit else text
    if not explicit and (Path(text).expanduser().exists() or not _ID.match(text)):
        return None
    folder = minari_root() / dataset_id
    if not (folder / "data" / "main_data.hdf5").is_file():
        raise DatasetError(f"no Minari dataset {dataset_id!r}: looked for "
                           f"{folder / 'data' / 'main_data.hdf5'} ($MINARI_DATASETS_PATH, else "
                           "~/.minari/datasets)",
                           "download it with `minari download ID`, set MINARI_DATASETS_PATH, or pass a path")
    return folder


def minari_metadata(path: str | os.PathLike) -> dict:
    """Env name and reference scores from a Minari dataset's data/metadata.json ({} when absent)."""
    file = minari_file(path)
    meta_path = file.with_name("metadata.json")
    if not meta_path.is_file():
        return {}
    try:
        meta = json.loads(meta_path.read_text())
        spec = json.loads(meta["env_spec"]) if isinstance(meta.get("env_spec"), str) else meta.get("env_spec")
    except (ValueError, KeyError, TypeError):
        return {}
    out = {k: meta[k] for k in ("ref_min_score", "ref_max_score", "dataset_id") if k in meta}
    if spec and spec.get("id"):
        out["env"] = spec["id"]
    return out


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
            terminals = flags(ep["terminations"], f"{file}: {name}/terminations")
            timeouts = flags(ep["truncations"], f"{file}: {name}/truncations")
            timeouts[-1] |= not terminals[-1]  # an episode that stops without a flag was cut
            parts["terminals"].append(terminals)
            parts["timeouts"].append(timeouts)
            parts["ids"].append(np.full(steps, eid))
    if not parts["obs"]:
        raise DatasetError(f"{file}: the dataset is empty", "every episode has zero steps")
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return Transitions.from_arrays(cat["obs"], cat["actions"], cat["rewards"], cat["next_obs"],
                                   cat["terminals"], cat["timeouts"], cat["ids"],
                                   {"source": str(file), "layout": "minari", **minari_metadata(path)})


def write_minari(dataset_id: str, t: Transitions, gym_id: str, ref_min_score: float, ref_max_score: float,
                 description: str = "", overwrite: bool = False) -> Path:
    """Write `t` as the Minari dataset `dataset_id` (under minari_root()) with the `minari` package, with the
    env spec and the reference scores in its metadata (so `minari.get_normalized_score` works on it)."""
    try:
        import minari
        from minari.data_collector import EpisodeBuffer
    except ImportError:
        raise DatasetError("writing Minari datasets needs the minari package",
                           "pip install 'ombrl[minari]' (minari==0.5.4)") from None
    folder = minari_root() / dataset_id
    if folder.exists():
        if not overwrite:
            raise DatasetError(f"Minari dataset {dataset_id!r} already exists ({folder})",
                               "pass --overwrite to replace it, or another --minari-id")
        minari.delete_dataset(dataset_id)
    starts = np.r_[0, np.flatnonzero(t.episode_ids[1:] != t.episode_ids[:-1]) + 1, len(t)]
    episodes = []
    for i, (a, b) in enumerate(zip(starts[:-1], starts[1:])):
        episodes.append(EpisodeBuffer(
            id=i, observations=np.concatenate([t.obs[a:b], t.next_obs[b - 1:b]]), actions=t.actions[a:b],
            rewards=t.rewards[a:b], terminations=t.terminals[a:b],
            truncations=t.timeouts[a:b] | (np.arange(a, b) == b - 1) & ~t.terminals[a:b]))
    with warnings.catch_warnings():  # minari warns about every metadata field left empty
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers(
            dataset_id, episodes, env=gym_id, algorithm_name="ombrl", author="ombrl",
            code_permalink="https://github.com/ombrl/ombrl", ref_min_score=ref_min_score,
            ref_max_score=ref_max_score, description=description or f"{len(t)} transitions made by ombrl",
            data_format="hdf5")
    return folder
