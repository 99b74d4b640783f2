"""Resumable training states: a pytree of arrays plus JSON metadata, written atomically, read back by one
loader that refuses, with one message, anything it cannot resume exactly.

Two layouts, both as ombrl has always written them (runs from before this module still resume):

- one file (`Checkpointer.file`): the pytree's state dict as msgpack, with the metadata as a JSON string
  under one key (MOPO's `checkpoint.msgpack` under "log", the model trainer's `train_state.msgpack` under
  "meta");
- step folders (`Checkpointer.steps`): `ckpt-<step>/` holding the pytree (flax msgpack), the metadata (a JSON
  file) and any extra files, and a `latest` pointer flipped only once the folder is whole (online SAC).

The metadata records the layout's version (`VERSION`); a checkpoint without one is version 1.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import flax.serialization
import jax
import msgpack.exceptions
import numpy as np

from ombrl.atomic import atomic_write_bytes
from ombrl.errors import ConfigError

VERSION = 1
"""Layout version written into every checkpoint's metadata; files written before it was recorded are 1."""
VERSION_KEY = "version"
"""The metadata entry holding the version (the last entry, so the older entries keep their order)."""
_UNREADABLE = (ValueError, KeyError, TypeError, IndexError, AttributeError, UnicodeDecodeError,
               msgpack.exceptions.UnpackException)


def _sorted_dicts(d: Any) -> Any:
    return {k: _sorted_dicts(d[k]) for k in sorted(d)} if isinstance(d, dict) else d


def tree_bytes(tree: Any) -> bytes:
    """`flax.serialization.to_bytes` with every dict's keys in sorted order: the order a jitted update
    returns, while a freshly restored state has its initializer's order. So a state saved right after
    resuming (a run killed after its last checkpoint) gives the bytes the uninterrupted run wrote."""
    return flax.serialization.msgpack_serialize(_sorted_dicts(flax.serialization.to_state_dict(tree)))


def refusal(path: Path, why: str) -> ConfigError:
    """The one error for a checkpoint this ombrl cannot resume: where, why, and what to do instead."""
    return ConfigError(f"{path} holds a checkpoint in another layout ({why}), so this run cannot be resumed",
                       "pass --overwrite to restart it from scratch")


@dataclass(frozen=True)
class Restored:
    """A checkpoint read back."""

    tree: Any
    """The pytree, shaped like the template it was read into (numpy leaves)."""
    meta: Any
    """The metadata, without its version entry (or what `load`'s `parse` made of it)."""
    version: int
    """The layout version it was written with (1 when it recorded none)."""
    path: Path
    """The checkpoint file, or its step folder (where its extra files lie)."""


class Checkpointer:
    """Saves and restores one run's checkpoint; build it with `Checkpointer.file` or `Checkpointer.steps`."""

    def __init__(self, path: Path, meta_key: str, tree_file: str | None = None, prefix: str = "ckpt-",
                 pointer: str = "latest") -> None:
        self.path = Path(path)
        self.meta_key = meta_key
        self.tree_file = tree_file
        self.prefix = prefix
        self.pointer = pointer

    @classmethod
    def file(cls, path: Path, meta_key: str) -> "Checkpointer":
        """One msgpack file at `path`; the metadata is a JSON string under `meta_key`."""
        return cls(path, meta_key)

    @classmethod
    def steps(cls, run: Path, tree_file: str, meta_file: str) -> "Checkpointer":
        """Step folders `run/ckpt-<step>/` (the pytree in `tree_file`, the metadata in `meta_file`) and the
        `run/latest` pointer; saving a step removes the older folders."""
        return cls(run, meta_file, tree_file)

    @property
    def _stepped(self) -> bool:
        return self.tree_file is not None

    def exists(self) -> bool:
        """Whether there is a checkpoint to resume."""
        return (self.path / self.pointer).is_file() if self._stepped else self.path.is_file()

    def save(self, tree: Any, meta: dict, step: int | None = None,
             extra: dict[str, Callable[[Path], None]] | None = None) -> Path:
        """Write `tree` and `meta` (JSON-able) atomically; returns the file or step folder written.

        Step folders need `step`; `extra` maps file names to writers of further files in the folder."""
        meta = {**meta, VERSION_KEY: VERSION}
        if not self._stepped:
            d = jax.tree_util.tree_map(np.asarray, flax.serialization.to_state_dict(tree))
            d[self.meta_key] = json.dumps(meta)
            atomic_write_bytes(self.path, flax.serialization.msgpack_serialize(d))
            return self.path
        if step is None:
            raise ValueError("a step-folder checkpoint needs the step it is saved at")
        folder = self.path / f"{self.prefix}{step}"
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(folder / self.tree_file, tree_bytes(tree))
        for name, write in (extra or {}).items():
            write(folder / name)
        atomic_write_bytes(folder / self.meta_key, json.dumps(meta).encode())
        atomic_write_bytes(self.path / self.pointer, str(step).encode())  # flips once the folder is whole
        for old in self.path.glob(f"{self.prefix}*"):
            if old != folder:
                shutil.rmtree(old)
        return folder

    def load(self, template: Any, parse: Callable[[dict], Any] | None = None) -> Restored | None:
        """The checkpoint read into the structure of `template`, or None when there is none.

        `parse` turns the metadata into what the caller keeps; a checkpoint whose arrays do not fit the
        template, whose metadata `parse` cannot read, or of a newer layout version, is refused with
        `refusal`'s message."""
        if not self.exists():
            return None
        where, raw, meta = self._read()
        version = meta.pop(VERSION_KEY, 1)
        if not isinstance(version, int) or version > VERSION:
            raise refusal(where, f"layout version {version}, written by a newer ombrl; this one reads "
                                 f"version {VERSION}")
        try:
            tree = flax.serialization.from_state_dict(template, raw)
        except _UNREADABLE:
            raise refusal(where, "its arrays do not fit this run's: written by an older ombrl, e.g. one "
                                 "whose optimizer states held no learning rate") from None
        if parse is not None:
            try:
                meta = parse(meta)
            except _UNREADABLE as e:
                raise refusal(where, f"its metadata cannot be read: {e}") from None
        return Restored(tree, meta, version, where)

    def peek_meta(self, data: bytes | None = None) -> Restored | None:
        """The checkpoint's metadata and where it is, without fitting its arrays to a template (`tree` is
        the raw state dict); None when there is none. What a caller that only reports on a run needs (how far
        it got), refused like `load` when it cannot be read. `data`: a one-file checkpoint's bytes, read
        already, so that the metadata is of exactly those bytes (a save meanwhile does not mix in)."""
        if data is None and not self.exists():
            return None
        where, raw, meta = self._read(data)
        version = meta.pop(VERSION_KEY, 1)
        return Restored(raw, meta, version if isinstance(version, int) else 0, where)

    def _read(self, data: bytes | None = None) -> tuple[Path, dict, dict]:
        """(where, the pytree's state dict, the metadata) of the checkpoint, or its refusal."""
        if self._stepped:
            try:
                folder = self.path / f"{self.prefix}{int(self.path.joinpath(self.pointer).read_text())}"
                raw = flax.serialization.msgpack_restore((folder / self.tree_file).read_bytes())
                meta = json.loads((folder / self.meta_key).read_text())
            except (*_UNREADABLE, OSError):
                raise refusal(self.path / self.pointer, f"no readable {self.prefix}<step>/"
                              f"{self.tree_file} and {self.meta_key} where it points") from None
        else:
            folder = self.path
            try:
                raw = flax.serialization.msgpack_restore(self.path.read_bytes() if data is None else data)
                meta = json.loads(raw.pop(self.meta_key))
            except (*_UNREADABLE, OSError):
                raise refusal(self.path, f"not a msgpack state with its metadata under {self.meta_key!r}"
                              ) from None
        if not isinstance(raw, dict) or not isinstance(meta, dict):
            raise refusal(folder, "not a state dict with a metadata record")
        return folder, raw, meta
