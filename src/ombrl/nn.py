"""Vectorized layers: S independent nets (ensemble members or autoregressive dims) in one einsum."""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


def torch_uniform(fan_in: int):
    """PyTorch's `nn.Linear` default for kernels and biases alike: U(-1/sqrt(fan_in), 1/sqrt(fan_in))."""
    bound = 1.0 / fan_in**0.5
    return lambda key, shape, dtype=jnp.float32: jax.random.uniform(key, shape, dtype, -bound, bound)


class StackedDense(nn.Module):
    """S parallel dense layers: [S, B, in] -> [S, B, out], one kernel [S, in, out] per layer."""

    n_stack: int
    features: int
    weight_init: str = "lecun"
    """"lecun" (flax's default: truncated normal 1/sqrt(fan_in), zero bias) or "torch" (PyTorch's default)."""

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        if self.weight_init == "torch":
            k_init = b_init = torch_uniform(x.shape[-1])
        else:
            k_init = nn.initializers.lecun_normal(in_axis=-2, out_axis=-1, batch_axis=(0,))
            b_init = nn.initializers.zeros
        kernel = self.param("kernel", k_init, (self.n_stack, x.shape[-1], self.features))
        bias = self.param("bias", b_init, (self.n_stack, 1, self.features))
        return jnp.einsum("sbi,sio->sbo", x, kernel) + bias


class StackedLayerNorm(nn.Module):
    """LayerNorm over the features of each of S stacked nets: [S, B, H]; a scale and bias [S, 1, H]."""

    n_stack: int
    epsilon: float = 1e-5
    """Added to the variance (PyTorch's nn.LayerNorm default)."""

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        scale = self.param("scale", nn.initializers.ones, (self.n_stack, 1, x.shape[-1]))
        bias = self.param("bias", nn.initializers.zeros, (self.n_stack, 1, x.shape[-1]))
        mean = jnp.mean(x, axis=-1, keepdims=True)
        var = jnp.mean(jnp.square(x - mean), axis=-1, keepdims=True)
        return (x - mean) * jax.lax.rsqrt(var + self.epsilon) * scale + bias


class StackedMLP(nn.Module):
    """S MLPs with `n_layers` common ReLU layers and one output head per entry of `head_sizes`.

    Heads listed in `tanh_heads` get their own tanh hidden layer before the linear output (the paper's
    "two output heads with tanh activations" for the mean and the standard deviation).
    """

    n_stack: int
    hidden: int
    n_layers: int
    head_sizes: Sequence[int]
    tanh_heads: Sequence[bool]
    dropout: float = 0.0
    batch_norm: bool = False
    weight_init: str = "lecun"
    """Weight initialization of every layer (see StackedDense)."""
    layer_norm: bool = False
    """LayerNorm after each hidden layer's dense, before its ReLU (per stacked net)."""

    @nn.compact
    def __call__(self, x: jnp.ndarray, train: bool = False) -> list[jnp.ndarray]:
        for _ in range(self.n_layers):
            x = StackedDense(self.n_stack, self.hidden, self.weight_init)(x)
            if self.layer_norm:
                x = StackedLayerNorm(self.n_stack)(x)
            if self.batch_norm:
                # normalize over the batch axis only, separately for each stacked net
                x = nn.BatchNorm(use_running_average=not train, axis=(0, 2), momentum=0.9)(x)
            x = nn.relu(x)
            if self.dropout > 0:
                x = nn.Dropout(self.dropout, deterministic=not train)(x)
        outs = []
        for size, tanh in zip(self.head_sizes, self.tanh_heads):
            h = nn.tanh(StackedDense(self.n_stack, self.hidden, self.weight_init)(x)) if tanh else x
            outs.append(StackedDense(self.n_stack, size, self.weight_init)(h))
        return outs
