"""Run folders' identities: every stage reads and writes its artifacts (config, metrics, checkpoints) in one
folder, which holds one run. Each stage records a hash of its resolved configuration and inputs (dataset
parent run) in run.json: rerunning with the same identity resumes, a different one is refused with the
differing fields named, unless the caller asks to overwrite.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

from ombrl.atomic import remove_stale_temps
from ombrl.digest import dataset_checksum
from ombrl.errors import ConfigError, DatasetError
from ombrl.runs.files import RUN, read_json, write_json


def read_run(folder: str | os.PathLike) -> dict:
    """The run.json record of the run in `folder`; refused, with what to do, when there is none or it is
    damaged."""
    path = RUN.path(folder)
    if not path.is_file():
        raise DatasetError(f"{folder} is not an ombrl run folder (no {RUN.name})",
                           "pass a folder written by `ombrl train-model`")
    try:
        info = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise DatasetError(f"{path} cannot be read as JSON ({e})",
                           "the folder's run record is damaged: rerun the command that made it into a new "
                           "folder (or with --overwrite)") from None
    if not isinstance(info, dict):
        raise DatasetError(f"{path} does not hold a run record (a JSON object)",
                           "rerun the command that made it into a new folder (or with --overwrite)")
    return info


def identity_hash(identity: dict) -> str:
    """A short stable hash of a JSON-able identity."""
    return hashlib.sha256(json.dumps(identity, sort_keys=True, default=str).encode()).hexdigest()[:16]


RESULT_NEUTRAL = {"mopo": ("checkpoint_every",), "train": ("checkpoint_every",)}
"""Trial parameters that do not change a trial's result (how often a MOPO run or a model's training
checkpoints; resuming from any checkpoint ends as the uninterrupted run, tests/test_faults.py): a finished
trial is reused whatever they were, as its run folder is (the run identities leave them out too)."""


def result_params(params: dict) -> dict:
    """`params` without the RESULT_NEUTRAL settings: what a finished trial's result depends on."""
    return {k: ({f: x for f, x in v.items() if f not in RESULT_NEUTRAL[k]}
                if k in RESULT_NEUTRAL and isinstance(v, dict) else v) for k, v in params.items()}


def flatten(d: dict, prefix: str = "") -> dict:
    """{"a.b": value} of a nested dict."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def differing_fields(old: dict, new: dict) -> list[str]:
    """'field: old -> new' for every leaf that differs between two identities."""
    a, b = flatten(old), flatten(new)
    return [f"{k}: {a.get(k, '(absent)')} -> {b.get(k, '(absent)')}" for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k)]


def claim_run(folder: Path, stage: str, identity: dict, overwrite: bool = False, info: dict | None = None,
              command: str | None = None) -> bool:
    """Make `folder` the run of `identity`; True when it already held this run (resume), False when new.

    A folder holding a run of another identity, or files that are not an ombrl run, is refused unless
    `overwrite`, which empties it first. `info` (what later stages read: dataset path, sizes, configs) is
    written into run.json with the identity, in one atomic write; a new run also records `command`, the
    command line that made it (None: none recorded)."""
    folder = Path(folder)
    new_hash = identity_hash(identity)
    info_path = RUN.path(folder)
    if folder.exists() and any(folder.iterdir()):
        old = read_json(info_path)  # a damaged run.json counts as no run: refused unless --overwrite
        if old is not None and old.get("identity_hash") == new_hash and old.get("stage") == stage:
            write_json(info_path, {**old, **(info or {})})
            remove_stale_temps(folder)  # what a killed run of it was writing
            return True
        if not overwrite:
            if old is None:
                raise ConfigError(f"{folder} is not empty and holds no ombrl run",
                                  "choose another --out, or pass --overwrite to empty it")
            if "identity" not in old:
                raise ConfigError(f"{folder} holds a {old.get('stage', '?')} run written before runs "
                                  "recorded their identity, so it cannot be resumed safely",
                                  "pass --overwrite to replace it, or choose another --out")
            diff = differing_fields(old["identity"], identity) if old.get("stage") == stage else [
                f"stage: {old.get('stage')} -> {stage}"]
            raise ConfigError(f"{folder} holds another {old.get('stage', '?')} run; rerunning into it would "
                              "mix two configurations. Differing: " + "; ".join(diff),
                              "pass --overwrite to replace it, or choose another --out")
        shutil.rmtree(folder)
    folder.mkdir(parents=True, exist_ok=True)
    record = {"stage": stage, "identity_hash": new_hash, "identity": identity, **(info or {})}
    if command:
        record["command"] = command
    write_json(info_path, record)
    return False


PATH_INPUTS = {"model_run": "model_identity", "dataset": "dataset_sha256"}
"""Inputs a run identity records by absolute path, and the field that identifies each by content."""


def run_key(info: dict) -> str:
    """What counts copies of one run (a run.json record) once, wherever their folders are: the hash of its
    identity with the input paths whose content it also records (PATH_INPUTS: a MOPO run's model run by the
    model's identity, its dataset by checksum) cut to their last component, and its dataset's file name; so
    an archive restored on a machine whose folders differ still names the same run. A model run's identity
    names no path: its hash."""
    ident = info.get("identity")
    inputs = ident.get("inputs") if isinstance(ident, dict) else None
    # a path is cut only where its content is recorded: two legacy model runs without an identity hash
    # (model_identity None) in folders of the same name are two runs
    cut = {p for p, c in PATH_INPUTS.items()
           if isinstance(inputs, dict) and isinstance(inputs.get(p), str) and inputs.get(c)}
    if not cut:
        return info.get("identity_hash") or identity_hash(ident)
    kept = {k: (Path(v).name if k in cut else v) for k, v in inputs.items()}
    return identity_hash({**ident, "inputs": kept, "dataset": Path(str(info.get("dataset", ""))).name})


def agent_inputs(model_run: Path, dataset: Path) -> dict:
    """What an agent run is trained from, recorded in its run.json so results join to their model later."""
    model_run, dataset = Path(model_run).resolve(), Path(dataset).resolve()
    return {"model_run": str(model_run), "model_identity": read_run(model_run).get("identity_hash"),
            "dataset": str(dataset), "dataset_sha256": dataset_checksum(dataset)}
