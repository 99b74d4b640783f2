"""What identifies a dataset by content, and the machine that wrote it.

A file's SHA-256 changes with anything in it, the attributes naming the machine that generated it
included. A dataset's checksum is therefore taken over its content: for an HDF5 file, every array (name,
dtype, shape and bytes, in name order) and every attribute but the machine ones (MACHINE_PREFIX); for
anything else (a Minari dataset directory), the bytes of its files. Two machines that generate the same data
agree on it even though their files differ in those attributes.
"""

from __future__ import annotations

import functools
import hashlib
import os
import platform
from pathlib import Path

MACHINE_PREFIX = "machine_"
"""Attributes that describe the machine a file was written on, not its data: left out of the checksum."""
ISA_FLAGS = ("sse4_2", "avx", "fma", "avx2", "avx512f")
"""The x86 instruction-set extensions recorded with a generated dataset."""


def file_checksum(path: str | os.PathLike) -> str:
    """SHA-256 of a file, or of every file under a directory (a Minari dataset), in path order."""
    path = Path(path)
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    h = hashlib.sha256()
    for f in files:
        if path.is_dir():
            h.update(str(f.relative_to(path)).encode())
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def _is_hdf5(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(8) == b"\x89HDF\r\n\x1a\n"


def dataset_checksum(path: str | os.PathLike) -> str:
    """The content SHA-256 of a dataset (see the module's docstring): the same for the same data on any
    machine. Remembered per (file, size, modification time) within a process, as a sweep asks it per trial."""
    path = Path(path).resolve()
    st = path.stat()
    return _dataset_checksum(path, st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=64)
def _dataset_checksum(path: Path, size: int, mtime_ns: int) -> str:
    import h5py
    import numpy as np

    if path.is_dir() or not _is_hdf5(path):
        return file_checksum(path)
    h = hashlib.sha256()
    with h5py.File(path, "r") as f:
        names: list[str] = []
        f.visititems(lambda name, node: names.append(name) if isinstance(node, h5py.Dataset) else None)
        for name in sorted(names):
            arr = np.ascontiguousarray(f[name][()])
            h.update(f"{name}|{arr.dtype.str}|{arr.shape}|".encode())
            h.update(arr.tobytes())
        for k in sorted(f.attrs):
            if not k.startswith(MACHINE_PREFIX):
                v = f.attrs[k]
                h.update(f"@{k}={v.decode() if isinstance(v, bytes) else v!r}|".encode())
    return h.hexdigest()


def dataset_matches(recorded: str, path: str | os.PathLike) -> bool:
    """Whether `path` holds the dataset whose checksum a run recorded: by content, or, for runs that
    recorded a file's SHA-256, by its bytes."""
    return dataset_checksum(path) == recorded or file_checksum(path) == recorded


def cpu_flags() -> set[str]:
    """The host's CPU feature flags (Linux /proc/cpuinfo; empty elsewhere)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.partition(":")[2].split())
    return set()


def cpu_model() -> str:
    """The host's CPU model name, else the platform's processor string."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_attrs() -> dict[str, str]:
    """What a generated dataset records of the machine that made it (MACHINE_PREFIX attributes): CPU, its
    instruction sets, the C library and MuJoCo. MuJoCo's stepping calls the C library's maths, whose x86
    variants differ in their last bits with and without FMA, so those decide whether another machine can
    reproduce the file."""
    import mujoco
    import numpy as np

    flags = cpu_flags()
    libc = "-".join(platform.libc_ver()) or "unknown"
    return {f"{MACHINE_PREFIX}cpu": cpu_model(), f"{MACHINE_PREFIX}arch": platform.machine(),
            f"{MACHINE_PREFIX}isa": " ".join(f for f in ISA_FLAGS if f in flags) or "unknown",
            f"{MACHINE_PREFIX}libc": libc, f"{MACHINE_PREFIX}mujoco": mujoco.__version__,
            f"{MACHINE_PREFIX}numpy": np.__version__}
