"""Stage: a model run -> static metrics on its validation split -> static_metrics.json, figures, table."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

from ombrl.envs import get_env_spec
from ombrl.experiments.figures import plot_long_horizon, plot_per_dim, plot_pit_histograms
from ombrl.experiments.tables import print_static_table
from ombrl.experiments.train_model import load_run_data
from ombrl.metrics import long_horizon_metrics, static_metrics
from ombrl.models import FittedModel, Mixture

METRICS_FILE = "static_metrics.json"


def predict_chunked(model: FittedModel, t, chunk: int = 20000) -> Mixture:
    """The model's per-dim mixtures on all rows of `t`, in chunks to bound memory."""
    parts = [model.predict(t.obs[i:i + chunk], t.actions[i:i + chunk], t.next_obs[i:i + chunk],
                           t.rewards[i:i + chunk]) for i in range(0, len(t), chunk)]
    return Mixture(*(np.concatenate([np.asarray(getattr(p, f)) for p in parts]) for f in Mixture._fields))


def evaluate_run(run: Path, max_horizon: int = 20, n_samples: int = 100, n_starts: int = 200, seed: int = 0,
                 figures: bool = True) -> dict:
    """All static metrics of the model in `run` on its validation split; writes run/static_metrics.json."""
    model, _, val, env = load_run_data(run)
    names = list(get_env_spec(env).target_names)
    if model.net.out_dim != len(names):
        names = [f"y{j}" for j in range(model.net.out_dim)]
    y = np.asarray(model.targets(val.obs, val.next_obs, val.rewards))
    one_step = static_metrics(y, predict_chunked(model, val))
    pit = one_step.pop("pit")
    long = long_horizon_metrics(model, val, jax.random.PRNGKey(seed), max_horizon, n_samples, n_starts, seed)
    result = {"run": str(run), "model": model.config.kind, "env": env, "n_val": len(val), "dims": names,
              **one_step, "long_horizon": long}
    (run / METRICS_FILE).write_text(json.dumps(result, indent=2))
    if figures:
        fig_dir = run / "figures"
        fig_dir.mkdir(exist_ok=True)
        plot_per_dim(result, fig_dir / "per_dim_metrics.png")
        plot_pit_histograms(pit, names, result["per_dim"]["KS"], fig_dir / "pit_histograms.png")
        plot_long_horizon({run.name: long}, fig_dir / "long_horizon.png")
    print_static_table(result)
    return result


def load_metrics(run: Path) -> dict:
    path = Path(run) / METRICS_FILE
    if not path.is_file():
        from ombrl.errors import DatasetError

        raise DatasetError(f"{run} has no {METRICS_FILE}", f"run `ombrl evaluate --model {run}` first")
    return json.loads(path.read_text())
