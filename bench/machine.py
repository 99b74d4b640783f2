"""The machine's dense float32 matmul rate, printed beside every benchmark table: speeds differ between
machines (81 and 254 GFLOP/s were measured on two 2-core machines of the same kind), ratios measured in one
run do not."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp


def matmul_gflops(n: int = 2048, reps: int = 20) -> float:
    """GFLOP/s of a jitted n x n float32 matmul on the default JAX device."""
    a = jnp.ones((n, n), jnp.float32)

    def square(x: jnp.ndarray) -> jnp.ndarray:
        return x @ x

    f = jax.jit(square)
    f(a).block_until_ready()
    t = time.perf_counter()
    for _ in range(reps):
        f(a).block_until_ready()
    return 2 * n**3 * reps / (time.perf_counter() - t) / 1e9


def print_machine(n: int = 2048) -> float:
    """Print and return the matmul rate (of n x n matrices; a smoke run passes a small n)."""
    rate = matmul_gflops(n)
    print(f"machine: dense float32 matmul {rate:.0f} GFLOP/s on {jax.devices()[0].platform} "
          f"({jax.device_count()} device(s))")
    return rate
