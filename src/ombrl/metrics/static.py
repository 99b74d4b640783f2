"""Static (one-step) metrics from ground truth y [N, d] and per-dim mixtures [N, d, C].

Definitions follow ramp-workflow's generative-regression scores, as used by the paper (DESIGN.md sec. 4).
Pure numpy/JAX array functions: no model internals.
"""

from __future__ import annotations

import numpy as np

from ombrl.models.mixture import Mixture, mixture_cdf, mixture_logpdf, mixture_mean

P_MIN = 1.4867195147342979e-06
LOG_P_MIN = float(np.log(P_MIN))


def r2_per_dim(y: np.ndarray, pred_mean: np.ndarray) -> np.ndarray:
    """[d] explained variance 1 - mean_i (y - E[y])^2 / var_i(y), var with 1/N."""
    y, pred_mean = np.asarray(y, np.float64), np.asarray(pred_mean, np.float64)
    return 1.0 - np.mean((y - pred_mean) ** 2, axis=0) / np.var(y, axis=0)


def ks_per_dim(pit: np.ndarray) -> np.ndarray:
    """[d] max_i |sort_i(F_ij) - i/N|, i = 0..N-1, for PIT values F [N, d]."""
    pit = np.sort(np.asarray(pit, np.float64), axis=0)
    n = pit.shape[0]
    return np.max(np.abs(pit - (np.arange(n) / n)[:, None]), axis=0)


def baseline_loglik(y: np.ndarray) -> np.ndarray:
    """[N, d] log-density of each y_ij under a Gaussian with dim j's own mean and std (1/N)."""
    y = np.asarray(y, np.float64)
    mu, sd = y.mean(axis=0), y.std(axis=0)
    return -0.5 * ((y - mu) / sd) ** 2 - np.log(sd) - 0.5 * np.log(2 * np.pi)


def _lr(logp: np.ndarray, valid: np.ndarray, base: np.ndarray, axis=None) -> np.ndarray:
    """exp(mean log p over valid entries - mean baseline log-lik over all entries)."""
    nll = -np.sum(np.where(valid, logp, 0.0), axis=axis) / np.sum(valid, axis=axis)
    return np.exp(-nll - np.mean(base, axis=axis))


def static_metrics(y: np.ndarray, mix: Mixture) -> dict:
    """R2, OR, LR, KS aggregated and per dim, and the PIT values F_j(y_ij) [N, d]."""
    y = np.asarray(y, np.float64)
    logp = np.asarray(mixture_logpdf(mix, y), np.float64)
    pit = np.asarray(mixture_cdf(mix, y), np.float64)
    valid = logp > LOG_P_MIN  # p > p_min, compared in log space so tiny stds cannot underflow
    base = baseline_loglik(y)
    r2 = r2_per_dim(y, np.asarray(mixture_mean(mix)))
    ks = ks_per_dim(pit)
    per_dim = {"R2": r2, "OR": 1.0 - valid.mean(axis=0), "LR": _lr(logp, valid, base, axis=0), "KS": ks}
    aggregate = {"R2": float(r2.mean()), "OR": float(1.0 - valid.mean()), "LR": float(_lr(logp, valid, base)),
                 "KS": float(ks.mean())}
    return {"aggregate": aggregate, "per_dim": {k: v.tolist() for k, v in per_dim.items()}, "pit": pit}
