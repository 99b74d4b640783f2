"""`ombrl select --validate`: every offline estimator's picks set against the real returns the runs logged.

Two baselines take no estimate at all: `last` (the last checkpoint of every run, ties broken at random) and
`random`. `validate` sets each pick against the real returns the runs also logged: Spearman's rho over the
candidates, and DOPE's regret@1 (the true values min-max normalized over the candidates, 1 minus the
normalized true value of the top pick; a tie at the top counts as the mean over the tied candidates, so a
tie is a random pick among them). An estimator logged for only some runs (FQE needs kept actors) is also
validated over those runs alone, beside every other estimator over the same runs. The coarser choice ranks
configurations (model run x MOPO settings, seeds pooled): its true value is the configuration's
best-agent score (the mean over seeds of each run's best evaluation, the paper's measure), its estimate the
mean over seeds of the estimator's best evaluation; its baseline is a random configuration.

Every static metric's ranking of the models is set beside their agents' scores, to measure which one
`select` should rank models by.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy import stats

from ombrl.errors import DatasetError
from ombrl.metrics.catalog import STATIC_METRICS
from ombrl.report.runs_index import agent_groups, best_groups, collect
from ombrl.select.candidates import Candidate, comparable, read_candidates
from ombrl.select.estimators import ESTIMATORS, finite

if TYPE_CHECKING:
    from ombrl.agents.fqe import FQEConfig


def spearman(estimates: Sequence[float], truth: Sequence[float]) -> float | None:
    """Spearman's rho (average ranks for ties); None when either series is constant or shorter than 2."""
    x, y = np.asarray(estimates, float), np.asarray(truth, float)
    if len(x) < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    return float(stats.spearmanr(x, y).statistic)


def normalized_truth(truth: Sequence[float]) -> np.ndarray:
    """True values min-max normalized over the candidates (DOPE); all 1 when they are all equal."""
    y = np.asarray(truth, float)
    span = np.ptp(y)
    return (y - y.min()) / span if span > 0 else np.ones_like(y)


def top_picks(estimates: Sequence[float]) -> np.ndarray:
    """The indices tied for the highest estimate, in order: an estimator's pick is a random one of them, so
    its true value is their mean (DOPE's regret@1 counts a tie so)."""
    x = np.asarray(estimates, float)
    return np.flatnonzero(x == x.max())


def regret_at_1(estimates: Sequence[float], truth: Sequence[float]) -> float:
    """DOPE's regret@1: 1 - the normalized true value of the estimate's top pick (a tie at the top: the mean
    over the tied candidates, i.e. the expected regret of a random pick among them)."""
    return float(1.0 - normalized_truth(truth)[top_picks(estimates)].mean())


def random_regret(truth: Sequence[float]) -> float:
    """The expected regret@1 of a uniformly random pick."""
    return float(1.0 - normalized_truth(truth).mean())


@dataclass(frozen=True)
class Scored:
    """One estimator's (or baseline's) picks over one candidate set, set against the truth."""

    name: str
    """Estimator or baseline name."""
    n: int
    """Candidates it scored (0: the estimator was not logged for every candidate)."""
    spearman: float | None
    """Spearman's rho of its estimates against the true values (None: random, or undefined)."""
    regret_at_1: float | None
    """DOPE's regret@1 of its top pick (None: not logged)."""
    pick: str
    """What it picked (run and updates, or the configuration), for the table."""
    pick_real: float | None
    """The pick's true value (normalized score; the mean over a tie)."""

    def to_json(self) -> dict:
        """selection.json's entry: {n, spearman, regret_at_1, pick, pick_real}."""
        return {"n": self.n, "spearman": self.spearman, "regret_at_1": self.regret_at_1, "pick": self.pick,
                "pick_real": self.pick_real}


def _score(name: str, estimates: list[float | None], truth: list[float], names: list[str]) -> Scored:
    if not all(finite(e) for e in estimates):
        return Scored(name, 0, None, None, "not logged", None)
    x = np.asarray(estimates, float)
    top = top_picks(x)
    pick = names[top[0]] + (f" (tie of {len(top)})" if len(top) > 1 else "")
    return Scored(name, len(x), spearman(x, truth), regret_at_1(x, truth), pick,
                  float(np.mean(np.asarray(truth)[top])))


def _last_estimates(cands: list[Candidate]) -> list[float]:
    last = {}
    for c in cands:
        last[c.run] = max(last.get(c.run, 0), c.updates)
    return [1.0 if c.updates == last[c.run] else 0.0 for c in cands]


def run_names(runs: Sequence[Path]) -> dict[Path, str]:
    """Each run folder's name, with as many of its parent folders as it takes to tell the runs apart (a
    study's families hold folders of the same names: agents/darmdn/h5-s0, agents/dmdn/h5-s0)."""
    runs = sorted(set(runs))
    for k in range(1, max((len(r.parts) for r in runs), default=1) + 1):
        names = {r: "/".join(r.parts[-k:]) for r in runs}
        if len(set(names.values())) == len(runs):
            return names
    return {r: str(r) for r in runs}


def score_checkpoints(cands: list[Candidate]) -> list[Scored]:
    """Every estimator and baseline over (run, checkpoint) candidates."""
    truth = [c.real for c in cands]
    run_name = run_names([c.run for c in cands])
    names = [f"{run_name[c.run]} @ {c.updates}" for c in cands]
    out = [_score(n, [f(c.point) for c in cands], truth, names) for n, f in ESTIMATORS.items()]
    # a 0/1 indicator has no ranking to correlate, and its pick is one checkpoint per run
    last = _score("last", _last_estimates(cands), truth, names)
    out.append(replace(last, spearman=None, pick=f"the last checkpoint of each of the {len(run_name)} runs"))
    out.append(Scored("random", len(cands), None, random_regret(truth), "uniform", float(np.mean(truth))))
    return out


def group_configurations(cands: list[Candidate]) -> dict[str, dict[Path, list[Candidate]]]:
    groups: dict[str, dict[Path, list[Candidate]]] = {}
    for c in cands:
        groups.setdefault(c.config, {}).setdefault(c.run, []).append(c)
    return groups


def configuration_estimate(runs: dict[Path, list[Candidate]], f: Callable[[dict], float | None]
                           ) -> float | None:
    """A configuration's estimate: the mean over its runs (seeds) of each run's best estimate (None when a
    checkpoint lacks it or has it nan or infinite)."""
    per_run = []
    for cands in runs.values():
        vals = [f(c.point) for c in cands]
        if not all(finite(v) for v in vals):  # a nan would win or lose `max` by its place in the list
            return None
        per_run.append(max(vals))
    return float(np.mean(per_run))


def score_configurations(cands: list[Candidate]) -> list[Scored]:
    """Every estimator and the random baseline over configurations: truth, the mean over seeds of each run's
    best real evaluation; estimate, the mean over seeds of each run's best estimate."""
    groups = group_configurations(cands)
    keys = list(groups)
    label = {c.config: c.label for c in cands}
    truth = [float(np.mean([max(c.real for c in run) for run in groups[k].values()])) for k in keys]
    names = [f"{label[k]} ({len(groups[k])} seed(s))" for k in keys]

    # no "last" here: choosing a configuration has no "last" one; a random configuration is the baseline
    out = [_score(n, [configuration_estimate(groups[k], f) for k in keys], truth, names)
           for n, f in ESTIMATORS.items()]
    out.append(Scored("random", len(keys), None, random_regret(truth), "uniform", float(np.mean(truth))))
    return out


def model_scores(root: Path) -> tuple[list, dict[str, float]]:
    """(the model runs under `root`, {model identity: its best-agent score}), as the report's Table 2 and
    correlation section have them: the mean over seeds of each run's best real evaluation, in the
    configuration that ran the most seeds (a sweep's selected one; among those, by its first seed)."""
    models, agents = collect(root)
    best = best_groups(agent_groups(models, agents)[0])
    return models, {ident: float(np.mean(g.best)) for ident, g in best.items()}


def score_models(models: Sequence, truth: dict[str, float]) -> list[Scored]:
    """Every static metric (and the random baseline) as the ranking of the model runs of `models` (report
    ModelRuns) that have a score in `truth` (`model_scores`) and were scored by `ombrl evaluate`."""
    ms = [m for m in models if m.identity in truth and m.static]
    if not ms:
        return []
    names = run_names([m.path for m in ms])
    y = [truth[m.identity] for m in ms]
    out = []
    for metric in STATIC_METRICS:
        values = [metric.value(m.static) for m in ms]
        signed = [None if v is None else metric.sign * v for v in values]
        scored = _score(metric.name, signed, y, [names[m.path] for m in ms])
        # two models always rank at +-1: a correlation needs three, as in the report's correlation section
        out.append(scored if len(ms) >= 3 else replace(scored, spearman=None))
    out.append(Scored("random", len(ms), None, random_regret(y), "uniform", float(np.mean(y))))
    return out


def _validation(cands: list[Candidate], models: Sequence = (), truth: dict[str, float] | None = None) -> dict:
    scored = {s.name: s.to_json() for s in score_models(models, truth or {})}
    return {"n_runs": len({c.run for c in cands}), "n_checkpoints": len(cands),
            "n_configurations": len(group_configurations(cands)),
            "cross_model_incomplete": sum("cross_model_missing" in c.point for c in cands),
            "checkpoints": {s.name: s.to_json() for s in score_checkpoints(cands)},
            "configurations": {s.name: s.to_json() for s in score_configurations(cands)},
            **({"n_models": scored["random"]["n"], "models": scored} if scored else {})}


def logged_runs(cands: list[Candidate], estimator: str) -> list[Candidate]:
    """The candidates of the runs the estimator scored at every checkpoint."""
    f = ESTIMATORS[estimator]
    lacking = {c.run for c in cands if not finite(f(c.point))}
    return [c for c in cands if c.run not in lacking]


def validate(root: Path, dataset: str | None = None, fqe: FQEConfig | None = None) -> dict:
    """selection.json's content: per dataset, each estimator's and baseline's Spearman and regret@1 over the
    (run, checkpoint) candidates ("checkpoints") and over the configurations ("configurations"); and for
    each estimator logged for some runs but not all, the same over those runs alone ("subsets": {estimator:
    the same entries}), where every other estimator is set beside it on equal terms; and every static
    metric as the ranking of the dataset's models with agents ("models": truth, each model's best-agent
    score; what `--metric` should be, measured on your own runs). Unfinished runs are
    left out (their last checkpoint and best agent are not final; "unfinished_runs" counts them). FQE: the
    values fitted with `fqe`'s settings (None: the defaults)."""
    out = {}
    models, truth = model_scores(root)
    for ds, every in sorted(read_candidates(root, dataset, fqe).items()):
        # the unfinished runs left out before the common set of other models is formed: a model only they
        # were scored in must not take the finished checkpoints' returns in other models away
        cands = comparable([c for c in every if c.finished])
        unfinished = len({c.run for c in every if not c.finished})
        if not cands:
            raise DatasetError(f"{ds}: none of its {unfinished} MOPO run(s) under {root} has finished",
                               "validate when runs have written results.json (their last evaluation)")
        ds_models = [m for m in models if m.dataset == ds]
        out[ds] = {**_validation(cands, ds_models, truth), "unfinished_runs": unfinished}
        subsets = {}
        for name in ESTIMATORS:
            sub = logged_runs(cands, name)
            if 0 < len(sub) < len(cands) and len({c.run for c in sub}) >= 2:
                subsets[name] = _validation(sub)
        if subsets:
            out[ds]["subsets"] = subsets
    return out
