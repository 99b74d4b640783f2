"""Model configuration: one dataclass for all families. Fields left at 0 take the family's paper default when
`registry.resolve_config` resolves them; this module knows no family (the registry imports it, not the
reverse)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Annotated

import tyro

from ombrl.errors import ConfigError


@dataclass(frozen=True)
class ModelConfig:
    """Architecture and target definition of a dynamics model."""

    kind: Annotated[str, tyro.conf.arg(aliases=("--model",))] = "darmdn"  # the registry's first family
    """Model family: darmdn (autoregressive), dmdn (single mixture net) or ens (ensemble of DMDNs)."""
    n_components: int = 1
    """D, Gaussian components per mixture."""
    n_members: int = 0
    """K, ensemble members (ensembles only); 0 = the family's default (ens: the paper's 3; single models:
    1)."""
    hidden: int = 0
    """Hidden units per layer (Nhu); 0 = the paper's best for this kind (darmdn 200, dmdn/ens 500)."""
    n_layers: int = 0
    """Common hidden layers (Ncl); 0 = the paper's best for this kind (darmdn 2, dmdn/ens 3)."""
    lr: float = 0.0
    """Adam learning rate; 0 = the paper's best for this kind (darmdn 1e-3, dmdn/ens 3e-4)."""
    weight_decay: float = 0.0
    """Decoupled weight decay (AdamW) on all parameters; 0 = plain Adam."""
    batch_norm: bool = False
    """Batch normalization after each common layer (per net, over the batch)."""
    dropout: float = 0.0
    """Dropout rate after each common layer (0 = off)."""
    tanh_heads: bool = True
    """Mean and log-std heads get their own tanh hidden layer (the paper's tanh output heads)."""
    delta: bool = True
    """Predict s' - s (True) or s' (False) for the state dims."""
    min_logstd: float = -10.0
    """Soft lower bound of predicted log-std, in standardized target units."""
    max_logstd: float = 2.0
    """Soft upper bound of predicted log-std, in standardized target units."""
    order: tuple[int, ...] = field(default_factory=tuple)
    """darmdn: order of the output dims (indices into obs dims then reward); empty = env order, reward
    last."""
    bootstrap: bool = False
    """ens: members train on bootstrap resamples instead of independently shuffled copies."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "order", tuple(int(i) for i in self.order))
        if self.n_components < 1 or min(self.n_members, self.hidden, self.n_layers, self.lr) < 0:
            raise ConfigError("n_components must be >= 1; n_members, hidden, n_layers and lr >= 0; got "
                              f"n_components {self.n_components}, n_members {self.n_members}, hidden "
                              f"{self.hidden}, n_layers {self.n_layers}, lr {self.lr}")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"dropout must be in [0, 1), got {self.dropout}")
        if self.min_logstd >= self.max_logstd:
            raise ConfigError(f"min_logstd must be below max_logstd, got {self.min_logstd} and "
                              f"{self.max_logstd}")

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "ModelConfig":
        return ModelConfig(**{**d, "order": tuple(d.get("order", ()))})
