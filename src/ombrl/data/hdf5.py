"""Safe HDF5 access: every failure becomes a DatasetError that says what is wrong with which file."""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import h5py
import numpy as np

from ombrl.atomic import temp_path
from ombrl.errors import DatasetError


@contextmanager
def open_hdf5(path: str | os.PathLike) -> Iterator[h5py.File]:
    """Open an HDF5 file read-only, turning missing, unreadable and truncated files into DatasetError."""
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"dataset file not found: {p}",
                           "check the path, or create one with `ombrl data make`")
    if p.is_dir():
        raise DatasetError(f"{p} is a directory, not an HDF5 file",
                           "pass the .hdf5 file itself, or a Minari dataset directory containing "
                           "data/main_data.hdf5")
    try:
        f = h5py.File(p, "r")
    except OSError as e:
        raise DatasetError(f"cannot read {p} as HDF5 ({e})",
                           "the file is not HDF5 or is truncated/corrupt; re-download or regenerate it"
                           ) from None
    try:
        yield f
    finally:
        f.close()


def read_array(f: h5py.File, key: str) -> np.ndarray:
    """Read a whole dataset, reporting truncated data as a DatasetError."""
    try:
        node = f[key]
        if not isinstance(node, h5py.Dataset):
            raise DatasetError(f"{f.filename}: '{key}' is a group, expected an array",
                               "dictionary observation spaces are not supported; flatten them first")
        return node[()]
    except (OSError, KeyError) as e:
        raise DatasetError(f"{f.filename}: cannot read '{key}' ({e})",
                           "the file is truncated or corrupt; re-download or regenerate it") from None


def write_hdf5(path: str | os.PathLike, arrays: dict[str, np.ndarray], attrs: dict,
               **dataset_opts) -> Path:
    """Write named arrays and file attributes atomically: a temporary sibling file renamed into place,
    removed if writing fails. `dataset_opts` go to `create_dataset` (compression, ...)."""
    path = Path(path)
    tmp = temp_path(path)
    try:
        with h5py.File(tmp, "w") as f:
            for key, arr in arrays.items():
                f.create_dataset(key, data=arr, **dataset_opts)
            for k, v in attrs.items():
                f.attrs[k] = v
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def scalar_attrs(meta: dict) -> dict:
    """The entries of a Transitions' free-form meta that HDF5 can store as attributes (str, int, float)."""
    return {k: v for k, v in meta.items() if isinstance(v, (str, int, float))}
