"""`ombrl select`'s candidates: a dataset's (agent run, evaluation) pairs, every line of every MOPO run's
curve.jsonl, with the returns in other models (cross_eval.jsonl) and the FQE values (fqe.jsonl) scored after
training joined to the evaluations they score, and the estimates that would not be comparable within a
dataset left out."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from ombrl.errors import DatasetError
from ombrl.report.runs_index import dataset_label
from ombrl.runs.files import CROSS, CURVE, FQE, find_runs, read_config, read_curve, read_lines, read_results
from ombrl.runs.folder import flatten, run_key

if TYPE_CHECKING:
    from ombrl.agents.fqe import FQEConfig


@dataclass(frozen=True)
class Candidate:
    """One (agent run, evaluation) pair."""

    dataset: str
    """Label of the dataset (its file name without the extension)."""
    run: Path
    """The MOPO run folder."""
    config: str
    """The agent configuration it belongs to (model run, MOPO and SAC settings but the seed)."""
    label: str
    """Short name of the configuration: model family and run, h, lambda, heuristic."""
    seed: int
    """The agent's seed."""
    updates: int
    """SAC updates at the evaluation."""
    point: dict
    """The curve.jsonl line: the estimators' inputs, and the real return (validation only)."""
    model: str = ""
    """The folder name of the model run it was trained on (what returns in models are keyed by)."""
    finished: bool = True
    """Whether its run has finished (results.json written): validation leaves unfinished runs out, as their
    last checkpoint and best agent are not yet what they will be."""

    @property
    def real(self) -> float:
        """The normalized real return: the truth the picks are validated against, never an input."""
        return float(self.point["normalized"])


def candidates(root: Path, dataset: str | None = None, fqe: FQEConfig | None = None
               ) -> dict[str, list[Candidate]]:
    """{dataset label: candidates} of every MOPO run under `root` (or of the dataset `dataset`: its label or
    its path), with the FQE values fitted with the settings `fqe` (None: FQEConfig's defaults).

    Runs with the same identity (a copy of a run, or an earlier, shorter state of it) count once, by their
    longest curve. Within a dataset, estimates that would not be comparable are left out rather than
    mixed: returns in other models count only where a checkpoint has them in every model of the dataset but
    its own (`_common_models`); FQE values of other settings are not read."""
    return {ds: comparable(cands) for ds, cands in read_candidates(root, dataset, fqe).items()}


def comparable(cands: list[Candidate]) -> list[Candidate]:
    """One dataset's candidates with the estimates that would not be comparable among them left out (in
    place) and the labels made distinct."""
    _common_models(cands)
    return _distinct_labels(cands)


def read_candidates(root: Path, dataset: str | None, fqe: FQEConfig | None) -> dict[str, list[Candidate]]:
    """`candidates` as logged, before `comparable`."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root} is not a folder", "pass the folder holding your MOPO run folders")
    wanted = None if dataset is None else dataset_label(dataset)
    settings = fqe_settings(fqe)
    runs: dict[str, tuple[Path, dict, dict, list[dict]]] = {}
    for run, info in find_runs(root, "mopo"):
        if "identity" not in info:
            continue
        config = read_config(run)
        curve, later, values = read_curve(run), cross_lines(run), fqe_lines(run, settings)
        for p in curve:  # returns in models scored after training join those logged during it
            if "updates" not in p or "normalized" not in p:
                raise DatasetError(f"{CURVE.path(run)} has an evaluation without updates or normalized "
                                   "return", "pass run folders written by `ombrl mopo` (or a sweep)")
            extra = later.get(int(p["updates"]))
            if extra:
                p["cross_model_returns"] = {**(p.get("cross_model_returns") or {}), **extra}
            if int(p["updates"]) in values:
                p["fqe"] = values[int(p["updates"])]
        key = run_key(info)
        if curve and (key not in runs or len(curve) > len(runs[key][3])):
            runs[key] = (run, info, config, curve)
    out: dict[str, list[Candidate]] = {}
    for run, info, config, curve in runs.values():
        label_ds = dataset_label(info.get("dataset", "unknown"))
        if wanted is not None and wanted != label_ds:
            continue
        ident = info["identity"]
        mopo = {k: v for k, v in ident["mopo"].items() if k != "seed"}
        key = json.dumps({"model": ident["inputs"].get("model_identity"), "mopo": mopo, "sac": ident["sac"]},
                         sort_keys=True)
        kind = (config.get("model") or {}).get("kind")  # config.json is not archived: then the model's name
        model_name = Path(ident["inputs"].get("model_run", "?")).name
        label = (f"{kind} ({model_name})" if kind else model_name) + (
            f" h {mopo.get('horizon')} lam {mopo.get('penalty'):g} {mopo.get('heuristic')}")
        seed = int(ident["mopo"].get("seed", 0))
        finished = read_results(run) is not None
        out.setdefault(label_ds, []).extend(
            Candidate(label_ds, run, key, label, seed, int(p["updates"]), p, model_name, finished)
            for p in curve)
    if not out:
        where = f" of dataset {dataset!r}" if dataset else ""
        raise DatasetError(f"no MOPO runs{where} with evaluations under {root}",
                           "pass a folder holding `ombrl mopo` (or sweep/reproduce) run folders")
    return out


def _distinct_labels(cands: list[Candidate]) -> list[Candidate]:
    """The candidates, with the labels of configurations that share one (they differ in settings the short
    label leaves out: rollout batch, SAC, or a model run of the same folder name) extended by what differs."""
    keys: dict[str, set[str]] = {}
    for c in cands:
        keys.setdefault(c.label, set()).add(c.config)
    extra: dict[str, str] = {}
    for label, configs in keys.items():
        if len(configs) < 2:
            continue
        flat = {k: flatten(json.loads(k)) for k in configs}
        fields = {f for d in flat.values() for f in d}
        differ = sorted(f for f in fields if len({str(d.get(f)) for d in flat.values()}) > 1)
        for k, d in flat.items():
            extra[k] = ", ".join(f"{f} {d.get(f)}" for f in differ)
    return [replace(c, label=f"{c.label} ({extra[c.config]})") if c.config in extra else c for c in cands]


def _common_models(cands: list[Candidate]) -> None:
    """Leave out, in place, the returns in other models of each checkpoint that lacks some: its set must be
    every model the dataset's checkpoints were scored in but its own, or its mean and spread would be over
    other models than its rivals' (e.g. a model scored later only in the runs that kept their actors)."""
    scored = set().union(*((c.point.get("cross_model_returns") or {}).keys() for c in cands))
    for c in cands:
        cross = c.point.get("cross_model_returns")
        if cross and set(cross) != scored - {c.model}:
            c.point["cross_model_missing"] = sorted(scored - {c.model} - set(cross))
            del c.point["cross_model_returns"]


def fqe_settings(cfg: FQEConfig | None = None) -> dict:
    """The settings FQE values are filed under in fqe.jsonl (FQEConfig's fields; None: the defaults)."""
    from dataclasses import asdict

    from ombrl.agents.fqe import FQEConfig

    return asdict(FQEConfig() if cfg is None else cfg)


def fqe_lines(run: Path, settings: dict) -> dict[int, float]:
    """{updates: value} of a run's fqe.jsonl lines fitted with `settings` (`fqe_settings`)."""
    return {int(d["updates"]): float(d["fqe"]) for d in read_lines(run, FQE)
            if isinstance(d, dict) and {"updates", "fqe"} <= d.keys() and d.get("fqe_config") == settings}


def cross_lines(run: Path) -> dict[int, dict[str, float]]:
    """{updates: {model: return}} of a run's cross_eval.jsonl."""
    out: dict[int, dict[str, float]] = {}
    for d in read_lines(run, CROSS):
        if isinstance(d, dict) and "updates" in d and isinstance(d.get("cross_model_returns"), dict):
            out.setdefault(int(d["updates"]), {}).update(d["cross_model_returns"])
    return out
