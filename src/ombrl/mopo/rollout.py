"""Penalized model MDP rollouts (jitted) and the device-side model-rollout buffer."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ombrl.agents.sac import SAC, Batch
from ombrl.models.fitted import FittedModel


class ModelBuffer(NamedTuple):
    """FIFO ring of model transitions on the device. Arrays have a leading [capacity] axis."""

    obs: jnp.ndarray
    actions: jnp.ndarray
    rewards: jnp.ndarray
    next_obs: jnp.ndarray
    dones: jnp.ndarray
    ptr: jnp.ndarray
    size: jnp.ndarray

    @staticmethod
    def empty(capacity: int, obs_dim: int, action_dim: int) -> "ModelBuffer":
        def zeros(*shape: int) -> jnp.ndarray:
            return jnp.zeros((capacity,) + shape, jnp.float32)

        return ModelBuffer(zeros(obs_dim), zeros(action_dim), zeros(), zeros(obs_dim), zeros(),
                           jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))

    @staticmethod
    def nbytes(capacity: int, obs_dim: int, action_dim: int) -> int:
        """Bytes of a buffer of `capacity` float32 transitions."""
        return 4 * capacity * (2 * obs_dim + action_dim + 2)

    def insert(self, t: Batch, valid: jnp.ndarray) -> "ModelBuffer":
        """Append the rows of `t` where `valid` (others are dropped), overwriting the oldest rows.

        When more valid rows come than the buffer holds, exactly the newest `capacity` of them are kept; every
        kept row gets its own slot (a scatter to repeated indices has no defined order on GPUs)."""
        cap = self.rewards.shape[0]
        pos = jnp.cumsum(valid) - 1  # rank of each valid row among the valid rows
        n = jnp.sum(valid).astype(jnp.int32)
        skip = jnp.maximum(n - cap, 0)  # the oldest valid rows that would be overwritten in this same insert
        keep = valid & (pos >= skip)
        idx = jnp.where(keep, (self.ptr + pos - skip) % cap, cap)  # index `cap` is out of range: dropped

        def put(buf: jnp.ndarray, x: jnp.ndarray) -> jnp.ndarray:
            return buf.at[idx].set(x, mode="drop")

        return ModelBuffer(put(self.obs, t.obs), put(self.actions, t.actions), put(self.rewards, t.rewards),
                           put(self.next_obs, t.next_obs), put(self.dones, t.dones),
                           (self.ptr + n - skip) % cap, jnp.minimum(self.size + n, cap))

    def sample(self, key, n: int) -> Batch:
        idx = jax.random.randint(key, (n,), 0, jnp.maximum(self.size, 1))
        return Batch(self.obs[idx], self.actions[idx], self.rewards[idx], self.next_obs[idx], self.dones[idx])


def penalized_step(model: FittedModel, key, obs, actions, penalty: float, heuristic: str,
                   disagreement_on_reward: bool = False):
    """One step of the P-MDP: (s', r - lambda u(s, a), u) sampled from the model. obs [B, ds], actions [B,
    da]."""
    next_obs, reward, u = model.sample(key, obs, actions, heuristic, disagreement_on_reward)
    return next_obs, reward - penalty * u, u


def rollout(sac: SAC, actor, model: FittedModel, termination_fn, key, start_obs, horizon: int, penalty: float,
            heuristic: str, disagreement_on_reward: bool = False) -> tuple[Batch, jnp.ndarray, jnp.ndarray]:
    """h-step rollouts of the current (stochastic) policy from start_obs [B, ds] in the penalized model MDP.

    A rollout stops at the env's termination function: its steps after a terminal transition are marked
    invalid. Returns transitions flattened to [h*B], their validity [h*B] and the uncertainties [h*B].
    """

    def step(carry, k):
        obs, alive = carry
        k_act, k_model = jax.random.split(k)
        a, _ = sac.sample_action(actor, obs, k_act)
        next_obs, r, u = penalized_step(model, k_model, obs, a, penalty, heuristic, disagreement_on_reward)
        done = termination_fn(obs, a, next_obs)
        out = (Batch(obs, a, r, next_obs, done.astype(jnp.float32)), alive, u)
        return (next_obs, alive & ~done), out

    B = start_obs.shape[0]
    _, (t, valid, u) = jax.lax.scan(step, (start_obs, jnp.ones(B, bool)), jax.random.split(key, horizon))
    def flat(a):
        return a.reshape((-1,) + a.shape[2:])
    return jax.tree_util.tree_map(flat, t), flat(valid), flat(u)


def policy_return_in_model(sac: SAC, actor, model: FittedModel, termination_fn, key, start_obs, horizon: int,
                           penalty: float, heuristic: str, gamma: float = 1.0,
                           disagreement_on_reward: bool = False) -> tuple[jnp.ndarray, jnp.ndarray,
                                                                          jnp.ndarray]:
    """Return (discounted by `gamma`; undiscounted by default) of the deterministic policy in the model from
    start_obs [B, ds], over at most `horizon` steps, stopping at termination: (model return [B], penalized
    return [B], episode length [B]).

    Set beside the real return of the same policy, it measures how much the policy exploits the model; its
    discounted penalized return from dataset states, beside the critic's Q there, measures overestimation."""

    def step(carry, k):
        obs, alive, disc, ret, pen, length = carry
        a = sac.act(actor, obs)
        next_obs, r, u = penalized_step(model, k, obs, a, penalty, heuristic, disagreement_on_reward)
        done = termination_fn(obs, a, next_obs)
        w = alive * disc
        carry = (next_obs, alive & ~done, disc * gamma, ret + w * (r + penalty * u), pen + w * r,
                 length + alive)
        return carry, None

    B = start_obs.shape[0]
    zeros = jnp.zeros(B)
    init = (start_obs, jnp.ones(B, bool), jnp.ones(B), zeros, zeros, zeros)
    (_, _, _, ret, pen, length), _ = jax.lax.scan(step, init, jax.random.split(key, horizon))
    return ret, pen, length
