"""Every file of a run folder, declared once, and the one reader and one writer of each JSON record.

A `RunFile` names a file (or folder) of a run folder and says what an archive keeps of it. The JSON and
JSON-lines records are read and written here only (`read_record`/`write_record`, `read_lines`/`write_lines`/
`append_lines`, and the typed helpers below); binary files are declared here with the module that owns their
format (the checkpointer, the fitted model, the actor files), which reads them at `RunFile.path`. So a new
file is archived by being declared with `archived=True`, and nothing outside `ombrl.runs` spells a file name.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

from ombrl.atomic import atomic_write_bytes
from ombrl.errors import DatasetError


@dataclass(frozen=True)
class RunFile:
    """One file (or folder) of a run folder."""

    name: str
    """Its name in the run folder."""
    doc: str
    """What it holds."""
    archived: bool = False
    """Kept by an archive of the finished run: small, and what a report or a restore on a fresh machine
    needs."""
    inflight: bool = False
    """Kept by the in-flight copy of an unfinished MOPO run, beside its portable checkpoint."""
    appended: bool = False
    """JSON lines appended after training, where a torn line (a kill mid-write, ended by the next append) may
    sit anywhere; otherwise a JSON-lines file is rewritten whole, and only its last line can be torn."""

    def path(self, folder: str | os.PathLike) -> Path:
        """Where the file is in `folder`."""
        return Path(folder) / self.name


# ---- what every stage writes ------------------------------------------------------------------------------
RUN = RunFile("run.json", "The run's stage, identity (hash and body), inputs and the command that made it.",
              archived=True, inflight=True)
TRIAL = RunFile("trial.json", "A finished sweep trial: its name, kind, parameters, result and timing.",
                archived=True)
CONFIG = RunFile("config.json", "The resolved configs a MOPO or online-SAC run trained with.", inflight=True)

# ---- a MOPO run ------------------------------------------------------------------------------------------
RESULTS = RunFile("results.json", 'The best and last evaluation and the updates: {"best", "last", '
                  '"updates"}.',
                  archived=True)
CURVE = RunFile("curve.jsonl", "Every real-environment evaluation, one JSON object a line.", archived=True)
ROUNDS = RunFile("rounds.jsonl", "Every round's diagnostics (losses, Q statistics, rollouts), a line each.",
                 archived=True)
CROSS = RunFile("cross_eval.jsonl", 'The kept actors\' returns in models scored after training: {"updates", '
                '"cross_model_returns"} a line (`ombrl select --eval-model`).', archived=True, appended=True)
FQE = RunFile("fqe.jsonl", 'The kept actors\' FQE values: {"updates", "fqe", "td_loss", "fqe_config"} a line '
              "(`ombrl select --fqe`).", archived=True, appended=True)
REPLAYS = RunFile("replays.jsonl", "A line for every resume from the portable checkpoint: what its replay "
                  "reproduced.", archived=True, inflight=True)
COMPUTE = RunFile("compute.jsonl", "The training's wall time, a line at every checkpoint: "
                  '{"start", "from", "updates", "seconds"}: when the start began (UTC), the SAC updates '
                  "since its previous line (or since the point it resumed from) and their wall seconds, its "
                  "start-up included.",
                  archived=True, inflight=True, appended=True)
CHECKPOINT = RunFile("checkpoint.msgpack", "The resumable state, model buffer included (ombrl.checkpoint).")
PORTABLE = RunFile("portable.msgpack", "The buffer-free checkpoint a fresh machine resumes from "
                   "(ombrl.mopo.portable).", inflight=True)
BEST_ACTOR = RunFile("best_actor.msgpack", "The best agent's actor, with its .json description "
                     "(ombrl.agents.io).", inflight=True)
BEST_ACTOR_INFO = RunFile("best_actor.json", "The best actor's evaluation point.", inflight=True)
LAST_ACTOR = RunFile("last_actor.msgpack", "The last agent's actor (ombrl.agents.io).")
ACTORS = RunFile("actors", "Every evaluated actor, <updates>.msgpack and .json (`--keep-actors`).",
                 inflight=True)

# ---- a model run -----------------------------------------------------------------------------------------
MODEL = RunFile("model.json", "The fitted model's config and normalizers (ombrl.models.fitted).",
                archived=True)
MODEL_PARAMS = RunFile("model.msgpack", "The fitted model's parameters, which its agents need "
                       "(ombrl.models.fitted).", archived=True)
HISTORY = RunFile("metrics.jsonl", "The model's training history, an epoch a line.", archived=True)
TRAIN_CONFIG = RunFile("train_config.json", "The training config the model was fitted with.", archived=True)
TRAIN_STATE = RunFile("train_state.msgpack", "The trainer's resumable state (ombrl.checkpoint).")
STATIC = RunFile("static_metrics.json", "The static metrics on the held-out split (`ombrl evaluate`).",
                 archived=True)
FIGURES = RunFile("figures", "The run's figures (*.png are archived).", archived=True)

# ---- an online SAC (behaviour) run -------------------------------------------------------------------------
ONLINE_CURVE = RunFile("curve.json", 'Every evaluation and episode: {"curve": [...], "episodes": [...]}.')
ONLINE_STATE = RunFile("sac.msgpack", "The SAC state in each ckpt-<step>/ folder (ombrl.checkpoint).")
ONLINE_TRAINER = RunFile("trainer.json", "The trainer's progress in each ckpt-<step>/ folder.")
POLICIES = RunFile("policies", "The actor at each evaluation, actor-<step>.msgpack (ombrl.agents.io).")
FINAL_ACTOR = RunFile("actor.msgpack", "The final actor (ombrl.agents.io).")

FILES: tuple[RunFile, ...] = (RUN, TRIAL, CONFIG, RESULTS, CURVE, ROUNDS, CROSS, FQE, REPLAYS, COMPUTE,
                              CHECKPOINT, PORTABLE, BEST_ACTOR, BEST_ACTOR_INFO, LAST_ACTOR, ACTORS, MODEL,
                              MODEL_PARAMS, HISTORY, TRAIN_CONFIG, TRAIN_STATE, STATIC, FIGURES, ONLINE_CURVE,
                              ONLINE_STATE, ONLINE_TRAINER, POLICIES, FINAL_ACTOR)
"""Every file a run folder may hold."""
SUMMARY: tuple[RunFile, ...] = (RUN, TRIAL, RESULTS, CURVE, ROUNDS, STATIC, HISTORY, TRAIN_CONFIG, MODEL,
                                MODEL_PARAMS, CROSS, FQE, REPLAYS, COMPUTE)
"""The files an archive keeps of a finished run (besides figures/*.png), in the order it copies them
(trial.json is moved last by the archive, so a copy cut short is not taken as finished)."""
assert set(SUMMARY) == {f for f in FILES if f.archived and f is not FIGURES}
INFLIGHT: tuple[RunFile, ...] = (RUN, CONFIG, REPLAYS, COMPUTE, BEST_ACTOR, BEST_ACTOR_INFO)
"""What an unfinished MOPO run's in-flight copy holds besides its kept actors and, last, its portable
checkpoint."""
assert set(INFLIGHT) | {ACTORS, PORTABLE} == {f for f in FILES if f.inflight}
RELOCATED: tuple[RunFile, ...] = (RUN, TRIAL)
"""The records that name absolute paths (run identities, trial parameters), which a restore elsewhere
rewrites."""

# ---- the sweeps' summaries, beside the run folders they name ---------------------------------------------
MODELS_SUMMARY = RunFile("models.json", "A model sweep: its trials and each family's final.")
AGENTS_SUMMARY = RunFile("agents.json", "An agent sweep: its trials and results.")
REPRODUCE_SUMMARY = RunFile("reproduce.json", "The preset a study was reproduced with, and its datasets.")
SWEEP_SUMMARIES: tuple[RunFile, ...] = (MODELS_SUMMARY, AGENTS_SUMMARY, REPRODUCE_SUMMARY)
"""Sweep summaries, archived beside the trial folders they name."""


# ---- reading and writing ---------------------------------------------------------------------------------
def write_json(path: str | os.PathLike, obj) -> None:
    """Write `obj` as indented JSON atomically (a reader never sees a half-written file)."""
    atomic_write_bytes(Path(path), json.dumps(obj, indent=2, default=str).encode())


def read_json(path: str | os.PathLike) -> dict | None:
    """The JSON object in `path`; None when it is missing, unreadable, not JSON or not an object (a damaged
    or absent record, which callers treat as no record)."""
    try:
        obj = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    return obj if isinstance(obj, dict) else None


def read_record(folder: str | os.PathLike, file: RunFile) -> dict | None:
    """The JSON object `file` of `folder` holds; None when it is missing or damaged."""
    return read_json(file.path(folder))


def write_record(folder: str | os.PathLike, file: RunFile, obj) -> None:
    """Write the JSON object `file` of `folder` (atomically)."""
    write_json(file.path(folder), obj)


def read_lines(folder: str | os.PathLike, file: RunFile) -> list[dict]:
    """The records of the JSON-lines `file` of `folder`, in order (none without the file).

    A torn line is left out where it can come from a kill mid-write: anywhere in an appended file, the last
    line of a rewritten one (a run killed mid-append; its resume rewrites the file). A bad line before the
    last of a rewritten file is damage, named in the error."""
    path = file.path(folder)
    lines = [line for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []
    out = []
    for i, line in enumerate(lines):
        try:
            out.append(json.loads(line))
        except ValueError:
            if file.appended or i == len(lines) - 1:
                continue
            raise DatasetError(f"{path}: line {i + 1} of {len(lines)} is not JSON",
                               "the file is damaged: restore the run from its checkpoint (rerun the "
                               "command that made it) or move the run out of the folder") from None
    return out


def write_lines(folder: str | os.PathLike, file: RunFile, records: Iterable[dict]) -> None:
    """Rewrite the JSON-lines `file` of `folder` with `records` (atomically)."""
    atomic_write_bytes(file.path(folder), "".join(json.dumps(r) + "\n" for r in records).encode())


def append_lines(folder: str | os.PathLike, file: RunFile, records: Iterable[dict]) -> None:
    """Append `records` to the JSON-lines `file` of `folder`; a torn last line (a kill mid-write) is ended
    first, so it stays one skipped line instead of swallowing the first new one."""
    path = file.path(folder)
    torn = path.is_file() and path.stat().st_size > 0 and not path.read_bytes().endswith(b"\n")
    text = "".join(json.dumps(r) + "\n" for r in records)
    with open(path, "a") as f:
        f.write(("\n" if torn else "") + text)


def find_runs(root: str | os.PathLike, stage: str | None = None) -> Iterator[tuple[Path, dict]]:
    """(run folder, its run.json record) of every run under `root` (of `stage` if given), in path order;
    folders whose record is missing or damaged are skipped."""
    for path in sorted(Path(root).rglob(RUN.name)):
        info = read_json(path)
        if info is not None and (stage is None or info.get("stage") == stage):
            yield path.parent, info


def find_summaries(root: str | os.PathLike, file: RunFile) -> Iterator[tuple[Path, dict]]:
    """(folder, record) of every sweep summary `file` (of SWEEP_SUMMARIES) under `root`, in path order;
    damaged ones are skipped."""
    for path in sorted(Path(root).rglob(file.name)):
        rec = read_json(path)
        if rec is not None:
            yield path.parent, rec


def finished_trials(root: str | os.PathLike) -> list[Path]:
    """Every run folder under `root` that holds a finished sweep trial (its trial.json), in path order."""
    return [p.parent for p in sorted(Path(root).rglob(TRIAL.name))]


def is_finished_trial(folder: str | os.PathLike) -> bool:
    """Whether `folder` holds a finished sweep trial."""
    return TRIAL.path(folder).is_file()


def attempts_log(folder: str | os.PathLike) -> Path:
    """<folder>.attempts.log, beside a trial's run folder: a line for every start of the trial."""
    return Path(folder).with_name(Path(folder).name + ".attempts.log")


def read_curve(folder: str | os.PathLike) -> list[dict]:
    """The evaluation points of a MOPO run (curve.jsonl), in order; none when it has none yet."""
    return read_lines(folder, CURVE)


def read_results(folder: str | os.PathLike) -> dict | None:
    """A finished MOPO run's results.json ({"best", "last", "updates"}); None before it finished."""
    return read_record(folder, RESULTS)


def read_static(folder: str | os.PathLike) -> dict | None:
    """A model run's static metrics (static_metrics.json); None when it was not evaluated."""
    return read_record(folder, STATIC)


def read_config(folder: str | os.PathLike) -> dict:
    """The configs a MOPO or online run trained with (config.json; empty when absent: it is not archived)."""
    return read_record(folder, CONFIG) or {}


def read_trial(folder: str | os.PathLike) -> dict | None:
    """A finished trial's trial.json record; None when it has none (or a damaged one)."""
    return read_record(folder, TRIAL)


def kept_actors(folder: str | os.PathLike) -> list[Path]:
    """A MOPO run's kept actors (actors/<updates>.msgpack), by updates."""
    return sorted(ACTORS.path(folder).glob("*.msgpack"), key=lambda p: int(p.stem))


def actor_file(folder: str | os.PathLike, updates: int) -> Path:
    """The kept actor of a MOPO run at `updates` (its .json description beside it)."""
    return ACTORS.path(folder) / f"{updates}.msgpack"


def portable_progress(folder: str | os.PathLike) -> dict | None:
    """How far an unfinished MOPO run's portable checkpoint got ({"curve", "rounds", "best", "updates"}, its
    metadata); None when it has none."""
    from ombrl.checkpoint import Checkpointer

    peeked = Checkpointer.file(PORTABLE.path(folder), meta_key="log").peek_meta()
    return peeked.meta if peeked is not None else None


def online_actor_file(folder: str | os.PathLike, step: int) -> Path:
    """An online run's actor at evaluation step `step`."""
    return POLICIES.path(folder) / f"actor-{step}.msgpack"


__all__ = ["RunFile", "RUN", "TRIAL", "CONFIG", "RESULTS", "CURVE", "ROUNDS", "CROSS", "FQE", "REPLAYS",
           "COMPUTE", "CHECKPOINT", "PORTABLE", "BEST_ACTOR", "BEST_ACTOR_INFO", "LAST_ACTOR", "ACTORS",
           "MODEL", "MODEL_PARAMS", "HISTORY", "TRAIN_CONFIG", "TRAIN_STATE", "STATIC", "FIGURES",
           "ONLINE_CURVE", "ONLINE_STATE", "ONLINE_TRAINER", "POLICIES", "FINAL_ACTOR", "FILES", "SUMMARY",
           "INFLIGHT",
           "RELOCATED", "MODELS_SUMMARY", "AGENTS_SUMMARY", "REPRODUCE_SUMMARY", "SWEEP_SUMMARIES",
           "write_json", "read_json", "read_record", "write_record", "read_lines", "write_lines",
           "append_lines", "find_runs", "find_summaries", "finished_trials", "is_finished_trial",
           "attempts_log", "read_curve", "read_results", "read_static", "read_config", "read_trial",
           "kept_actors", "actor_file", "portable_progress", "online_actor_file"]
