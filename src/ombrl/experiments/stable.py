"""The stable-agents experiment: each family's final model, the levers' screening and the stable block, as
sweep trials from one experiment file (`ombrl run experiments/stable.toml`, kind "stable").

The file names a model recipe (a committed study's finals: their model and training configs and static
metrics settings are reused exactly), the screening (levers on one family's final, a few agent seeds) and
the block (every family, a small h/lambda grid whose point seed `choose_seed` picks, then the block's seeds).
Every run is a trial of ombrl's sweep, so a rerun resumes interrupted runs and skips finished ones, a trial
whose dataset changed is run again, and each finished run's summary is archived as it lands. Agents are
scored by their final agent: the mean of their last `FINAL_EVALS` evaluations.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from rich.console import Console

from ombrl.agents.sac import SACConfig
from ombrl.errors import ConfigError
from ombrl.experiments.archive import archiving
from ombrl.experiments.config import check_int as _int
from ombrl.experiments.config import check_table as _table
from ombrl.experiments.config import fail as _fail
from ombrl.experiments.config import settings_text
from ombrl.experiments.grids import point_name
from ombrl.experiments.presets import dataset_level, paper_setting
from ombrl.experiments.protocol import EVALUATE, _model_trial, round_points
from ombrl.experiments.sweep import Trial, TrialOutcome, run_all
from ombrl.mopo.train import MOPOConfig
from ombrl.report.stable import FINAL_EVALS, final_score, write_stable_report
from ombrl.runs import RUN, read_curve, read_record, read_static

STAGES = ("models", "screening", "block")
"""What a stable experiment can run, in this order: the finals, the screening, the block."""

MAX_UPDATES = 500_000
"""The most SAC updates an agent of the experiment may take (the levers' budget ceiling)."""

console = Console()

RUN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


def final_agent(folder: Path) -> float | None:
    """A MOPO run's final agent: the mean normalized score of its last `FINAL_EVALS` evaluations (None
    while it has fewer)."""
    return final_score(read_curve(folder))


@dataclass(frozen=True)
class Levers:
    """Options of one agent configuration: MOPOConfig and SACConfig fields over the defaults."""

    mopo: dict = field(default_factory=dict)
    """MOPOConfig fields (e.g. heuristic = "bellman", bellman_samples = 5)."""
    sac: dict = field(default_factory=dict)
    """SACConfig fields (e.g. actor_lr = 1e-4, actor_lr_schedule = "cosine")."""

    @classmethod
    def read(cls, source: Path, key: str, raw: object) -> "Levers":
        """The levers of table `raw` at `key` of `source`, each checked against its config."""
        if not isinstance(raw, dict):
            raise _fail(source, key, f"{raw!r} is not a table", f"write {key} as a table with mopo and sac")
        unknown = sorted(set(raw) - {"mopo", "sac"})
        if unknown:
            raise _fail(source, key, f"unknown key(s) {', '.join(unknown)}",
                        "put MOPO options in its mopo table and SAC options in its sac table")
        out = cls(dict(raw.get("mopo", {})), dict(raw.get("sac", {})))
        for name, table, config in (("mopo", out.mopo, MOPOConfig), ("sac", out.sac, SACConfig)):
            known = {f.name for f in fields(config)} - {"n_updates", "seed"}
            bad = sorted(set(table) - known)
            if bad:
                raise _fail(source, f"{key}.{name}", f"unknown option(s) {', '.join(bad)}",
                            f"use {config.__name__} fields: {', '.join(sorted(known))}")
        return out

    def over(self, base: "Levers") -> "Levers":
        """These levers over `base`'s (these win)."""
        return Levers({**base.mopo, **self.mopo}, {**base.sac, **self.sac})


@dataclass(frozen=True)
class ScreeningSpec:
    """The levers' screening: named runs on one family's final, each on a few agent seeds."""

    model: str
    """The family whose final every screening run uses (e.g. darmdn)."""
    seeds: tuple[int, ...]
    """The agent seeds of every run."""
    n_updates: int
    """SAC updates of every run."""
    base: Levers
    """The options every run shares (e.g. the study's h 50, lambda 1)."""
    runs: dict[str, Levers]
    """Each run's name and its levers over `base` (an empty table: the baseline)."""


@dataclass(frozen=True)
class BlockSpec:
    """The stable block: the chosen levers on every family, a small grid chosen on one seed, then the
    block's seeds."""

    seeds: tuple[int, ...]
    """The block's agent seeds (none of the screening's, so choosing does not inflate the block)."""
    choose_seed: int
    """The seed whose final agents choose each family's grid point."""
    n_updates: int
    """SAC updates of every block run."""
    levers: Levers
    """The levers the screening chose, on every run of the block."""
    grid: dict[str, tuple[dict, ...]]
    """Each family's grid points (MOPO options, e.g. horizon and penalty)."""
    round_transitions: int
    """Model transitions per round: every point's rollout_batch is this over its horizon (0: as given)."""
    chosen: bool
    """Whether `levers` is the screening's choice: the block refuses to run before it is."""


@dataclass(frozen=True)
class StableSpec:
    """An experiment of kind "stable"."""

    source: Path
    """The file it was read from (its errors name it)."""
    dataset: str
    """The named dataset (generated, or taken from the cache, at `steps`, seed 0)."""
    steps: int | None
    """The dataset's transitions; None: its default size."""
    recipe: Path
    """A folder of committed finals (one per family): the model and training configs every final reuses."""
    families: tuple[str, ...]
    """The families whose finals are trained (the block runs every one of them)."""
    stages: tuple[str, ...]
    """What a run does, of models, screening and block."""
    screening: ScreeningSpec
    """The levers' screening."""
    block: BlockSpec
    """The stable block."""
    model: dict = field(default_factory=dict)
    """Model config fields over the recipe's (e.g. hidden for a tiny check); empty: the recipe's own."""
    train: dict = field(default_factory=dict)
    """Training config fields over the recipe's (e.g. max_epochs); empty: the recipe's own."""
    evaluate: dict = field(default_factory=dict)
    """Static metrics settings over the recipe's (max_horizon, n_samples, n_starts, seed)."""
    protocol: Path | None = None
    """A study's archive whose Table 2 configurations on the same dataset (the paper-protocol block) the
    block's report sets beside the block (None: the block alone)."""
    final_cpus: int = 0
    """CPUs each final trains with, every final before any agent: a model's training state is not archived
    (an ENS's is 61 MB), so a long final must run in one go, and alone it runs fastest (0: with the agents'
    CPUs, the screening's family first and the others between its agents)."""

    def __post_init__(self) -> None:
        from ombrl.models.registry import FAMILIES

        src = self.source
        bad = sorted(set(self.families) - set(FAMILIES))
        if bad or not self.families:
            raise _fail(src, "stable.families", f"unknown or no families {bad}", f"use some of {FAMILIES}")
        bad = sorted(set(self.stages) - set(STAGES))
        if bad or not self.stages:
            raise _fail(src, "stable.stages", f"unknown or no stages {bad}", f"use some of {STAGES}")
        s, b = self.screening, self.block
        if "screening" in self.stages and s.model not in self.families:
            raise _fail(src, "stable.screening.model", f"{s.model!r} is not one of the families",
                        f"use one of {list(self.families)}")
        if "block" in self.stages:
            if not b.chosen:
                raise _fail(src, "stable.block.chosen", "the block's levers are not chosen yet",
                            "set stable.block.levers from the screening table and stable.block.chosen = "
                            "true, or leave block out of stable.stages")
            if self.protocol is not None and not self.protocol.is_dir():
                raise _fail(src, "stable.protocol", f"{self.protocol} is not a folder",
                            "name a study's archive (e.g. results/study/runs), or leave protocol out")
            missing = sorted(set(self.families) - set(b.grid))
            if missing:
                raise _fail(src, "stable.block.grid", f"no grid for {missing}",
                            "give every family at least one grid point")
            if b.choose_seed in b.seeds:
                raise _fail(src, "stable.block.choose_seed", f"seed {b.choose_seed} is also a block seed",
                            "choose on a seed the block does not report")
        for key, n in (("stable.screening.n_updates", s.n_updates), ("stable.block.n_updates", b.n_updates)):
            if not 0 < n <= MAX_UPDATES:
                raise _fail(src, key, f"{n} is not in 1..{MAX_UPDATES}",
                            f"give at most {MAX_UPDATES} updates")
        for name in s.runs:
            if not RUN_NAME.fullmatch(name):
                raise _fail(src, f"stable.screening.runs.{name}", "is not one folder name",
                            "use letters, digits, '.', '_' and '-'")
        for key, seeds in (("stable.screening.seeds", s.seeds), ("stable.block.seeds", b.seeds)):
            if not seeds or any(x < 0 for x in seeds) or len(set(seeds)) != len(seeds):
                raise _fail(src, key, f"{list(seeds)} is not a list of distinct seeds >= 0",
                            f"give e.g. {key} = [0, 2]")
        # every configuration is built once here, so a bad option fails before anything trains
        for name, lv in s.runs.items():
            _configs(src, f"stable.screening.runs.{name}", lv.over(s.base), s.n_updates)
        for fam, points in b.grid.items():
            for p in round_points([dict(q) for q in points], b.round_transitions):
                # a point (with the rollout_batch its rounding adds) wins over the levers, so one that sets a
                # chosen lever would run without it
                clash = sorted(set(p) & set(b.levers.mopo))
                if clash:
                    raise _fail(src, f"stable.block.grid.{fam}",
                                f"the point {p} sets {', '.join(clash)}, which stable.block.levers also "
                                "sets: that point would run without the chosen lever",
                                "drop the option from the point, or from the levers to grid it (the "
                                "rollout_batch comes from stable.block.round_transitions unless it is 0)")
                _configs(src, f"stable.block.grid.{fam}", Levers(p).over(self._block_base(fam)), b.n_updates)

    def _block_base(self, fam: str) -> Levers:
        """The block's levers over the family's default heuristic (ensembles: esd, the others: std)."""
        from ombrl.models.registry import family

        return self.block.levers.over(Levers({"heuristic": family(fam).default_heuristic}))


def _configs(source: Path, key: str, lv: Levers, n_updates: int,
             seed: int = 0) -> tuple[MOPOConfig, SACConfig]:
    try:
        return (MOPOConfig(**{**lv.mopo, "n_updates": n_updates, "seed": seed}),
                replace(SACConfig(), **lv.sac))
    except ConfigError as e:
        raise _fail(source, key, e.message, e.hint) from None
    except (TypeError, ValueError) as e:
        raise _fail(source, key, str(e), "fix the option's value") from None


def agent_trial(name: str, model_run: Path, folder: Path, lv: Levers, seed: int, n_updates: int,
                eval_models: list[Path]) -> Trial:
    """One MOPO run as a sweep trial (the levers are MOPOConfig / SACConfig fields)."""
    m = MOPOConfig(**{**lv.mopo, "n_updates": n_updates, "seed": seed})
    params = {"model_run": str(model_run.resolve()), "mopo": m.params(),
              "sac": replace(SACConfig(), **lv.sac).identity(), "keep_actors": True}
    if eval_models:
        params["eval_models"] = [str(p.resolve()) for p in eval_models]
    return Trial(f"{name}-s{seed}", "agent", str((folder / f"{name}-s{seed}").resolve()), params)


def model_trials(spec: StableSpec, dataset: Path, runs: Path) -> list[Trial]:
    """Each family's final, with the recipe's exact model and training configs, on `dataset`; on another
    dataset level than the recipe's, with the architecture of the paper's Table 4 for that level."""
    out = []
    for fam in spec.families:
        folder = spec.recipe / fam
        rec = read_record(folder, RUN)
        if rec is None:
            raise ConfigError(f"{spec.source}: stable.recipe: {folder} holds no model run (no run.json)",
                              "name a folder of committed finals, one per family (e.g. "
                              "results/study/runs/hopper-medium/models/final)")
        ev = (read_static(folder) or {}).get("identity", {})
        evaluate = {k: ev.get(k, v) for k, v in EVALUATE.items()} | spec.evaluate
        model, train = dict(rec["model"]), dict(rec["train"])
        if dataset_level(Path(rec["dataset"]).name) != dataset_level(dataset.name):
            p = paper_setting(dataset.name, fam, rec["env"])
            model.update(lr=p.lr, hidden=p.hidden, n_layers=p.n_layers)
        model.update(spec.model)
        train.update(spec.train)
        out.append(_model_trial(fam, runs / "models" / "final" / fam, dataset, model, train,
                                rec["val_fraction"], rec["train_subset"], rec["split_seed"], evaluate))
    return out


def screening_trials(spec: StableSpec, runs: Path) -> list[Trial]:
    """Every screening run on every seed, seed-major: each lever's first seed lands before any second."""
    s = spec.screening
    model_run = runs / "models" / "final" / s.model
    return [agent_trial(name, model_run, runs / "screening", lv.over(s.base), seed, s.n_updates, [])
            for seed in s.seeds for name, lv in s.runs.items()]


def block_points(spec: StableSpec, fam: str) -> list[dict]:
    """A family's grid points, each with the rollout batch that gives every point the same model
    transitions per round."""
    return round_points([dict(p) for p in spec.block.grid[fam]], spec.block.round_transitions)


def block_trials(spec: StableSpec, runs: Path, choose: dict[str, dict] | None) -> list[Trial]:
    """The block's grid on its choosing seed (`choose` None), or the chosen point of each family on the
    block's seeds; every agent's returns in the other families' finals are logged for `ombrl select`."""
    b = spec.block
    finals = {fam: runs / "models" / "final" / fam for fam in spec.families}
    trials = []
    for fam in spec.families:
        points = [choose[fam]] if choose is not None else block_points(spec, fam)
        seeds = b.seeds if choose is not None else (b.choose_seed,)
        others = [f for f2, f in finals.items() if f2 != fam]
        for p in points:
            lv = Levers(p).over(spec._block_base(fam))
            trials.extend(agent_trial(f"{fam}-{point_name(p)}", finals[fam], runs / "block", lv, seed,
                                      b.n_updates, others) for seed in seeds)
    return trials


def chosen_points(spec: StableSpec, grid: list[TrialOutcome]) -> dict[str, dict]:
    """Each family's grid point of the best final agent on the choosing seed (ties: the first point)."""
    by_name = {o.trial.name: o for o in grid if o.result is not None}
    seed, choose = spec.block.choose_seed, {}
    for fam in spec.families:
        points = block_points(spec, fam)
        scores = [final_agent(Path(by_name[n].trial.folder)) if (n := f"{fam}-{point_name(p)}-s{seed}")
                  in by_name else None for p in points]
        if all(x is None for x in scores):
            raise ConfigError(f"{fam}: no grid point on seed {seed} has a final agent (a finished run with "
                              f"{FINAL_EVALS} evaluations)",
                              "rerun to retry failed points; a run with fewer evaluations cannot choose")
        best = max(range(len(points)), key=lambda i: -math.inf if scores[i] is None else scores[i])
        choose[fam] = points[best]
        console.print(f"{fam}: chose {choose[fam]} (final agents {scores})", highlight=False)
    return choose


def _announce(o: TrialOutcome) -> None:
    state = "reused" if o.reused else ("failed" if o.result is None else "done")
    score = final_agent(Path(o.trial.folder)) if o.trial.kind == "agent" and o.result is not None else None
    extra = f", final agent {score:.1f}" if score is not None else ""
    console.print(f"{state} {o.trial.name}: {o.result}{extra}" + (f"\n{o.error}" if o.error else ""),
                  highlight=False, soft_wrap=True)


def run_stable(spec: StableSpec, dataset: Path, runs: Path, archive: Path, engine_args: dict,
               report: Path | None = None, block_report: Callable[[], object] | None = None) -> dict:
    """Run the experiment's stages on `dataset` (finished trials reused, unfinished ones resumed), archiving
    each finished trial into `archive` as it lands, and rebuilding `report`/screening.md from the archive
    after each (so a commit of the archive carries its report), and the block's report with
    `block_report` (the CLI's: it holds `ombrl select`'s picks, a layer above this one) after each and at
    the end of the block; returns {stage: outcomes}. `engine_args` are `run_trials`' engine, address,
    cpus_per_trial, retries and command."""
    announce: Callable | None = engine_args.get("on_done")

    def done(o: TrialOutcome) -> None:  # after the trial is archived
        _announce(o)
        if o.result is not None and not o.reused and report is not None:
            write_stable_report(archive, report)
            if "block" in spec.stages and block_report is not None:
                block_report()
        if announce is not None:
            announce(o)

    engine = archiving({**engine_args, "on_done": done}, runs, archive)  # a fresh machine goes on

    def go(trials: list[Trial], name: str, cpus: int = 0) -> list[TrialOutcome]:
        if cpus and not engine.get("address"):  # a local Ray would wait forever for more CPUs than it has
            cpus = min(cpus, os.cpu_count() or 1)
        return run_all(trials, runs / "ray", name, **{**engine, **({"cpus_per_trial": cpus} if cpus else {})})

    out: dict[str, list[TrialOutcome]] = {}
    finals = model_trials(spec, dataset, runs)
    screened = spec.screening.model
    screening_only = "screening" in spec.stages and "block" not in spec.stages and not spec.final_cpus
    # the screening needs its family's final first; the other finals share the cores with its agents, one
    # final after each agent in the queue (unless the finals train first, each with final_cpus)
    first = [t for t in finals if t.name == screened or not screening_only]
    out["models"] = go(first, "models", spec.final_cpus)
    if "screening" in spec.stages:
        queue, rest = [], [t for t in finals if t not in first]
        for t in screening_trials(spec, runs):
            queue += [t] + ([rest.pop(0)] if rest else [])
        out["screening"] = go(queue + rest, "screening")
    if "block" in spec.stages:
        out["block-grid"] = go(block_trials(spec, runs, None), "block-grid")
        out["block"] = go(block_trials(spec, runs, chosen_points(spec, out["block-grid"])), "block")
        if block_report is not None:  # also when every run was reused, so a report of older code is rebuilt
            block_report()
    return out


def _levers_text(lv: Levers) -> str:
    return settings_text({**lv.mopo, **lv.sac}, "(none)")


def plan_lines(spec: StableSpec) -> list[str]:
    """What a run of the experiment does, from its file."""
    s, b = spec.screening, spec.block
    size = f"{spec.steps:,} transitions" if spec.steps else "its default size"
    lines = [f"  dataset: {spec.dataset} ({size}, seed 0)",
             f"  finals: {', '.join(spec.families)}, with the recipe of {spec.recipe}"
             + (f"; each alone with {spec.final_cpus} CPUs, before any agent" if spec.final_cpus else ""),
             f"  stages: {', '.join(spec.stages)}"]
    if "screening" in spec.stages:
        lines.append(f"  screening on the {s.model} final, seeds {list(s.seeds)}, {s.n_updates:,} updates, "
                     f"{len(s.runs) * len(s.seeds)} runs; every run: {_levers_text(s.base)}")
        lines += [f"    {name}: {_levers_text(lv)}" for name, lv in s.runs.items()]
    if "block" in spec.stages:
        n_points = sum(len(b.grid[f]) for f in spec.families)
        lines.append(f"  block: levers {_levers_text(b.levers)}, {b.n_updates:,} updates; the grid "
                     f"({n_points} points) on seed {b.choose_seed}, then each family's chosen point on seeds "
                     f"{list(b.seeds)}: {n_points + len(spec.families) * len(b.seeds)} runs")
        if spec.protocol is not None:
            lines.append(f"  block report: beside the paper-protocol block of {spec.protocol}")
    elif b.chosen is False:
        lines.append("  block: not run (its levers are not chosen yet)")
    return lines


_TOP = ("dataset", "steps", "recipe", "families", "stages", "screening", "block", "model", "train",
        "evaluate", "protocol", "final_cpus")


def _ints(source: Path, key: str, v: object) -> tuple[int, ...]:
    if not isinstance(v, list):
        raise _fail(source, key, f"{v!r} is not a list", f"write {key} as a list of integers, e.g. [0, 2]")
    return tuple(_int(source, key, x) for x in v)


def read_stable(source: Path, raw: object) -> StableSpec:
    """The [stable] table `raw` of experiment file `source`, validated."""
    t = _table(source, "stable", raw, _TOP, ("dataset", "recipe", "families", "stages", "screening", "block"))
    s = _table(source, "stable.screening", t["screening"], ("model", "seeds", "n_updates", "base", "runs"),
               ("model", "seeds", "n_updates", "runs"))
    b = _table(source, "stable.block", t["block"],
               ("seeds", "choose_seed", "n_updates", "levers", "grid", "round_transitions", "chosen"),
               ("seeds", "choose_seed", "n_updates", "grid"))
    for key in ("families", "stages"):
        if not isinstance(t[key], list) or not all(isinstance(x, str) for x in t[key]):
            raise _fail(source, f"stable.{key}", f"{t[key]!r} is not a list of strings",
                        f"write stable.{key} as a list of names, e.g. {list(STAGES[:2])} for stages")
    for key in ("dataset", "recipe") + (("protocol",) if "protocol" in t else ()):
        if not isinstance(t[key], str) or not t[key]:
            raise _fail(source, f"stable.{key}", f"{t[key]!r} is not a non-empty string",
                        f"give stable.{key}")
    if not isinstance(s["model"], str):
        raise _fail(source, "stable.screening.model", f"{s['model']!r} is not a string", "name a family")
    if not isinstance(s["runs"], dict) or not s["runs"]:
        raise _fail(source, "stable.screening.runs", "no runs",
                    "add a [stable.screening.runs.baseline] table")
    grid = b["grid"]
    if not isinstance(grid, dict) or not all(isinstance(v, list) and v and all(isinstance(p, dict) for p in v)
                                             for v in grid.values()):
        raise _fail(source, "stable.block.grid", f"{grid!r} is not a table of lists of points",
                    'write e.g. darmdn = [{horizon = 50, penalty = 1.0}]')
    for key in ("model", "train", "evaluate"):
        if not isinstance(t.get(key, {}), dict):
            raise _fail(source, f"stable.{key}", f"{t[key]!r} is not a table", f"write it as [stable.{key}]")
    if not isinstance(b.get("chosen", False), bool):
        raise _fail(source, "stable.block.chosen", f"{b['chosen']!r} is not true or false",
                    "write true or false")
    return StableSpec(
        source=source, dataset=t["dataset"],
        steps=_int(source, "stable.steps", t["steps"], 1) if "steps" in t else None,
        recipe=Path(t["recipe"]), families=tuple(t["families"]), stages=tuple(t["stages"]),
        screening=ScreeningSpec(
            model=s["model"], seeds=_ints(source, "stable.screening.seeds", s["seeds"]),
            n_updates=_int(source, "stable.screening.n_updates", s["n_updates"], 1),
            base=Levers.read(source, "stable.screening.base", s.get("base", {})),
            runs={name: Levers.read(source, f"stable.screening.runs.{name}", lv)
                  for name, lv in s["runs"].items()}),
        block=BlockSpec(
            seeds=_ints(source, "stable.block.seeds", b["seeds"]),
            choose_seed=_int(source, "stable.block.choose_seed", b["choose_seed"]),
            n_updates=_int(source, "stable.block.n_updates", b["n_updates"], 1),
            levers=Levers.read(source, "stable.block.levers", b.get("levers", {})),
            grid={fam: tuple(dict(p) for p in points) for fam, points in grid.items()},
            round_transitions=_int(source, "stable.block.round_transitions", b.get("round_transitions", 0)),
            chosen=b.get("chosen", False)),
        model=dict(t.get("model", {})), train=dict(t.get("train", {})), evaluate=dict(t.get("evaluate", {})),
        protocol=Path(t["protocol"]) if "protocol" in t else None,
        final_cpus=_int(source, "stable.final_cpus", t.get("final_cpus", 0)))
