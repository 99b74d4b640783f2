"""Compact lossless storage of a dataset of contiguous episodes, for files shipped inside the package.

Within an episode s'_t is s_{t+1}, so only each episode's last next state is stored; the float arrays are
byte-shuffled and gzipped by HDF5. About 50 bytes per Hopper transition instead of 110. A buffer that still
packs to more than a file may be (the repository's limit) is written in parts of whole episodes.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ombrl.data.hdf5 import open_hdf5, read_array, scalar_attrs, write_hdf5
from ombrl.data.transitions import Transitions, episode_ids_from_ends
from ombrl.errors import DatasetError

_OPTS = {"compression": "gzip", "compression_opts": 9, "shuffle": True}


def _episode_ends(t: Transitions) -> np.ndarray:
    """[n_episodes] index of each episode's last row."""
    return np.flatnonzero(np.append(t.episode_ids[1:] != t.episode_ids[:-1], True))


def write_packed(path: str | os.PathLike, t: Transitions) -> Path:
    """Write `t` (contiguous episodes, s'_t = s_{t+1} inside each) compactly and atomically."""
    ends = _episode_ends(t)
    inner = np.setdiff1d(np.arange(len(t) - 1), ends)
    if not np.array_equal(t.next_obs[inner], t.obs[inner + 1]):
        raise DatasetError("next_obs differs from the next row's obs inside an episode",
                           "only datasets of contiguous episodes can be packed")
    arrays = {"observations": t.obs, "actions": t.actions, "rewards": t.rewards,
              "final_next_observations": t.next_obs[ends], "terminals": t.terminals, "timeouts": t.timeouts,
              "episode_ends": ends}
    return write_hdf5(path, arrays, scalar_attrs(t.meta), **_OPTS)


def read_packed(path: str | os.PathLike) -> Transitions:
    """The Transitions written by `write_packed`."""
    with open_hdf5(path) as f:
        d = {k: read_array(f, k) for k in ("observations", "actions", "rewards", "final_next_observations",
                                           "terminals", "timeouts", "episode_ends")}
        meta = {k: (v.item() if hasattr(v, "item") else v) for k, v in f.attrs.items()}
    obs, ends = d["observations"], d["episode_ends"]
    next_obs = np.empty_like(obs)
    next_obs[:-1] = obs[1:]
    next_obs[ends] = d["final_next_observations"]
    is_end = np.zeros(len(obs), bool)
    is_end[ends] = True
    return Transitions.from_arrays(obs, d["actions"], d["rewards"], next_obs, d["terminals"], d["timeouts"],
                                   episode_ids_from_ends(is_end), meta)


MAX_FILE_BYTES = 19 * 2**20
"""Largest file a shipped buffer may be: under the repository's 20 MiB limit on files."""


def part_paths(path: str | os.PathLike, n: int) -> list[Path]:
    """The files of a buffer written in `n` parts: <stem>.part1of<n>.h5, ..."""
    path = Path(path)
    return [path.with_name(f"{path.stem}.part{i}of{n}{path.suffix}") for i in range(1, n + 1)]


def _existing_parts(path: Path) -> list[Path]:
    return sorted(path.parent.glob(f"{path.stem}.part*of*{path.suffix}"))


def packed_exists(path: str | os.PathLike) -> bool:
    """Whether a buffer is written at `path`, in one file or in parts."""
    return Path(path).is_file() or bool(_existing_parts(Path(path)))


def write_packed_parts(path: str | os.PathLike, t: Transitions,
                       max_bytes: int = MAX_FILE_BYTES) -> list[Path]:
    """`write_packed` into `path`, or, when that file would exceed `max_bytes`, into as few parts of whole
    episodes (`part_paths`) as keep each under it; returns the files. Older files of the buffer go."""
    path = Path(path)
    old = [p for p in [path, *_existing_parts(path)] if p.exists()]
    ends = _episode_ends(t) + 1  # [n_episodes] one past each episode's last row
    n = 1
    while True:
        if n > len(ends):
            raise DatasetError(f"one episode of {path.name} packs to more than {max_bytes} bytes",
                               "raise max_bytes")
        targets = [path] if n == 1 else part_paths(path, n)
        cuts = np.searchsorted(ends, np.linspace(0, len(t), n + 1)[1:-1])  # nearest whole-episode cuts
        bounds = [0, *ends[cuts].tolist(), len(t)]
        if len(set(bounds)) < len(bounds):  # too few episodes to cut there: an empty part
            n += 1
            continue
        written = [write_packed(p, t.select(np.arange(a, b))) for p, a, b in
                   zip(targets, bounds[:-1], bounds[1:])]
        if all(p.stat().st_size <= max_bytes for p in written):
            break
        for p in written:
            p.unlink()
        n += 1
    for p in old:
        if p not in written:
            p.unlink(missing_ok=True)  # a try with fewer parts may have removed it
    return written


def read_packed_parts(path: str | os.PathLike) -> Transitions:
    """The buffer `write_packed_parts` wrote at `path`, from its one file or all of its parts."""
    path = Path(path)
    if path.is_file():
        return read_packed(path)
    parts = _existing_parts(path)
    if not parts:
        raise DatasetError(f"{path} is missing (nor is it in parts: {path.stem}.part1of<n>{path.suffix})",
                           "reinstall ombrl, or write the buffer again")
    n = int(parts[0].stem.rsplit("of", 1)[1])
    if parts != sorted(part_paths(path, n)):
        raise DatasetError(f"{path.name} is written in {n} parts, but the folder holds "
                           + ", ".join(p.name for p in parts), "reinstall ombrl, or write the buffer again")
    return Transitions.concatenate([read_packed(p) for p in part_paths(path, n)])
