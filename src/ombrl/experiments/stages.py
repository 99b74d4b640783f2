"""The stage API: one keyword-only function per stage that trains something, typed configs in, a typed
result out. The CLI, the sweeps' trials, `reproduce` and the demo all call these, so "load the model run ->
load its dataset -> event log -> train -> close" is written once.

Presets resolve through unset fields in the configs (0 in `ModelConfig`'s lr/hidden/n_layers, None in
`MOPOConfig`'s horizon/penalty/heuristic): a preset fills only what the caller left unset, so an explicit
value, whatever flag spelled it, always wins.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

from rich.console import Console

from ombrl.agents.sac import SACConfig
from ombrl.data import load_dataset, resolve_dataset_path
from ombrl.digest import dataset_checksum, dataset_matches
from ombrl.envs import get_env_spec
from ombrl.errors import ConfigError, DatasetError
from ombrl.experiments.presets import paper_setting
from ombrl.experiments.train_model import train_model
from ombrl.models import FittedModel, ModelConfig, TrainConfig
from ombrl.models.registry import resolve_config
from ombrl.mopo.train import MOPOConfig, train_mopo
from ombrl.report.figures import write_agent_figures
from ombrl.runs.folder import agent_inputs, read_run
from ombrl.runs.records import AgentResult
from ombrl.tblog import EventLog

console = Console()
Preset = Literal["none", "paper"]


@dataclass(frozen=True)
class DataSplit:
    """How a model run splits its dataset (recorded in run.json, rebuilt identically by later stages)."""

    val_fraction: float = 0.1
    """Share of transitions held out, as whole episodes, for the static metrics only."""
    split_seed: int = 0
    """Seed of the held-out split (the same for every model of a dataset)."""
    stop_fraction: float = 0.1
    """Share of the training episodes used for early stopping (split by the training seed)."""
    train_subset: int = 0
    """Fit on a random subset of this many training transitions; 0 = all."""
    drop_nonfinite: bool = False
    """Drop the dataset's episodes with a NaN/inf row instead of refusing the dataset."""

    def __post_init__(self) -> None:
        for name, value in (("val_fraction", self.val_fraction), ("stop_fraction", self.stop_fraction)):
            if not 0.0 < value < 1.0:  # also NaN
                raise ConfigError(f"--{name.replace('_', '-')} must be in (0, 1), got {value}",
                                  f"DataSplit.{name}: a share of the episodes, e.g. 0.1")
        if self.split_seed < 0:  # numpy's generator, which splits the episodes, accepts only seeds >= 0
            raise ConfigError(f"--split-seed must be >= 0, got {self.split_seed}",
                              "DataSplit.split_seed: a non-negative integer, e.g. 0")
        if self.train_subset < 0:
            raise ConfigError(f"--train-subset must be >= 0 (0 = all), got {self.train_subset}",
                              "DataSplit.train_subset: training transitions to fit on, e.g. 50000")


@dataclass(frozen=True)
class ModelRunResult:
    """What `run_model` produced."""

    folder: Path
    """The run folder (model.msgpack, model.json, run.json, metrics.jsonl)."""
    model: FittedModel
    """The best epoch's model."""
    config: ModelConfig
    """The resolved architecture it was trained with (preset and family defaults applied)."""
    best_epoch: int
    """Epoch of the lowest early-stopping NLL."""
    stop_nll: float
    """That NLL (per sample, standardized units)."""
    epochs: int
    """Epochs trained."""


@dataclass(frozen=True)
class AgentRunResult:
    """What `run_agent` produced."""

    folder: Path
    """The run folder (results.json, curve.jsonl, rounds.jsonl, best/last actors)."""
    mopo: MOPOConfig
    """The resolved MOPO configuration (preset and defaults applied)."""
    result: AgentResult
    """What training produced: the best and last evaluation points, the updates, the curve and rounds."""


def resolve_model_preset(arch: ModelConfig, preset: Preset, dataset: Path, env: str | None,
                         drop_nonfinite: bool = False) -> ModelConfig:
    """`arch` with the preset's Table 4 values in the fields it leaves at 0 (lr, hidden, n_layers)."""
    if preset == "none":
        return arch
    env_name = get_env_spec(env).name if env else load_dataset(dataset, drop_nonfinite=drop_nonfinite)[1].name
    p = paper_setting(Path(dataset).name, arch.kind, env_name)
    return replace(arch, lr=arch.lr or p.lr, hidden=arch.hidden or p.hidden,
                   n_layers=arch.n_layers or p.n_layers)


def default_model_folder(dataset: Path, kind: str, seed: int) -> Path:
    """runs/models/<dataset>-<model>-s<seed>."""
    return Path("runs/models") / f"{Path(dataset).name.removesuffix('.hdf5')}-{kind}-s{seed}"


def run_model(*, dataset: Path, arch: ModelConfig, train: TrainConfig, out: Path | None = None,
              split: DataSplit = DataSplit(), env: str | None = None, preset: Preset = "none",
              overwrite: bool = False, progress: bool = True, tensorboard: bool = True,
              command: str | None = None) -> ModelRunResult:
    """Train (or resume) a dynamics model run of `arch` on `dataset` into `out`; a new run records
    `command`, the command line that started it."""
    resolve_config(arch)  # an unknown family or a bad field fails before any data is read
    arch = resolve_model_preset(arch, preset, dataset, env, split.drop_nonfinite)
    if preset != "none":
        console.print(f"{preset} preset for {Path(dataset).name}: lr {arch.lr:g}, {arch.hidden} units, "
                      f"{arch.n_layers} layers")
    out = out or default_model_folder(dataset, arch.kind, train.seed)
    tb = EventLog(out, tensorboard)
    try:
        res = train_model(dataset=dataset, out=out, arch=arch, train=train, env=env,
                          val_fraction=split.val_fraction, train_subset=split.train_subset,
                          drop_nonfinite=split.drop_nonfinite, progress=progress, split_seed=split.split_seed,
                          stop_fraction=split.stop_fraction, overwrite=overwrite,
                          on_epoch=tb.hook("epoch", "model"), command=command)
    finally:
        tb.close()
    return ModelRunResult(out, res.model, resolve_config(arch), res.best["epoch"], res.best["val_nll"],
                          len(res.history))


def resolve_agent_preset(mopo: MOPOConfig, preset: Preset, dataset: Path, kind: str, env: str) -> MOPOConfig:
    """`mopo` with the preset's Table 4 row (for the model's dataset level and family `kind`) in its unset
    fields, then the built-in defaults."""
    if preset == "none":
        return mopo.resolved()
    p = paper_setting(Path(dataset).name, kind, env)
    return mopo.resolved(horizon=p.horizon, penalty=p.penalty, heuristic=p.heuristic)


def default_agent_folder(model_run: Path, mopo: MOPOConfig) -> Path:
    """runs/mopo/<model run>-h<h>-lam<lambda>-<heuristic>-s<seed> (of a resolved config)."""
    m = mopo
    return Path("runs/mopo") / f"{Path(model_run).name}-h{m.horizon}-lam{m.penalty:g}-{m.heuristic}-s{m.seed}"


def eval_model_runs(folders: tuple[Path, ...]) -> dict[str, tuple[Path, dict]]:
    """{folder name: (folder, run.json)} of `--eval-model` folders: each must be a model run, and their
    folder names (which name them in curve.jsonl and cross_eval.jsonl) distinct."""
    out: dict[str, tuple[Path, dict]] = {}
    for folder in map(Path, folders):
        info = read_run(folder)
        if info.get("stage") != "model":
            raise ConfigError(f"--eval-model {folder} is not a model run (its run.json says stage "
                              f"{info.get('stage')!r})", "pass folders written by `ombrl train-model`")
        if folder.name in out:
            raise ConfigError(f"two --eval-model folders are named {folder.name!r}",
                              "their folder names name them in curve.jsonl: rename one")
        out[folder.name] = (folder, info)
    return out


def recorded_dataset(info: dict) -> str | None:
    """The dataset checksum a run recorded: a model run's identity.dataset_sha256, an agent run's
    identity.inputs.dataset_sha256 (None for runs that recorded none)."""
    ident = info.get("identity") if isinstance(info.get("identity"), dict) else {}
    inputs = ident.get("inputs") if isinstance(ident.get("inputs"), dict) else {}
    return ident.get("dataset_sha256") or inputs.get("dataset_sha256")


def check_model_dataset(run: Path, info: dict, data_path: Path, allow_other: bool = False,
                        flag: str = "--dataset") -> dict | None:
    """Refuse to pair the model run `run` (its run.json `info`) with a dataset file other than the one it was
    trained on, which would mix two datasets silently (start states and real rows from one, a model of
    another). With `allow_other` the pair is allowed and returned as {model's checksum, file's checksum},
    for the caller to record in its run's identity; None when the two match."""
    recorded = recorded_dataset(info)
    if recorded is None or dataset_matches(recorded, data_path):
        return None
    loaded = dataset_checksum(data_path)
    if allow_other:
        console.print(f"[yellow]{run} was trained on dataset sha256 {recorded[:16]}..., {data_path} is "
                      f"{loaded[:16]}...: going on, as --allow-other-dataset asks (recorded in the run)[/]")
        return {"model_dataset_sha256": recorded, "dataset_sha256": loaded}
    raise DatasetError(
        f"the model run {run} was trained on dataset sha256 {recorded}, but {data_path} holds "
        f"sha256 {loaded}: another dataset (regenerated on a machine whose CPU gives other data, or another "
        "file of that name)",
        f"pass {flag} with the file the model was trained on (its run.json names it), regenerate it "
        "with `ombrl data make` on a machine that reproduces it (it says so), or retrain the model on this "
        "file" + ("; --allow-other-dataset goes on anyway and records the mismatch" if flag else ""))


def load_eval_models(folders: tuple[Path, ...], env: str, model_run: Path, data_path: Path | None = None
                     ) -> dict[str, tuple[str | None, FittedModel]]:
    """{folder name: (identity hash, model)} of the model runs in `folders` (`eval_model_runs`); each must
    also model `env`, be another run than `model_run` and, given `data_path` (the agent's dataset), be
    trained on that dataset."""
    out: dict[str, tuple[str | None, FittedModel]] = {}
    for name, (folder, info) in eval_model_runs(folders).items():
        if info.get("env") != env:
            raise ConfigError(f"--eval-model {folder} models {info.get('env')!r}, the agent's model {env!r}",
                              "pass model runs of the same environment")
        if folder.resolve() == Path(model_run).resolve():
            raise ConfigError(f"--eval-model {folder} is the model the agent is trained on",
                              "pass other model runs (its own model's return is always recorded)")
        if data_path is not None:
            check_model_dataset(folder, info, data_path, flag="")
        out[name] = (info.get("identity_hash"), FittedModel.load(folder))
    return out


def run_agent(*, model_run: Path, mopo: MOPOConfig, sac: SACConfig, out: Path | None = None,
              dataset: Path | None = None, preset: Preset = "none", overwrite: bool = False,
              progress: bool = True, tensorboard: bool = True, figures: bool = True,
              title: str | None = None, eval_models: tuple[Path, ...] = (),
              keep_actors: bool = False, allow_other_dataset: bool = False,
              command: str | None = None) -> AgentRunResult:
    """Train (or resume) a MOPO agent on the model in `model_run` into `out`.

    `dataset` supplies start states and real data (default: the one the model was trained on). With
    `figures`, the run's curve and diagnostics figures are drawn (titled `title`). Each evaluation also
    records the policy's return in the models of `eval_models` (model run folders of the same env, named by
    their folder names), which the agent is not trained on; with `keep_actors` every evaluated actor is kept
    in the run's actors/ folder. A dataset other than the model's is refused unless `allow_other_dataset`,
    which records the mismatch in the run's identity. A new run records `command`, the command line that
    started it."""
    info = read_run(model_run)
    model = FittedModel.load(model_run)
    data_path = resolve_dataset_path(dataset) if dataset else Path(info["dataset"])
    mismatch = check_model_dataset(model_run, info, data_path, allow_other_dataset)
    others = load_eval_models(eval_models, info["env"], model_run, data_path)
    data, spec = load_dataset(data_path, info["env"], info["drop_nonfinite"])
    m = resolve_agent_preset(mopo, preset, Path(info["dataset"]), model.config.kind, info["env"])
    if preset != "none":
        console.print(f"{preset} preset: h {m.horizon}, lambda {m.penalty:g}, heuristic {m.heuristic}")
    out = out or default_agent_folder(model_run, m)
    console.print(f"MOPO with {model.config.kind} on {len(data)} transitions -> {out}")
    inputs = agent_inputs(model_run, data_path)
    if mismatch:  # only then: the identities of runs on their model's own dataset stay as they were
        inputs["other_dataset"] = mismatch
    if others:  # only then: the identities of runs without them stay as they were
        inputs["eval_models"] = {name: ident for name, (ident, _) in others.items()}
    res = train_mopo(model, data, spec, out, m, sac, progress=progress, inputs=inputs, overwrite=overwrite,
                     tensorboard=tensorboard, eval_models={name: mod for name, (_, mod) in others.items()},
                     keep_actors=keep_actors, command=command)
    if figures:
        write_agent_figures(out, res, title or f"MOPO {model.config.kind}, h={m.horizon}, "
                                               f"lambda={m.penalty:g}, {m.heuristic}, seed {m.seed}")
    return AgentRunResult(out, m, res)
