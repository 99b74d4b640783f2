"""Stage: a model run -> static metrics on its validation split -> static_metrics.json, figures, table."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from ombrl.digest import file_checksum
from ombrl.envs import get_env_spec
from ombrl.errors import ConfigError, DatasetError
from ombrl.experiments.train_model import load_run_data
from ombrl.metrics import long_horizon_metrics, static_metrics
from ombrl.metrics.long_horizon import start_points
from ombrl.models import FittedModel, Mixture
from ombrl.report.figures import plot_long_horizon, plot_per_dim, plot_pit_histograms
from ombrl.report.static_table import print_static_table
from ombrl.runs.files import FIGURES as FIGURE_DIR
from ombrl.runs.files import MODEL_PARAMS, STATIC, read_static, write_record
from ombrl.runs.folder import differing_fields, read_run


def predict_chunked(model: FittedModel, t, chunk: int = 20000, target: str = "next") -> Mixture:
    """The model's per-dim mixtures of `target` on all rows of `t`, in chunks to bound memory."""
    parts = [model.predict(t.obs[i:i + chunk], t.actions[i:i + chunk], t.next_obs[i:i + chunk],
                           t.rewards[i:i + chunk], target) for i in range(0, len(t), chunk)]
    return Mixture(*(np.concatenate([np.asarray(getattr(p, f)) for p in parts]) for f in Mixture._fields))


TARGET_NAMES = {"next": "next state s' and reward r (the paper's)",
                "delta": "state change s' - s and reward r"}


PIT_BINS = 20
FIGURES = ("per_dim_metrics.png", "pit_histograms.png", "long_horizon.png")
"""The figures an evaluation draws into its run's figures/ folder."""


def pit_histogram(pit: np.ndarray) -> dict:
    """Counts of the PIT values [N, d] in PIT_BINS equal bins of [0, 1], per dim: the PIT histograms' data,
    kept so a report can judge calibration from static_metrics.json alone."""
    return {"bins": PIT_BINS, "counts": [np.histogram(pit[:, j], bins=PIT_BINS, range=(0.0, 1.0))[0].tolist()
                                         for j in range(pit.shape[1])]}


def check_scoring(max_horizon: int, n_samples: int, n_starts: int) -> None:
    """ConfigError on long-horizon scoring settings no evaluation can run with."""
    if max_horizon < 1 or n_samples < 1 or n_starts < 2:
        raise ConfigError(f"--max-horizon and --n-samples must be >= 1, --n-starts >= 2 (got {max_horizon}, "
                          f"{n_samples}, {n_starts})", "e.g. --max-horizon 10 --n-samples 50 --n-starts 100")


def evaluate_run(run: Path, max_horizon: int = 20, n_samples: int = 100, n_starts: int = 200, seed: int = 0,
                 *, figures: bool = True, target: str = "next", overwrite: bool = False,
                 show: bool = True) -> dict:
    """All static metrics of the model in `run` on its held-out split; writes run/static_metrics.json.

    `target` "next" scores (s', r), as the paper does, whatever the model predicts internally; "delta" scores
    (s' - s, r). The long-horizon metrics always score the absolute state. An evaluation with the same
    settings already in `run` is returned as it is; one with other settings is refused unless `overwrite`.
    `show` prints the tables."""
    if target not in TARGET_NAMES:
        raise ConfigError(f"unknown target {target!r}", "use --target next (the paper's) or --target delta")
    check_scoring(max_horizon, n_samples, n_starts)
    identity = {"model_identity": read_run(run).get("identity_hash"), "max_horizon": max_horizon,
                "n_samples": n_samples, "n_starts": n_starts, "seed": seed, "target": target}
    weights = MODEL_PARAMS.path(run)
    checksum = file_checksum(weights) if weights.is_file() else None
    old = read_static(run) if not overwrite else None
    if old is not None:
        # reused only when it scored these very weights (a run extended since, e.g. to more epochs of a
        # schedule its identity leaves out, has new ones; records from before the checksum are taken as
        # they are) and holds what this call asks for (figures drawn)
        same_model = old.get("model_sha256", checksum) == checksum
        drawn = not figures or all((FIGURE_DIR.path(run) / f).is_file() for f in FIGURES)
        if old.get("identity") == identity and "pit_histogram" in old and same_model and drawn:
            if show:
                print_static_table(old)
            return old
        diff = differing_fields(old.get("identity", {}), identity)
        if diff:  # none: evaluated before PIT histograms were kept, so the same evaluation is redone
            raise ConfigError(f"{run} was already evaluated with other settings. Differing: "
                              + "; ".join(diff), f"pass --overwrite to replace {STATIC.name}")
    model, _, val, env = load_run_data(run)
    names = list(get_env_spec(env).target_names)
    if model.net.out_dim != len(names):
        names = [f"y{j}" for j in range(model.net.out_dim)]
    y = np.asarray(model.targets(val.obs, val.next_obs, val.rewards, target))
    one_step = static_metrics(y, predict_chunked(model, val, target=target))
    pit = one_step.pop("pit")
    if len(start_points(val, max_horizon, 2, seed)) < 2:
        raise ConfigError(f"{run}: fewer than 2 held-out episodes continue for {max_horizon} steps, so the "
                          f"{max_horizon}-step metrics have no start points",
                          "pass a smaller --max-horizon (or give the model more held-out data)")
    long = long_horizon_metrics(model, val, jax.random.PRNGKey(seed), max_horizon, n_samples, n_starts, seed)
    result = {"run": str(run), "model": model.config.kind, "env": env, "n_val": len(val), "dims": names,
              "target": target, "target_description": TARGET_NAMES[target], "identity": identity, **one_step,
              "pit_histogram": pit_histogram(pit), "long_horizon": long,
              **({"model_sha256": checksum} if checksum else {})}
    write_record(run, STATIC, result)
    if figures:
        fig_dir = FIGURE_DIR.path(run)
        fig_dir.mkdir(exist_ok=True)
        per_dim, pits, long_png = FIGURES
        plot_per_dim(result, fig_dir / per_dim)
        plot_pit_histograms(pit, names, result["per_dim"]["KS"], fig_dir / pits)
        plot_long_horizon({run.name: long}, fig_dir / long_png)
    if show:
        print_static_table(result)
    return result


def load_metrics(run: Path) -> dict:
    """The static metrics of the model run in `run`; refused, with the command that makes them, when it has
    none."""
    res = read_static(run)
    if res is None:
        raise DatasetError(f"{run} has no {STATIC.name} (or a damaged one)",
                           f"run `ombrl evaluate --model {run}` first")
    return res
