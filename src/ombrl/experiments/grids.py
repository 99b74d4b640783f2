"""Hyperparameter grids: the paper's (appendix A) and grid files a user writes (JSON, or YAML with PyYAML).

A model grid maps a family to lists of ModelConfig fields, e.g. {"darmdn": {"lr": [1e-3, 3e-4],
"hidden": [50, 100, 200], "n_layers": [1, 2]}}; an agent grid maps MOPOConfig fields to lists, e.g.
{"horizon": [1, 5], "penalty": [0.1, 1]}, and "heuristic" is swept only for ensembles.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import fields
from pathlib import Path

from ombrl.errors import ConfigError

PAPER_MODEL_GRID: dict[str, dict[str, list]] = {
    "darmdn": {"lr": [1e-3, 3e-4], "hidden": [50, 100, 200], "n_layers": [1, 2]},
    "dmdn": {"lr": [1e-3, 3e-4], "hidden": [100, 200, 500], "n_layers": [2, 3, 4]},
}
PAPER_AGENT_GRID: dict[str, list] = {"horizon": [1, 5, 50, 100], "penalty": [0.1, 1.0, 5.0, 25.0],
                                     "heuristic": ["ma", "mpd", "esd"]}
ENSEMBLE_ONLY = ("heuristic",)
"""Agent-grid fields swept only on ensembles (single models use their learned std)."""


def load_grid(spec: str, paper: dict) -> dict:
    """`paper` for "paper", else the grid in the file `spec` (.json, or .yaml/.yml with PyYAML)."""
    if spec == "paper":
        return paper
    path = Path(spec)
    if not path.is_file():
        raise ConfigError(f"grid {spec!r} is neither 'paper' nor a file",
                          "pass --grid paper or a JSON/YAML file")
    try:
        if path.suffix in (".yaml", ".yml"):
            try:
                import yaml
            except ImportError:
                raise ConfigError("YAML grids need PyYAML",
                                  "pip install pyyaml, or write the grid as JSON") from None
            grid = yaml.safe_load(path.read_text())
        else:
            grid = json.loads(path.read_text())
    except ValueError as e:
        raise ConfigError(f"grid file {path} does not parse ({e})", "fix its syntax") from None
    if not isinstance(grid, dict) or not grid:
        raise ConfigError(f"grid file {path} must hold a non-empty mapping",
                          "see `ombrl sweep models --help`")
    return grid


def _check_fields(grid: dict, cls: type, where: str) -> None:
    names = {f.name for f in fields(cls)}
    for k, v in grid.items():
        if k not in names:
            raise ConfigError(f"{where}: unknown field {k!r}", f"use fields of {cls.__name__}: "
                              + ", ".join(sorted(names)))
        if not isinstance(v, list) or not v:
            raise ConfigError(f"{where}: {k} must be a non-empty list of values, got {v!r}")


def expand(grid: dict[str, list]) -> list[dict]:
    """Every combination of the grid's values, in a stable order."""
    keys = list(grid)
    return [dict(zip(keys, values)) for values in itertools.product(*(grid[k] for k in keys))]


def model_points(grid: dict) -> list[tuple[str, dict]]:
    """(family, ModelConfig overrides) for every point of a model grid."""
    from ombrl.models.config import ModelConfig
    from ombrl.models.registry import family

    out = []
    for fam, sub in grid.items():
        family(fam)
        if not isinstance(sub, dict):
            raise ConfigError(f"model grid: {fam} must map fields to lists, got {sub!r}")
        _check_fields(sub, ModelConfig, f"model grid {fam}")
        out += [(fam, p) for p in expand(sub)]
    return out


def agent_points(grid: dict, ensemble: bool) -> list[dict]:
    """MOPOConfig overrides for every point of an agent grid (heuristics only for ensembles)."""
    from ombrl.mopo.train import MOPOConfig

    _check_fields(grid, MOPOConfig, "agent grid")
    sub = {k: v for k, v in grid.items() if ensemble or k not in ENSEMBLE_ONLY}
    return expand(sub)


def point_name(params: dict) -> str:
    """A folder-safe name of a grid point: lr0.001-hidden200-n_layers1."""
    def fmt(v) -> str:
        return f"{v:g}" if isinstance(v, float) else str(v)
    return "-".join(f"{k}{fmt(v)}" for k, v in params.items()) or "default"
