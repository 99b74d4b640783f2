"""Whether a benchmark's optional packages (pyproject.toml's extras: bench = PyTorch and Stable-Baselines3,
sweep = Ray Tune) are installed, and the line that says how to install them; every benchmark skips or
refuses what needs them through these, rather than failing with an ImportError."""

from __future__ import annotations

import importlib.util
import os

INSTALL = {"bench": "pip install -e '.[bench]' (torch==2.13.0, stable-baselines3==2.9.2)",
           "sweep": "pip install -e '.[sweep]' (ray[tune]==2.60.0)"}
"""How to install each extra."""
BASELINES = ("torch", "stable_baselines3")
"""The bench extra's modules: the baselines SB3 and PyTorch."""


def have(*modules: str) -> bool:
    """Whether every module is installed (found, not imported: importing torch alone takes seconds)."""
    return all(importlib.util.find_spec(m) is not None for m in modules)


def _missing(modules: tuple[str, ...], extra: str) -> str:
    return f"{' and '.join(m for m in modules if not have(m))} not installed; {INSTALL[extra]}"


def skipped(what: str, modules: tuple[str, ...] = BASELINES, extra: str = "bench") -> str:
    """The line printed in place of a measurement whose packages are missing."""
    return f"{what}: skipped, {_missing(modules, extra)}"


def require(script: str, modules: tuple[str, ...] = BASELINES, extra: str = "bench") -> None:
    """Exit with a clear message when `script` cannot run its full size without `modules`."""
    if not have(*modules):
        raise SystemExit(f"{script} needs the {extra} extra: {_missing(modules, extra)}")


def fast_compile() -> None:
    """Have XLA compile without its backend optimizations, which halves a smoke run's compile time (its
    numbers mean nothing anyway). Call it before JAX first computes: XLA reads XLA_FLAGS when its backend
    starts."""
    flag = "--xla_backend_optimization_level=0"
    flags = os.environ.get("XLA_FLAGS", "")
    if flag not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {flag}".strip()
