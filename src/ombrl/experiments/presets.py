"""The paper's optimal hyperparameters per dataset level and model (its Table 4), in one place.

`ombrl train-model --preset paper` and `ombrl mopo --preset paper` read them by the dataset's level; options
given explicitly on the command line still win.
"""

from __future__ import annotations

from dataclasses import dataclass

from ombrl.errors import ConfigError
from ombrl.report.literature import LEVELS, PAPER_ENV, dataset_level

__all__ = ["LEVELS", "PAPER_ENV", "TABLE4", "PaperSetting", "dataset_level", "paper_setting"]


@dataclass(frozen=True)
class PaperSetting:
    """One row of the paper's Table 4."""

    lr: float
    """Adam learning rate of the model."""
    hidden: int
    """Hidden units per layer (Nhu)."""
    n_layers: int
    """Common hidden layers (Ncl)."""
    horizon: int
    """MOPO rollout horizon h."""
    penalty: float
    """MOPO penalty lambda."""
    heuristic: str
    """Uncertainty heuristic u (std for single models)."""


TABLE4: dict[str, dict[str, PaperSetting]] = {
    "random": {"dmdn": PaperSetting(3e-4, 500, 3, 5, 0.1, "std"),
               "darmdn": PaperSetting(1e-3, 200, 2, 100, 1.0, "std"),
               "ens": PaperSetting(3e-4, 500, 3, 5, 5.0, "esd")},
    "medium": {"dmdn": PaperSetting(3e-4, 500, 3, 5, 0.1, "std"),
               "darmdn": PaperSetting(1e-3, 200, 1, 5, 0.1, "std"),
               "ens": PaperSetting(3e-4, 500, 3, 50, 25.0, "esd")},
    "medium-replay": {"dmdn": PaperSetting(3e-4, 500, 3, 5, 0.1, "std"),
                      "darmdn": PaperSetting(1e-3, 200, 2, 100, 0.1, "std"),
                      "ens": PaperSetting(3e-4, 500, 3, 50, 5.0, "mpd")},
    # the paper gives no DMDN row for medium-expert
    "medium-expert": {"darmdn": PaperSetting(1e-3, 200, 1, 100, 0.1, "std"),
                      "ens": PaperSetting(3e-4, 200, 3, 5, 0.1, "esd")},
}


def paper_setting(dataset_name: str, kind: str, env: str) -> PaperSetting:
    """Table 4's row for the dataset's level and the model family (Hopper datasets only)."""
    if env != PAPER_ENV:
        raise ConfigError(f"no paper preset for {env}: the paper tuned its hyperparameters on {PAPER_ENV} "
                          "only",
                          "pass --horizon/--penalty/--heuristic (mopo) or --hidden/--n-layers/--lr "
                          "(train-model) explicitly instead of --preset paper")
    level = dataset_level(dataset_name)
    if kind not in TABLE4[level]:
        raise ConfigError(f"the paper gives no {kind} setting for {level} (Table 4 has "
                          f"{', '.join(TABLE4[level])})", "pass the hyperparameters explicitly")
    return TABLE4[level][kind]
