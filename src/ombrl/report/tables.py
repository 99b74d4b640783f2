"""The report's tables: each one function of the `ReportData` returning a `render.Table`, and `SECTIONS`,
report.md's table sections in order (heading, the paragraph above the table, what it says when the table
is empty). A new table is one function and one `Section` here; the renderers only format them."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from scipy import stats

from ombrl.metrics.catalog import STATIC_METRICS, TABLE1
from ombrl.models.registry import KINDS
from ombrl.mopo.train import EXPLOIT_RATIO, OVERESTIMATE_RATIO
from ombrl.report.data import Z90, ReportData, Reported, Scores, model_label, paper_level, relpath
from ombrl.report.literature import PAPER_ENV, table3_literature
from ombrl.report.render import Cell, Link, Table, markdown
from ombrl.report.runs_index import AgentGroup
from ombrl.report.static_table import table1_row


def _seed_links(g: AgentGroup, out: Path) -> tuple[Link, ...]:
    return tuple(Link(str(r.seed), relpath(r.path, out)) for r in g.runs)


def _model_links(data: ReportData) -> dict[str, Link]:
    return {m.identity: Link(model_label(m), relpath(m.path, data.out)) for m in data.models}


def table1(data: ReportData) -> Table:
    """Static metrics per dataset and model run, in the paper's units: a dataset's sweep finals first."""
    role, link = data.roles, _model_links(data)
    ordered = sorted(data.models, key=lambda m: (m.dataset, role[m.identity] != "final", m.kind, str(m.path)))
    head = ["Dataset", "Model", "Stage"] + [m.column for m in TABLE1]
    return Table.of(head, ([m.dataset, link[m.identity], role[m.identity],
                            *(table1_row(m.static) if m.static else ["-"] * len(TABLE1))] for m in ordered))


def table2(data: ReportData) -> Table:
    """Dynamic scores of the reported configuration per dataset and family."""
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
                      updates(r), _seed_links(r.group, data.out)] for r in data.reported))


def improvement_table(data: ReportData) -> Table:
    """Probability of improvement between the families of each dataset."""
    return Table.of(["Dataset", "P(X > Y)", "best agents [95% CI]", "last agents [95% CI]"],
                    ([i.dataset, f"{i.x} > {i.y}", i.best.text(2), i.last.text(2)]
                     for i in data.improvements))


def findings_table(data: ReportData) -> Table:
    """The paper's findings beside ours, per dataset."""
    return Table.of(["Dataset", "The paper finds", "The paper", "Ours", "Verdict", "Why"],
                    ([f.dataset, f.claim, f.paper, f.ours, f.verdict, f.why] for f in data.findings))


def table3(data: ReportData) -> Table:
    """Ours beside the literature rows the paper quotes (Hopper datasets with a D4RL level name)."""
    rows = []
    envs = {m.dataset: m.env for m in data.models}
    for ds in sorted(envs):
        level = paper_level(ds) if envs[ds] == PAPER_ENV else None  # the paper quotes Hopper only
        ours = {r.family: f"{r.scores.best_mean:.1f}"
                + (f" ± {r.scores.best_ci90:.1f}" if len(r.scores.best) > 1 else "")
                for r in data.reported if r.dataset == ds}
        if level and ours:
            rows.append([ds, *[ours.get(k, "-") for k in KINDS], *table3_literature(level).values()])
    return Table.of(["Dataset", *[f"ombrl {k.upper()}" for k in KINDS], *table3_literature("medium")], rows)


def table4(data: ReportData) -> Table:
    """Hyperparameters of the reported models and agents."""
    def row(r: Reported) -> list[str]:
        c, mo = r.group.model.config, r.group.mopo
        return [r.dataset, r.family, f"{c['lr']:g}", str(c["hidden"]), str(c["n_layers"]), str(mo["horizon"]),
                f"{mo['penalty']:g}", mo["heuristic"], f"{r.group.runs[0].results['updates']:,}"]

    return Table.of(["Dataset", "Model", "lr", "Nhu", "Ncl", "h", "lambda", "u", "SAC updates"],
                    (row(r) for r in data.reported))


def correlation_table(data: ReportData) -> Table:
    """Spearman rho and Pearson r per scope and static metric."""
    def num(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f}"

    measured = {m.name: "one step" if m.step is None else f"rollout step {m.step + 1}"
                for m in STATIC_METRICS}
    return Table.of(["Scope", "Metric", "measured", "n", "rho", "r"],
                    ([scope, name, measured[name], str(v["n"]), num(v["rho"]), num(v["r"])]
                     for scope, ms in data.correlations.items() for name, v in ms.items()))


def configurations_table(data: ReportData) -> Table:
    """Every agent configuration, reported or not."""
    link = _model_links(data)

    def row(g: AgentGroup) -> list[Cell]:
        s = Scores.of(g)
        return [g.model.dataset, link[g.model.identity], str(g.mopo["horizon"]), f"{g.mopo['penalty']:g}",
                g.mopo["heuristic"], str(len(g.runs)), s.best_text(), s.last_text(), _seed_links(g, data.out)]

    return Table.of(["Dataset", "Model", "h", "lambda", "u", "seeds", "best agent", "last agent", "runs"],
                    (row(g) for g in data.groups))


def diagnostics_table(data: ReportData) -> Table:
    """Per finished agent run, its exploitation and overestimation diagnostics."""
    def num(x: float | None) -> str:
        return "-" if x is None else f"{x:.0f}"

    def row(r: dict) -> list[Cell]:
        at = f" ({r['best_updates'] // 1000}K)" if r["best_updates"] else ""
        return [r["dataset"], r["model"], str(r["horizon"]), f"{r['penalty']:g}", str(r["heuristic"]),
                Link(str(r["seed"]), relpath(Path(r["run"]), data.out)), f"{r['best']:.1f}{at}",
                f"{r['last']:.1f}", f"{num(r['return_mean'])} / {num(r['model_return'])}",
                f"{num(r['q_data'])} / {num(r['model_value_data'])}",
                f"{r['exploited']} of {r['evaluations']}", f"{r['overestimated']} of {r['evaluations']}"]

    return Table.of(["Dataset", "Model", "h", "lambda", "u", "seed", "best (at)", "last",
                     "return: real / model", "Q / model value", "exploited", "overestimated"],
                    (row(r) for r in data.diagnostics))


def compute_table(data: ReportData) -> Table:
    """Starts and trial hours of the sweep trials per dataset and stage."""
    def cell(v: object) -> str:
        return "-" if v is None else f"{v:.1f}" if isinstance(v, float) else str(v)

    return Table.of(["Dataset", "Stage", "runs", "timed", "starts", "trial h", "from", "to"],
                    ([r["dataset"], r["stage"], str(r["runs"]), str(r["timed"]), cell(r["starts"]),
                      cell(r["trial_h"]), cell(r["first_start"]), cell(r["last_finish"])]
                     for r in data.compute))


def _not_reported(data: ReportData) -> list[str]:
    if not data.not_reported:
        return []
    return ["Not reported (unfinished, or their model run is not under the folder): "
            + ", ".join(f"[{a.path.name}]({relpath(a.path, data.out)})" for a in data.not_reported), ""]


@dataclass(frozen=True)
class Section:
    """One table section of report.md."""

    heading: str
    """Its Markdown heading line."""
    table: Callable[[ReportData], Table]
    """The table it shows."""
    intro: str | Callable[[ReportData], str] = ""
    """The paragraph above the table ("": none), or the function writing it from the data."""
    empty: str | None = None
    """What it says instead of an empty table; None: a section whose table is empty is left out."""
    after: Callable[[ReportData], list[str]] | None = None
    """Lines below the table, from the data (None: nothing)."""

    def markdown(self, data: ReportData) -> list[str]:
        """Its lines of report.md (none when it is left out)."""
        table = self.table(data)
        if not table.rows and self.empty is None:
            return []
        intro = self.intro(data) if callable(self.intro) else self.intro
        md = [self.heading, ""] + ([intro, ""] if intro else [])
        md += [markdown(table) if table.rows else self.empty, ""]
        return md + (self.after(data) if self.after else [])


SECTIONS = (
    Section(
        "## Table 1: static metrics (held-out split)", table1, lambda data: (
        "Units as in the paper: KS x 1e-3, OR and R2 x 1e-4, LR plain. Stage: a model sweep's retrained "
        "best (final) or grid point (HPO), - for runs no sweep under the folder names. One-step metrics "
        "score " + (", ".join(data.targets) if data.targets else "-") + " (`next` = (s', r), the paper's)."),
        empty="-"),
    Section(
        "## Table 2: dynamic scores (D4RL normalized)", table2,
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
        "No finished agent runs joined to these models."),
    Section(
        "### Probability of improvement", improvement_table,
        "P(X > Y): the chance that a seed of X's reported configuration scores above a seed of Y's "
        "(ties count half), with its 95% stratified-bootstrap interval (rliable). 0.5 = no "
        "difference."),
    Section(
        "## The paper's findings beside ours", findings_table,
        "Each finding of the paper on the same dataset, its numbers and ours (the units of Table 1), "
        "marked confirmed, refuted or not settled.", "No dataset with evaluated models."),
    Section(
        "## Table 3: beside the literature the paper quotes", table3,
        "Literature rows as printed in the paper's Table 3 (D4RL v0/v2 Hopper; ours are on the datasets "
        "above), but the paper's own DARMDN, which is its Table 2's at that table's precision (Table 3 "
        "shortens it to one decimal). Ours: best agent, mean ± 90% Gaussian CI, the paper's form.",
        "No Hopper dataset with a D4RL level name."),
    Section(
        "## Table 4: hyperparameters of the reported runs", table4, empty="-"),
    Section(
        "## Correlations of static metrics with the dynamic score", correlation_table,
        "Spearman rho and Pearson r over model runs (metrics negated where lower is better; the dynamic "
        "score is each model's best configuration's mean best-agent score); n < 3 is not computed. "
        "Measured: one step, Table 1's metrics of the predicted distribution itself; rollout step L, "
        "R2(L) and KS(L) of model trajectories from held-out states driven by the true actions. So "
        "R2(1) and KS(1) are the rollouts' first step, not the one-step R2 and KS.", "-"),
    Section(
        "## Every agent configuration", configurations_table,
        "Best agent: mean ± the paper's 90% Gaussian CI (Table 2 gives its Student-t interval beside it); "
        "last agent: mean ± 90% Student-t interval.", "-", after=_not_reported),
    Section(
        "## Diagnostics of every agent run", diagnostics_table,
        "Why an agent learns or not, from its evaluations (curve.jsonl). At its last evaluation: the "
        "real return beside its return in the model from dataset start states (far above the real "
        "one: the policy exploits the model), and the critic's Q(s, pi(s)) at dataset states beside "
        "the policy's discounted penalized return in the model from them (far above it: the critic "
        "overestimates). Exploited / overestimated: how many of its evaluations "
        f"`ombrl.mopo.train.diagnose` flags (model return over {EXPLOIT_RATIO:g}x the real one; Q over "
        f"{OVERESTIMATE_RATIO:g}x the model value). Best (at): the best agent's score and the updates it "
        "came at."),
    Section(
        "## Compute", compute_table,
        "Sweep trials that record their timing (trial.json; trials finished before ombrl recorded it "
        "are counted in runs only): starts = 1 per trial + its restarts (after an interruption or a "
        "retried failure); trial h sums the wall time of the attempts that finished them (trials run "
        "side by side each count; work lost to an interruption is not counted, and a trial resumed "
        "from a checkpoint counts only its last part); from/to: the first of those attempts' starts "
        "and the last finish (UTC)."),
)
"""report.md's table sections, in order; the figures and the provenance follow them."""
