"""Per-sample, per-dimension univariate Gaussian mixtures: the common output every model gives metrics."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

LOG_SQRT_2PI = 0.5 * np.log(2 * np.pi)


class Mixture(NamedTuple):
    """For each sample i and output dim j, a mixture of C univariate Gaussians. Each field is [N, d, C]."""

    log_weights: jnp.ndarray
    """Log mixture weights; logsumexp over the last axis is 0."""
    means: jnp.ndarray
    """Component means."""
    stds: jnp.ndarray
    """Component standard deviations (> 0)."""


def gaussian_logpdf(y, mean, std):
    """log N(y; mean, std), elementwise."""
    z = (y - mean) / std
    return -0.5 * z * z - jnp.log(std) - LOG_SQRT_2PI


def mixture_logpdf(m: Mixture, y: jnp.ndarray) -> jnp.ndarray:
    """[N, d] log p_j(y_ij) for y [N, d], by log-sum-exp over components."""
    return jax.nn.logsumexp(m.log_weights + gaussian_logpdf(y[..., None], m.means, m.stds), axis=-1)


def mixture_cdf(m: Mixture, y: jnp.ndarray) -> jnp.ndarray:
    """[N, d] F_j(y_ij) for y [N, d]."""
    comp = jax.scipy.stats.norm.cdf(y[..., None], m.means, m.stds)
    return jnp.sum(jnp.exp(m.log_weights) * comp, axis=-1)


def mixture_mean(m: Mixture) -> jnp.ndarray:
    """[N, d] mean of each marginal."""
    return jnp.sum(jnp.exp(m.log_weights) * m.means, axis=-1)


def mixture_std(m: Mixture) -> jnp.ndarray:
    """[N, d] standard deviation of each marginal: sqrt(sum w (s^2 + mu^2) - mean^2)."""
    w = jnp.exp(m.log_weights)
    mean = jnp.sum(w * m.means, axis=-1)
    second = jnp.sum(w * (m.stds**2 + m.means**2), axis=-1)
    return jnp.sqrt(jnp.maximum(second - mean**2, 0.0))


def affine(m: Mixture, shift, scale) -> Mixture:
    """The mixture of scale * Y + shift, with [d] shift and scale (undoing standardization)."""
    return Mixture(m.log_weights, m.means * scale[:, None] + shift[:, None], m.stds * scale[:, None])


def equal_mixture(members: Mixture) -> Mixture:
    """Equal-weight mixture of K members given as [K, N, d, C] -> [N, d, K*C]."""
    k, n, d, c = members.means.shape
    def flat(a):
        return jnp.moveaxis(a, 0, 2).reshape(n, d, k * c)
    return Mixture(flat(members.log_weights) - jnp.log(k), flat(members.means), flat(members.stds))
