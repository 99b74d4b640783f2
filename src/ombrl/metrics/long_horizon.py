"""Long-horizon metrics R2(L), KS(L): model rollouts driven by the true actions of held-out traces."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from ombrl.data.transitions import Transitions
from ombrl.metrics.static import ks_per_dim, r2_per_dim
from ombrl.models.fitted import FittedModel


def start_points(t: Transitions, horizon: int, n_starts: int, seed: int) -> np.ndarray:
    """Row indices i whose episode continues for at least `horizon` more transitions (seeded choice)."""
    ids = t.episode_ids
    ok = np.zeros(len(t), dtype=bool)
    ok[: len(t) - horizon + 1] = ids[: len(t) - horizon + 1] == ids[horizon - 1:]
    rows = np.flatnonzero(ok)
    if len(rows) > n_starts:
        rows = np.sort(np.random.default_rng(seed).choice(rows, n_starts, replace=False))
    return rows


@partial(jax.jit, static_argnums=0)
def _rollouts(n_samples: int, model: FittedModel, key, s0, actions):
    """n sampled trajectories per start: s0 [P, ds], actions [P, L, da] -> targets [L, n, P, ds + 1].

    The target at step L is (s_{t+L}, r_{t+L-1}): the absolute state, since deltas only exist per step.
    """
    P = s0.shape[0]
    s = jnp.tile(s0, (n_samples, 1))  # [n*P, ds]
    acts = jnp.tile(jnp.swapaxes(actions, 0, 1), (1, n_samples, 1))  # [L, n*P, da]

    def step(s, inputs):
        a, k = inputs
        s_next, reward, _ = model.sample(k, s, a)
        out = jnp.concatenate([s_next, reward[:, None]], 1)
        return s_next, out.reshape(n_samples, P, -1)

    keys = jax.random.split(key, acts.shape[0])
    _, outs = jax.lax.scan(step, s, (acts, keys))
    return outs


def long_horizon_metrics(model: FittedModel, t: Transitions, key, max_horizon: int = 20, n_samples: int = 100,
                         n_starts: int = 200, seed: int = 0) -> dict:
    """R2(L) and KS(L), L = 1..max_horizon, averaged over start points and dims (also per dim)."""
    rows = start_points(t, max_horizon, n_starts, seed)
    if len(rows) < 2:
        raise ValueError(f"fewer than 2 start points with {max_horizon} steps left in their episode")
    steps = rows[:, None] + np.arange(max_horizon)[None, :]  # [P, L]
    truth = np.concatenate([t.next_obs[steps], t.rewards[steps][..., None]], -1)  # [P, L, d]
    samples = np.asarray(_rollouts(n_samples, model, key, jnp.asarray(t.obs[rows]),
                                   jnp.asarray(t.actions[steps])))  # [L, n, P, d]
    r2, ks = [], []
    for L in range(max_horizon):
        y = truth[:, L]
        r2.append(r2_per_dim(y, samples[L].mean(axis=0)))
        ks.append(ks_per_dim(np.mean(samples[L] <= y[None], axis=0)))
    r2, ks = np.array(r2), np.array(ks)  # [L, d]
    return {"L": list(range(1, max_horizon + 1)), "R2": r2.mean(1).tolist(), "KS": ks.mean(1).tolist(),
            "R2_per_dim": r2.tolist(), "KS_per_dim": ks.tolist(), "n_starts": int(len(rows)),
            "n_samples": n_samples}
