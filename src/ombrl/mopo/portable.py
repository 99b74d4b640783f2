"""A MOPO run's checkpoint without its model buffer: small enough to commit, so a long run can move to a
fresh machine and go on exactly where it was.

The full checkpoint holds the model buffer (1.25M transitions, about 135 MB, in the study), which cannot be
committed. But the buffer is a function of what filled it: each round's rollouts are drawn by the actor at
that round's start with that round's key, and the FIFO keeps the newest rows. So the portable checkpoint
holds the SAC state, the run's key, and the actors and keys of the last rounds whose rollouts cover the
buffer (the window); a resume replays those rounds' rollouts into an empty buffer set at the window's first
write position. On the same software and CPU that gives the buffer back bit for bit: the SHA-256 of the
buffer at the save is recorded and checked. Another CPU may round the rollouts differently (XLA compiles for
the host's vector units), as it would round every later update: the resume then goes on, and what the
replay matched (write position, size, the largest difference over a fixed sample of rows) is recorded in the
run's replays.jsonl, which is archived with the run.
"""

from __future__ import annotations

import hashlib
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from ombrl.checkpoint import Checkpointer, refusal
from ombrl.errors import ConfigError
from ombrl.mopo.rollout import ModelBuffer

SAMPLE_ROWS = 1024
"""Rows of the buffer (evenly spaced slots) saved beside its digest, to measure an inexact replay."""


def _copy(tree: Any) -> Any:
    # np.array copies: on the CPU a device array's numpy view shares memory that the next round, to which the
    # state is donated, overwrites
    return jax.tree_util.tree_map(lambda a: np.array(a, copy=True), tree)


def buffer_digest(buffer: ModelBuffer) -> str:
    """SHA-256 of the buffer's rows, write position and size: what a replay must reproduce."""
    h = hashlib.sha256()
    for a in buffer:
        h.update(np.ascontiguousarray(np.asarray(a)).tobytes())
    return h.hexdigest()


@dataclass(frozen=True)
class Round:
    """What one round put into the buffer, and from what."""

    actor: Any
    """The actor at the round's start (numpy leaves), which drew its rollouts."""
    key: np.ndarray
    """The round's key (the one `_round` splits into start, rollout and update keys)."""
    ptr: int
    """The buffer's write position at the round's start."""
    size: int
    """The buffer's size at the round's start."""
    rows: int
    """The rows the round wrote: min(its valid transitions, capacity)."""


class Window:
    """The last rounds whose rollouts cover the buffer: every slot was last written by one of them."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.rounds: deque[Round] = deque()

    def before(self, actor: Any, key: jax.Array, buffer: ModelBuffer) -> tuple:
        """Copies of what a round starts from (call before the round, to which they are donated)."""
        return _copy(actor), np.array(key, copy=True), int(buffer.ptr), int(buffer.size)

    def add(self, before: tuple, buffer: ModelBuffer) -> None:
        """Record a round from `before`'s copies and the buffer it left; drop rounds no slot depends on."""
        actor, key, ptr, size = before
        advance = (int(buffer.ptr) - ptr) % self.capacity
        # a round writes at least its start states' first steps (all valid), so no advance means a full lap
        self.rounds.append(Round(actor, key, ptr, size, advance or self.capacity))
        while len(self.rounds) > 1 and sum(r.rows for r in list(self.rounds)[1:]) >= self.capacity:
            self.rounds.popleft()

    @property
    def complete(self) -> bool:
        """Whether replaying the window rebuilds the whole buffer: its rounds overwrote every slot, or the
        first of them started from the empty buffer."""
        if not self.rounds:
            return False
        first = self.rounds[0]
        return sum(r.rows for r in self.rounds) >= self.capacity or (first.ptr == 0 and first.size == 0)


def _sample(buffer: ModelBuffer) -> np.ndarray:
    """[SAMPLE_ROWS, 2 ds + da + 2] rows of the buffer at fixed, evenly spaced slots."""
    cap = buffer.rewards.shape[0]
    idx = np.linspace(0, cap - 1, min(cap, SAMPLE_ROWS)).astype(int)
    cols = [np.asarray(a)[idx].reshape(len(idx), -1) for a in buffer[:5]]
    return np.concatenate(cols, axis=1)


def save(path: Path, state: Any, key: jax.Array, window: Window, buffer: ModelBuffer, log: dict) -> None:
    """Write the portable checkpoint of a run whose window is complete; `log` is the full checkpoint's."""
    rounds = list(window.rounds)
    stack = jax.tree_util.tree_map(lambda *a: np.stack(a), *[r.actor for r in rounds])
    tree = {"state": state, "key": key, "actors": stack, "keys": np.stack([r.key for r in rounds]),
            "sample": _sample(buffer)}
    meta = {**log, "window": {"ptr": [r.ptr for r in rounds], "size": [r.size for r in rounds],
                              "rows": [r.rows for r in rounds]},
            "buffer": {"capacity": window.capacity, "ptr": int(buffer.ptr), "size": int(buffer.size),
                       "sha256": buffer_digest(buffer)}}
    Checkpointer.file(path, meta_key="log").save(tree, meta)


@dataclass(frozen=True)
class Resumed:
    """A run read back from its portable checkpoint, its buffer replayed."""

    state: Any
    """The SAC state."""
    buffer: ModelBuffer
    """The model buffer, rebuilt."""
    key: jax.Array
    """The run's key."""
    progress: Any
    """What `load`'s `parse` made of the checkpoint's log."""
    window: Window
    """The rounds replayed, to go on from."""
    replay: dict
    """What the replay matched (a line of replays.jsonl, without the updates)."""


def _read(path: Path, state: Any, key: jax.Array, capacity: int) -> tuple[dict, dict, dict, dict] | None:
    """(tree, log, window record, buffer record) of the portable checkpoint at `path`, None when there is
    none; one of another layout or buffer size is refused."""
    ckpt = Checkpointer.file(path, meta_key="log")
    template = {"state": state, "key": key, "actors": state.actor, "keys": key, "sample": np.zeros(0)}
    restored = ckpt.load(template, parse=lambda m: m)
    if restored is None:
        return None
    meta, tree = restored.meta, restored.tree
    try:
        win, buf = meta.pop("window"), meta.pop("buffer")
        saved = int(buf["capacity"])
        if not len(win["ptr"]) == len(win["size"]) == len(win["rows"]) == len(tree["keys"]):
            raise KeyError("window lengths differ")
    except (KeyError, TypeError) as e:
        raise refusal(path, f"its metadata has no window record: {e}") from None
    if saved != capacity:
        raise refusal(path, f"its buffer holds {saved:,} transitions, this run's {capacity:,}")
    return tree, meta, win, buf


def read_window(path: Path, state: Any, key: jax.Array, updates: int, buffer: ModelBuffer) -> Window | None:
    """The window saved beside a full checkpoint (the portable checkpoint at `path` written with it: the
    same updates and the same buffer), so a run resumed from the full checkpoint goes on writing portable
    ones at once; None when there is no such portable checkpoint (e.g. an older one)."""
    try:
        read = _read(path, state, key, buffer.rewards.shape[0])
    except ConfigError:
        return None
    if read is None:
        return None
    tree, meta, win, buf = read
    if meta.get("updates") != updates or buf.get("sha256") != buffer_digest(buffer):
        return None
    window = Window(int(buf["capacity"]))
    for i in range(len(win["ptr"])):
        actor = jax.tree_util.tree_map(lambda a, i=i: np.array(a[i]), tree["actors"])
        window.rounds.append(Round(actor, np.array(tree["keys"][i]), int(win["ptr"][i]), int(win["size"][i]),
                                   int(win["rows"][i])))
    return window


def load(path: Path, state: Any, key: jax.Array, empty: ModelBuffer,
         replay: Callable[[Any, ModelBuffer, jax.Array], ModelBuffer],
         parse: Callable[[dict], Any]) -> Resumed | None:
    """Resume from the portable checkpoint at `path`, or None when there is none: the buffer is rebuilt by
    `replay(actor, buffer, round key)` over the window's rounds.

    `state`, `key` and `empty` (this run's empty buffer) are templates. A checkpoint of another buffer size
    is refused."""
    read = _read(path, state, key, empty.rewards.shape[0])
    if read is None:
        return None
    tree, meta, win, buf = read
    n, capacity = len(win["ptr"]), int(buf["capacity"])
    window = Window(capacity)
    buffer = empty._replace(ptr=jnp.asarray(win["ptr"][0], jnp.int32),
                            size=jnp.asarray(win["size"][0], jnp.int32))
    for i in range(n):
        actor = jax.tree_util.tree_map(lambda a, i=i: jnp.asarray(a[i]), tree["actors"])
        before = window.before(actor, tree["keys"][i], buffer)
        buffer = replay(actor, buffer, jnp.asarray(tree["keys"][i]))
        window.add(before, buffer)
    exact = buffer_digest(buffer) == buf["sha256"]
    same_rows = int(buffer.ptr) == buf["ptr"] and int(buffer.size) == buf["size"]
    diff = 0.0 if exact else float(np.max(np.abs(_sample(buffer) - np.asarray(tree["sample"]))))
    record = {"rounds": n, "exact": exact, "same_write_position": same_rows, "sample_max_abs_diff": diff}
    state = jax.tree_util.tree_map(jnp.asarray, tree["state"])
    return Resumed(state, buffer, jnp.asarray(tree["key"]), parse(meta), window, record)
