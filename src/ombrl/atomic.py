"""Atomic file writes: write a sibling temporary file, then rename it into place.

An interrupted save therefore never leaves a half-written file that looks whole.
"""

from __future__ import annotations

import os
from pathlib import Path


def temp_path(path: Path) -> Path:
    """A sibling temporary path for `path` (its folder is created); `os.replace` it onto `path` when done."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write `data` to `path` atomically."""
    tmp = temp_path(path)
    tmp.write_bytes(data)
    os.replace(tmp, path)
