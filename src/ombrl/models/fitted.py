"""A trained model in raw units: standardization in, mixtures and samples out; exact save/load."""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from ombrl.atomic import atomic_write_bytes
from ombrl.data.normalize import Normalizer
from ombrl.errors import ConfigError, DatasetError
from ombrl.models.config import ModelConfig
from ombrl.models.mixture import Mixture, affine
from ombrl.models.registry import DynamicsNet, build_net
from ombrl.models.uncertainty import uncertainty
from ombrl.runs.files import MODEL, MODEL_PARAMS, read_record, write_record

TARGETS = ("model", "next", "delta")
"""What a mixture describes: the model's own targets, (s', r) or (s' - s, r)."""


@partial(jax.jit, static_argnums=0)
def _mixture(net: DynamicsNet, variables, x_norm, y_norm, x, y):
    m = net.mixture(variables, (x - x_norm.mean) / x_norm.std, (y - y_norm.mean) / y_norm.std)
    return affine(m, y_norm.mean, y_norm.std)


@partial(jax.jit, static_argnums=(0, 6, 7))
def _sample(net: DynamicsNet, variables, x_norm, y_norm, key, x, heuristic: str, state_dims: int | None):
    y, means, stds = net.sample(variables, key, (x - x_norm.mean) / x_norm.std)

    def raw(a: jnp.ndarray) -> jnp.ndarray:
        return a * y_norm.std + y_norm.mean

    return raw(y), uncertainty(heuristic, raw(means), stds * y_norm.std, state_dims)


@partial(jax.jit, static_argnums=(0, 6))
def _sample_members(net: DynamicsNet, variables, x_norm, y_norm, key, x, n: int):
    y = net.sample_members(variables, key, (x - x_norm.mean) / x_norm.std, n)
    return y * y_norm.std + y_norm.mean


@dataclass(frozen=True)
class FittedModel:
    """`net` with trained `variables` and the training data's normalizers. Users pass raw arrays."""

    net: DynamicsNet
    variables: dict
    x_norm: Normalizer
    """Standardization of inputs (s, a)."""
    y_norm: Normalizer
    """Standardization of targets (s' - s or s', r)."""
    obs_dim: int

    @property
    def config(self) -> ModelConfig:
        return self.net.cfg

    def _check(self, obs, action):
        obs, action = jnp.asarray(obs, jnp.float32), jnp.asarray(action, jnp.float32)
        if obs.ndim != 2 or action.ndim != 2 or obs.shape[0] != action.shape[0]:
            raise DatasetError(f"expected obs [N, {self.obs_dim}] and actions [N, A], got {obs.shape}, "
                               f"{action.shape}")
        if obs.shape[1] + action.shape[1] != self.net.in_dim or obs.shape[1] != self.obs_dim:
            raise DatasetError(f"model expects obs dim {self.obs_dim} and action dim "
                               f"{self.net.in_dim - self.obs_dim}, got {obs.shape[1]} and {action.shape[1]}",
                               "use the model trained on this environment's data")
        return jnp.concatenate([obs, action], axis=1)

    def _offset(self, obs, target: str):
        """[N, d] what to add to the model's own targets to get `target`: "model" (what the model predicts),
        "next" ((s', r), what the paper scores) or "delta" ((s' - s, r))."""
        if target not in TARGETS:
            raise ConfigError(f"unknown target {target!r}", f"use one of: {', '.join(TARGETS)}")
        obs = jnp.asarray(obs, jnp.float32)
        zero = jnp.zeros((obs.shape[0], 1), jnp.float32)
        sign = {("next", True): 1.0, ("delta", False): -1.0}.get((target, self.config.delta), 0.0)
        return jnp.concatenate([sign * obs, zero], axis=1)

    def targets(self, obs, next_obs, reward, target: str = "model"):
        """[N, d] raw targets: the model's own (s' - s or s', r) by default, else (s', r) for target "next"
        and (s' - s, r) for target "delta"."""
        state = next_obs - obs if self.config.delta else next_obs
        own = jnp.concatenate([jnp.asarray(state), jnp.asarray(reward).reshape(-1, 1)], axis=1)
        return own + self._offset(obs, target)

    def predict(self, obs, action, next_obs=None, reward=None, target: str = "model") -> Mixture:
        """Per-sample, per-dim raw-unit mixtures [N, d, C] of the targets (see `targets`; a delta model's
        mixture of s' is its mixture of s' - s shifted by s). An autoregressive model (DARMDN) conditions
        dim j on the true previous dims, so it needs `next_obs` and `reward`; other models ignore them."""
        x = self._check(obs, action)
        if next_obs is None:
            if self.net.conditions_on_targets:
                raise ConfigError(f"{self.config.kind} predictions condition on the true previous dims: pass "
                                  "next_obs and reward")
            y = jnp.zeros((x.shape[0], self.net.out_dim))
        else:
            y = self.targets(jnp.asarray(obs), jnp.asarray(next_obs), jnp.asarray(reward))
        m = _mixture(self.net, self.variables, self.x_norm, self.y_norm, x, y)
        return m._replace(means=m.means + self._offset(obs, target)[:, :, None])

    def sample(self, key, obs, action, heuristic: str = "std", disagreement_on_reward: bool = False):
        """Draw (next_obs [N, ds], reward [N]) and the MOPO uncertainty u(s, a) [N].

        The disagreement heuristics (mpd, esd) are measured on the next-state dims, as MOPO does, unless
        `disagreement_on_reward`; std and ma cover every dim."""
        x = self._check(obs, action)
        y, u = _sample(self.net, self.variables, self.x_norm, self.y_norm, key, x, heuristic,
                       None if disagreement_on_reward else self.obs_dim)
        state = y[:, : self.obs_dim]
        return (jnp.asarray(obs) + state if self.config.delta else state), y[:, -1], u

    def sample_members(self, key, obs, action, n: int):
        """[n, M, N, ds] next states: `n` draws from each member's own distribution (a single model: `n`
        draws from its own), for obs [N, ds] and actions [N, da]."""
        x = self._check(obs, action)
        y = _sample_members(self.net, self.variables, self.x_norm, self.y_norm, key, x, n)
        state = y[..., : self.obs_dim]
        return jnp.asarray(obs) + state if self.config.delta else state

    def save(self, folder: str | os.PathLike) -> Path:
        """Write model.json (config, dims, normalizers) and model.msgpack (variables), each atomically."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        meta = {"config": self.config.to_dict(), "in_dim": self.net.in_dim, "out_dim": self.net.out_dim,
                "obs_dim": self.obs_dim,
                "x_norm": {k: v.tolist() for k, v in self.x_norm.to_dict().items()},
                "y_norm": {k: v.tolist() for k, v in self.y_norm.to_dict().items()}}
        atomic_write_bytes(MODEL_PARAMS.path(folder), flax.serialization.msgpack_serialize(
            jax.tree_util.tree_map(np.asarray, flax.serialization.to_state_dict(self.variables))))
        write_record(folder, MODEL, meta)
        return folder

    @staticmethod
    def load(folder: str | os.PathLike) -> "FittedModel":
        folder = Path(folder)
        if not MODEL.path(folder).is_file() or not MODEL_PARAMS.path(folder).is_file():
            raise DatasetError(f"no trained model in {folder} (expected {MODEL.name} and "
                               f"{MODEL_PARAMS.name})",
                               "pass the run folder written by `ombrl train-model`")
        meta = read_record(folder, MODEL)
        try:
            if meta is None:
                raise ValueError(f"{MODEL.name} is not a JSON object")
            variables = flax.serialization.msgpack_restore(MODEL_PARAMS.path(folder).read_bytes())
        except (ValueError, OSError) as e:
            raise DatasetError(f"model files in {folder} are unreadable ({e})", "retrain the model") from None
        net = build_net(ModelConfig.from_dict(meta["config"]), meta["in_dim"], meta["out_dim"])
        # only the tree's structure is needed: eval_shape traces the init without running it (running it
        # compiled every initializer separately, about a second per load)
        template = jax.eval_shape(net.init, jax.random.PRNGKey(0))
        variables = flax.serialization.from_state_dict(template, variables)
        return FittedModel(net, jax.tree_util.tree_map(jnp.asarray, variables),
                           Normalizer.from_dict(meta["x_norm"]), Normalizer.from_dict(meta["y_norm"]),
                           meta["obs_dim"])


# A pytree (arrays: variables and normalizers; static: the net and dims), so jitted code such as MOPO's
# rollouts takes a whole model as one argument.
jax.tree_util.register_dataclass(FittedModel, data_fields=["variables", "x_norm", "y_norm"],
                                 meta_fields=["net", "obs_dim"])
