"""Soft actor-critic with Stable-Baselines3's defaults, as pure jitted functions over a state pytree.

`update(state, batch, key) -> (state, info)` follows SB3's `SAC.train` order: entropy-coefficient loss,
critic loss (twin Q, target from the current actor), actor loss on min Q, Polyak update of the targets.
`update_many` runs many updates inside one `lax.scan`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from functools import partial
from typing import Literal, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from ombrl.errors import ConfigError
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
    actor_lr_schedule: Literal["constant", "cosine"] = "constant"
    """The actor's learning rate over the run: constant, or a cosine from its value to 0 over
    schedule_updates updates (OfflineRL-Kit's MOPO and MOBILE)."""
    schedule_updates: int = 0
    """Updates the cosine schedule spans; 0 = the whole run (MOPO sets its n_updates)."""
    fixed_alpha: float | None = None
    """Hold the entropy coefficient at this value instead of tuning it (MOBILE: 0.2); None = tuned."""
    critic_layer_norm: bool = False
    """LayerNorm after each hidden layer of the critics (unifloral's MoBRAC)."""

    def __post_init__(self) -> None:
        if self.fixed_alpha is not None and not (math.isfinite(self.fixed_alpha) and self.fixed_alpha > 0):
            raise ConfigError(f"fixed_alpha must be a finite number > 0, got {self.fixed_alpha}",
                              "leave --fixed-alpha out to tune the coefficient automatically")
        if self.schedule_updates < 0:
            raise ConfigError(f"schedule_updates must be >= 0 (0 = the whole run), got "
                              f"{self.schedule_updates}")

    def identity(self) -> dict:
        """The fields that change training; the stabilizing options at their defaults are left out, so runs
        made before they existed keep their identity."""
        d = asdict(self)
        for k, v in STABILIZERS.items():
            if d[k] == v:
                del d[k]
        return d


STABILIZERS = {"actor_lr_schedule": "constant", "schedule_updates": 0, "fixed_alpha": None,
               "critic_layer_norm": False}
"""SACConfig's stabilizing options and their off values (the paper's SAC)."""


def cosine_factor(step, total: int):
    """The cosine schedule's multiplier at `step` of `total`: 1 at 0, 0 at `total` and after."""
    frac = jnp.minimum(jnp.asarray(step, jnp.float32) / total, 1.0)
    return 0.5 * (1.0 + jnp.cos(jnp.pi * frac))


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
                          weight_init=self.cfg.weight_init, layer_norm=self.cfg.critic_layer_norm)

    @property
    def target_entropy(self) -> float:
        return -float(self.action_dim) if self.cfg.target_entropy is None else self.cfg.target_entropy

    @property
    def opt(self):
        """The critics' optimizer."""
        return _adam(self.cfg.lr)

    @property
    def actor_opt(self):
        adam = _adam(self.cfg.lr if self.cfg.actor_lr is None else self.cfg.actor_lr)
        if self.cfg.actor_lr_schedule == "cosine":
            if self.cfg.schedule_updates < 1:
                raise ConfigError("the cosine actor learning rate needs the run's length",
                                  "set schedule_updates (MOPO sets it to its n_updates)")
            total = self.cfg.schedule_updates

            def factor(count):
                return cosine_factor(count, total)

            return optax.chain(adam, optax.scale_by_schedule(factor))
        return adam

    @property
    def alpha_opt(self):
        return _adam(self.cfg.lr if self.cfg.alpha_lr is None else self.cfg.alpha_lr)

    def init(self, key) -> SACState:
        k1, k2 = jax.random.split(key)
        actor = self.actor_net.init(k1, jnp.zeros((1, self.obs_dim)))
        critic = self.critic_net.init(k2, jnp.zeros((2, 1, self.obs_dim + self.action_dim)))
        alpha0 = self.cfg.init_alpha if self.cfg.fixed_alpha is None else self.cfg.fixed_alpha
        log_alpha = jnp.log(jnp.asarray(alpha0, jnp.float32))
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

    def update(self, state: SACState, batch: Batch, key, penalty=None,
               clip_target: bool = False) -> tuple[SACState, dict]:
        """One SAC gradient step on `batch`. `penalty` [B], if given, is subtracted from the rewards in the
        critics' target, which `clip_target` then clamps at >= 0 (MOBILE's Bellman-inconsistency penalty)."""
        # SB3 draws one policy sample per step for both the entropy and the actor loss: one key serves both
        k_pi, k_next = jax.random.split(key)
        opt = self.opt
        # entropy coefficient (SB3: loss on log_alpha with the current policy's log-prob)
        _, logp = self.sample_action(state.actor, batch.obs, k_pi)
        def alpha_loss_fn(la):
            return -jnp.mean(la * jax.lax.stop_gradient(logp + self.target_entropy))
        if self.cfg.fixed_alpha is None:
            alpha_loss, g = jax.value_and_grad(alpha_loss_fn)(state.log_alpha)
            upd, alpha_opt = self.alpha_opt.update(g, state.alpha_opt, state.log_alpha)
            log_alpha = optax.apply_updates(state.log_alpha, upd)
        else:  # held where init put it
            alpha_loss, alpha_opt = alpha_loss_fn(state.log_alpha), state.alpha_opt
            log_alpha = state.log_alpha
        alpha = jnp.exp(state.log_alpha)  # SB3 reads the coefficient before its optimizer step
        # critics
        next_a, next_logp = self.sample_action(state.actor, batch.next_obs, k_next)
        next_q = jnp.min(self.q_values(state.target_critic, batch.next_obs, next_a),
                         axis=0) - alpha * next_logp
        rewards = batch.rewards if penalty is None else batch.rewards - penalty
        target_q = rewards + (1.0 - batch.dones) * self.cfg.gamma * next_q
        if clip_target:
            target_q = jnp.maximum(target_q, 0.0)
        target_q = jax.lax.stop_gradient(target_q)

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
