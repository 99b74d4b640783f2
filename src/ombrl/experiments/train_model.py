"""Stage: dataset -> episode-wise split -> (subsample) -> trained dynamics model in a run folder."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

from rich.console import Console

from ombrl.data import load_dataset, resolve_dataset_path, split_episodes, subsample
from ombrl.data.transitions import Transitions
from ombrl.digest import dataset_checksum, dataset_matches
from ombrl.errors import DatasetError
from ombrl.models import FittedModel, ModelConfig, TrainConfig, fit
from ombrl.models.registry import resolve_config
from ombrl.runs.folder import claim_run, read_run

console = Console()


def dataset_split(dataset: Path, env: str | None, val_fraction: float, split_seed: int,
                  drop_nonfinite: bool) -> tuple[Transitions, Transitions, str]:
    """The (train, validation) split a run uses, rebuilt identically from its recorded settings."""
    t, spec = load_dataset(dataset, env, drop_nonfinite)
    train, val = split_episodes(t, val_fraction, split_seed)
    return train, val, spec.name


def stopping_split(train: Transitions, stop_fraction: float, seed: int) -> tuple[Transitions, Transitions]:
    """(fit, early-stopping) split of the training episodes; the held-out split is never used to stop."""
    return split_episodes(train, stop_fraction, seed)


@dataclass(frozen=True)
class TrainedModel:
    """What `train_model` returns: the best epoch's model and the per-epoch log (metrics.jsonl's rows)."""

    model: FittedModel
    """The model of the lowest early-stopping NLL (the one saved)."""
    history: tuple[dict, ...]
    """Per epoch: {epoch, train_nll, val_nll, lr}."""

    @property
    def best(self) -> dict:
        """The epoch of the lowest early-stopping NLL."""
        return min(self.history, key=lambda h: h["val_nll"])


def train_model(*, dataset: Path, out: Path, arch: ModelConfig, train: TrainConfig, env: str | None = None,
                val_fraction: float = 0.1, train_subset: int = 0, drop_nonfinite: bool = False,
                progress: bool = True, split_seed: int = 0, stop_fraction: float = 0.1,
                overwrite: bool = False, on_epoch: Callable[[dict], None] | None = None,
                command: str | None = None) -> TrainedModel:
    """Train `arch` with `train` on `dataset` into `out`; a rerun with the same folder resumes from its
    checkpoint.

    The dataset's episodes are split by `split_seed` (the same for every model of a dataset) into training
    and a held-out `val_fraction` that only the static metrics see; early stopping uses `stop_fraction` of the
    training episodes (split by the training seed), as rl_simulator does. `train_subset` then subsamples the
    rest for fitting (the paper's HPO: 50K training points). A folder holding a run of another configuration
    or dataset is refused unless `overwrite`. `on_epoch` gets each epoch's {epoch, train_nll, val_nll}.
    `command` (the command line that started the run) is recorded in a new run's run.json."""
    resolved = resolve_config(arch)  # an unknown family or a bad field fails before the dataset loads
    dataset = resolve_dataset_path(dataset)  # a Minari id names its folder
    rows, val, env_name = dataset_split(dataset, env, val_fraction, split_seed, drop_nonfinite)
    fit_part, stop = stopping_split(rows, stop_fraction, train.seed)
    if train_subset:
        fit_part = subsample(fit_part, train_subset, train.seed)
    tdict = asdict(train)
    identity = {"dataset_sha256": dataset_checksum(dataset), "env": env_name, "val_fraction": val_fraction,
                "split_seed": split_seed, "stop_fraction": stop_fraction, "train_subset": train_subset,
                "drop_nonfinite": drop_nonfinite, "model": resolved.to_dict(),
                "train": train.identity()}
    claim_run(out, "model", identity, overwrite, info={
        "dataset": str(Path(dataset).resolve()), "env": env_name, "val_fraction": val_fraction,
        "split_seed": split_seed, "stop_fraction": stop_fraction, "train_subset": train_subset,
        "drop_nonfinite": drop_nonfinite, "n_train": len(fit_part), "n_stop": len(stop), "n_val": len(val),
        "model": arch.to_dict(), "train": tdict}, command=command)
    console.print(f"training {arch.kind} on {len(fit_part)} transitions, early stopping on {len(stop)}, "
                  f"{len(val)} held out for evaluation -> {out}")
    model, hist = fit(arch, fit_part, stop, train, out, progress, on_epoch)
    res = TrainedModel(model, tuple(hist))
    best = res.best
    console.print(f"best epoch {best['epoch']}: early-stopping NLL {best['val_nll']:.4f}; model saved in "
                  f"{out}")
    return res


def load_run_data(run: Path) -> tuple[FittedModel, Transitions, Transitions, str]:
    """A model run's fitted model and its exact (train, validation) split."""
    info = read_run(run)
    recorded = info.get("identity", {}).get("dataset_sha256")
    path = Path(info["dataset"])
    if recorded and path.exists() and not dataset_matches(recorded, path):
        raise DatasetError(f"{path} is no longer the dataset the model run {run} was trained on (it recorded "
                           f"sha256 {recorded}, the file is {dataset_checksum(path)}): its held-out split "
                           "would come from other data",
                           "put the model's file back at that path, or regenerate it with `ombrl data make` "
                           "on a machine that reproduces it (it says so)")
    model = FittedModel.load(run)
    train, val, env = dataset_split(Path(info["dataset"]), info["env"], info["val_fraction"],
                                    info["split_seed"], info["drop_nonfinite"])
    return model, train, val, env
