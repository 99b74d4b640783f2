import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ombrl.data import load_dataset
from ombrl.models import FittedModel
from ombrl.runs import read_run

run = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/learning-check/darmdn")
info = read_run(run)
model = FittedModel.load(run)
data, spec = load_dataset(Path(info["dataset"]), info["env"], False)
rng = np.random.default_rng(0)
idx = rng.choice(len(data), 20000, replace=False)
obs, act = data.obs[idx], data.actions[idx]


def stats(name, o, a):
    _, _, u = model.sample(jax.random.PRNGKey(0), o, a, "std")
    u = np.asarray(u)
    print(
        f"{name:28s} u mean {u.mean():.3f} median {np.median(u):.3f} p90 {np.quantile(u, 0.9):.3f} p99 {np.quantile(u, 0.99):.3f} max {u.max():.2f}"  # noqa: E501
    )
    return u


stats("data (s,a)", obs, act)
stats("data s, uniform a", obs, rng.uniform(-1, 1, act.shape).astype(np.float32))
stats("data s, saturated +-1 a", obs, np.sign(rng.uniform(-1, 1, act.shape)).astype(np.float32))
# normalized-unit u for comparison: divide each dim's std by the target std
print("target std (y_norm):", np.round(np.asarray(model.y_norm.std), 3))
ys = np.asarray(model.y_norm.std)


def stats_norm(name, o, a):
    x = model._check(o, a)
    y, m, s = model.net.sample(
        model.variables, jax.random.PRNGKey(0), (x - model.x_norm.mean) / model.x_norm.std
    )
    u = np.asarray(jnp.linalg.norm(s[0], axis=-1))
    per_dim = np.asarray(jnp.median(s[0], axis=0))
    print(
        f"{name:28s} NORMALIZED u mean {u.mean():.3f} median {np.median(u):.3f} p90 {np.quantile(u, 0.9):.3f} p99 {np.quantile(u, 0.99):.3f}"  # noqa: E501
    )
    print("   per-dim median std (normalized):", np.round(per_dim, 3))


stats_norm("data (s,a)", obs, act)
stats_norm("data s, uniform a", obs, rng.uniform(-1, 1, act.shape).astype(np.float32))
stats_norm("data s, saturated a", obs, np.sign(rng.uniform(-1, 1, act.shape)).astype(np.float32))
