"""The model families: one public contract every dynamics net implements, and the registry of families.

A family is a network class implementing `DynamicsNet` plus one `Family` entry in `FAMILIES` (its paper
defaults, default MOPO penalty and the configs the contract test exercises). Everything else (trainer,
`FittedModel`, MOPO, the CLI, the contract test) asks the registry or the net, never a family's name, so a
new family is one new file and one entry here.

Shapes: S = parallel data streams (K for an ensemble, 1 otherwise), B batch, d output dims, C components.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, runtime_checkable

from ombrl.errors import ConfigError
from ombrl.models.nets import AutoregressiveNet, MixtureNet


@runtime_checkable
class DynamicsNet(Protocol):
    """A density net over standardized targets y given standardized inputs x = (s, a)."""

    in_dim: int
    """Input dims (obs + action)."""
    out_dim: int
    """Target dims d (obs + reward)."""
    cfg: Any
    """The resolved `ModelConfig` it was built from."""

    @property
    def n_streams(self) -> int:
        """S: how many data streams train in parallel (one per ensemble member, else 1)."""

    @property
    def n_members(self) -> int:
        """M: members whose means and stds `sample` returns (1 for single models)."""

    @property
    def conditions_on_targets(self) -> bool:
        """Whether `mixture` of dim j conditions on the true y_<j (autoregressive), so it needs y."""

    def init(self, key) -> dict:
        """Fresh variables (params, and batch statistics where used)."""

    def loss(self, variables: dict, key, x, y, train: bool = True) -> tuple[Any, dict]:
        """x [S,B,in], y [S,B,d] -> (mean NLL per sample, updated batch statistics)."""

    def mixture(self, variables: dict, x, y=None):
        """x [B,in] (and y [B,d] where it conditions on targets) -> per-dim Mixture [B,d,C]."""

    def sample(self, variables: dict, key, x) -> tuple[Any, Any, Any]:
        """x [B,in] -> (y [B,d] one draw, member means [M,B,d], member stds [M,B,d])."""


@dataclass(frozen=True)
class Family:
    """One model family: how to build its net and what the paper used for it."""

    name: str
    """Name on the command line (--model NAME)."""
    description: str
    """One line for --help and reports."""
    build: Callable[[int, int, Any], DynamicsNet]
    """(in_dim, out_dim, resolved ModelConfig) -> the net."""
    hidden: int
    """Paper default hidden units per layer (Nhu; appendix A, D4RL random)."""
    n_layers: int
    """Paper default common hidden layers (Ncl)."""
    lr: float
    """Paper default Adam learning rate."""
    heuristic: str
    """Default MOPO penalty heuristic u(s, a)."""
    ensemble: bool = False
    """Whether n_members applies (and with it the disagreement heuristics)."""
    test_variants: dict[str, dict] = field(default_factory=dict)
    """ModelConfig overrides (beyond the family's name) the contract test trains and checks."""


FAMILIES: dict[str, Family] = {f.name: f for f in (
    Family("darmdn", "autoregressive: one mixture net per output dim, conditioned on the previous dims",
           AutoregressiveNet, 200, 2, 1e-3, "std",
           test_variants={"": {}, "2-reordered": {"n_components": 2, "order": (2, 0, 1)}}),
    Family("dmdn", "one mixture net of diagonal Gaussians over all dims", MixtureNet, 500, 3, 3e-4, "std",
           test_variants={"": {}, "3": {"n_components": 3}}),
    Family("ens", "ensemble of K DMDNs, stacked in one vectorized net (MOPO's model)", MixtureNet,
           500, 3, 3e-4, "ma", ensemble=True,
           test_variants={"": {"n_members": 3},
                          "bootstrap-bn-dropout": {"n_members": 2, "bootstrap": True, "batch_norm": True,
                                                   "dropout": 0.1}}),
)}
KINDS = tuple(FAMILIES)


def family(name: str) -> Family:
    """The registered family `name`; a clear error naming the registered ones otherwise."""
    if name not in FAMILIES:
        raise ConfigError(f"unknown model {name!r}", f"use one of: {', '.join(FAMILIES)}")
    return FAMILIES[name]
