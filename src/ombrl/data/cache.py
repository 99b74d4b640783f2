"""The dataset cache: where generated datasets live and their SHA-256 sidecars (pure file I/O)."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from ombrl.atomic import atomic_write_bytes
from ombrl.data.d4rl import write_d4rl
from ombrl.data.transitions import Transitions


def cache_dir() -> Path:
    """$OMBRL_DATA, else ~/.cache/ombrl/datasets."""
    return Path(os.environ.get("OMBRL_DATA", Path.home() / ".cache" / "ombrl" / "datasets")).expanduser()


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def checksum_path(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def write_with_checksum(path: Path, t: Transitions) -> Path:
    write_d4rl(path, t)
    atomic_write_bytes(checksum_path(path), (sha256(path) + "\n").encode())
    return path


def verify_checksum(path: Path) -> bool | None:
    """True/False when a checksum sidecar exists and matches/does not; None without one."""
    side = checksum_path(path)
    if not side.is_file():
        return None
    return side.read_text().strip() == sha256(path)
