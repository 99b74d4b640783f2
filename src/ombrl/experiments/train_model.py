"""Stage: dataset -> episode-wise split -> (subsample) -> trained dynamics model in a run folder."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from rich.console import Console

from ombrl.data import load_dataset, split_episodes, subsample
from ombrl.data.transitions import Transitions
from ombrl.experiments.runs import read_run_info, write_run_info
from ombrl.models import FittedModel, ModelConfig, TrainConfig, fit

console = Console()


def dataset_split(dataset: Path, env: str | None, val_fraction: float, split_seed: int,
                  drop_nonfinite: bool) -> tuple[Transitions, Transitions, str]:
    """The (train, validation) split a run uses, rebuilt identically from its recorded settings."""
    t, spec = load_dataset(dataset, env, drop_nonfinite)
    train, val = split_episodes(t, val_fraction, split_seed)
    return train, val, spec.name


def train_model(dataset: Path, out: Path, cfg: ModelConfig, tcfg: TrainConfig, env: str | None = None,
                val_fraction: float = 0.1, train_subset: int = 0, drop_nonfinite: bool = False,
                progress: bool = True) -> FittedModel:
    """Train `cfg` on `dataset` into `out`; a rerun with the same folder resumes from its checkpoint."""
    train, val, env_name = dataset_split(dataset, env, val_fraction, tcfg.seed, drop_nonfinite)
    if train_subset:
        train = subsample(train, train_subset, tcfg.seed)
    write_run_info(out, {"stage": "model", "dataset": str(Path(dataset).resolve()), "env": env_name,
                         "val_fraction": val_fraction, "split_seed": tcfg.seed, "train_subset": train_subset,
                         "drop_nonfinite": drop_nonfinite, "n_train": len(train), "n_val": len(val),
                         "model": cfg.to_dict(), "train": asdict(tcfg)})
    console.print(f"training {cfg.kind} on {len(train)} transitions, validating on {len(val)} -> {out}")
    model, hist = fit(cfg, train, val, tcfg, out, progress)
    best = min(hist, key=lambda h: h["val_nll"])
    console.print(f"best epoch {best['epoch']}: validation NLL {best['val_nll']:.4f}; model saved in {out}")
    return model


def load_run_data(run: Path) -> tuple[FittedModel, Transitions, Transitions, str]:
    """A model run's fitted model and its exact (train, validation) split."""
    info = read_run_info(run)
    model = FittedModel.load(run)
    train, val, env = dataset_split(Path(info["dataset"]), info["env"], info["val_fraction"], info["split_seed"],
                                    info["drop_nonfinite"])
    return model, train, val, env
