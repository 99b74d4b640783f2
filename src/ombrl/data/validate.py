"""Dataset checks with actionable messages: dims against the env, non-finite rows, emptiness, episode
order."""

from __future__ import annotations

import numpy as np

from ombrl.data.transitions import Transitions
from ombrl.envs import EnvSpec
from ombrl.errors import DatasetError


def nonfinite_rows(t: Transitions) -> np.ndarray:
    """[N] bool: rows with a NaN or inf in obs, actions, rewards or next_obs."""
    bad = ~np.isfinite(t.rewards)
    for arr in (t.obs, t.actions, t.next_obs):
        bad |= ~np.isfinite(arr).all(axis=1)
    return bad


def validate(t: Transitions, env: EnvSpec | None = None, drop_nonfinite: bool = False) -> Transitions:
    """Check `t` (against `env` if given); return it, or a copy without non-finite rows when asked to drop
    them."""
    source = t.meta.get("source", "dataset")
    if len(t) == 0:
        raise DatasetError(f"{source}: the dataset is empty", "generate or load a dataset with transitions")
    if env is not None:
        if t.obs_dim != env.obs_dim:
            raise DatasetError(f"{source}: observations have {t.obs_dim} dims but {env.gym_id} has "
                               f"{env.obs_dim}",
                               "pass the right --env for this file, or the right file for this env")
        if t.action_dim != env.action_dim:
            raise DatasetError(f"{source}: actions have {t.action_dim} dims but {env.gym_id} has "
                               f"{env.action_dim}",
                               "pass the right --env for this file, or the right file for this env")
    if np.any(np.diff(t.episode_ids) < 0):
        raise DatasetError(f"{source}: episode rows are not contiguous",
                           "sort transitions by episode, then time")
    bad = nonfinite_rows(t)
    if bad.any():
        where = np.flatnonzero(bad)
        if not drop_nonfinite:
            shown = ", ".join(map(str, where[:10])) + (" ..." if len(where) > 10 else "")
            raise DatasetError(f"{source}: {len(where)} of {len(t)} rows contain NaN or inf (rows {shown})",
                               "fix the data, or pass --drop-nonfinite to drop those rows")
        t = t.select(~bad)
        t.meta["dropped_nonfinite"] = int(len(where))
        if len(t) == 0:
            raise DatasetError(f"{source}: every row contains NaN or inf",
                               "the data is unusable; regenerate it")
    return t
