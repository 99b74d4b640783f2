"""Soft actor-critic with Stable-Baselines3's defaults, as pure jitted functions over a state pytree.

`update(state, batch, key) -> (state, info)` follows SB3's `SAC.train` order: entropy-coefficient loss,
critic loss (twin Q, target from the current actor), actor loss on min Q, Polyak update of the targets.
`update_many` runs many updates inside one `lax.scan`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Literal, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from ombrl.nn import StackedMLP, torch_uniform

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # SB3's clamp of the actor's log-std


@dataclass(frozen=True)
class SACConfig:
    """SAC hyperparameters (defaults: Stable-Baselines3)."""

    hidden: int = 256
    """Units per hidden layer of actor and critics."""
    n_layers: int = 2
    """Hidden layers of actor and critics."""
    lr: float = 3e-4
    """Adam learning rate of the critics (and of actor and entropy coefficient unless set below)."""
    actor_lr: float | None = None
    """Adam learning rate of the actor; None = lr (OfflineRL-Kit's MOPO: 1e-4)."""
    alpha_lr: float | None = None
    """Adam learning rate of the entropy coefficient; None = lr (OfflineRL-Kit's MOPO: 1e-4)."""
    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak coefficient of the target critics."""
    batch_size: int = 256
    """Minibatch size."""
    init_alpha: float = 1.0
    """Initial entropy coefficient (automatically tuned)."""
    target_entropy: float | None = None
    """Entropy target; None = -action_dim."""
    weight_init: Literal["torch", "lecun"] = "torch"
    """Weight initialization: "torch" (PyTorch's nn.Linear default, as in SB3) or "lecun" (flax's default)."""


class Batch(NamedTuple):
    """A minibatch of transitions; `dones` are terminations only (time-limit cuts bootstrap)."""

    obs: jnp.ndarray  # [B, ds]
    actions: jnp.ndarray  # [B, da]
    rewards: jnp.ndarray  # [B]
    next_obs: jnp.ndarray  # [B, ds]
    dones: jnp.ndarray  # [B] float


class SACState(NamedTuple):
    actor: dict
    critic: dict
    target_critic: dict
    log_alpha: jnp.ndarray
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    alpha_opt: optax.OptState
    step: jnp.ndarray


class Actor(nn.Module):
    """Tanh-squashed Gaussian policy: obs [B, ds] -> mean, log_std [B, da]."""

    action_dim: int
    hidden: int
    n_layers: int
    weight_init: Literal["torch", "lecun"] = "torch"

    def dense(self, features: int, fan_in: int) -> nn.Dense:
        if self.weight_init == "torch":
            return nn.Dense(features, kernel_init=torch_uniform(fan_in), bias_init=torch_uniform(fan_in))
        return nn.Dense(features)

    @nn.compact
    def __call__(self, obs):
        x = obs
        for _ in range(self.n_layers):
            x = nn.relu(self.dense(self.hidden, x.shape[-1])(x))
        mean = self.dense(self.action_dim, x.shape[-1])(x)
        log_std = jnp.clip(self.dense(self.action_dim, x.shape[-1])(x), LOG_STD_MIN, LOG_STD_MAX)
        return mean, log_std


def _adam(lr: float):
    # the learning rate lives in the optimizer state (a traced array), not in the program
    return optax.inject_hyperparams(optax.adam)(learning_rate=lr)


@dataclass(frozen=True)
class SAC:
    """SAC for `obs_dim` observations and `action_dim` actions in [-1, 1].

    The learning rates are set in the optimizer states by `init` and read from them by `update`, so they are
    not part of what the jitted functions specialize on: SACs that differ only in learning rates compare
    and hash equal and share one compilation."""

    obs_dim: int
    action_dim: int
    cfg: SACConfig = SACConfig()

    def _program(self) -> tuple:
        """What shapes the jitted programs: everything but the learning rates."""
        from dataclasses import replace

        return self.obs_dim, self.action_dim, replace(self.cfg, lr=0.0, actor_lr=None, alpha_lr=None)

    def __hash__(self) -> int:
        return hash(self._program())

    def __eq__(self, other) -> bool:
        return isinstance(other, SAC) and self._program() == other._program()

    @property
    def actor_net(self) -> Actor:
        return Actor(self.action_dim, self.cfg.hidden, self.cfg.n_layers, self.cfg.weight_init)

    @property
    def critic_net(self) -> StackedMLP:
        # the twin Q networks stacked on a leading axis of 2
        return StackedMLP(2, self.cfg.hidden, self.cfg.n_layers, (1,), (False,),
                          weight_init=self.cfg.weight_init)

    @property
    def target_entropy(self) -> float:
        return -float(self.action_dim) if self.cfg.target_entropy is None else self.cfg.target_entropy

    @property
    def opt(self):
        """The critics' optimizer."""
        return _adam(self.cfg.lr)

    @property
    def actor_opt(self):
        return _adam(self.cfg.lr if self.cfg.actor_lr is None else self.cfg.actor_lr)

    @property
    def alpha_opt(self):
        return _adam(self.cfg.lr if self.cfg.alpha_lr is None else self.cfg.alpha_lr)

    def init(self, key) -> SACState:
        k1, k2 = jax.random.split(key)
        actor = self.actor_net.init(k1, jnp.zeros((1, self.obs_dim)))
        critic = self.critic_net.init(k2, jnp.zeros((2, 1, self.obs_dim + self.action_dim)))
        log_alpha = jnp.log(jnp.asarray(self.cfg.init_alpha, jnp.float32))
        # the target starts equal to the critic, as its own arrays: a MOPO round donates the state's buffers,
        # and a buffer may be donated only once
        target = jax.tree_util.tree_map(jnp.copy, critic)
        return SACState(actor, critic, target, log_alpha, self.actor_opt.init(actor), self.opt.init(critic),
                        self.alpha_opt.init(log_alpha), jnp.zeros((), jnp.int32))

    def q_values(self, critic, obs, actions):
        """[2, B] twin Q-values."""
        x = jnp.concatenate([obs, actions], -1)
        return self.critic_net.apply(critic, jnp.broadcast_to(x, (2,) + x.shape))[0][..., 0]

    def sample_action(self, actor, obs, key):
        """Squashed sample and its log-probability (with the tanh change-of-variables correction)."""
        mean, log_std = self.actor_net.apply(actor, obs)
        std = jnp.exp(log_std)
        u = mean + std * jax.random.normal(key, mean.shape)
        logp = jnp.sum(-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi), -1)
        a = jnp.tanh(u)
        return a, logp - jnp.sum(jnp.log(1.0 - a**2 + 1e-6), -1)

    def act(self, actor, obs, key=None, deterministic: bool = True):
        """Actions for obs [B, ds]: tanh(mean) when deterministic, else a sample."""
        if deterministic:
            return jnp.tanh(self.actor_net.apply(actor, obs)[0])
        return self.sample_action(actor, obs, key)[0]

    def update(self, state: SACState, batch: Batch, key) -> tuple[SACState, dict]:
        """One SAC gradient step on `batch`."""
        # SB3 draws one policy sample per step for both the entropy and the actor loss: one key serves both
        k_pi, k_next = jax.random.split(key)
        opt = self.opt
        # entropy coefficient (SB3: loss on log_alpha with the current policy's log-prob)
        _, logp = self.sample_action(state.actor, batch.obs, k_pi)
        def alpha_loss_fn(la):
            return -jnp.mean(la * jax.lax.stop_gradient(logp + self.target_entropy))
        alpha_loss, g = jax.value_and_grad(alpha_loss_fn)(state.log_alpha)
        upd, alpha_opt = self.alpha_opt.update(g, state.alpha_opt, state.log_alpha)
        log_alpha = optax.apply_updates(state.log_alpha, upd)
        alpha = jnp.exp(state.log_alpha)  # SB3 reads the coefficient before its optimizer step
        # critics
        next_a, next_logp = self.sample_action(state.actor, batch.next_obs, k_next)
        next_q = jnp.min(self.q_values(state.target_critic, batch.next_obs, next_a),
                         axis=0) - alpha * next_logp
        target_q = jax.lax.stop_gradient(batch.rewards + (1.0 - batch.dones) * self.cfg.gamma * next_q)

        def critic_loss_fn(c):
            q = self.q_values(c, batch.obs, batch.actions)
            return 0.5 * jnp.sum(jnp.mean((q - target_q[None]) ** 2, axis=1)), q

        (critic_loss, q), g = jax.value_and_grad(critic_loss_fn, has_aux=True)(state.critic)
        upd, critic_opt = opt.update(g, state.critic_opt, state.critic)
        critic = optax.apply_updates(state.critic, upd)

        # actor on the updated critics (SB3 order)
        def actor_loss_fn(a):
            act, lp = self.sample_action(a, batch.obs, k_pi)
            q_pi = jnp.min(self.q_values(critic, batch.obs, act), axis=0)
            return jnp.mean(alpha * lp - q_pi), -jnp.mean(lp)

        (actor_loss, entropy), g = jax.value_and_grad(actor_loss_fn, has_aux=True)(state.actor)
        upd, actor_opt = self.actor_opt.update(g, state.actor_opt, state.actor)
        actor = optax.apply_updates(state.actor, upd)
        tau = self.cfg.tau
        target = jax.tree_util.tree_map(lambda t, s: (1 - tau) * t + tau * s, state.target_critic, critic)
        new = SACState(actor, critic, target, log_alpha, actor_opt, critic_opt, alpha_opt, state.step + 1)
        info = {"critic_loss": critic_loss, "actor_loss": actor_loss, "alpha_loss": alpha_loss,
                "alpha": alpha, "entropy": entropy, "q_mean": jnp.mean(q),
                "q_max": jnp.max(q), "target_mean": jnp.mean(target_q)}
        return new, info


@partial(jax.jit, static_argnums=0)
def update(sac: SAC, state: SACState, batch: Batch, key) -> tuple[SACState, dict]:
    """Jitted single update."""
    return sac.update(state, batch, key)


@partial(jax.jit, static_argnums=0)
def update_many(sac: SAC, state: SACState, batches: Batch, key) -> tuple[SACState, dict]:
    """Jitted `lax.scan` over batches with a leading [n_updates] axis; info is averaged."""
    keys = jax.random.split(key, batches.rewards.shape[0])
    state, infos = jax.lax.scan(lambda s, x: sac.update(s, x[0], x[1]), state, (batches, keys))
    return state, jax.tree_util.tree_map(jnp.mean, infos)


@partial(jax.jit, static_argnums=(0, 4))
def act(sac: SAC, actor, obs, key, deterministic: bool):
    """Jitted batched action selection."""
    return sac.act(actor, obs, key, deterministic)
