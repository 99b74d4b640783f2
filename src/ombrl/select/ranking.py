"""`ombrl select`: choose the model, the agent configuration and the checkpoint without the real environment.

`select` ranks each dataset's checkpoints and configurations by one offline estimator (`FALLBACK` where a
run lacks what it needs, said in the result; never a subset silently) and its models by one static metric
(`MODEL_METRIC` by default; see its comment for why); with `validate`, it measures every estimator and
metric against the real returns instead (`validation.validate`). It returns a `SelectionResult`, whose
`to_json` is what `select --out` writes; the CLI only prints it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ombrl.errors import ConfigError, DatasetError
from ombrl.metrics.catalog import STATIC_METRICS
from ombrl.report.runs_index import collect, dataset_label
from ombrl.select.candidates import Candidate, candidates
from ombrl.select.estimators import DEFAULT_ESTIMATOR, ESTIMATORS, FALLBACK, NEEDS, finite
from ombrl.select.validation import configuration_estimate, group_configurations, validate

if TYPE_CHECKING:
    from ombrl.agents.fqe import FQEConfig


MODEL_METRIC = "LR"
"""The static metric models are ranked by: the paper's correlation study finds LR (and KS(1)) rank the
agents' scores at rho = 1 over its models; until the study's own correlation section has settled it, the
paper's finding stands (`--metric` picks another)."""


@dataclass(frozen=True)
class RankedModel:
    """A model run and its static metric."""

    folder: Path
    """The model run folder."""
    kind: str
    """Its family."""
    value: float | None
    """Its value of the ranking metric (None: not scored by `ombrl evaluate`)."""


def rank_models(root: Path, metric: str = MODEL_METRIC, dataset: str | None = None
                ) -> dict[str, list[RankedModel]]:
    """{dataset label: model runs under `root`, best first by `metric`} (unscored runs last)."""
    spec = {m.name: m for m in STATIC_METRICS}
    if metric not in spec:
        raise ConfigError(f"unknown static metric {metric!r}", f"use one of: {', '.join(spec)}")
    ranking = spec[metric]
    models, _ = collect(root)
    out: dict[str, list[RankedModel]] = {}
    for m in models:
        if dataset is None or m.dataset == dataset_label(dataset):
            value = ranking.value(m.static) if m.static else None
            out.setdefault(m.dataset, []).append(RankedModel(m.path, m.kind, value))
    for ranked in out.values():
        ranked.sort(key=lambda r: (r.value is None, -ranking.sign * (r.value or 0.0)))
    return out


def rank_checkpoints(cands: list[Candidate], estimator: str) -> list[tuple[Candidate, float]]:
    """The candidates with their estimates, best first; candidates the estimator has no value for are left
    out."""
    if estimator not in ESTIMATORS:
        raise ConfigError(f"unknown estimator {estimator!r}", f"use one of: {', '.join(ESTIMATORS)}")
    f = ESTIMATORS[estimator]
    scored = [(c, v) for c in cands if finite(v := f(c.point))]
    if not scored:
        raise DatasetError(f"no evaluation logged what the {estimator!r} estimator needs", NEEDS[estimator])
    return sorted(scored, key=lambda cv: -cv[1])


def rank_configurations(cands: list[Candidate], estimator: str) -> list[tuple[str, int, float]]:
    """(configuration label, seeds, estimate) of every configuration the estimator scores, best first."""
    f = ESTIMATORS[estimator]
    groups = group_configurations(cands)
    label = {c.config: c.label for c in cands}
    rows = [(label[k], len(runs), v) for k, runs in groups.items()
            if (v := configuration_estimate(runs, f)) is not None]
    return sorted(rows, key=lambda r: -r[2])


@dataclass(frozen=True)
class DatasetSelection:
    """One dataset's picks, best first."""

    dataset: str
    """Label of the dataset."""
    estimator: str
    """The estimator the checkpoints and configurations are ranked by (`FALLBACK` where some lacked the one
    asked for)."""
    metric: str
    """The static metric the models are ranked by."""
    checkpoints: tuple[tuple[Candidate, float], ...]
    """(candidate, estimate) of every checkpoint."""
    configurations: tuple[tuple[str, int, float], ...]
    """(configuration label, seeds, estimate) of every configuration."""
    models: tuple[RankedModel, ...]
    """The dataset's model runs (none when no model run is under the folder)."""
    candidates: int
    """Checkpoints of the dataset."""
    lacking: int = 0
    """Checkpoints without an estimate of the estimator asked for (then `estimator` is the fallback)."""
    unfinished: int = 0
    """Runs still training: their checkpoints so far are ranked."""

    def to_json(self) -> dict:
        """Its entry of the JSON `select --out` writes."""
        return {"estimator": self.estimator, "metric": self.metric,
                "checkpoints": [{"run": str(c.run), "updates": c.updates, "estimate": v}
                                for c, v in self.checkpoints],
                "configurations": [{"configuration": label, "seeds": n, "estimate": v}
                                   for label, n, v in self.configurations],
                "models": [{"run": str(m.folder), "kind": m.kind, "value": m.value} for m in self.models]}


@dataclass(frozen=True)
class SelectionResult:
    """What `ombrl select` chose, or with `validate`, measured."""

    estimator: str
    """The estimator asked for."""
    datasets: tuple[DatasetSelection, ...] = ()
    """Each dataset's picks, in label order (none with `validate`)."""
    validation: dict | None = None
    """With `validate`: selection.json's content (`validation.validate`); else None."""
    cross_added: int | None = None
    """Returns in other models added first (`eval_models`); None when none were asked for."""
    fqe_added: int | None = None
    """FQE values fitted first (`fqe`); None when not asked for."""

    def to_json(self) -> dict:
        """What `select --out` writes: the validation with `validate`, else {dataset: its picks}."""
        if self.validation is not None:
            return self.validation
        return {d.dataset: d.to_json() for d in self.datasets}


def _lacking(cands: Sequence[Candidate], estimator: str) -> int:
    return sum(not finite(ESTIMATORS[estimator](c.point)) for c in cands)


def usable_estimator(cands: Sequence[Candidate], estimator: str = DEFAULT_ESTIMATOR) -> str | None:
    """`estimator` where every one of `cands` has it, else the fallback where every one has that, else None:
    a subset of the candidates is never ranked."""
    for name in dict.fromkeys((estimator, FALLBACK)):
        if not _lacking(cands, name):
            return name
    return None


def _estimator_for(ds: str, cands: list[Candidate], estimator: str) -> tuple[str, int]:
    """The estimator to rank `cands` by, and how many of them lack the one asked for: where some lack it
    the fallback ranks them all, or it is an error."""
    name, lacking = usable_estimator(cands, estimator), _lacking(cands, estimator)
    if name is None:
        still = _lacking(cands, FALLBACK)
        also = "" if estimator == FALLBACK else f", and {still} have none of the fallback {FALLBACK}"
        raise DatasetError(f"{ds}: {lacking} of {len(cands)} checkpoints have no {estimator} "
                           f"estimate{also}", f"{NEEDS[estimator]}; or pass --dataset to rank "
                           "another dataset's runs")
    return name, lacking


def select(root: Path, dataset: str | None = None, estimator: str = DEFAULT_ESTIMATOR,
           metric: str = MODEL_METRIC, validate_picks: bool = False, eval_models: Sequence[Path] = (),
           fqe: bool = False, fqe_config: FQEConfig | None = None, progress: bool = True) -> SelectionResult:
    """Rank the checkpoints, configurations and models of the runs under `root` (of the dataset `dataset`
    only, if given) offline; first score the kept actors in `eval_models` and fit FQE for them (`fqe`, with
    `fqe_config`'s settings, whose values the fqe estimator reads), the slow part. With `validate_picks`,
    measure every estimator and static metric against the real returns instead."""
    from ombrl.select.scoring import cross_evaluate, fqe_evaluate

    if estimator not in ESTIMATORS:
        raise ConfigError(f"unknown estimator {estimator!r}", f"use one of: {', '.join(ESTIMATORS)}")
    metrics = [m.name for m in STATIC_METRICS]
    if metric not in metrics:
        raise ConfigError(f"unknown static metric {metric!r}", f"use one of: {', '.join(metrics)}")
    if eval_models or fqe:  # no runs (of `dataset`) is said before the slow part
        candidates(root, dataset)
    cross_added = cross_evaluate(root, eval_models, progress, dataset) if eval_models else None
    fqe_added = fqe_evaluate(root, fqe_config, progress, dataset) if fqe else None
    if validate_picks:
        return SelectionResult(estimator, validation=validate(root, dataset, fqe_config),
                               cross_added=cross_added, fqe_added=fqe_added)
    models = rank_models(root, metric, dataset)
    out = []
    for ds, cands in sorted(candidates(root, dataset, fqe_config).items()):
        name, lacking = _estimator_for(ds, cands, estimator)
        out.append(DatasetSelection(
            ds, name, metric, tuple(rank_checkpoints(cands, name)), tuple(rank_configurations(cands, name)),
            tuple(models.get(ds, [])), len(cands), lacking, len({c.run for c in cands if not c.finished})))
    return SelectionResult(estimator, tuple(out), cross_added=cross_added, fqe_added=fqe_added)
