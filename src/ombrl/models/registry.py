"""The model families: one public contract every dynamics net implements, and the registry of families.

A family is a network class implementing `DynamicsNet` plus one `Family` entry in `FAMILIES` (its paper
defaults, its capabilities: whether it is an ensemble, which family it is derived from, its default MOPO
heuristic; and its settings elsewhere: its model HPO grids, its demo model). Everything else (trainer,
`FittedModel`, MOPO, the CLI, the protocol, the demo, the report) asks the registry or the net, never a
family's name, so a new family is one new file and one entry here (a test checks that no other module
names a family, outside the paper's own tables, which it checks name registered families).

Shapes: S = parallel data streams (K for an ensemble, 1 otherwise), B batch, d output dims, C components.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Callable, Protocol, runtime_checkable

from ombrl.errors import ConfigError
from ombrl.models.config import ModelConfig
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

    def sample_members(self, variables: dict, key, x, n: int) -> Any:
        """x [B,in] -> y [n,M,B,d]: n draws from each member's own distribution (a single model's own)."""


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
    default_heuristic: str
    """MOPO penalty heuristic u(s, a) used for this family where none is chosen (the demo)."""
    ensemble: bool = False
    """Whether n_members applies (and with it the disagreement heuristics)."""
    default_members: int = 1
    """K when the config leaves n_members at 0."""
    derived_from: str | None = None
    """The family whose selected architecture this one reuses instead of its own HPO (ENS: K copies of the
    best DMDN, as the paper builds it)."""
    grids: dict[str, dict[str, list]] = field(default_factory=dict)
    """Its model HPO grids (ModelConfig field -> values) by scale: "paper" (the paper's appendix A) and
    the smaller ones of the `reproduce` presets of that name; none for a derived family."""
    demo: dict[str, Any] = field(default_factory=dict)
    """ModelConfig fields of its model in `make demo` (smaller than the paper's, so that the demo ends in
    about a minute on 2 cores); {} = the paper defaults."""


FAMILIES: dict[str, Family] = {f.name: f for f in (
    Family(name="darmdn",
           description="autoregressive: one mixture net per output dim, conditioned on the previous dims",
           build=AutoregressiveNet, hidden=200, n_layers=2, lr=1e-3, default_heuristic="std",
           grids={"paper": {"lr": [1e-3, 3e-4], "hidden": [50, 100, 200], "n_layers": [1, 2]},
                  "quick": {"hidden": [64, 128], "n_layers": [1, 2]},
                  "smoke": {"hidden": [16], "n_layers": [1]}},
           demo={"hidden": 64, "n_layers": 2}),
    Family(name="dmdn", description="one mixture net of diagonal Gaussians over all dims",
           build=MixtureNet, hidden=500, n_layers=3, lr=3e-4, default_heuristic="std",
           grids={"paper": {"lr": [1e-3, 3e-4], "hidden": [100, 200, 500], "n_layers": [2, 3, 4]},
                  "quick": {"hidden": [128, 256], "n_layers": [2]},
                  "smoke": {"hidden": [16, 32], "n_layers": [1]}},
           demo={"hidden": 128, "n_layers": 2}),
    Family(name="ens", description="ensemble of K DMDNs, stacked in one vectorized net (MOPO's model)",
           build=MixtureNet, hidden=500, n_layers=3, lr=3e-4, default_heuristic="esd", ensemble=True,
           default_members=3, derived_from="dmdn", demo={"hidden": 128, "n_layers": 2}),
)}
KINDS = tuple(FAMILIES)


def family(name: str) -> Family:
    """The registered family `name`; a clear error naming the registered ones otherwise."""
    if name not in FAMILIES:
        raise ConfigError(f"unknown model {name!r}", f"use one of: {', '.join(FAMILIES)}")
    return FAMILIES[name]


def model_grid(scale: str) -> dict[str, dict[str, list]]:
    """The model HPO grid of every family with one at `scale` (a key of `Family.grids`), in registry order:
    family -> ModelConfig field -> values (fresh lists, so that a caller's edit stays its own)."""
    return {f.name: {k: list(v) for k, v in f.grids[scale].items()} for f in FAMILIES.values()
            if scale in f.grids}


def derived_families(source: str) -> list[Family]:
    """The families built from `source`'s selected architecture (ENS from DMDN)."""
    return [f for f in FAMILIES.values() if f.derived_from == source]


def resolve_config(cfg: ModelConfig) -> ModelConfig:
    """`cfg` with its family's paper defaults filled in for 0 fields; n_members is refused on a single
    model rather than silently dropped."""
    f = family(cfg.kind)
    if not f.ensemble and cfg.n_members > 1:
        raise ConfigError(f"n_members = {cfg.n_members} but {cfg.kind} is not an ensemble",
                          "drop --n-members, or use an ensemble family ("
                          + ", ".join(g.name for g in FAMILIES.values() if g.ensemble) + ")")
    return replace(cfg, hidden=cfg.hidden or f.hidden, n_layers=cfg.n_layers or f.n_layers, lr=cfg.lr or f.lr,
                   n_members=(cfg.n_members or f.default_members) if f.ensemble else 1)


def build_net(cfg: ModelConfig, in_dim: int, out_dim: int) -> DynamicsNet:
    """The family `cfg.kind`'s net for `in_dim` inputs and `out_dim` targets (config resolved first)."""
    cfg = resolve_config(cfg)
    return family(cfg.kind).build(in_dim, out_dim, cfg)
