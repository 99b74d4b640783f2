"""Committed summaries of a long protocol: each finished trial's small files copied out of its run folder into
a folder that is committed (e.g. results/study/runs), and copied back on a fresh machine so the trial is not
run again.

A study takes longer than a machine may be kept: its run folders (with checkpoints and model buffers, far
too large to commit) live on one machine, and the study may go on on another. `archive_trial` copies a
finished trial's summary (run.json, trial.json, results, curves, static metrics, figures, and for a model run
its fitted parameters, a few MB) to the same relative place under the archive; `restore` copies every
archived summary back into the run folders that lack it, and `run_trials` then finds each one finished (its
trial.json) and reuses it. `ombrl report ARCHIVE` rebuilds the report from the archive alone: the sweep
summaries (models.json, agents.json) are archived with their folders relative to themselves.

A MOPO trial still running has a portable checkpoint (`ombrl.mopo.portable`: its state without the model
buffer, a few MB): `archive_inflight` copies it with the run's identity and attempts log into a sibling
folder, ARCHIVE-inflight (outside the tree the report reads); `restore_inflight` puts it back into a fresh
machine's run folder, where the trial resumes from it instead of from zero. A trial's in-flight copy is
removed from the archive when the trial is archived finished.

Trial parameters and run identities record absolute paths (a MOPO run's model run, a dataset in the cache), so
the archive also records the folders it was written from (ROOTS_FILE); a restore on a machine whose run folder
or dataset cache is elsewhere (a clone in another place, another user's home) rewrites those paths to its own
(`relocated`), and the trials are reused and resumed there as on the machine that ran them.
"""

from __future__ import annotations

import json
import logging
import shutil
from collections.abc import Iterable
from pathlib import Path

from rich.console import Console

from ombrl.atomic import atomic_write_bytes
from ombrl.checkpoint import Checkpointer
from ombrl.data.cache import cache_dir
from ombrl.errors import ConfigError
from ombrl.runs import files as rf
from ombrl.runs.files import attempts_log, read_json
from ombrl.runs.folder import identity_hash

console = Console()

logger = logging.getLogger(__name__)

SUMMARY_FILES = tuple(f.name for f in rf.SUMMARY)
"""A finished run's small files: the run store's declared summary (`ombrl.runs.files.SUMMARY`)."""
MAX_BYTES = 16 * 2**20
"""A file larger than this is not archived (the repository's files stay under 20 MiB)."""
INFLIGHT_FILES = tuple(f.name for f in rf.INFLIGHT)
"""What an unfinished MOPO trial's in-flight copy holds besides its kept actors (actors/*, which only its
machine has until FQE scores them) and, last, its portable checkpoint; its attempts log goes beside it."""


ROOTS_FILE = "roots.json"
"""In an archive: the absolute run folders ("runs") and dataset caches ("data") its trials were archived from,
every one seen (a restore elsewhere maps each of them to its own)."""
RELOCATED = tuple(f.name for f in rf.RELOCATED)
"""The archived files whose paths a restore elsewhere rewrites (run identities, trial parameters)."""


def _roots(archive: Path) -> dict[str, list[str]]:
    """The archive's ROOTS_FILE ({"runs": [...], "data": [...]}; empty lists without the file). One that
    cannot be read is refused, never overwritten: the folders it lists are what lets a restore elsewhere
    reuse the archived trials."""
    path = Path(archive) / ROOTS_FILE
    if not path.exists():
        return {"runs": [], "data": []}
    rec = read_json(path)

    def folders(v) -> bool:
        return isinstance(v, list) and all(isinstance(x, str) for x in v)

    if rec is None or not all(folders(rec.get(k, [])) for k in ("runs", "data")):
        raise ConfigError(f"{path} cannot be read as the archive's roots (a JSON object "
                          '{"runs": [folder, ...], "data": [folder, ...]})',
                          "repair it by hand (after a merge conflict: both sides' folders in each list); it "
                          "is never rewritten unread, since a restore elsewhere needs every folder it lists")
    return {k: list(rec.get(k, [])) for k in ("runs", "data")}


def _dataset_folders(obj, key: str | None = None) -> set[str]:
    """The folders of the absolute dataset paths (the "dataset" fields) in a parsed run.json, trial.json or
    sweep summary."""
    if isinstance(obj, dict):
        return set().union(*(_dataset_folders(v, k) for k, v in obj.items()))
    if isinstance(obj, list):
        return set().union(*(_dataset_folders(v, key) for v in obj))
    absolute = key == "dataset" and isinstance(obj, str) and obj.startswith("/")
    return {str(Path(obj).parent)} if absolute else set()


def record_roots(runs: Path, archive: Path, files: Iterable[Path] = ()) -> bool:
    """Add the run folder `runs` and the folders of the datasets the JSON `files` name (the ones being
    archived: what they record, whatever this process's $OMBRL_DATA) to the archive's ROOTS_FILE; True when
    it changed."""
    rec = _roots(archive)
    add = {"runs": {str(Path(runs).resolve())}, "data": set()}
    for f in files:
        if Path(f).suffix == ".json":
            add["data"] |= _dataset_folders(read_json(f))
    new = {k: rec[k] + sorted(x for x in add[k] if x not in rec[k]) for k in rec}
    return new != rec and _write(Path(archive) / ROOTS_FILE, json.dumps(new, indent=2).encode())


Relocation = list[tuple[str, str, str]]
"""(a folder the archive's files name, where it is on this machine, where a "dataset" path under it is) for
every recorded root, the longest first (`relocation`)."""


def relocation(archive: Path, runs: Path) -> Relocation:
    """(a folder the archive's files name, where it is on this machine, where a "dataset" field's path under
    it is) for every recorded root (none when they are all this machine's: `runs` and its dataset cache),
    with this machine's own folders mapped to themselves, the longest first: a path is moved by the longest
    root it lies under, so one under this machine's cache inside an old root stays where it is. A folder that
    was both a run folder and a dataset cache (`--out` and $OMBRL_DATA the same) moves its "dataset" fields
    to this machine's cache and every other path to its run folder."""
    rec = _roots(archive)
    here = {"runs": str(Path(runs).resolve()), "data": str(cache_dir().resolve())}
    table = {old: (here["data"], here["data"]) for old in rec["data"]}
    for old in rec["runs"]:
        table[old] = (here["runs"], table[old][1] if old in table else here["runs"])
    if all(old == new == new_data for old, (new, new_data) in table.items()):
        return []
    for mine in here.values():
        table.setdefault(mine, (mine, mine))
    return sorted(((old, *new) for old, new in table.items()), key=lambda p: -len(p[0]))


def _moved(obj, pairs: Relocation, key: str | None = None):
    """`obj` (parsed JSON; `key`: the field it is the value of) with each string path under a root of `pairs`
    moved by the first (longest) one."""
    if isinstance(obj, str):
        for old, new, new_data in pairs:
            if obj == old or obj.startswith(old + "/"):
                return (new_data if key == "dataset" else new) + obj[len(old):]
        return obj
    if isinstance(obj, dict):
        return {k: _moved(v, pairs, k) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_moved(v, pairs, key) for v in obj]
    return obj


def relocated(name: str, data: bytes, pairs: Relocation) -> bytes:
    """The archived file `name` (its bytes `data`) as this machine's run folder holds it: in a run.json or
    trial.json, every path under a root of `pairs` (`relocation`) moved to this machine's, and the identity's
    and parameters' hashes (the run's and trial's own, nothing refers to them) computed again; a model run's
    identity holds no path (its dataset by checksum), so the model identities its agents name stay valid.
    Other files, and files naming no such path, come back unchanged."""
    if not pairs or name not in RELOCATED:
        return data
    try:
        rec = json.loads(data)
    except ValueError:
        return data
    new = _moved(rec, pairs)
    if not isinstance(rec, dict) or json.dumps(new) == json.dumps(rec):  # as text: a nan equals itself
        return data
    for body, digest in (("identity", "identity_hash"), ("params", "params_hash")):
        if body in rec and rec.get(digest) == identity_hash(rec[body]):
            new[digest] = identity_hash(new[body])
    return json.dumps(new, indent=2, default=str).encode()


def inflight_files(folder: Path) -> list[Path]:
    """The files of an in-flight copy in `folder`, relative to it, the portable checkpoint last (a restore
    cut short is not taken as whole)."""
    names = [Path(f) for f in INFLIGHT_FILES if (folder / f).is_file()]
    names += sorted(p.relative_to(folder) for p in rf.ACTORS.path(folder).glob("*")
                    if p.is_file() and not p.name.startswith("."))
    return names + [Path(rf.PORTABLE.name)] if rf.PORTABLE.path(folder).is_file() else names


def _inflight_copy(folder: Path) -> dict[Path, bytes] | None:
    """The in-flight copy of the unfinished MOPO run in `folder` ({path relative to it: bytes}, the portable
    checkpoint last), consistent with that checkpoint, which is read first (one saved meanwhile does not mix
    in): the kept actors up to its updates and the best actor its log names. None, with a warning, when the
    checkpoint is unreadable or too large to commit."""
    path = rf.PORTABLE.path(folder)
    try:
        ckpt = path.read_bytes()
        peeked = Checkpointer.file(path, meta_key="log").peek_meta(ckpt)
        log = peeked.meta if peeked is not None else {}
        updates, best = int(log["updates"]), (log.get("best") or {}).get("updates")
    except Exception as e:  # noqa: BLE001 - one unreadable run must not stop the others' snapshot
        logger.warning(f"not archived: {path} cannot be read ({type(e).__name__}: {e})")
        return None
    if len(ckpt) > MAX_BYTES:
        logger.warning(f"not archived: {path} is {len(ckpt) / 2**20:.1f} MiB, over the archive's "
                       f"{MAX_BYTES / 2**20:.0f} MiB per file")
        return None
    files: dict[Path, bytes] = {}

    def take(src: Path, name: Path) -> None:
        try:
            files[name] = src.read_bytes()
        except FileNotFoundError:  # replaced in the meantime
            pass

    for f in rf.INFLIGHT:  # the records (the best actor is the one the checkpoint names, below)
        if f not in (rf.BEST_ACTOR, rf.BEST_ACTOR_INFO) and f.path(folder).is_file():
            take(f.path(folder), Path(f.name))
    for p in sorted(rf.ACTORS.path(folder).glob("*")):
        if p.is_file() and not p.name.startswith(".") and p.stem.isdigit() and int(p.stem) <= updates:
            take(p, p.relative_to(folder))
    best_json = rf.read_record(folder, rf.BEST_ACTOR_INFO) or {}
    src = rf.BEST_ACTOR.path(folder) if best_json.get("updates") == best else rf.actor_file(folder, best)
    if best is not None and src.is_file() and src.with_suffix(".json").is_file():
        take(src, Path(rf.BEST_ACTOR.name))
        take(src.with_suffix(".json"), Path(rf.BEST_ACTOR_INFO.name))
    files[Path(rf.PORTABLE.name)] = ckpt
    return files


def _write(dst: Path, data: bytes, src_mtime: float | None = None) -> bool:
    """Write `data` to `dst` atomically unless `dst` already holds those bytes, or (given the source's
    `src_mtime`) holds other bytes written after the source was: an archived summary redone in place (say, a
    final re-evaluated in the archive) is not reverted by the run folder's older copy. True when written."""
    if dst.is_file():
        if dst.read_bytes() == data or (src_mtime is not None and dst.stat().st_mtime > src_mtime):
            return False
    dst.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(dst, data)
    return True


def _archive_copy(dst: Path, data: bytes, pairs: Relocation,
                  src_mtime: float | None = None) -> bool:
    """`_write` of a run folder's file into the archive, unless the archived one differs from it by the
    relocation `pairs` only (a restored trial's run.json or trial.json: the archive keeps the paths of the
    machine that ran it). True when written."""
    if dst.is_file() and relocated(dst.name, dst.read_bytes(), pairs) == data:
        return False
    return _write(dst, data, src_mtime)


def summary_files(folder: Path) -> list[Path]:
    """The files of a run folder that an archive keeps: SUMMARY_FILES and figures/*.png, each under
    MAX_BYTES (checkpoints, buffers and event files are never among them); a larger one is named in a
    warning, since a fresh machine will lack it (a model's parameters: its agents could not run there)."""
    files = [f for f in [f.path(folder) for f in rf.SUMMARY] + sorted(rf.FIGURES.path(folder).glob("*.png"))
             if f.is_file()]
    for f in files:
        if f.stat().st_size > MAX_BYTES:
            logger.warning(f"not archived: {f} is {f.stat().st_size / 2**20:.1f} MiB, over the archive's "
                           f"{MAX_BYTES / 2**20:.0f} MiB per file (the repository's files stay under 20 MiB)")
    return [f for f in files if f.stat().st_size <= MAX_BYTES]


def archive_trial(folder: Path, runs: Path, archive: Path) -> list[Path]:
    """Copy the summary of the finished trial in `folder` (under `runs`) to the same place under `archive`;
    returns the files written (none when the archive already holds them)."""
    folder, runs = Path(folder).resolve(), Path(runs).resolve()
    if not rf.is_finished_trial(folder):
        return []
    rel = folder.relative_to(runs)
    dst = Path(archive) / rel
    # trial.json last: an archive cut short (a kill as a trial lands) is not taken as a finished trial
    files = sorted(summary_files(folder), key=lambda f: f.name == rf.TRIAL.name)
    targets = [(f, dst / f.relative_to(folder)) for f in files]
    pairs = relocation(archive, runs)
    record_roots(runs, archive, files)  # first: no file naming a folder is archived before it is recorded
    written = [t for f, t in targets if _archive_copy(t, f.read_bytes(), pairs, f.stat().st_mtime)]
    flying = inflight_root(archive) / rel
    if flying.is_dir():  # finished: its in-flight copy is stale
        shutil.rmtree(flying)
        attempts_log(flying).unlink(missing_ok=True)
    return written


def inflight_root(archive: Path) -> Path:
    """Where the in-flight copies of an archive's unfinished trials go: ARCHIVE-inflight beside it."""
    archive = Path(archive)
    return archive.with_name(archive.name + "-inflight")


def archive_inflight(runs: Path, archive: Path) -> list[Path]:
    """Copy every unfinished MOPO trial's portable checkpoint under `runs` (with its run.json, replays and
    attempts log) to the same place under `inflight_root(archive)`; returns the files written. Commit them,
    and a fresh machine resumes those trials where they were (`restore_inflight`)."""
    runs, root = Path(runs).resolve(), inflight_root(archive)
    out = []
    for ckpt in sorted(runs.rglob(rf.PORTABLE.name)):
        folder = ckpt.parent
        if rf.is_finished_trial(folder):
            continue
        dst = root / folder.relative_to(runs)
        files = _inflight_copy(folder)
        if files is None:
            continue
        log = attempts_log(folder)
        if log.is_file() and _write(attempts_log(dst), log.read_bytes()):
            out.append(attempts_log(dst))
        pairs = relocation(archive, runs)
        record_roots(runs, archive, [rf.RUN.path(folder)])
        out += [dst / f for f, data in files.items() if _archive_copy(dst / f, data, pairs)]
    return out


def _archived(root: Path, marker: rf.RunFile, runs: Path, pairs: Relocation):
    """(archived folder, its run folder under `runs`) for every folder under `root` holding `marker`, but
    those whose run folder holds another run (its run.json differs from the archived one, relocated by
    `pairs`)."""
    if not root.is_dir():
        return
    for found in sorted(root.rglob(marker.name)):
        src = found.parent
        dst = Path(runs) / src.relative_to(root)
        mine, archived = rf.RUN.path(dst), rf.RUN.path(src)
        if mine.is_file() and (not archived.is_file() or
                               mine.read_bytes() != relocated(rf.RUN.name, archived.read_bytes(), pairs)):
            continue
        yield src, dst


def restore_inflight(archive: Path, runs: Path) -> list[Path]:
    """Copy each in-flight copy under `inflight_root(archive)` into its run folder under `runs` where that
    folder has no checkpoint of its own and is not finished (a fresh machine); returns the folders restored.
    A folder holding another run (its run.json differs) is never touched. The portable checkpoint is copied
    last, so a restore cut short is finished by the next one."""
    restored, pairs = [], relocation(archive, runs)
    for src, dst in _archived(inflight_root(archive), rf.PORTABLE, runs, pairs):
        if any(f.path(dst).is_file() for f in (rf.TRIAL, rf.CHECKPOINT, rf.PORTABLE)):
            continue
        dst.mkdir(parents=True, exist_ok=True)
        if attempts_log(src).is_file() and not attempts_log(dst).is_file():
            atomic_write_bytes(attempts_log(dst), attempts_log(src).read_bytes())
        for f in inflight_files(src):  # the checkpoint last
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(dst / f, relocated(f.name, (src / f).read_bytes(), pairs))
        restored.append(dst)
    return restored


def _relative_folders(obj, base: Path):
    """`obj` (parsed JSON) with every "folder"/"run"/"seeds" path under `base` made relative to it."""
    def rel(v):
        if isinstance(v, str) and v.startswith("/"):
            p = Path(v)
            try:
                return str(p.relative_to(base))
            except ValueError:
                return v
        return v

    if isinstance(obj, dict):
        return {k: ([rel(x) for x in v] if k == "seeds" and isinstance(v, list) else
                    rel(v) if k in ("folder", "run") else _relative_folders(v, base)) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_relative_folders(x, base) for x in obj]
    return obj


def archive_sweeps(runs: Path, archive: Path,
                   files: tuple[rf.RunFile, ...] = rf.SWEEP_SUMMARIES) -> list[Path]:
    """Copy the sweep summaries (`files`, of the run store's SWEEP_SUMMARIES) under `runs` to the archive,
    their folder paths made relative to the file's own folder (so the report finds the archived folders they
    name); returns the files written."""
    runs = Path(runs).resolve()
    out, pairs = [], relocation(archive, runs)
    for file in files:
        for folder, rec in rf.find_summaries(runs, file):
            src = file.path(folder)
            data = _relative_folders(rec, folder)
            dst = Path(archive) / src.relative_to(runs)
            text = json.dumps(data, indent=2).encode()
            if dst.is_file() and json.dumps(_moved(read_json(dst), pairs), indent=2).encode() == text:
                continue  # the same but for the paths of the machine that archived it (its dataset's)
            record_roots(runs, archive, [src])
            if _write(dst, text):
                out.append(dst)
    return out


def archive_finished(runs: Path, archive: Path) -> list[Path]:
    """Archive every finished trial under `runs` (again: what changed since, such as an fqe.jsonl added);
    returns the files written."""
    runs = Path(runs).resolve()
    out = []
    for folder in rf.finished_trials(runs):
        out += archive_trial(folder, runs, archive)
    return out


def archive_all(runs: Path, archive: Path) -> list[Path]:
    """Archive every finished trial under `runs`, the unfinished MOPO trials' portable checkpoints and the
    sweep summaries; returns the files written."""
    return archive_finished(runs, archive) + archive_inflight(runs, archive) + archive_sweeps(runs, archive)


def restore(archive: Path, runs: Path) -> list[Path]:
    """Copy each archived trial back into its run folder under `runs` where that folder has no trial.json
    of its own (a fresh machine); returns the folders restored. A folder holding another run (finished or
    not: its run.json differs from the archived one) is never touched; one holding the archived run.json
    without a trial.json is a restore cut short, and is finished."""
    restored, pairs = [], relocation(archive, runs)
    for src, dst in _archived(Path(archive), rf.TRIAL, runs, pairs):
        if rf.is_finished_trial(dst):
            continue
        # trial.json last, each file whole: a restore cut short leaves a folder that is not taken as
        # finished, and that the next restore finishes
        for f in sorted(summary_files(src), key=lambda f: f.name == rf.TRIAL.name):
            target = dst / f.relative_to(src)
            target.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(target, relocated(f.name, f.read_bytes(), pairs))
        restored.append(dst)
    return restored


def archiving(engine_args: dict, out: Path, archive: Path) -> dict:
    """`engine_args` whose trials are restored from `archive` first and archived into it as each finishes."""
    restored = restore(archive, out)
    if restored:
        console.print(f"restored {len(restored)} finished trial(s) from {archive}")
    flying = restore_inflight(archive, out)
    if flying:
        console.print(f"restored {len(flying)} unfinished trial(s) from {archive}-inflight: they resume from "
                      "their portable checkpoints")
    report = engine_args.get("on_done")

    def on_done(o) -> None:
        if o.result is not None:
            archive_trial(Path(o.trial.folder), out, archive)
        if report is not None:
            report(o)

    return {**engine_args, "on_done": on_done}
