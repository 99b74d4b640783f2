"""The behavior policies of dataset generation in fixed-order arithmetic: the same bits on every x86 CPU.

XLA compiles a policy for the host's instruction set. The summation order of its matrix products and its
use of fused multiply-adds follow the vector width, so an action differs in its last bits between an AVX2
and an AVX-512 machine, and the hopper's dynamics grow that into another dataset. Here every value comes
from numpy's elementwise +, -, *, / and sqrt, one ufunc call per IEEE operation, in an order this code
fixes. Each such operation is correctly rounded whatever SIMD width numpy picks, so the result is the same
bits everywhere. Matrix products sum their terms in a fixed pairwise tree; exp, log and cos are polynomials
evaluated the same way, not libm's or numpy's SIMD kernels, whose last bits depend on the machine. The
noise is numpy's PCG64, integer arithmetic.
"""

from __future__ import annotations

import numpy as np

from ombrl.agents.sac import LOG_STD_MAX, LOG_STD_MIN

_INV_LN2 = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # ln 2 with 21 trailing zero bits: k * _LN2_HI is exact for |k| < 2^21
_LN2_LO = 1.90821492927058770002e-10
_TWO_PI = 6.283185307179586
_EXP_COEFFS = tuple(1.0 / float(np.prod(np.arange(1, n + 1, dtype=np.float64))) for n in range(14, -1, -1))
_COS_COEFFS = tuple((-1.0) ** n / float(np.prod(np.arange(1, 2 * n + 1, dtype=np.float64)))
                    for n in range(11, -1, -1))
_LOG_COEFFS = tuple(1.0 / (2 * n + 1) for n in range(12, -1, -1))


def _horner(x: np.ndarray, coeffs: tuple[float, ...]) -> np.ndarray:
    """sum c_i x^(n-i) for coeffs c_0..c_n (highest power first), one multiply and one add per term."""
    acc = np.full_like(x, coeffs[0])
    for c in coeffs[1:]:
        acc = np.add(np.multiply(acc, x), c)
    return acc


def exp64(x: np.ndarray) -> np.ndarray:
    """exp of float64 values (relative error ~1e-16), in machine-independent arithmetic."""
    x = np.clip(np.asarray(x, np.float64), -700.0, 700.0)
    k = np.rint(np.multiply(x, _INV_LN2))
    r = np.subtract(np.subtract(x, np.multiply(k, _LN2_HI)), np.multiply(k, _LN2_LO))  # |r| <= 0.35
    return np.ldexp(_horner(r, _EXP_COEFFS), k.astype(np.int32))


def log64(x: np.ndarray) -> np.ndarray:
    """Natural log of positive float64 values (relative error ~1e-16), in machine-independent arithmetic."""
    m, e = np.frexp(np.asarray(x, np.float64))  # m in [0.5, 1), exact
    low = m < 0.7071067811865476
    m = np.where(low, np.multiply(m, 2.0), m)  # now in [sqrt(1/2), sqrt(2))
    e = np.subtract(e, low.astype(e.dtype)).astype(np.float64)
    s = np.divide(np.subtract(m, 1.0), np.add(m, 1.0))  # |s| <= 0.172; log m = 2 atanh s
    log_m = np.multiply(np.multiply(_horner(np.multiply(s, s), _LOG_COEFFS), s), 2.0)
    return np.add(np.add(np.multiply(e, _LN2_LO), log_m), np.multiply(e, _LN2_HI))


def cos_2pi(u: np.ndarray) -> np.ndarray:
    """cos(2 pi u) of float64 values, in machine-independent arithmetic."""
    v = np.abs(np.subtract(u, np.rint(u)))  # in [0, 1/2], exact; cos is even and 1-periodic in u
    flip = v > 0.25
    w = np.where(flip, np.subtract(0.5, v), v)  # in [0, 1/4]: cos(2 pi v) = -cos(2 pi (1/2 - v))
    t = np.multiply(w, _TWO_PI)
    c = _horner(np.multiply(t, t), _COS_COEFFS)
    return np.where(flip, np.negative(c), c)


def tanh64(x: np.ndarray) -> np.ndarray:
    """tanh of float64 values, in machine-independent arithmetic."""
    e = exp64(np.multiply(np.abs(x), -2.0))
    t = np.divide(np.subtract(1.0, e), np.add(1.0, e))
    return np.where(x < 0, np.negative(t), t)


class NormalStream:
    """Standard normal float32 draws from a seeded PCG64: Box-Muller on 53-bit uniforms."""

    def __init__(self, seed: int | tuple[int, ...]) -> None:
        self._bits = np.random.PCG64(np.random.SeedSequence(seed))

    def uniforms(self, n: int) -> np.ndarray:
        """n uniforms in [0, 1) with 53 random bits each."""
        raw = self._bits.random_raw(n)
        return np.multiply((raw >> np.uint64(11)).astype(np.float64), 2.0 ** -53)

    def normal(self, shape: tuple[int, ...]) -> np.ndarray:
        n = int(np.prod(shape))
        u = self.uniforms(2 * n)
        u1 = np.subtract(1.0, u[:n])  # in (0, 1]: log is finite
        radius = np.sqrt(np.multiply(log64(u1), -2.0))
        return np.multiply(radius, cos_2pi(u[n:])).astype(np.float32).reshape(shape)


def dense(x: np.ndarray, kernel: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """x [n, k] @ kernel [k, m] + bias [m] in float32: products rounded one by one, summed in a fixed
    pairwise tree over k, then the bias added."""
    terms = np.multiply(x[:, :, None], kernel[None, :, :])  # [n, k, m]
    while terms.shape[1] > 1:
        if terms.shape[1] % 2:
            terms = np.concatenate([terms, np.zeros_like(terms[:, :1])], axis=1)
        terms = np.add(terms[:, 0::2], terms[:, 1::2])
    return np.add(terms[:, 0], bias)


class ExactActor:
    """The SAC actor's stochastic policy (tanh-squashed Gaussian), [n, ds] observations -> [n, da] actions.

    `params` is the actor's parameter tree as SAC's Actor module writes it: hidden layers Dense_0 ..
    Dense_{L-1} with ReLU, then the mean head Dense_L and the log-std head Dense_{L+1}."""

    def __init__(self, params: dict, seed: int) -> None:
        layers = params["params"] if "params" in params else params
        names = sorted(layers, key=lambda s: int(s.split("_")[-1]))
        self.layers = [(np.asarray(layers[k]["kernel"], np.float32),
                        np.asarray(layers[k]["bias"], np.float32)) for k in names]
        self.noise = NormalStream(seed)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, np.float32)
        for kernel, bias in self.layers[:-2]:
            x = np.maximum(dense(x, kernel, bias), np.float32(0))
        mean = dense(x, *self.layers[-2])
        log_std = np.clip(dense(x, *self.layers[-1]), np.float32(LOG_STD_MIN), np.float32(LOG_STD_MAX))
        std = exp64(log_std).astype(np.float32)
        u = np.add(mean, np.multiply(std, self.noise.normal(mean.shape)))
        return tanh64(u).astype(np.float32)


def random_actor_params(obs_dim: int, action_dim: int, hidden: int, n_layers: int, seed: int) -> dict:
    """A randomly initialized actor, PyTorch's nn.Linear default: weights and biases uniform in
    +-1/sqrt(fan_in), from 24-bit uniforms of a seeded PCG64 (exact on every machine; a stream of its own,
    apart from the actions' noise of the same seed)."""
    bits = NormalStream((seed, 1))
    sizes = [obs_dim] + [hidden] * n_layers
    shapes = [(a, b) for a, b in zip(sizes[:-1], sizes[1:])] + [(hidden, action_dim)] * 2
    out = {}
    for i, (fan_in, fan_out) in enumerate(shapes):
        bound = 1.0 / np.sqrt(np.float64(fan_in))

        def draw(n: int) -> np.ndarray:
            u = np.floor(np.multiply(bits.uniforms(n), 2.0 ** 24))  # 24-bit grid: 2u - 1 is exact
            return np.multiply(np.subtract(np.multiply(u, 2.0 ** -23), 1.0), bound).astype(np.float32)

        out[f"Dense_{i}"] = {"kernel": draw(fan_in * fan_out).reshape(fan_in, fan_out), "bias": draw(fan_out)}
    return {"params": out}
