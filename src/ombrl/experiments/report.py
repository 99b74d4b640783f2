"""`ombrl report`: the paper's tables, correlation study and figures, built from run folders alone.

Every model run (run.json stage "model", scored by `ombrl evaluate`) and every MOPO run (stage "mopo") under
a folder is read; agents join their model by the model's identity hash, so moved folders still join.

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
  side by side count twice), as their trial.json records them (`sweep.TrialTiming`), and the span from the
  first start to the last finish.

`select` reads the folders into a `ReportData` (the tables as `render.Table`s, the statistics, the runs);
`render_markdown`, `render_latex`, `render_json` and `render_html` only format it, and `build_report` writes
their outputs.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy import stats

from ombrl.errors import ConfigError, DatasetError
from ombrl.experiments import render
from ombrl.experiments.findings import Finding, paper_findings
from ombrl.experiments.intervals import Estimate, mean_and_iqm, probability_of_improvement
from ombrl.experiments.literature import table3_literature
from ombrl.experiments.presets import PAPER_ENV, dataset_level
from ombrl.experiments.render import Cell, Link, Table
from ombrl.experiments.sweep import TrialTiming
from ombrl.experiments.tables import COLUMNS, table1_row
from ombrl.models.registry import KINDS
from ombrl.mopo.train import EXPLOIT_RATIO, OVERESTIMATE_RATIO, exploits_model, overestimates
from ombrl.runs.files import (
    MODELS_SUMMARY,
    REPRODUCE_SUMMARY,
    find_runs,
    find_summaries,
    read_curve,
    read_record,
    read_results,
    read_static,
    read_trial,
    write_json,
)
from ombrl.runs.folder import run_key

Z90 = 1.6448536269514722  # two-sided 90%: the normal's 95% quantile
# (name, how to read it from static_metrics.json, sign making higher better)
CORR_METRICS = (("LR", ("aggregate", "LR"), 1.0), ("OR", ("aggregate", "OR"), -1.0),
                ("R2", ("aggregate", "R2"), 1.0), ("KS", ("aggregate", "KS"), -1.0),
                ("R2(1)", ("long_horizon", "R2", 0), 1.0), ("KS(1)", ("long_horizon", "KS", 0), -1.0),
                ("R2(10)", ("long_horizon", "R2", 9), 1.0), ("KS(10)", ("long_horizon", "KS", 9), -1.0))


@dataclass
class ModelRun:
    """A model run folder and what the report reads from it."""

    path: Path
    identity: str
    """The run's identity hash (agents name it)."""
    dataset: str
    """Label of the dataset: its file name without the extension."""
    kind: str
    config: dict
    command: str | None
    static: dict | None = None
    """static_metrics.json, None when the run was never evaluated."""
    env: str = "hopper"
    """Environment of the dataset (run.json's identity)."""


@dataclass
class AgentRun:
    """A finished (or unfinished) MOPO run folder."""

    path: Path
    model_identity: str | None
    mopo: dict
    sac: dict
    command: str | None
    results: dict | None = None
    """results.json: best and last evaluation; None while the run is unfinished."""
    curve: list[dict] = field(default_factory=list)

    @property
    def seed(self) -> int:
        return int(self.mopo.get("seed", 0))

    def group_key(self) -> str:
        """The agent configuration without its seed."""
        return json.dumps({"mopo": {k: v for k, v in self.mopo.items() if k != "seed"}, "sac": self.sac},
                          sort_keys=True)


@dataclass
class AgentGroup:
    """The seeds of one agent configuration on one model run."""

    model: ModelRun
    runs: list[AgentRun]

    @property
    def best(self) -> np.ndarray:
        return np.array([r.results["best"]["normalized"] for r in self.runs])

    @property
    def last(self) -> np.ndarray:
        return np.array([r.results["last"]["normalized"] for r in self.runs])

    @property
    def mopo(self) -> dict:
        return self.runs[0].mopo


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


def dataset_label(path: str | Path) -> str:
    """The label a dataset's runs are grouped under: its file name without .hdf5 / .h5."""
    name = Path(path).name
    for suffix in (".hdf5", ".h5"):
        name = name.removesuffix(suffix)
    return name


def collect(root: Path) -> tuple[list[ModelRun], list[AgentRun]]:
    """Every model and MOPO run folder under `root` (other stages are skipped). Folders of the same run (its
    identity: a copy, e.g. an archive beside the original, or an earlier state of it) count once, as in
    `ombrl select`: a model run by the copy with static metrics, an agent run by the finished copy, then the
    one with the longest curve; otherwise the first in path order."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root} is not a folder", "pass the folder holding your run folders (e.g. runs)")
    models: dict[str, ModelRun] = {}
    agents: dict[str, AgentRun] = {}
    for run, info in find_runs(root):
        if "identity" not in info:
            continue
        key = run_key(info) if "identity_hash" in info else str(run)
        if info.get("stage") == "model":
            cfg = info["identity"]["model"]
            m = ModelRun(run, info["identity_hash"], dataset_label(info["dataset"]), cfg["kind"], cfg,
                         info.get("command"), read_static(run),
                         info["identity"].get("env", "hopper"))
            if key not in models or (m.static is not None and models[key].static is None):
                models[key] = m
        elif info.get("stage") == "mopo":
            ident = info["identity"]
            a = AgentRun(run, ident["inputs"].get("model_identity"), ident["mopo"], ident["sac"],
                         info.get("command"), read_results(run), read_curve(run))
            if key not in agents or _more_complete(a) > _more_complete(agents[key]):
                agents[key] = a
    return list(models.values()), list(agents.values())


def _more_complete(a: AgentRun) -> tuple[bool, int]:
    return a.results is not None, len(a.curve)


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


def agent_groups(models: list[ModelRun], agents: list[AgentRun]) -> tuple[list[AgentGroup], list[AgentRun]]:
    """Finished agents grouped by (model run, configuration); also the agents that cannot be reported
    (unfinished, or whose model run is not under the folder)."""
    by_id = {m.identity: m for m in models}
    groups: dict[tuple[str, str], list[AgentRun]] = {}
    left = []
    for a in agents:
        if a.results is None or a.model_identity not in by_id:
            left.append(a)
            continue
        groups.setdefault((a.model_identity, a.group_key()), []).append(a)
    out = [AgentGroup(by_id[mid], sorted(runs, key=lambda r: r.seed)) for (mid, _), runs in groups.items()]
    return sorted(out, key=lambda g: (g.model.dataset, g.model.kind, -float(np.mean(g.best)))), left


def static_metric(static: dict, path: tuple) -> float | None:
    """The value at `path` (a CORR_METRICS entry's) in a static_metrics.json result; None when absent."""
    section, key = static.get(path[0], {}), path[1]
    value = section.get(key)
    if value is None:
        return None
    if len(path) == 3:
        return float(value[path[2]]) if len(value) > path[2] else None
    return float(value)


def correlations(points: list[tuple[str, dict, float]]) -> dict:
    """{scope: {metric: {rho, r, n}}} over (dataset, static metrics, dynamic score) points, per dataset and
    pooled; rho and r are None with fewer than 3 models or a constant series."""
    scopes = {ds: [p for p in points if p[0] == ds] for ds in sorted({p[0] for p in points})}
    if len(scopes) > 1:
        scopes["pooled"] = points
    out = {}
    for scope, pts in scopes.items():
        out[scope] = {}
        for name, path, sign in CORR_METRICS:
            xy = [(sign * v, score) for _, st, score in pts if (v := static_metric(st, path)) is not None]
            x, y = np.array([a for a, _ in xy]), np.array([b for _, b in xy])
            ok = len(xy) >= 3 and np.ptp(x) > 0 and np.ptp(y) > 0
            out[scope][name] = {"n": len(xy),
                                "rho": float(stats.spearmanr(x, y).statistic) if ok else None,
                                "r": float(stats.pearsonr(x, y).statistic) if ok else None}
    return out


def _label(m: ModelRun) -> str:
    c = m.config
    members = f"{c['n_members']}x " if c.get("n_members", 1) > 1 else ""
    return f"{m.path.name}: {m.kind} {members}{c['hidden']}x{c['n_layers']} lr {c['lr']:g}"


def _rel(path: Path, out: Path) -> str:
    return os.path.relpath(path, out)


def _level(dataset: str) -> str | None:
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
        chosen on the first seed's best agent (`_seeds_then_first_seed`, as a sweep chooses on its grid's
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
    table1: Table
    """Static metrics per dataset and model run."""
    table2: Table
    """Dynamic scores of the reported configuration per dataset and family."""
    improvement_table: Table
    """Probability of improvement between the families of each dataset."""
    improvements: tuple[Improvement, ...]
    """Its rows as data."""
    table3: Table
    """Ours beside the literature rows the paper quotes."""
    table4: Table
    """Hyperparameters of the reported models and agents."""
    correlation_table: Table
    """Spearman rho and Pearson r per scope and metric."""
    configurations: Table
    """Every agent configuration, reported or not."""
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


def _seeds_then_first_seed(g: AgentGroup) -> tuple[int, float]:
    """Most seeds first (a sweep's selected configuration, rerun with its seeds); among equals, the best agent
    of the first seed, as a sweep selects on its grid's one seed: the pick never uses the other seeds, which
    the table then reports (choosing by their mean would bias it upward)."""
    return len(g.runs), float(g.best[0])  # runs are sorted by seed


def best_groups(groups: list[AgentGroup]) -> dict[str, AgentGroup]:
    """Per model run (identity): the agent configuration run with the most seeds (a sweep's selected one),
    and among those the one whose first seed scored the highest best agent."""
    out: dict[str, AgentGroup] = {}
    for g in groups:
        cur = out.get(g.model.identity)
        if cur is None or _seeds_then_first_seed(g) > _seeds_then_first_seed(cur):
            out[g.model.identity] = g
    return out


def select_reported(models: list[ModelRun], best: dict[str, AgentGroup]) -> tuple[Reported, ...]:
    """Per dataset and family, the model run whose selected configuration (`best_groups`) ran the most seeds,
    then whose first seed scored highest: a sweep reruns its final with every seed, so a lucky one-seed grid
    point must not displace it."""
    out = []
    for ds, kind in sorted({(m.dataset, m.kind) for m in models}):
        cands = [best[m.identity] for m in models if (m.dataset, m.kind) == (ds, kind) and m.identity in best]
        if cands:
            # max keeps the first of equals, so folder order breaks ties
            g = max(cands, key=_seeds_then_first_seed)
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
        out += paper_findings(ds, _level(ds) if env == PAPER_ENV else None, static, best, improvement,
                              corr.get(ds))
    return tuple(out)


def _findings_table(fs: tuple[Finding, ...]) -> Table:
    return Table.of(["Dataset", "The paper finds", "The paper", "Ours", "Verdict", "Why"],
                    ([f.dataset, f.claim, f.paper, f.ours, f.verdict, f.why] for f in fs))


def _seed_links(g: AgentGroup, out: Path) -> tuple[Link, ...]:
    return tuple(Link(str(r.seed), _rel(r.path, out)) for r in g.runs)


def _table1(models: list[ModelRun], role: dict[str, str], link: dict[str, Link]) -> Table:
    ordered = sorted(models, key=lambda m: (m.dataset, role[m.identity] != "final", m.kind, str(m.path)))
    head = ["Dataset", "Model", "Stage"] + [f"{c}{'↑' if b == 'up' else '↓'}" for c, _, _, b in COLUMNS]
    return Table.of(head, ([m.dataset, link[m.identity], role[m.identity],
                            *(table1_row(m.static) if m.static else ["-"] * len(COLUMNS))] for m in ordered))


def _table2(reported: tuple[Reported, ...], out: Path) -> Table:
    def updates(r: Reported) -> str:
        each = r.updates_per_seed
        if len(set(each)) == 1:
            return f"{r.n_updates:,}"
        return f"{r.n_updates:,} (seeds: {', '.join(map(str, each))})"  # one stopped short

    return Table.of(["Dataset", "Model", "best agent", "best agent, 90% t", "best agent, other seeds",
                     "best agent mean [95% CI]", "best agent IQM [95% CI]", "last agent",
                     "last agent mean [95% CI]", "last agent IQM [95% CI]", "seeds", "SAC updates", "runs"],
                    ([r.dataset, r.family, r.scores.best_text(), r.scores.best_t_text(),
                      r.scores.best_others_text(), r.best_mean.text(), r.best_iqm.text(),
                      r.scores.last_text(), r.last_mean.text(), r.last_iqm.text(), str(len(r.scores.best)),
                      updates(r), _seed_links(r.group, out)] for r in reported))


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


def _improvement_table(imps: tuple[Improvement, ...]) -> Table:
    return Table.of(["Dataset", "P(X > Y)", "best agents [95% CI]", "last agents [95% CI]"],
                    ([i.dataset, f"{i.x} > {i.y}", i.best.text(2), i.last.text(2)] for i in imps))


def _table3(models: list[ModelRun], reported: tuple[Reported, ...]) -> Table:
    rows = []
    envs = {m.dataset: m.env for m in models}
    for ds in sorted(envs):
        level = _level(ds) if envs[ds] == PAPER_ENV else None  # the paper quotes Hopper only
        ours = {r.family: f"{r.scores.best_mean:.1f}"
                + (f" ± {r.scores.best_ci90:.1f}" if len(r.scores.best) > 1 else "")
                for r in reported if r.dataset == ds}
        if level and ours:
            rows.append([ds, *[ours.get(k, "-") for k in KINDS], *table3_literature(level).values()])
    return Table.of(["Dataset", *[f"ombrl {k.upper()}" for k in KINDS], *table3_literature("medium")], rows)


def _table4(reported: tuple[Reported, ...]) -> Table:
    def row(r: Reported) -> list[str]:
        c, mo = r.group.model.config, r.group.mopo
        return [r.dataset, r.family, f"{c['lr']:g}", str(c["hidden"]), str(c["n_layers"]), str(mo["horizon"]),
                f"{mo['penalty']:g}", mo["heuristic"], f"{r.group.runs[0].results['updates']:,}"]

    return Table.of(["Dataset", "Model", "lr", "Nhu", "Ncl", "h", "lambda", "u", "SAC updates"],
                    (row(r) for r in reported))


def _configurations(groups: list[AgentGroup], link: dict[str, Link], out: Path) -> Table:
    def row(g: AgentGroup) -> list[Cell]:
        s = Scores.of(g)
        return [g.model.dataset, link[g.model.identity], str(g.mopo["horizon"]), f"{g.mopo['penalty']:g}",
                g.mopo["heuristic"], str(len(g.runs)), s.best_text(), s.last_text(), _seed_links(g, out)]

    return Table.of(["Dataset", "Model", "h", "lambda", "u", "seeds", "best agent", "last agent", "runs"],
                    (row(g) for g in groups))


def _correlation_table(corr: dict) -> Table:
    def num(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f}"

    measured = {name: "one step" if path[0] == "aggregate" else f"rollout step {path[2] + 1}"
                for name, path, _ in CORR_METRICS}
    return Table.of(["Scope", "Metric", "measured", "n", "rho", "r"],
                    ([scope, name, measured[name], str(v["n"]), num(v["rho"]), num(v["r"])]
                     for scope, ms in corr.items() for name, v in ms.items()))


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


def _diagnostics_table(rows: list[dict], out: Path) -> Table:
    def num(x: float | None) -> str:
        return "-" if x is None else f"{x:.0f}"

    def row(r: dict) -> list[Cell]:
        at = f" ({r['best_updates'] // 1000}K)" if r["best_updates"] else ""
        return [r["dataset"], r["model"], str(r["horizon"]), f"{r['penalty']:g}", str(r["heuristic"]),
                Link(str(r["seed"]), _rel(Path(r["run"]), out)), f"{r['best']:.1f}{at}", f"{r['last']:.1f}",
                f"{num(r['return_mean'])} / {num(r['model_return'])}",
                f"{num(r['q_data'])} / {num(r['model_value_data'])}",
                f"{r['exploited']} of {r['evaluations']}", f"{r['overestimated']} of {r['evaluations']}"]

    return Table.of(["Dataset", "Model", "h", "lambda", "u", "seed", "best (at)", "last",
                     "return: real / model", "Q / model value", "exploited", "overestimated"],
                    (row(r) for r in rows))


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


def _compute_table(rows: list[dict]) -> Table:
    def cell(v: object) -> str:
        return "-" if v is None else f"{v:.1f}" if isinstance(v, float) else str(v)

    return Table.of(["Dataset", "Stage", "runs", "timed", "starts", "trial h", "from", "to"],
                    ([r["dataset"], r["stage"], str(r["runs"]), str(r["timed"]), cell(r["starts"]),
                      cell(r["trial_h"]), cell(r["first_start"]), cell(r["last_finish"])] for r in rows))


def _timing(run: Path) -> TrialTiming | None:
    rec = read_trial(run)
    return TrialTiming.of(rec) if rec else None


def select(root: Path, out: Path, note: str = "") -> ReportData:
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
    link = {m.identity: Link(_label(m), _rel(m.path, out)) for m in models}
    roles = sweep_roles(root)
    role = {m.identity: roles.get(str(m.path.resolve()), "-") for m in models}
    points = tuple((m.dataset, m.static, float(np.mean(best[m.identity].best)))
                   for m in models if m.static and m.identity in best)
    corr = correlations(list(points))
    imps = improvements(reported)
    return ReportData(
        root=root, out=out, note=note, models=tuple(models), agents=tuple(agents),
        targets=tuple(sorted({m.static.get("target", "model") for m in models if m.static})),
        table1=_table1(models, role, link), table2=_table2(reported, out),
        improvement_table=_improvement_table(imps), improvements=imps, table3=_table3(models, reported),
        table4=_table4(reported), correlation_table=_correlation_table(corr),
        configurations=_configurations(groups, link, out), reported=reported, points=points,
        correlations=corr, not_reported=tuple(left), findings=findings(models, reported, imps, corr, role),
        compute=tuple(compute_rows(models, agents)), diagnostics=tuple(diagnostic_rows(groups)))


def draw_figures(data: ReportData) -> tuple[Figure, ...]:
    """Draw the correlation and learning-curve figures into `data.out`/figures and return them, followed by
    the per-model figures `ombrl evaluate` drew (linked where they are)."""
    from ombrl.experiments.figures import plot_correlations, plot_seed_curves  # matplotlib only when drawing

    fig_dir = data.out / "figures"
    fig_dir.mkdir(exist_ok=True)
    figs: dict[str, str] = {}  # keyed by caption: two runs of one label share one figure entry, as always
    if data.points:
        plot_correlations([(ds, {n: static_metric(st, p) for n, p, _ in CORR_METRICS}, s)
                           for ds, st, s in data.points],
                          {n: s for n, _, s in CORR_METRICS}, fig_dir / "correlations.png")
        figs["Static metrics against the dynamic score (one point per model run)"] = (
            "figures/correlations.png")
    for r in data.reported:
        g, name = r.group, f"curve-{r.dataset}-{r.family}.png"
        plot_seed_curves([a.curve for a in g.runs], f"{r.family} on {r.dataset}: h={g.mopo['horizon']}, "
                         f"lambda={g.mopo['penalty']:g}, {len(g.runs)} seed(s)", fig_dir / name)
        figs[f"Learning curve, {r.family} on {r.dataset} (mean and min-max over seeds)"] = f"figures/{name}"
    for m in data.models:
        for f in ("per_dim_metrics.png", "pit_histograms.png", "long_horizon.png"):
            if (m.path / "figures" / f).is_file():
                figs[f"{_label(m)} on {m.dataset}: {f[:-4].replace('_', ' ')}"] = _rel(
                    m.path / "figures" / f, data.out)
    return tuple(Figure(caption, path) for caption, path in figs.items())


def render_markdown(data: ReportData) -> str:
    """report.md."""
    out = data.out

    def table(t: Table, empty: str) -> str:
        return render.markdown(t) if t.rows else empty

    md = ["# ombrl report", "", f"Built by `ombrl report {data.root}` from {len(data.models)} model run(s) "
          f"and {len(data.agents)} agent run(s).", ""] + ([data.note, ""] if data.note else [])
    md += ["## Table 1: static metrics (held-out split)", "",
           "Units as in the paper: KS x 1e-3, OR and R2 x 1e-4, LR plain. Stage: a model sweep's retrained "
           "best (final) or grid point (HPO), - for runs no sweep under the folder names. One-step metrics "
           "score "
           + (", ".join(data.targets) if data.targets else "-") + " (`next` = (s', r), the paper's).", "",
           render.markdown(data.table1), ""]
    md += ["## Table 2: dynamic scores (D4RL normalized)", "",
           "Best agent: mean ± 90% Gaussian CI over seeds (1.645 s/sqrt(n), the paper's form). Beside it, "
           "90% t: the same mean ± its 90% Student-t interval (t_0.95,n-1 s/sqrt(n)), the one that holds for "
           f"so few seeds: at 3 seeds it is {stats.t.ppf(0.95, 2) / Z90:.2f} times as wide. Other seeds: the "
           "mean best agent without the first seed, whose best agent chose the configuration (a sweep's grid "
           "runs each point on that seed alone), so that its score is selected high and lifts the mean over "
           "all seeds. Last agent: mean ± 90% Student-t interval. "
           "Per dataset and family, the model run and agent configuration "
           "run with the most seeds (a sweep's selected one), then with the highest best agent on its first "
           "seed (what a sweep selects on). "
           "Mean and IQM (interquartile mean) over seeds with their 95% stratified-bootstrap intervals "
           "(rliable). With 3 seeds the IQM trims nothing, so it is the mean, and the bootstrap interval is "
           "the seeds' [min, max] (1 resample in 27 draws the lowest seed three times): nominal, not 95%.",
           "", table(data.table2, "No finished agent runs joined to these models."), ""]
    if data.improvements:
        md += ["### Probability of improvement", "",
               "P(X > Y): the chance that a seed of X's reported configuration scores above a seed of Y's "
               "(ties count half), with its 95% stratified-bootstrap interval (rliable). 0.5 = no "
               "difference.", "",
               render.markdown(data.improvement_table), ""]
    md += ["## The paper's findings beside ours", "",
           "Each finding of the paper on the same dataset, its numbers and ours (the units of Table 1), "
           "marked confirmed, refuted or not settled.", "",
           table(_findings_table(data.findings), "No dataset with evaluated models."), ""]
    md += ["## Table 3: beside the literature the paper quotes", "",
           "Literature rows as printed in the paper's Table 3 (D4RL v0/v2 Hopper; ours are on the datasets "
           "above), but the paper's own DARMDN, which is its Table 2's at that table's precision (Table 3 "
           "shortens it to one decimal). Ours: best agent, mean ± 90% Gaussian CI, the paper's form.", "",
           table(data.table3, "No Hopper dataset with a D4RL level name."), ""]
    md += ["## Table 4: hyperparameters of the reported runs", "", table(data.table4, "-"), ""]
    md += ["## Correlations of static metrics with the dynamic score", "",
           "Spearman rho and Pearson r over model runs (metrics negated where lower is better; the dynamic "
           "score is each model's best configuration's mean best-agent score); n < 3 is not computed. "
           "Measured: one step, Table 1's metrics of the predicted distribution itself; rollout step L, "
           "R2(L) and KS(L) of model trajectories from held-out states driven by the true actions. So "
           "R2(1) and KS(1) are the rollouts' first step, not the one-step R2 and KS.", "",
           table(data.correlation_table, "-"), ""]
    md += ["## Every agent configuration", "",
           "Best agent: mean ± the paper's 90% Gaussian CI (Table 2 gives its Student-t interval beside it); "
           "last agent: mean ± 90% Student-t interval.", "", table(data.configurations, "-"), ""]
    if data.not_reported:
        md += ["Not reported (unfinished, or their model run is not under the folder): "
               + ", ".join(f"[{a.path.name}]({_rel(a.path, out)})" for a in data.not_reported), ""]
    if data.diagnostics:
        exploit, over = EXPLOIT_RATIO, OVERESTIMATE_RATIO  # the thresholds the section applies
        md += ["## Diagnostics of every agent run", "",
               "Why an agent learns or not, from its evaluations (curve.jsonl). At its last evaluation: the "
               "real return beside its return in the model from dataset start states (far above the real "
               "one: the policy exploits the model), and the critic's Q(s, pi(s)) at dataset states beside "
               "the policy's discounted penalized return in the model from them (far above it: the critic "
               "overestimates). Exploited / overestimated: how many of its evaluations "
               f"`ombrl.mopo.train.diagnose` flags (model return over {exploit:g}x the real one; Q over "
               f"{over:g}x the model value). Best (at): the best agent's score and the updates it came at.",
               "",
               render.markdown(_diagnostics_table(list(data.diagnostics), out)), ""]
    if data.compute:
        md += ["## Compute", "",
               "Sweep trials that record their timing (trial.json; trials finished before ombrl recorded it "
               "are counted in runs only): starts = 1 per trial + its restarts (after an interruption or a "
               "retried failure); trial h sums the wall time of the attempts that finished them (trials run "
               "side by side each count; work lost to an interruption is not counted, and a trial resumed "
               "from a checkpoint counts only its last part); from/to: the first of those attempts' starts "
               "and the last finish (UTC).", "",
               render.markdown(_compute_table(list(data.compute))),
               ""]
    md += ["## Figures", ""] + [f"![{f.caption}]({f.path})\n\n{f.caption}\n" for f in data.figures]
    runs = [(m.path, m.command) for m in data.models] + [(a.path, a.command) for a in data.agents]
    md += ["## Provenance", "", "Every number above links to its run folder; the command that made each:", ""]
    md += [f"- [{_rel(p, out)}]({_rel(p, out)}): `{c}`" if c else f"- [{_rel(p, out)}]({_rel(p, out)}): "
           "(made before runs recorded their command)" for p, c in runs]
    return "\n".join(md) + "\n"


def render_latex(data: ReportData) -> str:
    """tables.tex: Tables 1, 2 (without the run links) and 4."""
    tex = ["% Table 1", render.latex(data.table1), "% Table 2", render.latex(data.table2.drop("runs")),
           "% Table 4", render.latex(data.table4)]
    return "\n\n".join(tex) + "\n"


def render_json(data: ReportData) -> dict:
    """report.json (and `build_report`'s return value)."""
    def rel(path: Path) -> str:  # relative to the report, as its links are: the same however it was typed
        return _rel(path, data.out)

    return {"models": [{"path": rel(m.path), "dataset": m.dataset, "kind": m.kind, "config": m.config,
                        "static": m.static["aggregate"] if m.static else None} for m in data.models],
            "table2": [{"dataset": r.dataset, "model": r.family, "model_run": rel(r.group.model.path),
                        "best": list(r.scores.best), "last": list(r.scores.last),
                        "best_mean": r.scores.best_mean, "best_ci90": r.scores.best_ci90,
                        "best_t90": r.scores.best_t90, "best_others_mean": r.scores.best_others_mean,
                        "seeds": list(r.scores.seeds),
                        "last_mean": r.scores.last_mean, "last_t90": r.scores.last_t90,
                        "last_ci90": r.scores.last_ci90, "n_updates": r.n_updates,
                        "n_updates_per_seed": r.updates_per_seed, "rliable": {
                            "best_mean": r.best_mean.to_json(), "best_iqm": r.best_iqm.to_json(),
                            "last_mean": r.last_mean.to_json(), "last_iqm": r.last_iqm.to_json()},
                        "mopo": r.group.mopo, "runs": [rel(a.path) for a in r.group.runs]}
                       for r in data.reported],
            "improvements": [{"dataset": i.dataset, "x": i.x, "y": i.y, "best": i.best.to_json(),
                              "last": i.last.to_json()} for i in data.improvements],
            "correlations": data.correlations, "not_reported": [rel(a.path) for a in data.not_reported],
            "compute": list(data.compute), "diagnostics": list(data.diagnostics),
            "findings": [asdict(f) for f in data.findings]}


def render_html(markdown: str, out: Path) -> str:
    """index.html: the report's Markdown as one self-contained page, figures embedded."""
    # report.md says "nothing" with a lone "-", which CommonMark reads as an empty list item: escape it here
    # rather than change report.md
    return render.html_page(re.sub(r"(?m)^-$", r"\\-", markdown), out, "ombrl report")


def build_report(root: Path, out: Path, figures: bool = True, note: str = "") -> dict:
    """Write report.md, index.html, tables.tex, report.json (and figures/) into `out`; returns report.json's
    content. `note` (what made the runs, what was cut) goes under the title."""
    data = select(root, out, note)
    data.out.mkdir(parents=True, exist_ok=True)
    if figures:
        data = replace(data, figures=draw_figures(data))
    text = render_markdown(data)
    (data.out / "report.md").write_text(text)
    (data.out / "tables.tex").write_text(render_latex(data))
    (data.out / "index.html").write_text(render_html(text, data.out))
    result = render_json(data)
    write_json(data.out / "report.json", result)
    return result
