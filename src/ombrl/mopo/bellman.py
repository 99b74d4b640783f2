"""MOBILE's Bellman-inconsistency penalty: how much the target value of a model transition varies over the
next states the model could have drawn.

For a row (s, a), draw `n` next states s' from each member's own distribution, act a' ~ pi(s') with the
current policy and take the target critics' min Q(s', a'). An ensemble's penalty is the standard deviation
across its members of their mean over the draws (MOBILE's; OfflineRL-Kit `compute_lcb`); a single model's
(DMDN, DARMDN) is the standard deviation across the draws from its own predicted distribution, which tests
whether one calibrated model is uncertainty enough. Both use the unbiased estimate (torch.std's).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ombrl.agents.sac import SAC
from ombrl.models.fitted import FittedModel


def inconsistency(q: jnp.ndarray) -> jnp.ndarray:
    """q [n draws, M members, B] target values -> [B] penalty (see the module docstring)."""
    if q.shape[1] > 1:
        return jnp.std(jnp.mean(q, axis=0), axis=0, ddof=1)
    return jnp.std(q[:, 0], axis=0, ddof=1)


def bellman_penalty(sac: SAC, actor, target_critic, model: FittedModel, key, obs, actions,
                    n_samples: int) -> jnp.ndarray:
    """[B] penalty of the rows obs [B, ds], actions [B, da] (traced inside the MOPO round)."""
    k_model, k_act = jax.random.split(key)
    nxt = model.sample_members(k_model, obs, actions, n_samples)  # [n, M, B, ds]
    flat = nxt.reshape(-1, nxt.shape[-1])
    a, _ = sac.sample_action(actor, flat, k_act)
    q = jnp.min(sac.q_values(target_critic, flat, a), axis=0).reshape(nxt.shape[:3])
    return inconsistency(q)
