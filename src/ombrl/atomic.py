"""Atomic file writes: write a sibling temporary file, then rename it into place.

An interrupted save therefore never leaves a half-written file that looks whole.
"""

from __future__ import annotations

import os
from pathlib import Path

TMP_MARK = ".tmp"
"""A temporary file is named .<name>.tmp<pid of its writer>."""


def temp_path(path: Path) -> Path:
    """A sibling temporary path for `path` (its folder is created); `os.replace` it onto `path` when done."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return path.with_name(f".{path.name}{TMP_MARK}{os.getpid()}")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write `data` to `path` atomically."""
    tmp = temp_path(path)
    tmp.write_bytes(data)
    os.replace(tmp, path)


def remove_stale_temps(folder: Path) -> list[Path]:
    """Delete the temporary files that killed writers left under `folder` (those whose process is gone on
    this machine); returns them. A kill during a checkpoint's save would otherwise leave a file as large as
    the checkpoint behind on every interruption."""
    removed = []
    for p in Path(folder).rglob(f".*{TMP_MARK}*"):
        pid = p.name.rsplit(TMP_MARK, 1)[-1]
        if not (pid.isdigit() and p.is_file()):
            continue
        try:
            os.kill(int(pid), 0)
            continue  # its writer is alive: not stale
        except ProcessLookupError:
            pass
        except PermissionError:  # alive, another user's
            continue
        p.unlink(missing_ok=True)
        removed.append(p)
    return removed
