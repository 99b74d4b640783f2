"""D4RL HDF5 files: read the v2 layout (next_observations, timeouts) and the older v0 layout; write v2."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ombrl.data.hdf5 import open_hdf5, read_array, scalar_attrs, write_hdf5
from ombrl.data.transitions import Transitions, episode_ids_from_ends
from ombrl.data.validate import flags
from ombrl.errors import DatasetError

REQUIRED_KEYS = ("observations", "actions", "rewards", "terminals")


def _infer_timeouts(terminals: np.ndarray, horizon: int) -> np.ndarray:
    """Time-limit ends for files without a `timeouts` key: an episode that has not terminated ends after
    `horizon` steps."""
    timeouts = np.zeros_like(terminals)
    step = 0
    for i, term in enumerate(terminals):
        step += 1
        if term:
            step = 0
        elif step == horizon:
            timeouts[i], step = True, 0
    return timeouts


def read_d4rl(path: str | os.PathLike, horizon: int = 1000) -> Transitions:
    """Read a D4RL HDF5 file. Episodes end at terminals or timeouts; a transition never spans two episodes.

    v2 files carry `next_observations`. Without it (v0), s' is the next row of the same episode, and the
    last row of every episode (including terminal rows, whose s' is not stored) is dropped; the row before it
    is then marked as a timeout, because the data stops there. Without `timeouts` (and in v0, beside them),
    time-limit ends are inferred from `horizon`. The last episode of a file that stops mid-episode is marked
    truncated.
    """
    with open_hdf5(path) as f:
        missing = [k for k in REQUIRED_KEYS if k not in f]
        if missing:
            raise DatasetError(f"{path}: not a D4RL file, missing keys {missing} (found {sorted(f.keys())})",
                               f"a D4RL file needs {list(REQUIRED_KEYS)} and ideally timeouts, "
                               "next_observations")
        arrays = {k: read_array(f, k) for k in REQUIRED_KEYS}
        for k in ("timeouts", "next_observations"):
            if k in f:
                arrays[k] = read_array(f, k)
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
    lengths = {k: len(v) for k, v in arrays.items()}
    if len(set(lengths.values())) != 1:
        raise DatasetError(f"{path}: arrays have different lengths {lengths}",
                           "every key must have one row per transition; the file is inconsistent")
    n = lengths["observations"]
    if n == 0:
        raise DatasetError(f"{path}: the dataset is empty", "generate or download a dataset with transitions")
    terminals = flags(arrays["terminals"], f"{path}: terminals")
    timeouts = (flags(arrays["timeouts"], f"{path}: timeouts") if "timeouts" in arrays
                else _infer_timeouts(terminals, horizon))
    if "next_observations" not in arrays and "timeouts" in arrays:
        # a v0 file whose timeouts miss time-limit cuts (some carry the key all False) would pair an episode's
        # last step with the next one's first observation: the cuts `horizon` implies are added
        timeouts |= _infer_timeouts(terminals | timeouts, horizon)
    timeouts[-1] |= not terminals[-1]  # the file ends: the last episode is cut there
    ends = terminals | timeouts
    ids = episode_ids_from_ends(ends)
    obs, meta = arrays["observations"], {**attrs, "source": str(path)}
    if "next_observations" in arrays:
        meta["layout"] = "d4rl-v2"
        return Transitions.from_arrays(obs, arrays["actions"], arrays["rewards"], arrays["next_observations"],
                                       terminals, timeouts, ids, meta)
    meta["layout"] = "d4rl-v0"
    keep = ~ends
    next_obs = np.concatenate([obs[1:], obs[-1:]])
    # The kept row just before each dropped end row is now the last row of its episode.
    new_last = np.zeros(n, dtype=bool)
    new_last[:-1] = keep[:-1] & ends[1:]
    t = Transitions.from_arrays(obs, arrays["actions"], arrays["rewards"], next_obs, np.zeros(n, bool),
                                new_last, ids, meta)
    if not keep.any():
        raise DatasetError(f"{path}: no transition has a next observation (every episode has one step)",
                           "a v0 file needs episodes of at least two steps, or a next_observations key")
    return t.select(keep)


def write_d4rl(path: str | os.PathLike, t: Transitions, compression: str | None = None,
               attrs: dict | None = None) -> Path:
    """Write `t` in the D4RL v2 layout, atomically (a temporary file renamed into place)."""
    arrays = {"observations": t.obs, "actions": t.actions, "rewards": t.rewards,
              "next_observations": t.next_obs, "terminals": t.terminals, "timeouts": t.timeouts}
    return write_hdf5(path, arrays, {**scalar_attrs(t.meta), **(attrs or {})}, compression=compression)
