"""What `ombrl report` says, selected from run folders alone: the paper's tables, correlations, figures.

Every model run (run.json stage "model", scored by `ombrl evaluate`) and every MOPO run (stage "mopo") under
a folder is read (`runs_index.collect`); agents join their model by the model's identity hash, so moved
folders still join.

- Table 1: static metrics per dataset and model run (the paper's units).
- Table 2: dynamic scores per dataset and model family: the best-agent normalized score, mean +- 90%
  Gaussian CI over seeds (1.645 s / sqrt(n), s the sample std: the paper's form) with its 90% Student-t
  interval beside it (t_0.95,n-1 s / sqrt(n): the honest one for 3 seeds, 1.78 times as wide) and its mean
  over the seeds but the first (the first seed's best agent chose the configuration, so it is no fresh
  draw of it and lifts the mean over all seeds), and the last agent's, mean +- 90% Student-t interval.
  For each model run the agent configuration (all MOPO/SAC settings but the seed) run with the most seeds
  (the one a sweep selected and reran), then with the highest best agent on its first seed (what a sweep
  selects on; never the other seeds, which the row then reports), is its selected one; across the model
  runs of a family the same order picks the one reported (so a family's rerun final beats a lucky one-seed
  grid point); every configuration is listed in the appendix table.
- Table 3: ours beside the literature rows the paper quotes (its Table 3; `literature` holds them).
- Table 4: the hyperparameters of the reported models and agents.
- Correlations: Spearman rho and Pearson r of each static metric (negated where lower is better) against
  the model's dynamic score, per dataset and pooled over datasets (n >= 3 models; else not computed).
  R2(L) and KS(L) are the rollouts' metrics at step L: R2(1) and KS(1) are not Table 1's one-step R2 and KS.
- Diagnostics: per finished agent run, what says why it learned or not (its return in the model beside the
  real one, the critic's Q beside the policy's value in the model, and how many of its evaluations
  `ombrl.mopo.train` flags for model exploitation and for critic overestimation: `exploits_model`,
  `overestimates`).
- Compute: per dataset and stage, the sweep trials' starts and trial hours (summed over trials, so two run
  side by side count twice), as their trial.json records them (`ombrl.runs.records.TrialTiming`), and the
  span from the first start to the last finish.

`report_data` reads the folders (through `runs_index`) into a `ReportData`: the runs, the selections and the
statistics. `tables` makes each table a function of it, and `build` renders and writes the report.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from ombrl.errors import ConfigError, DatasetError
from ombrl.metrics.catalog import STATIC_METRICS
from ombrl.models.registry import KINDS
from ombrl.mopo.train import exploits_model, overestimates
from ombrl.report.findings import Finding, paper_findings
from ombrl.report.intervals import Estimate, mean_and_iqm, probability_of_improvement
from ombrl.report.literature import PAPER_ENV, dataset_level
from ombrl.report.runs_index import (
    AgentGroup,
    AgentRun,
    ModelRun,
    agent_groups,
    best_groups,
    collect,
    seeds_then_first_seed,
)
from ombrl.runs.files import MODELS_SUMMARY, REPRODUCE_SUMMARY, find_summaries, read_record, read_trial
from ombrl.runs.records import TrialTiming

Z90 = 1.6448536269514722  # two-sided 90%: the normal's 95% quantile


def gaussian_ci90(x: np.ndarray) -> float:
    """Half-width of the paper's 90% Gaussian interval of the mean: 1.645 s / sqrt(n) (nan for n < 2)."""
    return float(Z90 * np.std(x, ddof=1) / math.sqrt(len(x))) if len(x) > 1 else float("nan")


def t_ci90(x: np.ndarray) -> float:
    """Half-width of the 90% Student-t interval of the mean: t_{0.95, n-1} s / sqrt(n) (nan for n < 2)."""
    if len(x) < 2:
        return float("nan")
    return float(stats.t.ppf(0.95, len(x) - 1) * np.std(x, ddof=1) / math.sqrt(len(x)))


def _pm(mean: float, half: float, n: int) -> str:
    return f"{mean:.1f} ± {half:.1f}" if n > 1 else f"{mean:.1f} (1 seed)"


def table2_line(row: dict) -> str:
    """One report.json Table 2 row as the commands print it: best agent +- its interval, last agent."""
    n = len(row["best"])
    return (f"{row['dataset']} {row['model']}: best agent {_pm(row['best_mean'], row['best_ci90'], n)}"
            f"{f' ({n} seeds)' if n > 1 else ''}, last agent {_pm(row['last_mean'], row['last_t90'], n)}")


def sweep_roles(root: Path) -> dict[str, str]:
    """Model run folders (resolved paths) named by the model sweeps' summaries (`models.json`) under `root`:
    "final" for a family's retrained best, "HPO" for a grid point."""
    roles: dict[str, str] = {}
    for base, summary in find_summaries(root, MODELS_SUMMARY):
        if "trials" not in summary:
            continue
        def where(folder: str) -> str:  # archived summaries name their folders relative to themselves
            return str((base / folder).resolve())

        for t in summary["trials"]:
            roles.setdefault(where(t["folder"]), "HPO")
        for f in (summary.get("final") or {}).values():
            if f.get("folder"):
                roles[where(f["folder"])] = "final"
    return roles


def correlations(points: list[tuple[str, dict, float]]) -> dict:
    """{scope: {metric: {rho, r, n}}} over (dataset, static metrics, dynamic score) points, per dataset and
    pooled; rho and r are None with fewer than 3 models or a constant series."""
    scopes = {ds: [p for p in points if p[0] == ds] for ds in sorted({p[0] for p in points})}
    if len(scopes) > 1:
        scopes["pooled"] = points
    out = {}
    for scope, pts in scopes.items():
        out[scope] = {}
        for m in STATIC_METRICS:
            xy = [(m.sign * v, score) for _, st, score in pts if (v := m.value(st)) is not None]
            x, y = np.array([a for a, _ in xy]), np.array([b for _, b in xy])
            ok = len(xy) >= 3 and np.ptp(x) > 0 and np.ptp(y) > 0
            out[scope][m.name] = {"n": len(xy),
                                  "rho": float(stats.spearmanr(x, y).statistic) if ok else None,
                                  "r": float(stats.pearsonr(x, y).statistic) if ok else None}
    return out


def model_label(m: ModelRun) -> str:
    """The short name a model run's links show: its folder, family, size and learning rate."""
    c = m.config
    members = f"{c['n_members']}x " if c.get("n_members", 1) > 1 else ""
    return f"{m.path.name}: {m.kind} {members}{c['hidden']}x{c['n_layers']} lr {c['lr']:g}"


def relpath(path: Path, out: Path) -> str:
    """`path` relative to the report folder `out`, as every link of the report is."""
    return os.path.relpath(path, out)


def paper_level(dataset: str) -> str | None:
    """The D4RL level in a dataset's label, None when it names none (the presets' own matching)."""
    try:
        return dataset_level(dataset)
    except ConfigError:
        return None


@dataclass(frozen=True)
class Scores:
    """Best- and last-agent statistics over the seeds of one agent configuration."""

    best: tuple[float, ...]
    """Best-agent normalized score per seed, in seed order (as results.json holds it)."""
    last: tuple[float, ...]
    """Last-agent normalized score per seed, in seed order."""
    best_mean: float
    """Mean best-agent score."""
    best_ci90: float
    """Half-width of its 90% Gaussian interval, the paper's form (nan for one seed)."""
    last_mean: float
    """Mean last-agent score."""
    last_t90: float
    """Half-width of its 90% Student-t interval (nan for one seed)."""
    last_ci90: float = float("nan")
    """Half-width of its 90% Gaussian interval, the paper's form, beside the t one (nan for one seed)."""
    best_t90: float = float("nan")
    """Half-width of the best agent's 90% Student-t interval, beside the paper's form (nan for one seed)."""
    seeds: tuple[int, ...] = ()
    """The agent seeds, in order: the first is the one whose best agent chose the configuration."""

    @classmethod
    def of(cls, group: AgentGroup) -> Scores:
        """The statistics of `group`'s seeds."""
        b, la = group.best, group.last
        return cls(tuple(b.tolist()), tuple(la.tolist()), float(b.mean()), gaussian_ci90(b), float(la.mean()),
                   t_ci90(la), gaussian_ci90(la), t_ci90(b), tuple(r.seed for r in group.runs))

    @property
    def best_others_mean(self) -> float:
        """Mean best-agent score over the seeds after the first (nan for one seed). The configuration was
        chosen on the first seed's best agent (`seeds_then_first_seed`, as a sweep chooses on its grid's
        one seed), so that seed's score is selected high and only the others are fresh draws of it."""
        return float(np.mean(self.best[1:])) if len(self.best) > 1 else float("nan")

    def best_text(self) -> str:
        """Mean best-agent score +- its Gaussian interval, as the tables print it."""
        return _pm(self.best_mean, self.best_ci90, len(self.best))

    def best_t_text(self) -> str:
        """Mean best-agent score +- its Student-t interval."""
        return _pm(self.best_mean, self.best_t90, len(self.best))

    def best_others_text(self) -> str:
        """The mean best agent without the choosing seed, naming the seeds it averages ("-" for one seed)."""
        if len(self.best) < 2:
            return "-"
        rest = self.seeds[1:]
        return f"{self.best_others_mean:.1f} (seed{'s' * (len(rest) > 1)} {', '.join(map(str, rest))})"

    def last_text(self) -> str:
        """Mean last-agent score +- its Student-t interval, as the tables print it."""
        return _pm(self.last_mean, self.last_t90, len(self.last))


@dataclass(frozen=True)
class Reported:
    """The agent configuration Table 2 reports for one dataset and model family."""

    dataset: str
    """Dataset label."""
    family: str
    """Model family (kind)."""
    group: AgentGroup
    """Its model run and seeds."""
    scores: Scores
    """Its statistics."""
    best_mean: Estimate
    """Mean best-agent score with its 95% stratified-bootstrap interval (rliable)."""
    best_iqm: Estimate
    """Interquartile mean of the best-agent scores, with its interval."""
    last_mean: Estimate
    """Mean last-agent score with its interval."""
    last_iqm: Estimate
    """Interquartile mean of the last-agent scores, with its interval."""

    @property
    def n_updates(self) -> int:
        """SAC updates of its agents: the fewest any seed trained, the budget every seed reached (a seed
        stopped short must not hide behind the others; `updates_per_seed` has each)."""
        return min(self.updates_per_seed)

    @property
    def updates_per_seed(self) -> list[int]:
        """SAC updates of each seed's agent, in seed order."""
        return [int(r.results["updates"]) for r in self.group.runs]

    @classmethod
    def of(cls, dataset: str, family: str, group: AgentGroup) -> Reported:
        scores = Scores.of(group)
        return cls(dataset, family, group, scores, *mean_and_iqm(scores.best), *mean_and_iqm(scores.last))


@dataclass(frozen=True)
class Improvement:
    """The probability that an agent of one family beats one of another on the same dataset (rliable's
    probability of improvement over their seeds), for best and for last agents."""

    dataset: str
    x: str
    """The family whose improvement is measured."""
    y: str
    """The family it is set against."""
    best: Estimate
    last: Estimate


@dataclass(frozen=True)
class Figure:
    """One figure of the report."""

    caption: str
    """What it shows (also its alt text)."""
    path: str
    """The image, relative to the report folder."""


@dataclass(frozen=True)
class ReportData:
    """Everything the report says, selected from the run folders; the renderers only format it."""

    root: Path
    """The folder the runs were read from."""
    out: Path
    """The report folder; every link is relative to it."""
    note: str
    """What made the runs and what was cut ("" for nothing to say)."""
    models: tuple[ModelRun, ...]
    """Every model run, in folder order."""
    agents: tuple[AgentRun, ...]
    """Every MOPO run, reported or not, in folder order."""
    targets: tuple[str, ...]
    """The targets the model runs' one-step metrics score."""
    roles: dict[str, str]
    """Each model run's (identity's) stage in the sweeps under the folder: "final", "HPO" or "-"."""
    groups: tuple[AgentGroup, ...]
    """Every agent configuration on a model run, reported or not (`agent_groups`' order)."""
    improvements: tuple[Improvement, ...]
    """Probability of improvement between the families of each dataset."""
    reported: tuple[Reported, ...]
    """Table 2's selections, in (dataset, family) order."""
    points: tuple[tuple[str, dict, float], ...]
    """(dataset, static metrics, dynamic score) per scored model run with finished agents."""
    correlations: dict
    """{scope: {metric: {rho, r, n}}}, as `correlations` returns it."""
    not_reported: tuple[AgentRun, ...]
    """Agents left out: unfinished, or their model run is not under the folder."""
    findings: tuple[Finding, ...] = ()
    """The paper's findings beside ours, per dataset."""
    compute: tuple[dict, ...] = ()
    """Wall time and starts of the sweep trials per dataset and stage (`compute_rows`)."""
    diagnostics: tuple[dict, ...] = ()
    """Per finished agent run, its exploitation and overestimation diagnostics (`diagnostic_rows`)."""
    figures: tuple[Figure, ...] = ()
    """Figures drawn or linked (none until `draw_figures`)."""


def select_reported(models: list[ModelRun], best: dict[str, AgentGroup]) -> tuple[Reported, ...]:
    """Per dataset and family, the model run whose selected configuration (`best_groups`) ran the most seeds,
    then whose first seed scored highest: a sweep reruns its final with every seed, so a lucky one-seed grid
    point must not displace it."""
    out = []
    for ds, kind in sorted({(m.dataset, m.kind) for m in models}):
        cands = [best[m.identity] for m in models if (m.dataset, m.kind) == (ds, kind) and m.identity in best]
        if cands:
            # max keeps the first of equals, so folder order breaks ties
            g = max(cands, key=seeds_then_first_seed)
            out.append(Reported.of(ds, kind, g))
    return tuple(out)


def findings(models: list[ModelRun], reported: tuple[Reported, ...], imps: tuple[Improvement, ...],
             corr: dict, role: dict[str, str]) -> tuple[Finding, ...]:
    """The paper's findings per dataset, on one model per family: Table 2's, else the family's sweep final,
    else its only evaluated run (a family with several and none of these is left out)."""
    out: list[Finding] = []
    for ds in sorted({m.dataset for m in models}):
        env = next(m.env for m in models if m.dataset == ds)
        static = {}
        for kind in [k for k in KINDS if any((m.dataset, m.kind) == (ds, k) for m in models)]:
            rep = [r.group.model for r in reported if (r.dataset, r.family) == (ds, kind)]
            runs = [m for m in models if (m.dataset, m.kind) == (ds, kind) and m.static]
            finals = [m for m in runs if role.get(m.identity) == "final"]
            pick = rep or (finals if len(finals) == 1 else runs if len(runs) == 1 else [])
            if pick and pick[0].static:
                static[kind] = pick[0].static
        best = {r.family: r.scores.best for r in reported if r.dataset == ds}
        improvement = {(i.x, i.y): i.best for i in imps if i.dataset == ds}
        out += paper_findings(ds, paper_level(ds) if env == PAPER_ENV else None, static, best, improvement,
                              corr.get(ds))
    return tuple(out)


def improvements(reported: tuple[Reported, ...]) -> tuple[Improvement, ...]:
    """P(X > Y) for every pair of families reported on a dataset, X before Y in the registry's order."""
    out = []
    for ds in sorted({r.dataset for r in reported}):
        rows = sorted((r for r in reported if r.dataset == ds), key=lambda r: KINDS.index(r.family)
                      if r.family in KINDS else len(KINDS))
        for i, x in enumerate(rows):
            for y in rows[i + 1:]:
                out.append(Improvement(ds, x.family, y.family,
                                       probability_of_improvement(x.scores.best, y.scores.best),
                                       probability_of_improvement(x.scores.last, y.scores.last)))
    return tuple(out)


def diagnostic_rows(groups: list[AgentGroup]) -> list[dict]:
    """Per finished agent run (in `groups` order, then by seed), from its evaluations (curve.jsonl): its best
    score (and the updates it came at) and last score; at its last evaluation, the real return beside its
    return in the model, and the critic's Q(s, pi(s)) at dataset states beside the policy's discounted
    penalized return in the model from them; and how many of its evaluations `diagnose` flags for model
    exploitation and for critic overestimation. Values a run did not log (older runs) are None."""
    rows = []
    for g in groups:
        for a in g.runs:
            curve, last = a.curve, (a.curve[-1] if a.curve else {})
            evals = [c for c in curve if "return_mean" in c]
            rows.append({
                "dataset": g.model.dataset, "model": g.model.kind, "horizon": g.mopo.get("horizon"),
                "penalty": g.mopo.get("penalty"), "heuristic": g.mopo.get("heuristic"), "seed": a.seed,
                "run": str(a.path), "best": a.results["best"]["normalized"],
                "best_updates": a.results["best"].get("updates"), "last": a.results["last"]["normalized"],
                "evaluations": len(curve), **{k: last.get(k) for k in (
                    "return_mean", "model_return", "q_data", "model_value_data")},
                "exploited": sum(map(exploits_model, evals)),
                "overestimated": sum(map(overestimates, evals))})
    return rows


def compute_rows(models: list[ModelRun], agents: list[AgentRun]) -> list[dict]:
    """Per dataset and stage (its models; each family's finished agents): {dataset, stage, runs, timed,
    starts, trial_h, first_start, last_finish} over the runs that record their timing; trial_h sums the wall
    time of the attempts that finished them (trials run side by side each count). A stage none of whose
    runs records it (trained before trials did) is listed too, with timed 0 and None for the rest, so the
    section never reads as if it were all the compute; none at all where no run records its timing."""
    by_id = {m.identity: m for m in models}
    groups: dict[tuple[str, str], list[TrialTiming | None]] = {}
    for m in models:
        groups.setdefault((m.dataset, "models"), []).append(_timing(m.path))
    for a in agents:
        m = by_id.get(a.model_identity)
        if m is not None and a.results is not None:
            groups.setdefault((m.dataset, f"{m.kind} agents"), []).append(_timing(a.path))
    rows = []
    for (dataset, stage), ts in sorted(groups.items()):
        timed = [t for t in ts if t is not None]
        row = {"dataset": dataset, "stage": stage, "runs": len(ts), "timed": len(timed),
               "starts": None, "trial_h": None, "first_start": None, "last_finish": None}
        if timed:
            row.update(starts=sum(t.starts for t in timed),
                       trial_h=sum(t.last_attempt_s for t in timed) / 3600,
                       first_start=min(t.last_start for t in timed),
                       last_finish=max(t.finished for t in timed))
        rows.append(row)
    return rows if any(r["timed"] for r in rows) else []  # no run records it: no section


def _timing(run: Path) -> TrialTiming | None:
    rec = read_trial(run)
    return TrialTiming.of(rec) if rec else None


def report_data(root: Path, out: Path, note: str = "") -> ReportData:
    """Read every run under `root` and select what the report says, with links relative to `out`.
    `note` (what made the runs, what was cut) defaults to what a `reproduce` folder's reproduce.json says."""
    root, out = Path(root), Path(out)
    models, agents = collect(root)
    if not models:
        raise DatasetError(f"no model run folders under {root}",
                           "train models with `ombrl train-model` (and score them with `ombrl evaluate`)")
    made_by = read_record(root, REPRODUCE_SUMMARY)
    if not note and made_by:
        note = (f"Made by `ombrl reproduce --preset {made_by['preset']}`. Cut from the paper's protocol: "
                f"{made_by['cut']}. {made_by['estimate']}.")
    groups, left = agent_groups(models, agents)
    best = best_groups(groups)
    reported = select_reported(models, best)
    roles = sweep_roles(root)
    role = {m.identity: roles.get(str(m.path.resolve()), "-") for m in models}
    points = tuple((m.dataset, m.static, float(np.mean(best[m.identity].best)))
                   for m in models if m.static and m.identity in best)
    corr = correlations(list(points))
    imps = improvements(reported)
    return ReportData(
        root=root, out=out, note=note, models=tuple(models), agents=tuple(agents),
        targets=tuple(sorted({m.static.get("target", "model") for m in models if m.static})),
        roles=role, groups=tuple(groups), improvements=imps, reported=reported, points=points,
        correlations=corr, not_reported=tuple(left), findings=findings(models, reported, imps, corr, role),
        compute=tuple(compute_rows(models, agents)), diagnostics=tuple(diagnostic_rows(groups)))
