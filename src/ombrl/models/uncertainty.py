"""MOPO penalty heuristics u(s, a) from member means and stds, both [M, B, d] (M = 1 for single models)."""

from __future__ import annotations

import jax.numpy as jnp

from ombrl.errors import ConfigError

HEURISTICS = ("std", "ma", "mpd", "esd")


def max_aleatory(means, stds):
    """MA: max over members of ||sigma_l||_2 (for a single model, the norm of its predicted std)."""
    return jnp.max(jnp.linalg.norm(stds, axis=-1), axis=0)


def max_pairwise_difference(means, stds):
    """MPD: max over member pairs of ||mu_l - mu_l'||_2 (0 for a single model)."""
    diff = means[:, None] - means[None, :]  # [M,M,B,d]
    return jnp.max(jnp.linalg.norm(diff, axis=-1), axis=(0, 1))


def ensemble_std(means, stds):
    """ESD: norm over dims of the std of the equal mixture, sqrt(mean_l(s^2 + mu^2) - mean_l(mu)^2)."""
    var = jnp.mean(stds**2 + means**2, axis=0) - jnp.mean(means, axis=0) ** 2
    return jnp.linalg.norm(jnp.sqrt(jnp.maximum(var, 0.0)), axis=-1)


DISAGREEMENT = ("mpd", "esd")
"""Heuristics that measure the members' disagreement: MOPO's and OfflineRL-Kit's code take them over the
predicted next state only, not the reward."""


def uncertainty(heuristic: str, means, stds, state_dims: int | None = None):
    """[B] penalty u(s,a) by name: std (learned std; = MA for one member), ma, mpd, esd.

    means, stds [M, B, d]. With `state_dims`, the disagreement heuristics (mpd, esd) use only the first
    `state_dims` dims (the next state, as MOPO does); std and ma always use every dim, reward included."""
    fns = {"std": max_aleatory, "ma": max_aleatory, "mpd": max_pairwise_difference, "esd": ensemble_std}
    if heuristic not in fns:
        raise ConfigError(f"unknown uncertainty heuristic {heuristic!r}",
                          f"use one of: {', '.join(HEURISTICS)}")
    if state_dims is not None and heuristic in DISAGREEMENT:
        means, stds = means[..., :state_dims], stds[..., :state_dims]
    return fns[heuristic](means, stds)
