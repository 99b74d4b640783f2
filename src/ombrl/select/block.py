"""The stable block's report, block.md and block.json, built from a stable experiment's archive alone (and,
beside it, from the archive of the study whose paper-protocol block it is set against). It lives with
`ombrl select` because its offline-selected agents and its validation are select's; `ombrl run` writes it.

Per family: the grid point its choosing seed's final agent picked, then that point on the block's seeds,
scored by its final agent (the mean of its last `FINAL_EVALS` evaluations) with intervals, beside the best
agent (the paper's measure), the last and median evaluations and the offline-selected agent: the real score
of the checkpoint that `ombrl select`'s default estimator ranks first, in each run (one per seed) and over
the configuration's seeds (the one checkpoint a user would ship). Then P(X > Y) between the families on both
blocks, how well every offline estimator ranks the block's checkpoints, the block's targets, and the paper's
dynamic finding judged on both blocks.
"""

from __future__ import annotations

import json
import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ombrl.atomic import atomic_write_bytes
from ombrl.errors import DatasetError
from ombrl.models.registry import KINDS
from ombrl.report.data import gaussian_ci90, paper_level, relpath, select_reported, t_ci90
from ombrl.report.findings import Finding, dynamic
from ombrl.report.intervals import Estimate, mean_and_iqm, probability_of_improvement
from ombrl.report.literature import PAPER_ENV
from ombrl.report.render import Link, Table, markdown
from ombrl.report.runs_index import AgentGroup, AgentRun, agent_groups, best_groups, collect
from ombrl.report.stable import FINAL_EVALS, final_score, run_cost
from ombrl.runs import read_trial
from ombrl.runs.folder import flatten
from ombrl.runs.records import TrainingCompute, TrialTiming
from ombrl.select.candidates import Candidate, comparable, read_candidates
from ombrl.select.estimators import ESTIMATORS
from ombrl.select.ranking import usable_estimator
from ombrl.select.validation import Scored, score_checkpoints, score_configurations, top_picks

if TYPE_CHECKING:
    from ombrl.experiments.stable import StableSpec

TARGET_TOP = 90.0
"""The block's first target: one family's mean final agent at least this ..."""
TARGET_TOP_STD = 5.0
"""... with a seed standard deviation (ddof 1) of at most this."""
TARGET_ALL = 80.0
"""The second: every family's mean final agent at least this. The third: one pair of families settled,
P(X > Y) over final agents with a 95% interval that excludes 0.5."""
PENDING = "pending"
"""A target's or a finding's verdict while the block lacks seeds or families of its plan."""


@dataclass(frozen=True)
class BlockPlan:
    """What the block's report needs to know of its experiment file."""

    seeds: tuple[int, ...]
    """The block's agent seeds."""
    choose_seed: int
    """The seed whose final agents chose each family's grid point."""
    protocol: Path | None = None
    """A study's archive whose Table 2 configurations (the paper-protocol block) are set beside the block."""
    families: tuple[str, ...] = ()
    """The families the block runs: its targets are pending until each has every block seed."""
    grid_sizes: tuple[tuple[str, int], ...] = ()
    """(family, its number of grid points): a family's point is chosen once all have finished on the
    choosing seed, before any block seed's run has."""

    @classmethod
    def of(cls, spec: StableSpec) -> BlockPlan:
        """What the block's report needs of a stable experiment's file."""
        sizes = tuple((f, len(spec.block.grid[f])) for f in spec.families)
        return cls(spec.block.seeds, spec.block.choose_seed, spec.protocol, spec.families, sizes)


@dataclass(frozen=True)
class SeedScores:
    """One agent run's scores."""

    seed: int
    path: Path
    """Its run folder."""
    best: float
    """Its best evaluation (the paper's measure)."""
    best_updates: int
    final: float
    """Its final agent: the mean of its last FINAL_EVALS evaluations."""
    last: float
    median: float
    """The median of its evaluations."""
    offline: float | None
    """The real score of the checkpoint the estimator ranks first in the run (None: not logged)."""
    offline_updates: int | None
    """Where that checkpoint is (the first of a tie, whose scores `offline` averages)."""
    updates: int
    """Its SAC updates."""
    timing: TrialTiming | None
    compute: TrainingCompute | None = None
    """What its training cost over all its starts (None: a run from before it was recorded)."""


@dataclass(frozen=True)
class ConfigScores:
    """One family's configuration over its seeds."""

    family: str
    label: str
    """Its MOPO settings that differ between the grid points (e.g. h 50, lambda 1)."""
    runs: tuple[SeedScores, ...]
    pick: tuple[float, str] | None
    """The real score of the checkpoint the estimator ranks first over all its runs, and which one."""

    def column(self, name: str) -> np.ndarray:
        return np.array([getattr(r, name) for r in self.runs], dtype=float)

    @property
    def n(self) -> int:
        return len(self.runs)


def seed_scores(run: AgentRun, cands: Sequence[Candidate], estimator: str | None) -> SeedScores | None:
    """`run`'s scores, its offline pick among `cands` (its own checkpoints); None while it has fewer than
    FINAL_EVALS evaluations."""
    scores = [float(p["normalized"]) for p in run.curve]
    final = final_score(run.curve)
    if final is None or run.results is None:
        return None
    i = int(np.argmax(scores))
    offline, at = None, None
    if (picked := _pick(cands, estimator)) is not None:
        offline, at = picked[0], picked[1].updates
    rec = read_trial(run.path)
    return SeedScores(run.seed, run.path, scores[i], int(run.curve[i]["updates"]), final, scores[-1],
                      float(statistics.median(scores)), offline, at, int(run.curve[-1]["updates"]),
                      TrialTiming.of(rec) if rec else None, TrainingCompute.read(run.path))


def _pick(cands: Sequence[Candidate], estimator: str | None) -> tuple[float, Candidate] | None:
    """The real score of the checkpoint `estimator` ranks first over `cands` (a tie: the mean over the tied
    ones, as regret@1 counts it), and the first of them."""
    if estimator is None or not cands:
        return None
    top = top_picks([ESTIMATORS[estimator](c.point) for c in cands])
    return float(np.mean([cands[i].real for i in top])), cands[int(top[0])]


def configuration_pick(cands: Sequence[Candidate], estimator: str | None, names: dict[Path, str]
                       ) -> tuple[float, str] | None:
    """The real score of the checkpoint `estimator` ranks first over `cands` (a tie: their mean), and where
    it is."""
    if (picked := _pick(cands, estimator)) is None:
        return None
    real, c = picked
    return real, f"{names.get(c.run.resolve(), c.run.name)} @ {c.updates // 1000}K"


def _differing(groups: list[dict]) -> list[str]:
    keys = sorted({k for g in groups for k in g})
    return [k for k in keys if len({json.dumps(g.get(k)) for g in groups}) > 1]


def _settings(g: AgentGroup) -> dict:
    """A group's MOPO and SAC settings but the seed, flattened (mopo.horizon, sac.actor_lr, ...)."""
    return {k: v for k, v in flatten({"mopo": g.mopo, "sac": g.runs[0].sac}).items() if k != "mopo.seed"}


def _order(values: Sequence) -> tuple:
    """A sort key of setting values: numbers by value, before anything else by its text."""
    return tuple((0, v, "") if isinstance(v, int | float) else (1, 0, json.dumps(v)) for v in values)


def _label(settings: dict, keys: Sequence[str]) -> str:
    short = {"mopo.horizon": "h", "mopo.penalty": "lambda"}
    return ", ".join(f"{short.get(k, k.split('.', 1)[-1])} {settings.get(k)}" for k in keys) or \
        "(its only point)"


@dataclass(frozen=True)
class Block:
    """One block: each family's configuration over its seeds."""

    name: str
    """What the report calls it."""
    dataset: str
    """Its dataset label."""
    env: str
    rows: tuple[ConfigScores, ...]
    estimator: str | None
    """The estimator of its offline picks (None: its runs did not log one every checkpoint has)."""
    validation: tuple[tuple[Scored, ...], tuple[Scored, ...]] = ((), ())
    """Every estimator over its checkpoints, and over its configurations."""
    note: str = ""
    missing: tuple[str, ...] = ()
    """What it still lacks of its plan (a family, or a family's seeds): a target is pending while these could
    still change whether it is met."""
    seeds: tuple[int, ...] = ()
    """The seeds its plan runs each family on (empty: each row's seeds are all it has)."""


def _candidates(root: Path, runs: set[Path], dataset: str | None = None) -> list[Candidate]:
    """The finished checkpoints of `runs` (resolved folders) under `root`, made comparable among themselves
    alone, as `ombrl select --validate` of a folder holding just those runs makes them (none: no run has
    evaluations yet)."""
    try:
        every = read_candidates(root, dataset, None)
    except DatasetError:
        return []
    return comparable([c for cs in every.values() for c in cs if c.finished and c.run.resolve() in runs])


def _by_run(cands: Sequence[Candidate]) -> dict[Path, list[Candidate]]:
    out: dict[Path, list[Candidate]] = {}
    for c in cands:
        out.setdefault(c.run.resolve(), []).append(c)
    return out


def _config_scores(family: str, label: str, runs: list[AgentRun], by_run: dict[Path, list[Candidate]],
                   estimator: str | None, names: dict[Path, str]) -> ConfigScores | None:
    scored = [s for r in runs if (s := seed_scores(r, by_run.get(r.path.resolve(), []), estimator))]
    if not scored:
        return None
    pooled = [c for r in runs for c in by_run.get(r.path.resolve(), [])]
    return ConfigScores(family, label, tuple(sorted(scored, key=lambda s: s.seed)),
                        configuration_pick(pooled, estimator, names))


def _estimator_for(cands: Sequence[Candidate]) -> tuple[str | None, dict[Path, list[Candidate]]]:
    return (usable_estimator(cands) if cands else None), _by_run(cands)


def stable_blocks(archive: Path, plan: BlockPlan) -> tuple[list[ConfigScores], Block | None]:
    """(the grid on the choosing seed, one row per family and point; the block on its seeds) from a stable
    experiment's archive (its models/final and block/ folders); the block is None before any block-seed run
    has finished. Where a family has block runs of several points (a grid point rerun after the choice),
    the block reports the one whose choosing-seed final agent is highest, as the experiment chooses."""
    archive = Path(archive)
    block_dir = archive / "block"
    if not block_dir.is_dir():
        return [], None
    models, agents = collect(archive)
    mine = [a for a in agents if block_dir.resolve() in a.path.resolve().parents]
    groups, _ = agent_groups(models, mine)
    names = {a.path.resolve(): a.path.name for a in mine}
    chooser = {id(g): [r for r in g.runs if r.seed == plan.choose_seed] for g in groups}
    grid_est, grid_runs = _estimator_for(_candidates(
        block_dir, {r.path.resolve() for rs in chooser.values() for r in rs}))
    grid, picked, notes = [], [], []
    for fam in [k for k in KINDS if any(g.model.kind == k for g in groups)]:
        fam_groups = [g for g in groups if g.model.kind == fam]
        settings = {id(g): _settings(g) for g in fam_groups}
        keys = _differing(list(settings.values())) or ["mopo.horizon", "mopo.penalty"]
        labels = {i: _label(st, keys) for i, st in settings.items()}
        fam_grid = {}
        for g in sorted(fam_groups, key=lambda g: _order([settings[id(g)].get(k) for k in keys])):
            if row := _config_scores(fam, labels[id(g)], chooser[id(g)], grid_runs, grid_est, names):
                grid.append(row)
                fam_grid[id(g)] = row.runs[0].final
        ran = [(g, labels[id(g)]) for g in fam_groups
               if any(r.seed in plan.seeds and r.results is not None for r in g.runs)]
        if ran:
            best = max(ran, key=lambda gl: fam_grid.get(id(gl[0]), -math.inf))
            picked.append((fam, *best))
            if len(ran) > 1:
                others = ", ".join(lb for g, lb in ran if g is not best[0])
                notes.append(f"{fam.upper()} also has block runs of {others}, not its chosen point.")
    block_runs = {r.path.resolve() for _, g, _ in picked for r in g.runs if r.seed in plan.seeds}
    cands = _candidates(block_dir, block_runs)
    estimator, by_run = _estimator_for(cands)
    rows = [row for fam, g, label in picked
            if (row := _config_scores(fam, label, [r for r in g.runs if r.seed in plan.seeds], by_run,
                                      estimator, names))]
    if not rows:
        return grid, None
    missing = [f"{fam.upper()} (no block run)" for fam in plan.families
               if fam not in {r.family for r in rows}]
    for r in rows:
        if lacking := _lacking(r, plan.seeds):
            missing.append(f"{r.family.upper()} seed(s) {', '.join(map(str, lacking))}")
    g0 = picked[0][1].model
    validation = (tuple(score_checkpoints(cands)), tuple(score_configurations(cands))) if cands else ((), ())
    return grid, Block(f"stable block (seeds {', '.join(map(str, plan.seeds))})", g0.dataset, g0.env,
                       tuple(rows), estimator, validation, note=" ".join(notes), missing=tuple(missing),
                       seeds=plan.seeds)


def protocol_block(root: Path, dataset: str) -> Block | None:
    """The paper-protocol block of `dataset`: the study under `root`'s Table 2 configurations (per family,
    the one run with the most seeds), scored the same way; None when the study has none on that dataset."""
    models, agents = collect(root)
    groups, _ = agent_groups(models, agents)
    reported = [r for r in select_reported(models, best_groups(groups)) if r.dataset == dataset]
    if not reported:
        return None
    runs = [a for r in reported for a in r.group.runs]
    names = {a.path.resolve(): a.path.name for a in runs}
    estimator, by_run = _estimator_for(_candidates(root, set(names), dataset))
    keys = ["mopo.horizon", "mopo.penalty", "mopo.heuristic"]
    rows = [row for r in sorted(reported, key=lambda r: KINDS.index(r.family) if r.family in KINDS else 99)
            if (row := _config_scores(r.family, _label(_settings(r.group), keys), r.group.runs, by_run,
                                      estimator, names))]
    env = reported[0].group.model.env
    return Block("paper-protocol block (the study's Table 2)", dataset, env, tuple(rows), estimator,
                 note=f"Its configurations were chosen on their first seed's best agent, which these means "
                      f"count (the study's Table 2 gives the mean over the other seeds beside it). Offline "
                      f"picks by {estimator or 'no estimator (none logged)'}.")


def improvements(block: Block, measure: str) -> dict[tuple[str, str], Estimate]:
    """P(X > Y) over `measure` (final or best) for every pair of the block's families, in registry order."""
    rows = block.rows
    return {(x.family, y.family): probability_of_improvement(x.column(measure), y.column(measure))
            for i, x in enumerate(rows) for y in rows[i + 1:]}


def _pm(x: np.ndarray, half: float) -> str:
    return f"{np.mean(x):.1f} ± {half:.1f}" if len(x) > 1 else f"{np.mean(x):.1f} (1 seed)"


def _trial_cost(row: ConfigScores) -> tuple[str, str]:
    """The configuration's trial hours over its seeds ("at least" where a run's record misses part of it)
    and its SAC updates a second over the recorded part."""
    costs = [run_cost(r.updates, r.timing, r.compute) for r in row.runs]
    if any(c is None for c in costs):
        return "-", "-"
    hours = sum(c.seconds for c in costs) / 3600
    starts = sum(r.timing.starts for r in row.runs if r.timing is not None)
    text = ("" if all(c.whole for c in costs) else "at least ") + f"{hours:.2f} h"
    rated = [c for c in costs if c.rate is not None]
    rate = f"{sum(c.updates for c in rated) / sum(c.seconds for c in rated):.1f}" if rated else "-"
    return text + (f" ({starts} starts)" if starts > len(costs) else ""), rate


def _seed_cost(s: SeedScores) -> dict:
    c = run_cost(s.updates, s.timing, s.compute)
    return {"trial_s": c.seconds if c else None, "trial_whole": c.whole if c else None,
            "updates_per_s": c.rate if c else None, "starts": s.timing.starts if s.timing else None}


def block_table(block: Block, out: Path) -> Table:
    """Each family's configuration on the block's seeds: the final agent with its intervals first."""
    head = ["Model", "configuration", "final agent, 90% t", "final agent mean [95% CI]",
            "final agent IQM [95% CI]", "final agent, seed std", "best agent (paper's 90% CI)",
            "best agent, 90% t", "last agent, 90% t", "median evaluation",
            "offline-selected, per seed (90% t)", "offline-selected, over the seeds", "seeds", "SAC updates",
            "trial time", "updates/s"]
    rows = []
    for r in block.rows:
        final, best, last = r.column("final"), r.column("best"), r.column("last")
        mean, iqm = mean_and_iqm(final)
        off = [s.offline for s in r.runs]
        offline = _pm(np.array(off, float), t_ci90(np.array(off, float))) if all(o is not None for o in off) \
            else "-"
        pick = f"{r.pick[0]:.1f} ({r.pick[1]})" if r.pick else "-"
        cost, rate = _trial_cost(r)
        rows.append([r.family.upper(), r.label, _pm(final, t_ci90(final)), mean.text(), iqm.text(),
                     f"{np.std(final, ddof=1):.1f}" if r.n > 1 else "-", _pm(best, gaussian_ci90(best)),
                     _pm(best, t_ci90(best)), _pm(last, t_ci90(last)), f"{np.mean(r.column('median')):.1f}",
                     offline, pick, tuple(Link(str(s.seed), relpath(s.path, out)) for s in r.runs),
                     f"{min(s.updates for s in r.runs):,}", cost, rate])
    return Table.of(head, rows)


def chosen_labels(grid: list[ConfigScores], block: Block | None, plan: BlockPlan) -> set[tuple[str, str]]:
    """(family, point label) of each family's chosen point: the one its block seeds ran, or, once its whole
    grid has finished on the choosing seed, the one with the best final agent there, as the experiment
    chooses."""
    chosen = {(r.family, r.label) for r in block.rows} if block else set()
    for fam, n in plan.grid_sizes:
        rows = [r for r in grid if r.family == fam]
        if n and len(rows) >= n and not any(f == fam for f, _ in chosen):
            chosen.add((fam, max(rows, key=lambda r: r.runs[0].final).label))
    return chosen


def grid_table(grid: list[ConfigScores], chosen: set[tuple[str, str]], out: Path) -> Table:
    """Each family's grid points on the choosing seed, and the one the block runs (`chosen_labels`)."""
    return Table.of(["Model", "point", "final agent", "best (at updates)", "last", "median", "run", "chosen"],
                    ([r.family.upper(), r.label, f"{r.runs[0].final:.1f}",
                      f"{r.runs[0].best:.1f} ({r.runs[0].best_updates // 1000}K)", f"{r.runs[0].last:.1f}",
                      f"{r.runs[0].median:.1f}", Link(r.runs[0].path.name, relpath(r.runs[0].path, out)),
                      "yes" if (r.family, r.label) in chosen else ""] for r in grid))


def settled(e: Estimate) -> bool:
    """Whether P(X > Y)'s 95% interval excludes 0.5."""
    return e.low > 0.5 or e.high < 0.5


def improvement_table(blocks: Sequence[Block]) -> Table:
    """P(X > Y) between the families of each block, over final and over best agents."""
    rows = []
    for b in blocks:
        final, best = improvements(b, "final"), improvements(b, "best")
        short = _incomplete(b)
        for (x, y), e in final.items():
            verdict = "yes" if settled(e) else "no"
            rows.append([b.name, f"{x.upper()} > {y.upper()}", e.text(2), best[(x, y)].text(2),
                         f"{PENDING} ({verdict} so far)" if {x, y} & short else verdict])
    return Table.of(["Block", "P(X > Y)", "final agents [95% CI]", "best agents [95% CI]",
                     "settled (final agents)"], rows)


def validation_table(block: Block) -> Table:
    """Every offline estimator's ranking of the block's checkpoints and configurations, against their real
    scores."""
    checkpoints, configs = block.validation
    by_config = {s.name: s for s in configs}

    def num(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f}"

    rows = []
    for s in checkpoints:
        c = by_config.get(s.name)
        rows.append([s.name, str(s.n), num(s.spearman), num(s.regret_at_1), s.pick, num(s.pick_real),
                     num(c.spearman) if c else "-", num(c.regret_at_1) if c else "-"])
    return Table.of(["Estimator", "checkpoints", "Spearman", "regret@1", "pick", "pick's real score",
                     "configurations: Spearman", "configurations: regret@1"], rows)


def targets(block: Block) -> list[tuple[str, str, bool | None]]:
    """The block's three targets on the final agent: (target, measured, met; None: pending, while what the
    block lacks could still change it). A family with every planned seed decides the first target when it
    meets it and the second when it falls short, whatever the others do."""
    fin = {r.family: r.column("final") for r in block.rows}
    std = {k: float(np.std(v, ddof=1)) if len(v) > 1 else float("nan") for k, v in fin.items()}
    means = {k: float(np.mean(v)) for k, v in fin.items()}
    complete = {r.family for r in block.rows if not _lacking(r, block.seeds)}
    top = [k for k in fin if means[k] >= TARGET_TOP and std[k] <= TARGET_TOP_STD]
    short = [k for k in fin if means[k] < TARGET_ALL]
    imps = improvements(block, "final")
    done = [f"{x.upper()} > {y.upper()} {e.text(2)}" for (x, y), e in imps.items() if settled(e)]
    each = ", ".join(f"{k.upper()} {means[k]:.1f} "
                     + (f"(std {std[k]:.1f})" if len(fin[k]) > 1 else "(1 seed)") for k in fin)
    needs = "".join(f"; {r.family.upper()} needs {_needed(r, block.seeds):.1f} on its remaining seeds to "
                    f"reach {TARGET_ALL:g}" for r in block.rows
                    if r.family not in complete and r.family in short)
    lacks = f" (so far; it lacks {', '.join(block.missing)})" if block.missing else ""
    pending = bool(block.missing)
    top_met = True if any(k in complete for k in top) else None if pending else bool(top)
    all_met = False if any(k in complete for k in short) else None if pending else not short
    return [(f"one family >= {TARGET_TOP:g} with a seed std <= {TARGET_TOP_STD:g}", each + lacks, top_met),
            (f"every family >= {TARGET_ALL:g}", each + needs + lacks, all_met),
            ("one pair of families settled (P(X > Y)'s 95% interval excludes 0.5)",
             ("; ".join(done) or f"none of {len(imps)} pairs") + lacks, None if pending else bool(done))]


def _incomplete(block: Block) -> set[str]:
    """The families of `block` that lack some of its planned seeds: an interval with one of them in it can
    still move (at one seed it has no width at all)."""
    return {r.family for r in block.rows if _lacking(r, block.seeds)}


def _lacking(row: ConfigScores, seeds: tuple[int, ...]) -> list[int]:
    """The planned `seeds` that `row` has no run of yet, in order."""
    return sorted(set(seeds) - {s.seed for s in row.runs})


def _needed(row: ConfigScores, seeds: tuple[int, ...]) -> float:
    """The mean final agent `row`'s remaining planned seeds need for its mean over all of them to reach
    TARGET_ALL."""
    have = row.column("final")
    left = len(_lacking(row, seeds))
    return (TARGET_ALL * (len(have) + left) - float(have.sum())) / left


def _met(ok: bool | None) -> str:
    return PENDING if ok is None else "yes" if ok else "no"


def dynamic_findings(blocks: Sequence[Block]) -> list[Finding]:
    """The paper's dynamic finding on each block, over best agents (its measure) and, on the stable block,
    over final agents; "pending" on a block that lacks some of its plan."""
    out = []
    for b in blocks:
        level = paper_level(b.dataset) if b.env == PAPER_ENV else None
        for measure in ("best", "final"):
            f = dynamic(b.dataset, level, {r.family: tuple(r.column(measure)) for r in b.rows},
                        improvements(b, measure), measure=f"{measure} agents")
            paper = f.paper if measure == "best" or f.paper == "-" else "- (it reports best agents only)"
            verdict, why = f.verdict, f.why
            if b.missing:  # the seeds or families still to land could turn any verdict
                verdict, why = PENDING, f"{f.why}; so far {f.verdict}, while it lacks {', '.join(b.missing)}"
            out.append(Finding(b.name, f.claim, paper, f.ours, verdict, why))
    return out


def _row_json(r: ConfigScores) -> dict:
    return {"family": r.family, "configuration": r.label, "pick": list(r.pick) if r.pick else None,
            "runs": [{"seed": s.seed, "run": s.path.name, "best": s.best, "best_updates": s.best_updates,
                      "final": s.final, "last": s.last, "median": s.median, "offline": s.offline,
                      "offline_updates": s.offline_updates, "updates": s.updates, **_seed_cost(s)}
                     for s in r.runs]}


def block_report(archive: Path, out: Path, plan: BlockPlan) -> tuple[str, dict] | None:
    """(block.md, block.json's content), or None before the block has a finished run on its seeds."""
    grid, block = stable_blocks(archive, plan)
    if block is None:
        return None
    blocks = [block]
    protocol = protocol_block(plan.protocol, block.dataset) if plan.protocol else None
    if protocol is not None:
        blocks.append(protocol)
    est = block.estimator or "none logged"
    chosen = chosen_labels(grid, block, plan)
    lines = ["# Stable agents: the block", "",
             f"Each family's grid point was chosen on seed {plan.choose_seed} by its final agent (the mean "
             f"normalized score of the last {FINAL_EVALS} evaluations); the block runs that point on seeds "
             f"{', '.join(map(str, plan.seeds))}, none of which chose anything. Offline-selected: the real "
             f"score of the checkpoint `ombrl select`'s estimator ({est}) ranks first, in each run and over "
             f"the configuration's runs. Intervals: 90% Student-t of the mean (the paper's 90% Gaussian form "
             f"for the best agent beside it), and rliable's 95% stratified bootstrap. Built from "
             f"`{relpath(archive, out)}`" + (f" and `{relpath(plan.protocol, out)}`" if protocol else "")
             + " alone.", "",
             f"## Grid points (seed {plan.choose_seed})", "", markdown(grid_table(grid, chosen, out)), ""]
    for b in blocks:
        lines += [f"## The {b.name}: {b.dataset}", ""] + ([b.note, ""] if b.note else []) + \
            ([f"Not complete: it lacks {', '.join(b.missing)}.", ""] if b.missing else []) + \
            [markdown(block_table(b, out)), ""]
    if protocol is None:
        lines += ["No paper-protocol block of this dataset" + (f" under `{relpath(plan.protocol, out)}`"
                                                                if plan.protocol else " is named") + ".", ""]
    lines += ["## P(X > Y)", "", markdown(improvement_table(blocks)), "",
              "## Targets (final agents, the stable block)", "",
              markdown(Table.of(["Target", "measured", "met"],
                                ([t, m, _met(ok)] for t, m, ok in targets(block)))), "",
              "## Offline selection on the stable block's checkpoints", "",
              "Every estimator of `ombrl select --validate`, over the block's seeds only (the grid's runs "
              "chose the points and are left out).", "", markdown(validation_table(block)), "",
              "## The paper's dynamic finding on each block", "",
              markdown(Table.of(["Block", "The paper finds", "The paper", "Ours", "Verdict", "Why"],
                                ([f.dataset, f.claim, f.paper, f.ours, f.verdict, f.why]
                                 for f in dynamic_findings(blocks)))), ""]
    data = {"dataset": block.dataset, "choose_seed": plan.choose_seed, "seeds": list(plan.seeds),
            "estimator": block.estimator,
            "grid": [{**_row_json(r), "chosen": (r.family, r.label) in chosen} for r in grid],
            "blocks": [{"name": b.name, "estimator": b.estimator, "rows": [_row_json(r) for r in b.rows]}
                       for b in blocks],
            "targets": [{"target": t, "measured": m, "met": ok} for t, m, ok in targets(block)],
            "validation": {"checkpoints": {s.name: s.to_json() for s in block.validation[0]},
                           "configurations": {s.name: s.to_json() for s in block.validation[1]}}}
    return "\n".join(lines), data


def write_block_report(archive: Path, out: Path, plan: BlockPlan) -> Path | None:
    """Write `out`/block.md and block.json from the archive; returns block.md's path (None: no block yet)."""
    built = block_report(Path(archive), Path(out), plan)
    if built is None:
        return None
    text, data = built
    path = Path(out) / "block.md"
    atomic_write_bytes(path, text.encode())
    atomic_write_bytes(Path(out) / "block.json", (json.dumps(data, indent=1, sort_keys=True) + "\n").encode())
    return path

