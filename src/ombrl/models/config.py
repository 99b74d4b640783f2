"""Model configuration: one dataclass for all three families, with the paper's appendix-A defaults."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Annotated

import tyro

from ombrl.errors import ConfigError


def _family(name: str):
    # imported here: the registry imports the nets, which import this module
    from ombrl.models.registry import family

    return family(name)


@dataclass(frozen=True)
class ModelConfig:
    """Architecture and target definition of a dynamics model."""

    kind: Annotated[str, tyro.conf.arg(aliases=("--model",))] = "darmdn"
    """Model family: darmdn (autoregressive), dmdn (single mixture net) or ens (ensemble of DMDNs)."""
    n_components: int = 1
    """D, Gaussian components per mixture."""
    n_members: int = 3
    """K, ensemble members (ens only; the paper uses 3)."""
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
        _family(self.kind)
        object.__setattr__(self, "order", tuple(int(i) for i in self.order))
        if min(self.n_components, self.n_members) < 1 or min(self.hidden, self.n_layers, self.lr) < 0:
            raise ConfigError("n_components and n_members must be >= 1; hidden, n_layers and lr >= 0")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"dropout must be in [0, 1), got {self.dropout}")
        if self.min_logstd >= self.max_logstd:
            raise ConfigError("min_logstd must be below max_logstd")

    def resolve(self) -> "ModelConfig":
        """This config with its family's paper defaults filled in for 0 fields, and one member unless an
        ensemble."""
        f = _family(self.kind)
        return replace(self, hidden=self.hidden or f.hidden, n_layers=self.n_layers or f.n_layers,
                       lr=self.lr or f.lr, n_members=self.n_members if f.ensemble else 1)

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "ModelConfig":
        return ModelConfig(**{**d, "order": tuple(d.get("order", ()))})
