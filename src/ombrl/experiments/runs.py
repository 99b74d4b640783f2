"""Run folders: every stage reads and writes its artifacts (config, metrics, checkpoints) in one folder."""

from __future__ import annotations

import json
import os
from pathlib import Path

from ombrl.atomic import atomic_write_bytes
from ombrl.errors import DatasetError

RUN_FILE = "run.json"


def write_run_info(folder: Path, info: dict) -> None:
    """Record what produced this run (dataset, split, configs) so later stages can rebuild its inputs."""
    atomic_write_bytes(folder / RUN_FILE, json.dumps(info, indent=2, default=str).encode())


def read_run_info(folder: str | os.PathLike) -> dict:
    path = Path(folder) / RUN_FILE
    if not path.is_file():
        raise DatasetError(f"{folder} is not an ombrl run folder (no {RUN_FILE})",
                           "pass a folder written by `ombrl train-model`")
    return json.loads(path.read_text())
