"""Dataset checks with actionable messages: dims against the env, non-finite rows, emptiness, episode
order."""

from __future__ import annotations

import numpy as np

from ombrl.data.transitions import Transitions
from ombrl.envs import EnvSpec
from ombrl.errors import DatasetError


def flags(values: np.ndarray, what: str) -> np.ndarray:
    """[N] bool of a 0/1 (or bool) column such as `terminals`; DatasetError on any other value, which a
    cast to bool would silently read as True (nan, 2, -1)."""
    v = np.asarray(values).reshape(-1)
    if v.dtype == bool:
        return v.copy()
    bad = ~np.isin(v, (0, 1))  # nan is in neither
    if bad.any():
        where = np.flatnonzero(bad)
        shown = ", ".join(f"row {i}: {v[i]}" for i in where[:5]) + (" ..." if len(where) > 5 else "")
        raise DatasetError(f"{what} holds {len(where)} value(s) other than 0 and 1 ({shown})",
                           "flags must be 0/1 or booleans; fix or regenerate the file")
    return v.astype(bool)


def nonfinite_rows(t: Transitions) -> np.ndarray:
    """[N] bool: rows with a NaN or inf in obs, actions, rewards or next_obs."""
    bad = ~np.isfinite(t.rewards)
    for arr in (t.obs, t.actions, t.next_obs):
        bad |= ~np.isfinite(arr).all(axis=1)
    return bad


def validate(t: Transitions, env: EnvSpec | None = None, drop_nonfinite: bool = False) -> Transitions:
    """Check `t` (against `env` if given); return it, or a copy without the episodes that have a non-finite
    row when asked to drop them: a row dropped alone would join the steps before and after it into one
    episode (multi-step rollouts and the split would cross the gap)."""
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
                               "fix the data, or pass --drop-nonfinite to drop their episodes")
        episodes = np.unique(t.episode_ids[bad])
        drop = np.isin(t.episode_ids, episodes)
        t = t.select(~drop)
        t.meta["dropped_nonfinite"] = int(drop.sum())  # rows, the finite ones of those episodes included
        t.meta["dropped_nonfinite_episodes"] = int(len(episodes))
        if len(t) == 0:
            raise DatasetError(f"{source}: every row contains NaN or inf",
                               "the data is unusable; regenerate it")
    return t
