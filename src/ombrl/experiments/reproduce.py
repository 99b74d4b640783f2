"""`ombrl reproduce`: datasets -> model sweeps -> best models -> static metrics -> agent sweeps -> seeds ->
report, every stage resumable (datasets are cached with checksums, trials are run folders, the report is
rebuilt from the folders)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Callable

from rich.console import Console

from ombrl.errors import ConfigError
from ombrl.experiments.archive import archive_all, archive_sweeps, archiving
from ombrl.experiments.grids import PAPER_AGENT_GRID, PAPER_MODEL_GRID, expand
from ombrl.experiments.protocol import EVALUATE
from ombrl.models.registry import FAMILIES, model_grid

console = Console()


@dataclass(frozen=True)
class ReproducePreset:
    """The budgets of one `reproduce` preset."""

    datasets: tuple[str, ...]
    """Named datasets (D4RL protocol), generated and cached on first use."""
    steps: int | None
    """Transitions per dataset; None = D4RL's sizes."""
    model_grid: dict
    """Model HPO grid (family -> field -> values)."""
    train_subset: int
    """Training transitions of each model HPO trial."""
    hpo_val_fraction: float
    """Held-out share scoring the model HPO trials."""
    max_epochs: int
    """Epoch bound of the HPO trials."""
    final_epochs: int
    """Epoch bound of the final models."""
    agent_grid: dict
    """Agent HPO grid (MOPO field -> values; heuristic only for ensembles)."""
    seeds: int
    """Seeds of each model's selected agent configuration."""
    mopo: dict = field(default_factory=dict)
    """MOPOConfig fields every agent uses (budget, rollout batch, evaluation)."""
    cut: str = ""
    """What this preset cuts from the paper's protocol, said in the report; `{datasets}` stands for the
    datasets run (the preset's or `--datasets`)."""
    evaluate: dict = field(default_factory=lambda: dict(EVALUATE))
    """Settings of the static metrics every model is scored with."""
    model_archs: str = ""
    """"table4": no model HPO; each family's final is trained with the paper's Table 4 architecture for the
    dataset's level (plus model_overrides); "" = the HPO over model_grid."""
    model_overrides: dict = field(default_factory=dict)
    """Family -> ModelConfig fields set on top of the Table 4 architecture (the study's batch norm and
    dropout choice)."""
    round_transitions: int = 0
    """Model transitions per MOPO round: each agent point's rollout batch is this over its horizon, so every
    point sees the same amount of model data; 0 = the rollout batch of `mopo`."""
    cross_eval: bool = False
    """Every agent's evaluations also record its return in the dataset's other families' final models (the
    offline estimators of `ombrl select`), and every evaluated actor is kept in its run's actors/ folder (so
    models trained later can score them too)."""
    sac: dict = field(default_factory=dict)
    """SACConfig fields every agent uses (the rest: SACConfig's defaults, SB3's)."""


STUDY_EVALUATE = {**EVALUATE, "figures": True}


def _grid_sizes(grid: dict[str, dict[str, list]]) -> str:
    """A model grid's points per family, as a preset's cut says them: "4 DARMDN and 2 DMDN"."""
    return " and ".join(f"{len(expand(sub))} {fam.upper()}" for fam, sub in grid.items())


_ENSEMBLES = ", ".join(f.name.upper() for f in FAMILIES.values() if f.ensemble)
"""The families the heuristic is swept on, as the cuts name them."""


PRESETS: dict[str, ReproducePreset] = {
    "paper": ReproducePreset(
        datasets=("hopper-random", "hopper-medium", "hopper-medium-replay", "hopper-medium-expert"),
        steps=None, model_grid=PAPER_MODEL_GRID, train_subset=50_000, hpo_val_fraction=0.5, max_epochs=200,
        final_epochs=200, agent_grid=PAPER_AGENT_GRID, seeds=3, mopo={"n_updates": 1_000_000},
        cut="nothing: the paper's grids, budgets and seeds"),
    "quick": ReproducePreset(
        datasets=("hopper-random",), steps=100_000, model_grid=model_grid("quick"),
        train_subset=20_000, hpo_val_fraction=0.2, max_epochs=15, final_epochs=15,
        agent_grid={"horizon": [5], "penalty": [1.0, 5.0], "heuristic": ["ma", "esd"]}, seeds=3,
        mopo={"n_updates": 15_000, "rollout_batch": 5000, "eval_every": 5000, "eval_episodes": 5},
        cut="{datasets} at 100K transitions instead of D4RL's 1M; model grids of "
        + _grid_sizes(model_grid("quick")) + " points on 20K-transition subsets, 15 epochs; agent grid h {5} "
        "x lambda {1, 5} (x heuristic {ma, esd} for " + _ENSEMBLES + ") instead of 4 x 4 (x 3); 15K SAC "
        "updates per agent with 5K start states a round instead of 1M with 50K; 3 seeds as in the paper"),
    "smoke": ReproducePreset(
        datasets=("hopper-random",), steps=3000, model_grid=model_grid("smoke"),
        train_subset=1000, hpo_val_fraction=0.2, max_epochs=2, final_epochs=2,
        agent_grid={"horizon": [2], "penalty": [1.0], "heuristic": ["ma", "esd"]}, seeds=2,
        mopo={"n_updates": 200, "rollout_batch": 64, "rollout_every": 100, "eval_every": 100,
              "eval_episodes": 1, "model_eval_starts": 2},
        cut="everything: toy budgets (3K transitions, 2 epochs, 200 SAC updates of 32-unit nets on batches "
        "of 64) that check an installation runs every stage; its numbers mean nothing",
        # SB3's 256-unit nets made the agents' rounds over a quarter of the smoke run's time (cProfile of
        # `ombrl reproduce --preset smoke --no-ray` under the tests' XLA flags, warm cache: 36 of 131 s), and
        # the smoke checks code paths, not sizes
        sac={"hidden": 32, "batch_size": 64},
        evaluate={"max_horizon": 3, "n_samples": 5, "n_starts": 10, "seed": 0}),
    "study": ReproducePreset(
        datasets=("hopper-medium",), steps=None, model_grid={}, train_subset=0, hpo_val_fraction=0.1,
        max_epochs=40, final_epochs=40,
        agent_grid={"horizon": [5, 50], "penalty": [1.0, 5.0], "heuristic": ["ma", "esd"]}, seeds=3,
        mopo={"n_updates": 200_000, "eval_every": 10_000, "eval_episodes": 10, "checkpoint_every": 10_000},
        cut="{datasets} only; no model HPO (the paper's Table 4 architectures, its HPO result), each "
        "family's final on all the training data for 40 epochs; agent grid h {5, 50} x lambda {1, 5} (x u "
        "{ma, esd} for " + _ENSEMBLES + ") instead of 4 x 4 (x 3), each point with 250K model transitions "
        "per round (50K start states at h = 5, 5K at h = 50); 200K SAC updates per agent instead of 1M; 3 "
        "seeds as in the paper",
        # no batch norm, no dropout: on 50K-transition subsets each lost to neither, on both LR and KS, for
        # DARMDN and DMDN (results/study/regularizers/seeds.md); ENS's members are those DMDN nets
        # checkpoint_every 10K: a long trial is often interrupted, and each interruption loses the updates
        # since the last checkpoint; the interval changes no result (RESULT_NEUTRAL)
        evaluate=STUDY_EVALUATE, model_archs="table4", model_overrides={}, round_transitions=250_000,
        cross_eval=True),
}


def mopo_updates_per_second(model: dict, mopo: dict, scale: int = 10, sac: dict | None = None) -> float:
    """This machine's SAC updates per second inside MOPO rounds of `mopo` (MOPOConfig fields; its rollouts,
    buffer insert and updates) with the agent of `sac` (SACConfig fields; None = the defaults), on an
    untrained Hopper model of `model` (ModelConfig fields): one round with
    1/`scale` of the rollouts and of the updates, timed after its compilation (each phase's cost is linear in
    its rows, so the rate carries over to the full round)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from ombrl.agents.sac import SAC, Batch, SACConfig
    from ombrl.data import Normalizer
    from ombrl.envs import get_env_spec
    from ombrl.models import FittedModel, ModelConfig
    from ombrl.models.registry import build_net, resolve_config
    from ombrl.mopo.rollout import ModelBuffer
    from ombrl.mopo.train import MOPOConfig, RoundShape, mopo_round

    spec = get_env_spec("hopper")
    ds, da = spec.obs_dim, spec.action_dim
    cfg = MOPOConfig(**mopo).resolved()
    batch, every = max(1, cfg.rollout_batch // scale), max(1, cfg.rollout_every // scale)
    shape = replace(RoundShape.of(cfg), rollout_batch=batch, rollout_every=every)
    net = build_net(resolve_config(ModelConfig(**model)), ds + da, ds + 1)

    def ident(n: int) -> Normalizer:
        return Normalizer(np.zeros(n, np.float32), np.ones(n, np.float32))

    fitted = FittedModel(net, net.init(jax.random.PRNGKey(0)), ident(ds + da), ident(ds + 1), ds)
    rng = np.random.default_rng(0)
    n = 10_000
    obs = (0.05 * rng.normal(size=(n, ds))).astype(np.float32)
    obs[:, 0] += 1.25  # near Hopper's standing height: rollouts are not all cut short by termination
    data = Batch(jnp.asarray(obs), jnp.asarray(rng.uniform(-1, 1, (n, da)), jnp.float32), jnp.zeros(n),
                 jnp.asarray(obs), jnp.zeros(n))
    agent = SAC(ds, da, SACConfig(**(sac or {})))
    state = agent.init(jax.random.PRNGKey(0))
    buffer = ModelBuffer.empty(max(1, min(cfg.capacity // scale, cfg.capacity)), ds, da)
    times = []
    for i in range(2):  # the first call compiles
        t0 = time.perf_counter()
        state, buffer, info = mopo_round(agent, shape, spec.termination_fn, fitted, state, buffer, data,
                                         jax.random.PRNGKey(i), cfg.penalty)
        jax.block_until_ready((state, buffer))
        times.append(time.perf_counter() - t0)
    return every / times[-1]


def _round_settings(preset: ReproducePreset, ensemble: bool) -> list[dict]:
    """The MOPOConfig fields of each agent grid point of a family (its rollout batch set as the preset's)."""
    from ombrl.experiments.grids import agent_points
    from ombrl.experiments.protocol import round_points

    return [{**preset.mopo, **p}
            for p in round_points(agent_points(preset.agent_grid, ensemble), preset.round_transitions)]


def estimate(preset: ReproducePreset, archs: dict[str, dict],
             rate: Callable[[dict, dict], float] | None = None) -> str:
    """A line on the agent compute: every agent run's updates at the MOPO rate measured here for its round
    (`rate(model fields, MOPO fields)`, by default `mopo_updates_per_second` with the preset's agent:
    rollouts included; once per round shape, as the penalty and the
    heuristic change little but the nets) on its family's architecture (`archs`: family -> ModelConfig
    fields); a family's seed reruns at the mean rate of its grid points."""
    from ombrl.models.registry import family
    from ombrl.mopo.train import MOPOConfig

    if rate is None:
        rate = partial(mopo_updates_per_second, sac=preset.sac)
    updates = MOPOConfig(**preset.mopo).n_updates
    seconds, runs, rates = 0.0, 0, []
    for kind, arch in archs.items():
        points = _round_settings(preset, family(kind).ensemble)
        # the heuristic and lambda cost nothing next to the nets: one measurement per round shape
        measured: dict[tuple, float] = {}
        r = []
        for p in points:
            shape = (p.get("horizon"), p.get("rollout_batch"), p.get("rollout_every"))
            if shape not in measured:
                measured[shape] = rate({"kind": kind, **arch}, p)
            r.append(measured[shape])
        rates += r
        mean_time = float(sum(updates / x for x in r) / len(r))
        seconds += sum(updates / x for x in r) + (preset.seeds - 1) * mean_time
        runs += len(points) + preset.seeds - 1
    seconds *= len(preset.datasets)
    runs *= len(preset.datasets)
    hours = seconds / 3600
    return (f"compute estimate: {runs} MOPO runs x {updates:,} SAC updates at "
            f"{min(rates):.0f}-{max(rates):.0f} updates/s (MOPO rounds, rollouts included, measured here per "
            f"family and grid point): about {hours:.1f} h for the agents in one process on all cores (one "
            "trial per core runs faster in aggregate: `python bench/agents.py --scheduling` measures by how "
            "much); models come on top")


def table4_archs(dataset_name: str, families: list[str], overrides: dict) -> dict[str, dict]:
    """Family -> ModelConfig overrides: the paper's Table 4 architecture for the dataset's level, plus the
    preset's `overrides` of that family."""
    from ombrl.behavior.named import parse_name
    from ombrl.experiments.presets import paper_setting

    spec, _ = parse_name(dataset_name)
    out = {}
    for fam in families:
        p = paper_setting(dataset_name, fam, spec.name)
        out[fam] = {"hidden": p.hidden, "n_layers": p.n_layers, "lr": p.lr, **overrides.get(fam, {})}
    return out


def estimate_archs(preset: ReproducePreset, families: list[str]) -> dict[str, dict]:
    """Family -> the ModelConfig fields its agents' model will have, for the compute estimate: the Table 4
    architecture (of the first dataset) without HPO; with it, the grid's most expensive point (its source's
    grid for a derived family), as its outcome is not known in advance."""
    from ombrl.experiments.grids import model_points
    from ombrl.models import ModelConfig
    from ombrl.models.registry import FAMILIES, resolve_config

    if preset.model_archs:
        return table4_archs(preset.datasets[0], families, preset.model_overrides)
    out = {}
    for fam in families:
        src = FAMILIES[fam].derived_from or fam
        cfgs = [resolve_config(ModelConfig(kind=src, **p))
                for _, p in model_points({src: preset.model_grid[src]})]
        big = max(cfgs, key=lambda c: c.hidden * c.hidden * c.n_layers)
        out[fam] = {"hidden": big.hidden, "n_layers": big.n_layers}
    return out


def recorded_estimate(out: Path, archive: Path | None, same: dict) -> str | None:
    """The compute estimate a call of the same protocol (`same`: reproduce.json's preset, datasets, families
    and seeds) measured when it started: from `out`'s reproduce.json, or, on a fresh machine resuming a
    study, from the archived one; None when neither records a measured one. A record of another protocol
    in `out` ends the search (its run folders are another study's); one that was not measured (a call that
    stopped after the models) does not."""
    from ombrl.runs.files import REPRODUCE_SUMMARY, read_record

    for folder in (out, archive):
        before = read_record(folder, REPRODUCE_SUMMARY) if folder is not None else None
        if before:
            if {k: before.get(k) for k in same} != same:
                return None
            if "updates/s" in before.get("estimate", ""):
                return before["estimate"]
    return None


def run_families(preset: ReproducePreset, models: tuple[str, ...] = ()) -> set[str]:
    """The model families a call of `preset` runs: `models` when given, else every family without HPO,
    and with it the grid's families and those derived from them (no grid of their own)."""
    if models:
        return set(models)
    derived = {f.name for f in FAMILIES.values() if f.derived_from}
    return set(FAMILIES) if preset.model_archs else set(preset.model_grid) | derived


STAGES = ("models", "agents")
"""Where `reproduce --stop-after` may stop (the report is written either way)."""


def reproduce(preset_name: str, out: Path, datasets: tuple[str, ...] = (), models: tuple[str, ...] = (),
              seeds: int = 0, seed: int = 0, engine_args: dict | None = None, dry_run: bool = False,
              on_stage: Callable[[str], None] | None = None, preset: ReproducePreset | None = None,
              stop_after: str = "agents", archive: Path | None = None) -> dict:
    """Run the protocol of `preset_name` (or `preset`) into `out`; returns the report's content.

    `datasets`, `models` (families) and `seeds` narrow or change the preset; `stop_after` "models" ends
    after the final models (the agents come on a later call); a rerun resumes every stage. With `archive`,
    every finished trial's summary is copied there as it lands, and trials archived there before (another
    machine's) are restored into `out` first and not run again (`ombrl.experiments.archive`)."""
    from ombrl.agents.sac import SACConfig
    from ombrl.behavior.named import cached_dataset
    from ombrl.data.cache import cache_dir
    from ombrl.experiments.protocol import fixed_models, sweep_agents, sweep_models
    from ombrl.models.registry import FAMILIES
    from ombrl.mopo.train import MOPOConfig
    from ombrl.report import build_report
    from ombrl.runs.files import AGENTS_SUMMARY, MODELS_SUMMARY, REPRODUCE_SUMMARY, write_record

    if preset is None:
        if preset_name not in PRESETS:
            raise ConfigError(f"unknown preset {preset_name!r}", f"use one of: {', '.join(PRESETS)}")
        preset = PRESETS[preset_name]
    if stop_after not in STAGES:
        raise ConfigError(f"unknown stage {stop_after!r} to stop after", f"use one of: {', '.join(STAGES)}")
    if datasets:
        preset = replace(preset, datasets=tuple(datasets))
    if seeds:
        preset = replace(preset, seeds=seeds)
    wanted = run_families(preset, models)
    unknown = wanted - set(FAMILIES)
    if unknown:
        raise ConfigError(f"unknown model families {sorted(unknown)}", f"use some of: {', '.join(FAMILIES)}")
    # a derived family needs its source's HPO
    grid = {k: v for k, v in preset.model_grid.items()
            if k in wanted or any(FAMILIES[w].derived_from == k for w in wanted)}
    engine_args = engine_args or {"engine": "sequential"}
    same = {"preset": preset_name, "datasets": list(preset.datasets), "families": sorted(wanted),
            "seeds": preset.seeds}
    recorded = None if dry_run else recorded_estimate(out, archive, same)
    if recorded is not None:
        # a rerun of the same protocol: measured when it started (kept by a call that stops after the models,
        # which would otherwise archive "not measured" over it)
        line = recorded
    elif stop_after == "models" and not dry_run:  # no agents on this call: no need to measure their rate
        line = "compute estimate: not measured (this call stops after the models)"
    else:
        line = estimate(preset, estimate_archs(preset, sorted(wanted)))
    console.print(line)
    if dry_run:
        return {"estimate": line}
    out.mkdir(parents=True, exist_ok=True)
    if archive is not None:
        engine_args = archiving(engine_args, out, Path(archive))
    cut = preset.cut.replace("{datasets}", ", ".join(preset.datasets))
    write_record(out, REPRODUCE_SUMMARY, {"preset": preset_name, "datasets": preset.datasets,
                                        "families": sorted(wanted), "seeds": preset.seeds, "cut": cut,
                                        "estimate": line})
    if archive is not None:
        # now, not only at the end: a study's calls are mostly interrupted, and the report built from the
        # archive would say what an earlier call measured (seen: another call's families and rate)
        archive_sweeps(out, Path(archive), (REPRODUCE_SUMMARY,))
    failures: list[dict] = []
    unselected: list[str] = []  # grids with a failed point, where no point was selected (and why)

    def stage(msg: str) -> None:
        console.rule(msg)
        if on_stage is not None:
            on_stage(msg)

    for name in preset.datasets:
        stage(f"{name}: dataset")
        path = cached_dataset(name, preset.steps, seed, cache_dir(), progress=False)
        ds_out = out / name
        if preset.model_archs:
            archs = table4_archs(name, sorted(wanted), preset.model_overrides)
            stage(f"{name}: final models ({', '.join(archs)}), Table 4 architectures, no HPO")
            ms = fixed_models(path, ds_out / "models", archs, max_epochs=preset.final_epochs, seed=seed,
                              evaluate=preset.evaluate, **engine_args)
        else:
            stage(f"{name}: model sweep ({', '.join(grid)})")
            ms = sweep_models(path, ds_out / "models", grid, train_subset=preset.train_subset,
                              hpo_val_fraction=preset.hpo_val_fraction, max_epochs=preset.max_epochs,
                              final_epochs=preset.final_epochs, seed=seed, evaluate=preset.evaluate,
                              **engine_args)
        failures += ms["failures"]
        if archive is not None:  # now, not only at the end: the agents' stage is mostly interrupted,
            # and the report built from the archive would not know the finals as finals
            archive_sweeps(out, Path(archive), (MODELS_SUMMARY,))
        unselected += [f"{name} {fam} models: {why}" for fam, why in ms.get("unselected", {}).items()]
        finals = [Path(f["folder"]) for fam, f in ms["final"].items() if fam in wanted and f["result"]]
        if stop_after == "models":
            continue
        stage(f"{name}: agent sweeps on {', '.join(p.name for p in finals)}")
        ag = sweep_agents(finals, ds_out / "agents", preset.agent_grid, MOPOConfig(**preset.mopo),
                          SACConfig(**preset.sac), seeds=preset.seeds,
                          round_transitions=preset.round_transitions,
                          cross_eval=preset.cross_eval, keep_actors=preset.cross_eval,
                          **engine_args)
        failures += ag["failures"]
        if archive is not None:
            archive_sweeps(out, Path(archive), (AGENTS_SUMMARY,))
        unselected += [f"{name} agents on {tag}: {m['unselected']}" for tag, m in ag["models"].items()
                       if m.get("unselected")]
    if archive is not None:
        archive_all(out, archive)
    stage("report")
    note = (f"Made by `ombrl reproduce --preset {preset_name}`. Cut from the paper's protocol: {cut}. "
            f"{line}.")
    res = build_report(out, out / "report", note=note)
    return {**res, "failures": failures, "unselected": unselected}
