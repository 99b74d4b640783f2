"""The two networks behind the three registered families; both implement `registry.DynamicsNet`.

`MixtureNet` is DMDN (one member) and ENS (K members stacked on a leading axis); `AutoregressiveNet` is
DARMDN (one net per output dim, stacked likewise). Both work in standardized units; `FittedModel` maps
raw arrays in and out. Shapes: S = parallel data streams (K for ENS, 1 otherwise), B batch, d output dims,
D components.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from ombrl.models.mixture import (
    Mixture,
    equal_mixture,
    gaussian_logpdf,
    mixture_logpdf,
    mixture_mean,
    mixture_std,
)
from ombrl.nn import StackedMLP

if TYPE_CHECKING:  # annotations only: the config module sits beside, not below
    from ombrl.models.config import ModelConfig


def soft_clamp(x, lo: float, hi: float):
    """Smoothly keep x inside (lo, hi), so gradients never vanish at the bounds."""
    x = hi - jax.nn.softplus(hi - x)
    return lo + jax.nn.softplus(x - lo)


def _sample_mixture(key, log_w, means, stds):
    """One draw per row from mixtures [..., C] (component, then its Gaussian)."""
    k1, k2 = jax.random.split(key)
    comp = jax.random.categorical(k1, log_w, axis=-1)[..., None]
    mu = jnp.take_along_axis(means, comp, axis=-1)[..., 0]
    sd = jnp.take_along_axis(stds, comp, axis=-1)[..., 0]
    return mu + sd * jax.random.normal(k2, mu.shape)


@dataclass(frozen=True)
class _Net:
    in_dim: int
    out_dim: int
    cfg: ModelConfig

    def _apply(self, variables, x, train: bool, key=None, module=None):
        """Run the stacked MLP; returns (heads, new variables collections)."""
        module = module or self.module
        rngs = {"dropout": key} if (train and self.cfg.dropout > 0) else {}
        if self.cfg.batch_norm and train:
            heads, updates = module.apply(variables, x, train=True, rngs=rngs, mutable=["batch_stats"])
            return heads, updates
        return module.apply(variables, x, train=train, rngs=rngs), {}

    def init(self, key) -> dict:
        return self.module.init({"params": key}, jnp.zeros((self.module.n_stack, 1, self.net_in_dim)))

    def _logstd(self, raw):
        return soft_clamp(raw, self.cfg.min_logstd, self.cfg.max_logstd)


@dataclass(frozen=True)
class MixtureNet(_Net):
    """DMDN(D) with K = 1, ENS(K) of DMDN(D) members otherwise: diagonal Gaussian mixture over all dims."""

    @property
    def n_streams(self) -> int:
        return self.cfg.n_members

    @property
    def n_members(self) -> int:
        return self.cfg.n_members

    @property
    def conditions_on_targets(self) -> bool:
        return False

    @property
    def net_in_dim(self) -> int:
        return self.in_dim

    @cached_property
    def module(self) -> StackedMLP:
        D, d = self.cfg.n_components, self.out_dim
        return StackedMLP(self.cfg.n_members, self.cfg.hidden, self.cfg.n_layers, (D, D * d, D * d),
                          (False, self.cfg.tanh_heads, self.cfg.tanh_heads), self.cfg.dropout,
                          self.cfg.batch_norm)

    def _components(self, variables, x, train=False, key=None):
        """x [K,B,in] -> log weights [K,B,D], means and stds [K,B,D,d]."""
        (logits, mu, ls), updates = self._apply(variables, x, train, key)
        K, B = x.shape[:2]
        shape = (K, B, self.cfg.n_components, self.out_dim)
        return (jax.nn.log_softmax(logits, axis=-1), mu.reshape(shape),
                jnp.exp(self._logstd(ls.reshape(shape)))), updates

    def loss(self, variables, key, x, y, train: bool = True):
        (log_w, mu, sd), updates = self._components(variables, x, train, key)
        joint = jnp.sum(gaussian_logpdf(y[:, :, None, :], mu, sd), axis=-1)  # [K,B,D]
        return -jnp.mean(jax.nn.logsumexp(log_w + joint, axis=-1)), updates

    def member_mixtures(self, variables, x) -> Mixture:
        """Per-dim marginals of each member: [K,B,d,D]."""
        xs = jnp.broadcast_to(x, (self.cfg.n_members,) + x.shape)
        return self._as_marginals(*self._components(variables, xs)[0])

    def _as_marginals(self, log_w, mu, sd) -> Mixture:
        """Components [K,B,D] / [K,B,D,d] -> per-dim mixtures [K,B,d,D] (the weights are shared by all
        dims)."""
        def swap(a):
            return jnp.swapaxes(a, -1, -2)
        return Mixture(jnp.broadcast_to(log_w[:, :, None, :], mu.shape[:2] + (self.out_dim, mu.shape[2])),
                       swap(mu), swap(sd))

    def mixture(self, variables, x, y=None) -> Mixture:
        return equal_mixture(self.member_mixtures(variables, x))

    def sample(self, variables, key, x):
        xs = jnp.broadcast_to(x, (self.cfg.n_members,) + x.shape)
        (log_w, mu, sd), _ = self._components(variables, xs)
        k_member, k_comp, k_noise = jax.random.split(key, 3)
        B = x.shape[0]
        member = jax.random.randint(k_member, (B,), 0, self.cfg.n_members)  # MBPO/MOPO: one member per row
        rows = jnp.arange(B)
        comp = jax.random.categorical(k_comp, log_w[member, rows], axis=-1)  # [B]
        mean, std = mu[member, rows, comp], sd[member, rows, comp]  # [B,d]
        y = mean + std * jax.random.normal(k_noise, mean.shape)
        members = self._as_marginals(log_w, mu, sd)  # reuse the forward pass above
        return y, mixture_mean(members), mixture_std(members)

    def sample_members(self, variables, key, x, n):
        xs = jnp.broadcast_to(x, (self.cfg.n_members,) + x.shape)
        (log_w, mu, sd), _ = self._components(variables, xs)  # [M,B,D], [M,B,D,d]: one forward pass
        k_comp, k_noise = jax.random.split(key)
        comp = jax.random.categorical(k_comp, log_w, axis=-1, shape=(n,) + log_w.shape[:2])  # [n,M,B]
        idx = comp[..., None, None]
        pick = jnp.take_along_axis(jnp.broadcast_to(mu, (n,) + mu.shape), idx, axis=3)[:, :, :, 0]
        std = jnp.take_along_axis(jnp.broadcast_to(sd, (n,) + sd.shape), idx, axis=3)[:, :, :, 0]
        return pick + std * jax.random.normal(k_noise, pick.shape)


@dataclass(frozen=True)
class AutoregressiveNet(_Net):
    """DARMDN(D): net j models y_j | (x, y_1..y_{j-1}) as a univariate D-mixture; all d nets stacked."""

    @property
    def n_streams(self) -> int:
        return 1

    @property
    def n_members(self) -> int:
        return 1

    @property
    def conditions_on_targets(self) -> bool:
        return True

    @property
    def net_in_dim(self) -> int:
        return self.in_dim + self.out_dim

    @cached_property
    def order(self) -> np.ndarray:
        order = np.array(self.cfg.order or range(self.out_dim))
        if sorted(order.tolist()) != list(range(self.out_dim)):
            from ombrl.errors import ConfigError

            raise ConfigError(f"order {tuple(order)} is not a permutation of the {self.out_dim} output dims")
        return order

    @cached_property
    def module(self) -> StackedMLP:
        D = self.cfg.n_components
        return StackedMLP(self.out_dim, self.cfg.hidden, self.cfg.n_layers, (D, D, D),
                          (False, self.cfg.tanh_heads, self.cfg.tanh_heads), self.cfg.dropout,
                          self.cfg.batch_norm)

    def _inputs(self, x, y_ordered):
        """x [B,in], y [B,d] in model order -> [d,B,in+d]: net j sees only y_<j (teacher forcing)."""
        mask = jnp.tril(jnp.ones((self.out_dim, self.out_dim)), k=-1)  # mask[j, k] = k < j
        ys = y_ordered[None, :, :] * mask[:, None, :]
        return jnp.concatenate([jnp.broadcast_to(x, (self.out_dim,) + x.shape), ys], axis=-1)

    def _mixture_ordered(self, variables, x, y_ordered, train=False, key=None):
        (logits, mu, ls), updates = self._apply(variables, self._inputs(x, y_ordered), train, key)
        def t(a):  # [d,B,D] -> [B,d,D]
            return jnp.swapaxes(a, 0, 1)
        return Mixture(jax.nn.log_softmax(t(logits), -1), t(mu), jnp.exp(self._logstd(t(ls)))), updates

    def loss(self, variables, key, x, y, train: bool = True):
        y_ord = y[0][:, self.order]
        m, updates = self._mixture_ordered(variables, x[0], y_ord, train, key)
        return -jnp.mean(jnp.sum(mixture_logpdf(m, y_ord), axis=-1)), updates

    def mixture(self, variables, x, y) -> Mixture:
        m, _ = self._mixture_ordered(variables, x, y[:, self.order])
        inv = np.argsort(self.order)
        return Mixture(*(a[:, inv] for a in m))

    def sample(self, variables, key, x):
        """Sequential over dims inside one scan; each step runs only net j (its parameter slice)."""
        single = self.module.clone(n_stack=1)
        B, d = x.shape[0], self.out_dim

        def step(y, inputs):
            j, k = inputs
            v_j = jax.tree_util.tree_map(lambda p: jax.lax.dynamic_slice_in_dim(p, j, 1, 0), variables)
            inp = jnp.concatenate([x, y * (jnp.arange(d) < j)], axis=-1)[None]
            (logits, mu, ls), _ = self._apply(v_j, inp, False, module=single)
            m = Mixture(jax.nn.log_softmax(logits[0], -1), mu[0], jnp.exp(self._logstd(ls[0])))
            y_j = _sample_mixture(k, m.log_weights, m.means, m.stds)
            m1 = Mixture(*(a[:, None, :] for a in m))
            return y.at[:, j].set(y_j), (mixture_mean(m1)[:, 0], mixture_std(m1)[:, 0])

        y, (means, stds) = jax.lax.scan(step, jnp.zeros((B, d)), (jnp.arange(d), jax.random.split(key, d)))
        inv = np.argsort(self.order)
        return y[:, inv], means.T[None][:, :, inv], stds.T[None][:, :, inv]

    def sample_members(self, variables, key, x, n):
        # each draw conditions dim j on the draws of dims < j: a forward pass per draw
        return jax.vmap(lambda k: self.sample(variables, k, x)[0][None])(jax.random.split(key, n))
