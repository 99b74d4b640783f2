"""Fitted Q evaluation (FQE; Le et al. 2019, Paine et al. 2020, d3rlpy's FQE): the value of fixed policies
from logged transitions alone, with no model and no environment.

Each policy k gets its own Q_k(s, a), regressed on r + gamma (1 - done) Q_k'(s', pi_k(s')) over the dataset,
where Q_k' is a copy of Q_k refreshed every `target_every` updates (fitted Q iteration with an inexact inner
regression). The policy's value is the mean of Q_k(s0, pi_k(s0)) over the given start states. K policies are
fitted together, as K stacked networks on the same minibatches: one program for a run's checkpoints, and the
same samples for each of them, so their values differ by the policies rather than by the draws.

The networks predict Q / c with c = max|r| / (1 - gamma), the largest |Q| the rewards allow: targets of order
one suit Adam's step size whatever the reward scale; the values returned are in reward units again.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ombrl.data import Normalizer, Transitions
from ombrl.errors import ConfigError
from ombrl.nn import StackedMLP


@dataclass(frozen=True)
class FQEConfig:
    """FQE's network and fit (defaults sized to score a study's checkpoints on a CPU; see the README)."""

    hidden: int = 64
    """Units per hidden layer of each Q network."""
    n_layers: int = 2
    """Hidden ReLU layers of each Q network."""
    lr: float = 3e-4
    """Adam learning rate."""
    gamma: float = 0.99
    """Discount (SAC's, and d3rlpy's FQE default). On a study run's 20 checkpoints, 0.995 (a 200-step
    horizon) left a 10x larger Bellman error and values from -626 to 1625; 0.99 gave 110 to 451 (README)."""
    batch_size: int = 256
    """Transitions per update (the same ones for every policy)."""
    n_steps: int = 30_000
    """Gradient updates of each Q network."""
    target_every: int = 100
    """Updates between refreshes of the target network (each refresh is one fitted-Q iteration)."""
    seed: int = 0
    """Seed of the minibatch draws (the same for every policy) and, with each policy's own seed, of its
    network's initialization."""

    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        """Raise ConfigError on settings FQE cannot run with (every construction checks them)."""
        if not 0.0 < self.gamma < 1.0:
            raise ConfigError(f"FQE's gamma must be in (0, 1), got {self.gamma}",
                              "FQEConfig.gamma: the discount, e.g. 0.99")
        if not self.lr > 0.0:
            raise ConfigError(f"FQE's lr must be > 0, got {self.lr}", "Adam's step size, e.g. 3e-4")
        for name in ("hidden", "n_layers", "batch_size", "n_steps", "target_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"FQE's {name} must be >= 1, got {getattr(self, name)}",
                                  f"FQEConfig.{name}: a count, e.g. {getattr(FQEConfig, name)}")
        if self.n_steps % self.target_every:
            raise ConfigError(f"FQE's n_steps ({self.n_steps}) must be a multiple of target_every "
                              f"({self.target_every})", "round n_steps to whole target refreshes")


class FQEState(NamedTuple):
    """The K Q networks, their targets and their optimizer."""

    params: dict
    target: dict
    opt: optax.OptState


class _Data(NamedTuple):
    """The dataset on the device, states normalized, rewards and terminals as float."""

    obs: jnp.ndarray  # [N, ds]
    actions: jnp.ndarray  # [N, da]
    rewards: jnp.ndarray  # [N], divided by the value scale c
    next_obs: jnp.ndarray  # [N, ds]
    dones: jnp.ndarray  # [N] 1.0 where s' is terminal (time-limit cuts bootstrap)
    next_actions: jnp.ndarray  # [K, N, da] pi_k(s')


@dataclass(frozen=True)
class _FQE:
    """The jitted programs' static part: K stacked Q networks and the fit's settings."""

    n_policies: int
    """K, the policies fitted together."""
    cfg: FQEConfig
    """The network and the fit."""

    @property
    def net(self) -> StackedMLP:
        return StackedMLP(self.n_policies, self.cfg.hidden, self.cfg.n_layers, (1,), (False,))

    def q(self, params: dict, obs: jnp.ndarray, actions: jnp.ndarray) -> jnp.ndarray:
        """[K, B] scaled Q-values of obs [K or 1, B, ds] (normalized) and actions [K, B, da]."""
        obs = jnp.broadcast_to(obs, actions.shape[:2] + obs.shape[-1:])
        return self.net.apply(params, jnp.concatenate([obs, actions], -1))[0][..., 0]

    def update(self, state: FQEState, data: _Data, key: jax.Array) -> tuple[FQEState, jnp.ndarray]:
        idx = jax.random.randint(key, (self.cfg.batch_size,), 0, data.obs.shape[0])
        obs, actions = data.obs[idx][None], jnp.broadcast_to(data.actions[idx], (self.n_policies,)
                                                               + data.actions[idx].shape)
        next_q = self.q(state.target, data.next_obs[idx][None], data.next_actions[:, idx])
        y = data.rewards[idx] + self.cfg.gamma * (1.0 - data.dones[idx]) * next_q

        def loss_fn(p):
            # a sum over the policies of each one's mean: every network's gradient is its own
            return jnp.sum(jnp.mean((self.q(p, obs, actions) - y) ** 2, axis=1))

        loss, g = jax.value_and_grad(loss_fn)(state.params)
        upd, opt = optax.adam(self.cfg.lr).update(g, state.opt, state.params)
        return FQEState(optax.apply_updates(state.params, upd), state.target, opt), loss / self.n_policies


@partial(jax.jit, static_argnums=(0, 3))
def _blocks(fqe: _FQE, state: FQEState, data: _Data, n_blocks: int, key: jax.Array
            ) -> tuple[FQEState, jnp.ndarray]:
    """`n_blocks` fitted-Q iterations: `target_every` updates against a fixed target, then a refresh."""
    def block(s: FQEState, k):
        s, losses = jax.lax.scan(lambda s2, k2: fqe.update(s2, data, k2), s,
                                 jax.random.split(k, fqe.cfg.target_every))
        return s._replace(target=s.params), jnp.mean(losses)

    return jax.lax.scan(block, state, jax.random.split(key, n_blocks))


@partial(jax.jit, static_argnums=0)
def _start_values(fqe: _FQE, params: dict, obs: jnp.ndarray, actions: jnp.ndarray) -> jnp.ndarray:
    return jnp.mean(fqe.q(params, obs[None], actions), axis=1)


@dataclass(frozen=True)
class FQEResult:
    """FQE's estimates for K policies."""

    values: np.ndarray
    """[K] mean Q_k(s0, pi_k(s0)) over the start states: the estimated discounted return, in reward units."""
    td_loss: float
    """The mean squared Bellman error of the last fitted-Q iteration, in units of the value scale squared."""
    scale: float
    """The value scale c = max|r| / (1 - gamma) the networks predicted in."""


def fit_fqe(data: Transitions, next_actions: np.ndarray, start_obs: np.ndarray, start_actions: np.ndarray,
            cfg: FQEConfig = FQEConfig(), policy_seeds: Sequence[int] | None = None,
            advance: Callable[[int], None] | None = None) -> FQEResult:
    """FQE values of K policies on `data`.

    next_actions [K, N, da]: each policy's action at every next state `data.next_obs`; start_obs [S, ds] and
    start_actions [K, S, da]: the start states and each policy's actions there. `policy_seeds` (default
    0..K-1) seed each policy's network: with the shared minibatches, a policy's value does not depend on which
    others it is fitted with (up to float rounding). `advance(n)` is called after every n updates."""
    cfg.check()
    next_actions = np.asarray(next_actions, np.float32)
    start_actions = np.asarray(start_actions, np.float32)
    k, n = next_actions.shape[:2]
    if n != len(data) or next_actions.shape[2] != data.actions.shape[1]:
        raise ConfigError(f"next_actions is {next_actions.shape}; expected [K, {len(data)}, "
                          f"{data.actions.shape[1]}] (one action per policy and next state)")
    if start_actions.shape != (k, len(start_obs), data.actions.shape[1]):
        raise ConfigError(f"start_actions is {start_actions.shape}; expected [{k}, {len(start_obs)}, "
                          f"{data.actions.shape[1]}] (one action per policy and start state)")
    r_max = float(np.max(np.abs(data.rewards))) if len(data) else 0.0
    scale = max(r_max, 1e-8) / (1.0 - cfg.gamma)
    norm = Normalizer.fit(data.obs)
    dev = _Data(jnp.asarray(norm.apply(data.obs)), jnp.asarray(data.actions, jnp.float32),
                jnp.asarray(data.rewards / scale, jnp.float32), jnp.asarray(norm.apply(data.next_obs)),
                jnp.asarray(data.terminals, jnp.float32), jnp.asarray(next_actions))
    seeds = list(range(k)) if policy_seeds is None else [int(s) for s in policy_seeds]
    if len(seeds) != k:
        raise ConfigError(f"{len(seeds)} policy seeds for {k} policies")
    fqe = _FQE(k, cfg)
    k_init, k_fit = jax.random.split(jax.random.PRNGKey(cfg.seed))
    one = _FQE(1, cfg).net
    x1 = jnp.zeros((1, 1, data.obs.shape[1] + data.actions.shape[1]))
    # each network initialized alone from its policy's seed, then stacked: [K, 1, ...] -> [K, ...]
    keys = jnp.stack([jax.random.fold_in(k_init, s) for s in seeds])
    params = jax.tree_util.tree_map(lambda leaf: leaf[:, 0], jax.vmap(lambda key: one.init(key, x1))(keys))
    state = FQEState(params, params, optax.adam(cfg.lr).init(params))
    total = cfg.n_steps // cfg.target_every
    # whole calls of up to 10 refreshes: a progress bar that moves, and at most two programs (the remainder)
    per_call = min(10, total)
    done, loss = 0, jnp.zeros(())
    while done < total:
        n_blocks = min(per_call, total - done)
        k_fit, k_call = jax.random.split(k_fit)
        state, losses = _blocks(fqe, state, dev, n_blocks, k_call)
        loss = losses[-1]
        done += n_blocks
        if advance is not None:
            advance(n_blocks * cfg.target_every)
    v = _start_values(fqe, state.params, jnp.asarray(norm.apply(np.asarray(start_obs, np.float32))),
                      jnp.asarray(start_actions))
    return FQEResult(np.asarray(v, np.float64) * scale, float(loss), scale)
