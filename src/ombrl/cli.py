"""The `ombrl` command: one dataclass config per subcommand (tyro), errors printed without tracebacks."""

from __future__ import annotations

import contextlib
import inspect
import json
import shlex
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from ombrl.agents.fqe import FQEConfig
from ombrl.agents.sac import SACConfig
from ombrl.behavior.named import DEFAULT_N_ENVS
from ombrl.behavior.online import OnlineConfig
from ombrl.data.cache import cache_dir
from ombrl.errors import ConfigError, DatasetError, OmbrlError
from ombrl.models.config import ModelConfig
from ombrl.models.trainer import TrainConfig
from ombrl.mopo.train import MOPOConfig
from ombrl.runs.files import AGENTS_SUMMARY, FIGURES, MODELS_SUMMARY, STATIC

console = Console()


def _print_summary(summary: dict, title: str) -> None:
    table = Table(title=title, show_header=False)
    for k, v in summary.items():
        table.add_row(k, f"{v:.2f}" if isinstance(v, float) else str(v))
    console.print(table)


@dataclass
class DataInfo:
    """Summarize a dataset: transitions, episodes, episode returns and D4RL normalized scores."""

    path: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="PATH")]
    """D4RL HDF5 file, a Minari dataset directory / main_data.hdf5, or a Minari dataset id
    (e.g. mujoco/hopper/medium-v0, looked up in $MINARI_DATASETS_PATH, else ~/.minari/datasets)."""
    env: str | None = None
    """Environment (hopper, walker2d, halfcheetah); default: from the file's metadata, name or dims."""
    drop_nonfinite: bool = False
    """Drop the episodes with a NaN/inf row instead of refusing the dataset (a dropped row would join the
    steps around it into one episode)."""
    json: bool = False
    """Print the summary as JSON instead of a table."""

    def run(self) -> None:
        from ombrl.data import load_dataset, resolve_dataset_path
        from ombrl.data.cache import verify_checksum
        from ombrl.data.summary import summarize
        from ombrl.digest import MACHINE_PREFIX, dataset_checksum

        if self.path.is_file() and verify_checksum(self.path) is False:
            raise DatasetError(f"{self.path} does not match its checksum file (truncated or corrupt)",
                               "regenerate it with `ombrl data make NAME`")
        t, spec = load_dataset(self.path, self.env, self.drop_nonfinite)
        summary = {"path": str(self.path), **summarize(t, spec),
                   "content_sha256": dataset_checksum(resolve_dataset_path(self.path))}
        # the machine that generated it (ombrl's generated files; absent elsewhere)
        summary.update({k: str(v) for k, v in sorted(t.meta.items())
                        if k.startswith(MACHINE_PREFIX) or k == "generator"})
        if self.json:
            print(json.dumps(summary, indent=2))
        else:
            _print_summary(summary, f"dataset {self.path.name}")


@dataclass
class DataMake:
    """Generate a dataset by D4RL's protocol in the real environment (D4RL HDF5 layout), cached with a
    checksum."""

    name: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="NAME")]
    """<env>-<level>: env hopper|walker2d|halfcheetah; level random (a randomly initialized SAC actor),
    medium, medium-replay, expert, medium-expert (medium then expert)."""
    steps: int | None = None
    """Number of transitions; default 1M (2M for medium-expert, the whole shipped buffer for
    medium-replay)."""
    out: Path | None = None
    """Write here instead of the cache $OMBRL_DATA/<name>-n<steps>-s<seed>.hdf5 (default
    ~/.cache/ombrl/datasets; -e<n-envs> before .hdf5 when --n-envs is not 8)."""
    seed: int = 0
    """Seed of env resets and the policy's action sampling; same seed, same file."""
    n_envs: int = DEFAULT_N_ENVS
    """Number of environments stepped together (Gymnasium vector env); another count gives other episodes,
    so the cache keeps its file apart."""
    progress: bool = True
    """Show a progress bar."""
    format: Literal["d4rl", "minari"] = "d4rl"
    """d4rl: a D4RL HDF5 file (cached, or --out); minari: a Minari dataset written with the minari package
    under $MINARI_DATASETS_PATH (else ~/.minari/datasets), with the env spec and D4RL's reference scores in
    its metadata, so `minari.load_dataset(ID)` and `minari.get_normalized_score` work on it."""
    minari_id: str | None = None
    """--format minari: the dataset id; default ombrl/<env>/<level>-v0."""
    overwrite: bool = False
    """--format minari: replace an existing dataset of that id."""

    def run(self) -> Path:
        from ombrl.behavior.named import cached_dataset, make_named, parse_name
        from ombrl.data import read_d4rl, write_minari
        from ombrl.data.cache import write_with_checksum

        if (self.steps is not None and self.steps <= 0) or self.n_envs <= 0:
            raise ConfigError(f"--steps and --n-envs must be positive (got {self.steps}, {self.n_envs})")
        if self.format == "minari" and self.out is not None:
            raise ConfigError("--out is for --format d4rl; a Minari dataset goes under $MINARI_DATASETS_PATH",
                              "name it with --minari-id instead")
        if self.format == "d4rl" and (self.minari_id is not None or self.overwrite):
            raise ConfigError("--minari-id and --overwrite are for --format minari",
                              "add --format minari, or leave them out (a D4RL file is regenerated only "
                              "when its checksum fails)")
        if self.format == "minari":
            spec, level = parse_name(self.name)
            t = read_d4rl(cached_dataset(self.name, self.steps, self.seed, cache_dir(), self.n_envs,
                                         self.progress))
            dataset_id = self.minari_id or f"ombrl/{spec.name}/{level}-v0"
            out = write_minari(dataset_id, t, spec.gym_id, spec.ref_min_score, spec.ref_max_score,
                               f"{self.name} by the D4RL protocol (ombrl), {len(t)} transitions, seed "
                               f"{self.seed}", self.overwrite)
            console.print(f"Minari dataset {dataset_id}: {out}")
            return out
        if self.out is None:
            out = cached_dataset(self.name, self.steps, self.seed, cache_dir(), self.n_envs, self.progress)
        else:
            out = write_with_checksum(self.out, make_named(self.name, self.steps, self.seed, self.n_envs,
                                                           self.progress))
        console.print(f"dataset {self.name}: {out}")
        self.report_canonical(out)
        return out

    def report_canonical(self, out: Path) -> None:
        """Say whether `out` holds the canonical data of this name (the shipped checksum table)."""
        from ombrl.behavior.canonical import verdict
        from ombrl.behavior.named import parse_name, resolved_steps
        from ombrl.digest import dataset_checksum

        spec, level = parse_name(self.name)
        v = verdict(self.name, resolved_steps(spec, level, self.steps), self.seed, self.n_envs,
                    dataset_checksum(out))
        style = "green" if v.matches else ("yellow" if v.canonical else "dim")
        console.print(f"[{style}]{escape(v.message)}[/{style}]")


@dataclass
class TrainBehavior:
    """Train a SAC behavior policy online in the real env; resumable, keeps every evaluated actor."""

    env: str = "hopper"
    """Environment (hopper, walker2d, halfcheetah)."""
    online: Annotated[OnlineConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=OnlineConfig)
    sac: Annotated[SACConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=SACConfig)
    out: Path | None = None
    """Run folder; default $OMBRL_DATA/behavior/<env>-sac-s<seed>. Rerunning into it resumes (a larger
    --total-steps extends it)."""
    overwrite: bool = False
    """Replace a run of another configuration in --out (without it, such a folder is refused)."""
    progress: bool = True
    """Show a progress bar."""

    tensorboard: bool = True
    """Write TensorBoard event files into the run folder's tensorboard/ (`tensorboard --logdir runs`)."""

    def run(self, command: str | None = None) -> None:
        from ombrl.behavior.online import train_online
        from ombrl.envs import get_env_spec

        out = self.out or cache_dir() / "behavior" / f"{self.env}-sac-s{self.online.seed}"
        console.print(f"training SAC on {self.env} into {out} (resumes from its latest checkpoint)")
        res = train_online(get_env_spec(self.env), out, self.online, self.sac, progress=self.progress,
                           overwrite=self.overwrite, tensorboard=self.tensorboard, command=command)
        if res.best is not None:
            console.print(f"best evaluation: return {res.best.return_mean:.1f} at step {res.best.step}")


@dataclass
class ShipPolicies:
    """Select medium and expert policies (and the medium-replay buffer) from a train-behavior run into
    the package's policies/<env>/ (src/ombrl/policies/<env>/ in a checkout)."""

    source: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """Folder written by `ombrl data train-behavior`."""
    env: str = "hopper"
    """Environment the run trained on."""
    dest: Path | None = None
    """Destination folder; default the package's policies/<env>/ (what `ombrl data make` reads)."""
    replay_only: bool = False
    """Write only the medium-replay buffer, up to the step of the medium policy already in the destination,
    after checking that RUN's actor at that step is that policy: RUN is a rerun of the run the policies came
    from (the same env, seed and options), e.g. to ship a buffer the first run did not keep."""

    def run(self) -> None:
        from ombrl.behavior.named import POLICY_DIR
        from ombrl.behavior.select import ship_policies, ship_replay
        from ombrl.envs import get_env_spec

        spec = get_env_spec(self.env)
        if self.replay_only:
            r = ship_replay(self.source, self.dest or POLICY_DIR / spec.name)
            console.print(f"medium-replay: the first {r['transitions']} transitions (up to the medium "
                          f"policy, step {r['step']}) in {', '.join(str(f) for f in r['files'])}")
            return
        chosen = ship_policies(self.source, self.dest or POLICY_DIR / spec.name)
        for level, p in chosen.items():
            console.print(f"{level}: step {p['step']}, return {p['return_mean']:.1f} "
                          f"(normalized {spec.normalized_score(p['return_mean']):.1f})")


@dataclass
class TrainModel:
    """Train a dynamics model (DARMDN, DMDN or ENS) on a dataset and write a run folder."""

    dataset: Path
    """D4RL HDF5 file, Minari dataset directory or Minari dataset id (as for `ombrl data info`)."""
    arch: Annotated[ModelConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=ModelConfig)
    train: Annotated[TrainConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=TrainConfig)
    out: Path | None = None
    """Run folder; default runs/models/<dataset>-<model>-s<seed>. Rerunning into it resumes training."""
    env: str | None = None
    """Environment (hopper, walker2d, halfcheetah); default: from the dataset."""
    val_fraction: float = 0.1
    """Share of transitions held out, as whole episodes, for the static metrics only (the paper's HPO: 0.5,
    i.e. 500K validation points of 1M)."""
    split_seed: int = 0
    """Seed of the held-out split; keep it fixed so every model of a dataset is scored on the same
    episodes."""
    stop_fraction: float = 0.1
    """Share of the training episodes used for early stopping (split by the training seed)."""
    train_subset: int = 0
    """Fit on a random subset of this many training transitions (the paper's HPO uses 50000); 0 = all."""
    drop_nonfinite: bool = False
    """Drop the dataset's episodes with a NaN/inf row instead of refusing the dataset."""
    preset: Literal["none", "paper"] = "none"
    """paper: the learning rate, units and layers of the paper's Table 4 for this dataset's level (random,
    medium, medium-replay, medium-expert) and model; --lr, --hidden and --n-layers given explicitly still
    win."""
    progress: bool = True
    """Show a progress bar."""
    overwrite: bool = False
    """Replace a run of another configuration in --out (without it, such a folder is refused)."""

    tensorboard: bool = True
    """Write TensorBoard event files into the run folder's tensorboard/ (`tensorboard --logdir runs`)."""

    def run(self, command: str | None = None) -> None:
        from ombrl.experiments.stages import DataSplit, run_model

        split = DataSplit(self.val_fraction, self.split_seed, self.stop_fraction, self.train_subset,
                          self.drop_nonfinite)
        run_model(dataset=self.dataset, arch=self.arch, train=self.train, out=self.out, split=split,
                  env=self.env, preset=self.preset, overwrite=self.overwrite, progress=self.progress,
                  tensorboard=self.tensorboard, command=command)


@dataclass
class Evaluate:
    """Static evaluation of a trained model on its validation split: R2, LR, OR, KS, R2(L), KS(L), figures."""

    model: Path
    """Run folder written by `ombrl train-model`."""
    max_horizon: int = 20
    """Largest L of the long-horizon metrics R2(L), KS(L)."""
    n_samples: int = 100
    """Sampled model trajectories per start point for the long-horizon metrics."""
    n_starts: int = 200
    """Start points (held-out states with max_horizon steps left in their episode)."""
    seed: int = 0
    """Seed of start-point choice and model sampling."""
    figures: bool = True
    """Write figures/ (per-dim metrics, PIT histograms, long-horizon curves)."""
    target: Literal["next", "delta"] = "next"
    """What the one-step metrics score: next = the next state s' and the reward (the paper's Table 1, whatever
    the model predicts internally); delta = the state change s' - s and the reward."""
    overwrite: bool = False
    """Replace an evaluation made with other settings (without it, it is refused)."""

    def run(self) -> None:
        from ombrl.experiments.evaluate import evaluate_run

        evaluate_run(self.model, max_horizon=self.max_horizon, n_samples=self.n_samples,
                     n_starts=self.n_starts, seed=self.seed, figures=self.figures, target=self.target,
                     overwrite=self.overwrite)
        console.print(f"wrote {STATIC.path(self.model)}" + (f" and {FIGURES.path(self.model)}/"
                                                              if self.figures else ""))


@dataclass
class Compare:
    """Compare evaluated model runs in the layout of the paper's Table 1 (Markdown and LaTeX)."""

    runs: Annotated[list[Path], tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """Run folders that `ombrl evaluate` has scored."""
    out: Path | None = None
    """Write compare.md, compare.tex and long_horizon.png into this folder (default: print only)."""

    def run(self) -> None:
        from ombrl.experiments.evaluate import load_metrics
        from ombrl.report.figures import plot_long_horizon
        from ombrl.report.static_table import latex_table, markdown_table
        from ombrl.select import run_names

        if not self.runs:
            raise ConfigError("no run folders to compare", "pass one or more evaluated run folders, e.g. "
                              "`ombrl compare runs/models/a runs/models/b`")
        # runs of the same folder name (a/final/dmdn, b/final/dmdn) get as much of their path as tells
        # them apart: each is a row of its own
        names = run_names([r.resolve() for r in self.runs])
        rows = {names[r.resolve()]: load_metrics(r) for r in self.runs}
        md, tex = markdown_table(rows), latex_table(rows)
        print(md)
        if self.out:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "compare.md").write_text(md + "\n")
            (self.out / "compare.tex").write_text(tex + "\n")
            plot_long_horizon({k: v["long_horizon"] for k, v in rows.items()}, self.out / "long_horizon.png")
            console.print(f"wrote compare.md, compare.tex, long_horizon.png in {self.out}")


@dataclass
class _SweepEngine:
    """Where the trials of a sweep run."""

    ray: bool = True
    """Run the trials on Ray Tune; --no-ray runs the same trials one after another in this process
    (same results; for debugging)."""
    address: str | None = None
    """Address of an existing Ray cluster (e.g. ray://head:10001 or auto); default: a local Ray on this
    machine. Every node must see --out and the inputs (dataset, model runs) at the same paths (NFS): this is
    checked on every node first."""
    cpus_per_trial: int = 1
    """CPUs each trial holds (and the cores it is pinned to): a 2-core machine runs 2 one-CPU trials at a
    time."""
    retries: int = 1
    """Times a trial that raises is retried before it is reported as failed."""

    def engine_args(self) -> dict:
        from ombrl.experiments.sweep import check_engine

        check_engine("ray" if self.ray else "sequential", self.address, self.cpus_per_trial, self.retries)
        return {"engine": "ray" if self.ray else "sequential", "address": self.address,
                "cpus_per_trial": self.cpus_per_trial, "retries": self.retries, "on_done": _print_outcome}


def _print_outcome(o) -> None:
    if o.result is None:
        console.print(f"[red]failed[/] {o.trial.name} after {o.attempts} attempt(s): "
                      f"{escape((o.error or '').strip().splitlines()[-1] if o.error else '')}")
    else:
        shown = {k: v for k, v in o.result.items() if k in ("LR", "KS", "R2", "best", "last")}
        console.print(f"{'reused' if o.reused else 'done'} {o.trial.name}: "
                      + ", ".join(f"{k} {v:.4g}" for k, v in shown.items()))


def _report_unselected(lines: list[str]) -> None:
    for line in lines:
        console.print(f"[yellow]no point selected[/]: {escape(line)}")


def _report_failures(summary: dict) -> None:
    if summary["failures"]:
        for f in summary["failures"]:
            console.print(f"[red]failed trial[/] {f['trial']} ({f['folder']}), {f['attempts']} attempt(s):\n"
                          f"{escape(f['error'] or '')}")
        raise SystemExit(1)


@dataclass(kw_only=True)
class SweepModels(_SweepEngine):
    """The paper's model HPO: every grid point on a training subset, scored by the static metrics on a
    held-out split; each family's best retrained on 90% of the data; ENS = K copies of the best DMDN."""

    dataset: Path
    """D4RL HDF5 file or Minari dataset."""
    grid: str = "paper"
    """paper (appendix A: DARMDN lr {1e-3, 3e-4} x units {50, 100, 200} x layers {1, 2}; DMDN lr x units
    {100, 200, 500} x layers {2, 3, 4}) or a JSON/YAML file mapping families to lists of fields, e.g.
    {"darmdn": {"hidden": [50, 100]}}."""
    out: Path = Path("runs/sweep")
    """Sweep folder: hpo/<trial>/, final/<family>/, models.json, ray/ (Ray Tune's records, TensorBoard)."""
    train_subset: int = 50_000
    """Training transitions of each HPO trial (the paper's 50K)."""
    hpo_val_fraction: float = 0.5
    """Held-out share scoring the HPO trials (the paper: 500K validation points of 1M)."""
    max_epochs: int = 200
    """Upper bound on epochs of each HPO trial (early stopping ends most before)."""
    final_epochs: int = 0
    """Upper bound on epochs of the final models; 0 = --max-epochs."""
    final: bool = True
    """Retrain each family's best on all but --final-val-fraction of the data."""
    final_val_fraction: float = 0.1
    """Held-out share of the final models (the paper's 10%)."""
    ens_members: int = 3
    """K of the final ensemble (copies of the best DMDN configuration)."""
    seed: int = 0
    """Training seed of every model."""
    max_horizon: int = 10
    """Largest L of the long-horizon metrics each trial is scored with."""
    n_samples: int = 50
    """Sampled trajectories per start for the long-horizon metrics."""
    n_starts: int = 100
    """Start points of the long-horizon metrics."""

    def run(self, command: str | None = None) -> None:
        from ombrl.data import resolve_dataset_path
        from ombrl.experiments.grids import PAPER_MODEL_GRID, load_grid
        from ombrl.experiments.protocol import sweep_models

        dataset = resolve_dataset_path(self.dataset)
        if not dataset.exists():
            raise DatasetError(f"dataset {self.dataset} does not exist", "pass --dataset PATH or a Minari id")
        grid = load_grid(self.grid, PAPER_MODEL_GRID)
        summary = sweep_models(dataset, self.out, grid, train_subset=self.train_subset,
                               hpo_val_fraction=self.hpo_val_fraction, max_epochs=self.max_epochs,
                               final=self.final, final_epochs=self.final_epochs,
                               final_val_fraction=self.final_val_fraction, ens_members=self.ens_members,
                               seed=self.seed, evaluate={"max_horizon": self.max_horizon,
                                                         "n_samples": self.n_samples,
                                                         "n_starts": self.n_starts, "seed": 0},
                               **self.engine_args(), command=command)
        for fam, b in summary["best"].items():
            console.print(f"best {fam}: {b['trial']} (LR {b['result']['LR']:.1f}, KS "
                          f"{b['result']['KS']:.3f})")
        for fam, f in summary["final"].items():
            console.print(f"final {fam}: {f['folder']}")
        console.print(f"wrote {MODELS_SUMMARY.path(self.out)}")
        _report_unselected([f"{fam}: {why}" for fam, why in summary["unselected"].items()])
        _report_failures(summary)


@dataclass(kw_only=True)
class SweepAgents(_SweepEngine):
    """The paper's agent HPO: MOPO over h x lambda (x heuristic for ensembles) on each model, seed 0; the best
    point by its best-agent score is rerun with --seeds seeds."""

    model: Annotated[tuple[Path, ...], tyro.conf.arg(metavar="RUN")]
    """Model run folders (from `ombrl train-model` or `ombrl sweep models`)."""
    grid: str = "paper"
    """paper (h {1, 5, 50, 100} x lambda {0.1, 1, 5, 25} x heuristic {ma, mpd, esd} for ensembles) or a
    JSON/YAML file mapping MOPO fields to lists, e.g. {"horizon": [5, 20], "penalty": [1, 5]}. The grid's
    fields replace the same MOPO options given here (--horizon, --penalty, ...); the others set every
    point."""
    seeds: int = 3
    """Seeds of the selected point (the paper: 3): the grid runs on --seed (0 by default), the selected point
    again on the next seeds - 1."""
    round_transitions: int = 0
    """Model transitions per rollout round: each point's rollout batch becomes this over its horizon, so
    every point sees the same amount of model data (the study: 250000); 0 = --rollout-batch for all."""
    cross_eval: bool = False
    """Each agent's evaluations also record its return in the other --model runs, which it is not trained
    on (curve.jsonl's cross_model_returns: the cross-model estimators of `ombrl select`)."""
    keep_actors: bool = False
    """Keep every evaluated actor in its run folder's actors/, so models trained later can score it."""
    out: Path = Path("runs/sweep/agents")
    """Sweep folder: <model>/<point>-s<seed>/ (MOPO run folders), agents.json, ray/."""
    mopo: Annotated[MOPOConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=MOPOConfig)
    sac: Annotated[SACConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=SACConfig)

    def run(self, command: str | None = None) -> None:
        from ombrl.experiments.grids import PAPER_AGENT_GRID, load_grid
        from ombrl.experiments.protocol import SelectedPoint, sweep_agents

        grid = load_grid(self.grid, PAPER_AGENT_GRID)
        summary = sweep_agents(list(self.model), self.out, grid, self.mopo, self.sac, seeds=self.seeds,
                               round_transitions=self.round_transitions, cross_eval=self.cross_eval,
                               keep_actors=self.keep_actors, **self.engine_args(), command=command)
        for tag, m in summary["models"].items():
            if m["selected_point"]:
                b = SelectedPoint.from_json(m["selected_point"])
                console.print(f"{tag}: selected point {b.point}: best agent {b.best_agent_mean:.1f} over "
                              f"{len(b.seeds)} seed(s), last agent {b.last_agent_mean:.1f}")
        console.print(f"wrote {AGENTS_SUMMARY.path(self.out)}")
        _report_unselected([f"{tag}: {m['unselected']}" for tag, m in summary["models"].items()
                            if m.get("unselected")])
        _report_failures(summary)


@dataclass(kw_only=True)
class Reproduce(_SweepEngine):
    """The paper's protocol in one command: datasets -> model sweeps -> best models -> static metrics ->
    agent sweeps -> seeds -> report; every stage resumes where it stopped."""

    preset: Literal["quick", "study", "paper", "smoke"] = "quick"
    """quick: every stage at small budgets on hopper-random (about an hour on 2 cores; the report says what
    was cut); study: the paper's Table 2 on hopper-medium sized to one machine (Table 4 architectures, no
    model HPO, h {5, 50} x lambda {1, 5}, 200K updates, 3 seeds; see --dry-run); paper: the paper's grids,
    budgets and seeds on the four Hopper datasets (prints its compute estimate first); smoke: toy budgets
    (minutes) that check an installation runs every stage."""
    datasets: tuple[str, ...] = ()
    """Named datasets to run instead of the preset's (e.g. hopper-medium hopper-random)."""
    models: tuple[str, ...] = ()
    """Model families to run (darmdn dmdn ens); default all (ens needs the dmdn sweep)."""
    seeds: int = 0
    """Seeds of each selected agent configuration; 0 = the preset's (3; smoke: 2)."""
    out: Path = Path("runs/reproduce")
    """Folder of every run, and of report/ (report.md, index.html, tables.tex, figures)."""
    seed: int = 0
    """Seed of the datasets and of the model training."""
    dry_run: bool = False
    """Only print the compute estimate."""
    stop_after: Literal["models", "agents"] = "agents"
    """models: stop once the final models are trained and scored (the agents come with a later call,
    which reuses them); agents: run every stage."""
    archive: Path | None = None
    """A folder to commit (e.g. results/study/runs): each finished trial's summary (run.json, trial.json,
    results, curves, static metrics, figures, a model's parameters; no checkpoints or buffers) is copied
    there as it lands, and on a fresh machine the trials found there are restored into --out and not run
    again, even where --out or the dataset cache ($OMBRL_DATA) is elsewhere than on the machine that ran
    them (ARCHIVE/roots.json records those folders; restored identities name this machine's). `ombrl report
    ARCHIVE` rebuilds the report from it alone. Unfinished MOPO trials' portable checkpoints (a few MB each,
    no buffer) go to ARCHIVE-inflight with --snapshot; a fresh machine resumes them from there."""
    snapshot: bool = False
    """Only archive what --out holds now, and exit: the unfinished MOPO trials (their portable checkpoints,
    saved with every checkpoint, and kept actors) into ARCHIVE-inflight, to carry them to another machine,
    and the finished trials' summaries again (e.g. the fqe.jsonl that `ombrl select --fqe` added). Commit
    both folders. Safe beside a running reproduce."""

    def run(self, command: str | None = None) -> None:
        from ombrl.experiments.reproduce import reproduce

        if self.snapshot:
            self._snapshot()
            return

        res = reproduce(self.preset, self.out, self.datasets, self.models, self.seeds, self.seed,
                        {**self.engine_args(), "command": command}, self.dry_run, stop_after=self.stop_after,
                        archive=self.archive)
        if self.dry_run:
            return
        from ombrl.report import table2_line

        for row in res["table2"]:
            console.print(table2_line(row))
        console.print(f"report: {self.out / 'report' / 'report.md'}")
        _report_unselected(res["unselected"])
        _report_failures(res)

    def _snapshot(self) -> None:
        from ombrl.experiments.archive import ROOTS_FILE, archive_finished, archive_inflight, inflight_root

        if self.archive is None:
            raise ConfigError("--snapshot copies unfinished trials into the archive's in-flight folder, "
                              "and no --archive is given",
                              "pass the run's --archive too (e.g. results/study/runs)")
        if not Path(self.out).is_dir():
            raise ConfigError(f"--out {self.out} does not exist", "pass the --out of the running reproduce")
        roots = Path(self.archive) / ROOTS_FILE
        before = roots.read_bytes() if roots.is_file() else None
        finished = archive_finished(self.out, self.archive)
        written = archive_inflight(self.out, self.archive)
        moved = (roots.read_bytes() if roots.is_file() else None) != before
        console.print(f"{len(written)} file(s) of unfinished trials written to "
                      f"{inflight_root(self.archive)}, {len(finished)} of finished ones to {self.archive}"
                      + (f"; {roots} updated (the folders its trials came from)" if moved else "")
                      + (" (nothing changed since the last snapshot)" if not written + finished and not moved
                         else ""))


@dataclass(kw_only=True)
class Run(_SweepEngine):
    """Run, resume or archive a named experiment from its file (experiments/NAME.toml): its runs in its out
    folder, each finished trial archived as it lands, its report built from the archive at the end."""

    experiment: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="EXPERIMENT.toml")]
    """The experiment's file, e.g. experiments/study.toml (its format: the user guide's Sweeps page)."""
    dry_run: bool = False
    """Only print the plan: what the file says it runs and where (a reproduce experiment: and the compute
    estimate measured here)."""
    snapshot: bool = False
    """Only archive what the out folder holds now, and exit (`reproduce --snapshot`): the unfinished
    trials' portable checkpoints into ARCHIVE-inflight and the finished trials' summaries again. Safe beside
    a running `ombrl run` of the same experiment."""
    core: int | None = None
    """Run on this core only, with one XLA thread, and run the trials in this process one at a time (as
    --no-ray): two such runs share a 2-core machine without oversubscribing it. Default: the trials run on
    Ray Tune, one per core."""
    nice: int = 0
    """Lower this process's priority (and its trials') by this much, as `nice -n` (10: nice's default)."""

    snapshot_every: float = 0.0
    """While the run goes on, archive the unfinished trials' portable checkpoints into ARCHIVE-inflight every
    this many minutes, and once more when it stops (as --snapshot does; commit that folder with the landed
    summaries and a fresh machine goes on where this one was). 0: only with --snapshot."""

    only: tuple[str, ...] = ()
    """A stable experiment: run only these of its stages (models, screening, block), e.g. `--only models
    --cpus-per-trial 2` to train the finals alone with both cores of a 2-core machine. Default: the file's
    stages."""

    dataset: str | None = None
    """A stable experiment: run it on this named dataset instead of the file's (e.g. hopper-medium-replay):
    its finals and its block, with the file's chosen levers, in its folders with the part named after the
    file's dataset renamed; the report folder keeps the file so rewritten. Default: the file's dataset."""

    def run(self, command: str | None = None) -> None:
        import shlex
        from dataclasses import replace

        from ombrl.experiments.config import load_experiment, on_dataset
        from ombrl.pinning import lower_priority, pin_to_core

        # a bad file fails before the process is started again
        exp, text = on_dataset(self.experiment, self.dataset) if self.dataset else \
            (load_experiment(self.experiment), None)
        if self.only:
            if exp.stable is None:
                raise ConfigError(f"--only picks stages of a stable experiment, and {exp.source} is of kind "
                                  f"{exp.kind!r}", "drop --only")
            exp = replace(exp, stable=replace(exp.stable, stages=tuple(self.only)))
        if self.snapshot_every < 0:
            raise ConfigError(f"--snapshot-every {self.snapshot_every} is negative",
                              "give minutes between snapshots, or 0 for none")
        if self.core is not None:
            if self.address:
                raise ConfigError("--core runs the trials in this process, and --address names a Ray cluster",
                                  "drop --core to run on the cluster, or drop --address")
            pin_to_core(self.core, shlex.split(command)[1:] if command else sys.argv[1:])
        lower_priority(self.nice)
        if self.dry_run:
            for line in exp.plan():
                console.print(line, highlight=False, soft_wrap=True)
        snapshot = Reproduce(out=exp.out, archive=exp.archive, snapshot=True)
        if self.snapshot:
            snapshot.run()
            return
        if self.dry_run and exp.kind != "reproduce":
            return
        with _every(0 if self.dry_run else self.snapshot_every * 60, snapshot.run):
            if exp.kind == "stable":
                self._stable(exp, command)
            elif exp.kind == "runs":
                self._listed(exp, command)
            else:
                r = exp.reproduce
                Reproduce(preset=r.preset, datasets=r.datasets, models=r.models, seeds=r.seeds, out=exp.out,
                          seed=r.seed, dry_run=self.dry_run, stop_after=r.stop_after, archive=exp.archive,
                          ray=self.ray and self.core is None, address=self.address,
                          cpus_per_trial=self.cpus_per_trial, retries=self.retries).run(command=command)
        if self.dry_run:
            return
        from ombrl.atomic import atomic_write_bytes

        if exp.kind == "stable":
            from ombrl.report.stable import write_stable_report
            from ombrl.select.block import BlockPlan, write_block_report

            path = write_stable_report(exp.archive, exp.report)
            if "block" in exp.stable.stages:
                path = write_block_report(exp.archive, exp.report, BlockPlan.of(exp.stable)) or path
        else:
            from ombrl.report import build_report

            build_report(exp.archive, exp.report)
            path = exp.report / "report.md"
            if exp.kind == "runs":
                from ombrl.report.over_seeds import write_seeds_report

                write_seeds_report(exp.archive, exp.report)
        copy = exp.report / f"{exp.name}.toml"
        if not (copy.is_file() and copy.samefile(exp.source)):
            atomic_write_bytes(copy, exp.source.read_bytes() if text is None else text.encode())
        console.print(f"report from the archive: {path}; the experiment: {copy}")

    def _dataset(self, name: str, steps: int | None) -> Path:
        """The named dataset from the cache (generated if absent), and whether it is the canonical file."""
        from ombrl.behavior.named import cached_dataset

        data = cached_dataset(name, steps, 0, cache_dir(), progress=True)
        DataMake(name=name, steps=steps).report_canonical(data)
        return data

    def _engine(self, command: str | None) -> dict:
        engine = {**self.engine_args(), "command": command}
        if self.core is not None:
            engine["engine"] = "sequential"
        return engine

    def _listed(self, exp, command: str | None) -> None:
        from ombrl.experiments.listed import run_listed

        spec = exp.runs
        run_listed(spec, self._dataset(spec.dataset, spec.steps), exp.out, exp.archive, self._engine(command))

    def _stable(self, exp, command: str | None) -> None:
        from ombrl.experiments.stable import run_stable
        from ombrl.select.block import BlockPlan, write_block_report

        spec = exp.stable

        def block_report() -> None:
            write_block_report(exp.archive, exp.report, BlockPlan.of(spec))

        run_stable(spec, self._dataset(spec.dataset, spec.steps), exp.out, exp.archive,
                   {**self._engine(command), "on_done": None}, report=exp.report, block_report=block_report)


@contextlib.contextmanager
def _every(seconds: float, job: Callable[[], None]) -> Iterator[None]:
    """Run `job` every `seconds` (0: never) in a thread while the block runs, and once after it, however it
    ends (a snapshot of what an interruption leaves)."""
    if seconds <= 0:
        yield
        return
    stop = threading.Event()

    def loop() -> None:
        while not stop.wait(seconds):
            try:
                job()
            except Exception as e:  # a failed snapshot must not end the run; the next one retries
                console.print(f"[yellow]snapshot failed: {escape(str(e))}[/]")

    thread = threading.Thread(target=loop, name="snapshot", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
        try:
            job()
        except Exception as e:  # the run's own outcome (or error) is what the user must see
            console.print(f"[yellow]the last snapshot failed: {escape(str(e))}[/]")


@dataclass
class Play:
    """Evaluate a saved agent in the real env: per-episode returns, the normalized score, optionally a
    video."""

    agent: Path
    """A MOPO run folder (its --which actor), or an actor .msgpack (e.g. a shipped behavior policy,
    src/ombrl/policies/hopper/medium.msgpack in a checkout)."""
    episodes: int = 10
    """Episodes to run (deterministic policy)."""
    seed: int = 0
    """Seed of the env resets (the evaluation of a behavior policy at step k used 10000 + k)."""
    env: str | None = None
    """Environment; default: recorded with the agent, else from its dims."""
    which: Literal["best", "last"] = "best"
    """Run folders: the best evaluated agent or the last one."""
    video: Path | None = None
    """Render one episode offscreen to this .gif (or .mp4 with imageio-ffmpeg); needs EGL or OSMesa."""
    video_steps: int = 300
    """Steps of that episode the video shows at most (every 2nd step's frame; software rendering took 0.16 s
    a frame here)."""

    def run(self) -> None:
        from ombrl.experiments.play import play

        res = play(self.agent, self.episodes, self.seed, self.env, self.which, self.video, self.video_steps)
        t = Table(title=f"{res['agent']} on {res['env']}, seed {self.seed}")
        for col in ("episode", "return", "length"):
            t.add_column(col, justify="right")
        for i, (r, n) in enumerate(zip(res["returns"], res["lengths"])):
            t.add_row(str(i), f"{r:.1f}", str(n))
        console.print(t)
        recorded = f" (recorded when saved: {res['recorded']:.1f})" if res["recorded"] is not None else ""
        console.print(f"mean return {res['return_mean']:.1f}, D4RL normalized {res['normalized']:.1f}"
                      f"{recorded}")
        if self.video:
            console.print(f"video: {self.video} ({res['frames']} frames)")


@dataclass
class Report:
    """Build the paper's tables 1-4, the static-vs-dynamic correlation study and figures from run folders."""

    runs: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUNS_DIR")]
    """Folder searched (recursively) for model runs (`ombrl train-model`, scored by `ombrl evaluate`) and
    MOPO runs (`ombrl mopo`); agents join their model by its recorded identity."""
    out: Path = Path("report")
    """Folder for report.md, index.html (self-contained), tables.tex, report.json and figures/ (relative to
    the current folder, not RUNS_DIR)."""
    figures: bool = True
    """Draw the correlation and learning-curve figures (and link the models' own figures)."""

    def run(self) -> None:
        from ombrl.report import build_report, table2_line

        res = build_report(self.runs, self.out, self.figures)
        for row in res["table2"]:
            console.print(table2_line(row))
        if res["not_reported"]:
            console.print(f"[yellow]{len(res['not_reported'])} agent run(s) not reported[/] (unfinished, or "
                          "their model run is not under the folder): see report.md")
        console.print(f"wrote {self.out / 'report.md'}, index.html, tables.tex, report.json")


ModelRuns = Annotated[tuple[Path, ...], tyro.conf.arg(metavar="RUN", help_behavior_hint="(default: none)")]
"""A list of model run folders (empty by default)."""


def _print_validation(title: str, v: dict) -> None:
    """`select --validate`'s tables of one candidate set: checkpoints, configurations, then models."""
    if v.get("unfinished_runs"):
        console.print(f"[yellow]{title}: {v['unfinished_runs']} unfinished run(s) left out[/] (their last "
                      "checkpoint and best agent are not final yet)")
    if v.get("cross_model_incomplete"):
        console.print(f"[yellow]{title}: {v['cross_model_incomplete']} checkpoint(s) lack returns in some of "
                      "the models the others were scored in[/]: the cross-model estimators leave them out "
                      "(score their kept actors with --eval-model, or see their own table below)")
    for level in ("checkpoints", "configurations", "models"):
        if level not in v:  # models: none with agents and static metrics
            continue
        table = Table(title=f"{title}: {v['n_' + level]} {level} ({v['n_runs']} runs)")
        first = "static metric" if level == "models" else "estimator"
        for col in (first, "Spearman", "regret@1", "pick", "its real score"):
            table.add_column(col)
        for name, s in v[level].items():
            table.add_row(name, "-" if s["spearman"] is None else f"{s['spearman']:.2f}",
                          "-" if s["regret_at_1"] is None else f"{s['regret_at_1']:.2f}",
                          escape(s["pick"]), "-" if s["pick_real"] is None else f"{s['pick_real']:.1f}")
        console.print(table)


@dataclass
class Select:
    """Choose the model, the agent configuration and the checkpoint offline: no real-env return is used
    (with --validate, the picks are set against the real returns the runs logged)."""

    runs: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUNS_DIR")]
    """Folder searched (recursively) for model runs and MOPO runs."""
    dataset: str | None = None
    """Only the runs on this dataset (its file name without .hdf5, e.g. hopper-medium-n1000000-s0, or its
    path); default: every dataset, each ranked on its own."""
    estimator: str = "pessimistic"
    """Offline estimator ranking the checkpoints: own-model (return in the agent's own model),
    own-model-penalized, critic (its min-Q on dataset states), cross-model (mean return in the models it was
    not trained on), pessimistic (mean - std of its returns over all those models), worst-model, or fqe
    (fitted Q evaluation on the dataset; see --fqe). The cross-model three need agents trained with
    --eval-model / --cross-eval, or kept actors scored in other models by --eval-model here;
    own-model-penalized is the fallback when a run lacks what the estimator needs."""
    metric: str = "LR"  # ombrl.select.MODEL_METRIC (a test keeps them equal; not imported at the CLI's start)
    """Static metric ranking the models: LR, OR, R2, KS, R2(1), KS(1), R2(10) or KS(10) (the paper: LR and
    KS(1) rank agents at rho = 1)."""
    top: int = 5
    """Checkpoints, configurations and models shown per dataset."""
    validate: bool = False
    """Set every estimator's picks (and the baselines last checkpoint and random) against the real returns:
    Spearman and DOPE's regret@1 per dataset, over checkpoints and over configurations of the finished
    runs, and every static metric over the models (--estimator, --metric and --top do not apply: every
    estimator and metric is scored)."""
    out: Path | None = None
    """JSON file for the result (with --validate, default selection.json: regret_at_1 and spearman per
    estimator and dataset)."""
    eval_model: ModelRuns = ()
    """Model runs (e.g. trained after the agents, or another seed of their family) to score every kept
    actor in first (runs trained with --keep-actors; never an actor's own model): from the same starts with
    the same key as its evaluations, appended to each run's cross_eval.jsonl, then used by the cross-model
    estimators beside the returns logged during training."""
    fqe: bool = False
    """First fit FQE (fitted Q evaluation: each policy's Q regressed on the dataset's transitions, no model)
    for every kept actor (runs trained with --keep-actors) that has no FQE value yet, and append its value
    to the run's fqe.jsonl; the fqe estimator ranks by it. The CPU-heavy part: see the README for its cost."""
    fqe_config: FQEConfig = field(default_factory=FQEConfig)
    """FQE's network and fit: the settings --fqe fits with, and whose values the fqe estimator reads (values
    fitted with other settings are kept beside them in fqe.jsonl, never mixed)."""
    progress: bool = True
    """Show a progress bar while scoring kept actors (--eval-model, --fqe)."""

    def run(self) -> None:
        from ombrl.runs.files import write_json
        from ombrl.select import NEEDS, select

        if self.top < 1:
            raise ConfigError(f"--top must be >= 1, got {self.top}")
        res = select(self.runs, self.dataset, self.estimator, self.metric, self.validate, self.eval_model,
                     self.fqe, self.fqe_config, self.progress)
        if res.cross_added is not None:
            console.print(f"scored kept actors in {len(self.eval_model)} model(s): {res.cross_added} new "
                          "return(s)")
        if res.fqe_added is not None:
            console.print(f"fitted FQE for the kept actors: {res.fqe_added} new value(s)")
        if res.validation is not None:
            for ds, v in res.validation.items():
                _print_validation(ds, v)
                for name, sub in v.get("subsets", {}).items():
                    _print_validation(f"{ds}, the runs {name} scored", sub)
            out = self.out or Path("selection.json")
            write_json(out, res.to_json())
            console.print(f"wrote {out}")
            return
        for d in res.datasets:
            name, ds = d.estimator, d.dataset
            if d.lacking:
                console.print(f"[yellow]{ds}: {d.lacking} of {d.candidates} checkpoints have no "
                              f"{self.estimator} estimate[/] ({NEEDS[self.estimator]}); ranking by {name}")
            if d.unfinished:
                console.print(f"{ds}: {d.unfinished} run(s) still training: their checkpoints so far are "
                              "ranked")
            table = Table(title=f"{ds}: checkpoints by {name} (no real return used)")
            for col in ("rank", "run", "updates", name):
                table.add_column(col)
            for i, (c, v) in enumerate(d.checkpoints[: self.top], 1):
                table.add_row(str(i), escape(str(c.run)), str(c.updates), f"{v:.1f}")
            console.print(table)
            ct = Table(title=f"{ds}: configurations by {name} (mean over seeds of each run's best)")
            for col in ("rank", "configuration", "seeds", name):
                ct.add_column(col)
            for i, (label, n_seeds, v) in enumerate(d.configurations[: self.top], 1):
                ct.add_row(str(i), escape(label), str(n_seeds), f"{v:.1f}")
            console.print(ct)
            if not d.models:
                console.print(f"{ds}: no model runs under {self.runs}, so no models are ranked")
                continue
            mt = Table(title=f"{ds}: models by {self.metric}")
            for col in ("rank", "model run", "family", self.metric):
                mt.add_column(col)
            for i, m in enumerate(d.models[: self.top], 1):
                mt.add_row(str(i), escape(str(m.folder)), m.kind,
                           "-" if m.value is None else f"{m.value:.4g}")
            console.print(mt)
        if self.out:
            write_json(self.out, res.to_json())
            console.print(f"wrote {self.out}")


@dataclass
class Mopo:
    """Train a MOPO agent (SAC on uncertainty-penalized model rollouts), evaluated in the real env."""

    model: Path
    """Model run folder written by `ombrl train-model`."""
    mopo: Annotated[MOPOConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=MOPOConfig)
    sac: Annotated[SACConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=SACConfig)
    dataset: Path | None = None
    """Dataset for start states and real data; default: the one the model was trained on."""
    out: Path | None = None
    """Run folder; default runs/mopo/<model run>-h<h>-lam<lambda>-<heuristic>-s<seed>. Rerunning resumes."""
    preset: Literal["none", "paper"] = "none"
    """paper: h, lambda and heuristic of the paper's Table 4 for the model's dataset level and model family;
    --horizon, --penalty and --heuristic given explicitly still win."""
    progress: bool = True
    """Show a progress bar."""
    overwrite: bool = False
    """Replace a run of another configuration in --out (without it, such a folder is refused)."""
    tensorboard: bool = True
    """Write TensorBoard event files into the run folder's tensorboard/ (`tensorboard --logdir runs`)."""
    eval_model: ModelRuns = ()
    """Other model runs (same env) to evaluate the agent in too, at every evaluation: its return in each
    goes to curve.jsonl's cross_model_returns, for `ombrl select`; training is unchanged."""
    keep_actors: bool = False
    """Keep every evaluated actor in the run folder's actors/ (<updates>.msgpack and .json, about 0.3 MB
    each), so that models trained later can score them (`ombrl select --eval-model`)."""
    allow_other_dataset: bool = False
    """Train even when --dataset is not the file the model was trained on (its checksum differs); the
    mismatch is recorded in the run's identity. Without it such a pair is refused."""

    def run(self, command: str | None = None) -> None:
        from ombrl.experiments.stages import run_agent
        from ombrl.mopo.train import diagnose
        from ombrl.runs.files import RESULTS

        res = run_agent(model_run=self.model, mopo=self.mopo, sac=self.sac, out=self.out,
                        dataset=self.dataset, preset=self.preset, overwrite=self.overwrite,
                        progress=self.progress, tensorboard=self.tensorboard, eval_models=self.eval_model,
                        keep_actors=self.keep_actors, allow_other_dataset=self.allow_other_dataset,
                        command=command)
        best, last = res.result.best, res.result.last
        console.print(f"best: return {best.return_mean:.1f} (normalized {best.normalized:.1f}) at "
                      f"{best.updates} updates; last: {last.return_mean:.1f} (normalized "
                      f"{last.normalized:.1f}); results in {RESULTS.path(res.folder)}")
        for line in diagnose(last):
            console.print(f"[yellow]diagnostics of the last agent:[/] {escape(line)}")


@dataclass
class Demo:
    """Run the quick end-to-end pipeline on an embedded default and write a report."""

    out: Path = Path("runs/demo")
    """Folder for the demo's artifacts and report.md."""
    steps: int = 20000
    """Transitions of the random-policy Hopper dataset the demo generates."""
    seed: int = 0
    """Seed of everything the demo does."""
    epochs: int = 15
    """Training epochs of each dynamics model."""
    mopo_updates: int = 2000
    """SAC updates of each demo MOPO agent (evaluated every 1000, and at the end)."""
    sac: Annotated[SACConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=SACConfig)
    overwrite: bool = False
    """Replace the runs in --out made with other settings (without it, rerunning with other settings is
    refused; with the same settings the finished stages are reused)."""

    def run(self, command: str | None = None) -> None:
        from ombrl.experiments.demo import run_demo

        run_demo(self.out, steps=self.steps, seed=self.seed, epochs=self.epochs,
                 mopo_updates=self.mopo_updates, overwrite=self.overwrite, sac=self.sac, command=command)


COMMANDS: dict[str, type | dict[str, type]] = {
    "data": {"info": DataInfo, "make": DataMake, "train-behavior": TrainBehavior,
             "ship-policies": ShipPolicies},
    "train-model": TrainModel,
    "evaluate": Evaluate,
    "mopo": Mopo,
    "compare": Compare,
    "report": Report,
    "select": Select,
    "play": Play,
    "sweep": {"models": SweepModels, "agents": SweepAgents},
    "reproduce": Reproduce,
    "run": Run,
    "demo": Demo,
}


def _usage(prog: str, table: dict) -> str:
    lines = [f"usage: {prog} COMMAND [options]   ({prog} COMMAND --help for each)", "", "commands:"]
    for name, entry in table.items():
        doc = "group: " + ", ".join(entry) if isinstance(entry, dict) else (entry.__doc__ or "").strip()
        lines.append(f"  {name:<14} {doc}")
    return "\n".join(lines)


def _dispatch(argv: list[str], table: dict, prog: str, command: list[str] | None = None) -> None:
    """Run the command `argv` names in `table`; `command`: the whole command line's arguments (recorded in
    the run folders it makes)."""
    command = list(argv) if command is None else command
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage(prog, table))
        if not argv:
            raise SystemExit(2)
        return
    entry = table.get(argv[0])
    if entry is None:
        raise ConfigError(f"unknown command {argv[0]!r}", f"run `{prog} --help` for the list of commands")
    if isinstance(entry, dict):
        return _dispatch(argv[1:], entry, f"{prog} {argv[0]}", command)
    cfg = tyro.cli(entry, args=argv[1:], prog=f"{prog} {argv[0]}", description=entry.__doc__)
    _check_seeds(cfg)
    # the commands that make run folders record this command line in them
    if "command" in inspect.signature(cfg.run).parameters:
        cfg.run(command=shlex.join(["ombrl", *command]))
    else:
        cfg.run()


def _check_seeds(cfg: object, prefix: str = "") -> None:
    """Refuse a negative `--seed` (or `--*-seed`) of a command or of its nested configs, before any work:
    numpy's generators, which split data and draw datasets, accept only seeds >= 0. `prefix`: the nested
    config's part of the flag, as tyro names it (`fqe-config.`)."""
    for f in fields(cfg):
        value, name = getattr(cfg, f.name), prefix + f.name.replace("_", "-")
        if is_dataclass(value) and not isinstance(value, type):
            _check_seeds(value, name + ".")
        elif ((f.name == "seed" or f.name.endswith("_seed")) and isinstance(value, int)
              and not isinstance(value, bool) and value < 0):
            raise ConfigError(f"--{name} must be >= 0 (got {value})", f"give --{name} a non-negative integer")


def _log_to_console() -> None:
    """Show the library's `logging` messages (warnings and info) on stderr, once."""
    import logging

    from rich.logging import RichHandler

    lib = logging.getLogger("ombrl")
    if not any(isinstance(h, RichHandler) for h in lib.handlers):
        lib.addHandler(RichHandler(console=Console(stderr=True), show_time=False, show_path=False))
        lib.setLevel(logging.INFO)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the `ombrl` command."""
    _log_to_console()
    args = sys.argv[1:] if argv is None else list(argv)
    try:
        _dispatch(args, COMMANDS, "ombrl")
    except OmbrlError as e:
        err = Console(stderr=True, soft_wrap=True)  # never break a message (or a path in it) across lines
        err.print(f"[bold red]error:[/] {escape(e.message)}", highlight=False)
        if e.hint:
            err.print(f"  [bold]hint:[/] {escape(e.hint)}", highlight=False)
        raise SystemExit(2) from None
    except KeyboardInterrupt:
        Console(stderr=True).print("interrupted")
        raise SystemExit(130) from None
    except BrokenPipeError:  # output piped into e.g. `head`, which stopped reading
        sys.stderr.close()
        raise SystemExit(0) from None
    except OSError as e:  # the filesystem refused: a path the user gave, permissions, a full disk
        err = Console(stderr=True, soft_wrap=True)
        where = f": {e.filename}" if e.filename else ""
        err.print(f"[bold red]error:[/] {escape(e.strerror or str(e))}{escape(str(where))}", highlight=False)
        err.print("  [bold]hint:[/] check that path (e.g. an --out naming an existing file, a folder you "
                  "cannot write to, or a full disk)", highlight=False)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
