"""Datasets: Transitions, D4RL/Minari I/O, validation, splits, normalization, generation."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from ombrl.data.d4rl import read_d4rl, write_d4rl
from ombrl.data.hdf5 import open_hdf5
from ombrl.data.minari_io import read_minari, resolve_minari_id, write_minari
from ombrl.data.normalize import Normalizer, model_inputs, model_targets
from ombrl.data.split import split_episodes, subsample
from ombrl.data.transitions import Transitions
from ombrl.data.validate import validate
from ombrl.envs import EnvSpec, get_env_spec, guess_env_spec
from ombrl.errors import DatasetError

__all__ = ["Transitions", "read_d4rl", "write_d4rl", "read_minari", "validate", "split_episodes", "subsample",
           "Normalizer", "model_inputs", "model_targets", "load_dataset", "resolve_env",
           "resolve_dataset_path", "write_minari"]


def _is_minari_file(path: Path) -> bool:
    with open_hdf5(path) as f:
        return "observations" not in f and any(k.startswith("episode_") for k in f.keys())


def resolve_dataset_path(path: str | os.PathLike) -> Path:
    """A dataset's path: the folder of a Minari id (`mujoco/hopper/medium-v0`, `minari:...`), else `path`."""
    folder = resolve_minari_id(path)
    return folder if folder is not None else Path(path).expanduser()


def load_dataset(path: str | os.PathLike, env: str | None = None, drop_nonfinite: bool = False,
                 ) -> tuple[Transitions, EnvSpec]:
    """Read a D4RL file or Minari dataset (directory, main_data.hdf5 or Minari id), find its env and validate
    it. A Minari dataset's metadata names its env and reference scores; those scores then normalize."""
    p = resolve_dataset_path(path)
    if p.is_dir() or (p.is_file() and _is_minari_file(p)):
        t = read_minari(p)
    else:
        t = read_d4rl(p, horizon=get_env_spec(env).horizon if env else 1000)
    spec = resolve_env(t, env, hint=str(p))
    if "ref_min_score" in t.meta and "ref_max_score" in t.meta:
        spec = dataclasses.replace(spec, ref_min_score=float(t.meta["ref_min_score"]),
                                   ref_max_score=float(t.meta["ref_max_score"]))
    return validate(t, spec, drop_nonfinite), spec


def resolve_env(t: Transitions, env: str | None, hint: str = "") -> EnvSpec:
    """The env named by the user, else by the file's metadata or name, else the only one with these dims."""
    if env:
        return get_env_spec(env)
    named = t.meta.get("env") or t.meta.get("env_name")
    if named:
        return get_env_spec(str(named))
    spec = guess_env_spec(t.obs_dim, t.action_dim, hint)
    if spec is None:
        raise DatasetError(f"cannot tell which environment {hint or 'this dataset'} comes from "
                           f"(obs dim {t.obs_dim}, action dim {t.action_dim})",
                           "pass --env hopper|walker2d|halfcheetah")
    return spec
