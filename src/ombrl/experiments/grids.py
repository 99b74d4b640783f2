"""Hyperparameter grids: the paper's (appendix A) and grid files a user writes (JSON, or YAML with PyYAML).

A model grid maps a family to lists of ModelConfig fields, e.g. {"darmdn": {"lr": [1e-3, 3e-4],
"hidden": [50, 100, 200], "n_layers": [1, 2]}}; an agent grid maps MOPOConfig fields to lists, e.g.
{"horizon": [1, 5], "penalty": [0.1, 1]}, and "heuristic" is swept only for ensembles.
"""

from __future__ import annotations

import itertools
import json
import types
from dataclasses import MISSING, fields
from pathlib import Path
from typing import Annotated, Literal, Union, get_args, get_origin, get_type_hints

from ombrl.errors import ConfigError
from ombrl.models.registry import model_grid

PAPER_MODEL_GRID: dict[str, dict[str, list]] = model_grid("paper")
"""The paper's model HPO grid (appendix A): each family's own, from the registry."""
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
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"grid file {path} cannot be read as text ({e})",
                          "pass a UTF-8 JSON or YAML file") from None
    if path.suffix in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:
            raise ConfigError("YAML grids need PyYAML",
                              "pip install pyyaml, or write the grid as JSON") from None
        try:
            grid = yaml.safe_load(text)
        except yaml.YAMLError as e:
            mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
            where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
            problem = getattr(e, "problem", None) or str(e).splitlines()[0]
            raise ConfigError(f"grid file {path} is not valid YAML{where}: {problem}",
                              f"fix the YAML syntax{where}; e.g. "
                              "darmdn: {hidden: [100, 200]}") from None
    else:
        try:
            grid = json.loads(text)
        except json.JSONDecodeError as e:
            raise ConfigError(f"grid file {path} is not valid JSON at line {e.lineno}, column {e.colno}: "
                              f"{e.msg}",
                              f"fix the JSON syntax at line {e.lineno}; e.g. "
                              '{"darmdn": {"hidden": [100, 200]}}') from None
    if not isinstance(grid, dict) or not grid:
        raise ConfigError(f"grid file {path} must hold a non-empty mapping",
                          "see `ombrl sweep models --help`")
    return grid


def _value_fits(value, hint) -> bool:
    """Whether a grid value has the type of the config field it sets (bool is not a number here)."""
    origin, args = get_origin(hint), get_args(hint)
    if origin is Annotated:
        return _value_fits(value, args[0])
    if origin is Literal:
        return value in args
    if origin in (Union, types.UnionType):
        return any(_value_fits(value, a) for a in args)
    if hint is type(None):
        return value is None
    if origin is tuple:
        return isinstance(value, (list, tuple)) and all(_value_fits(v, args[0]) for v in value)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, hint) if isinstance(hint, type) else True


def _check_fields(grid: dict, cls: type, where: str, reserved: dict[str, str] | None = None) -> None:
    """ConfigError on a grid field `cls` lacks, one the sweep sets itself (`reserved`: field -> how it is
    set), a value of the wrong type, or two values that would name the same point (its folder)."""
    names = {f.name for f in fields(cls)}
    hints = get_type_hints(cls, include_extras=True)
    for k, v in grid.items():
        if k in (reserved or {}):
            raise ConfigError(f"{where}: {k} cannot be a grid field", reserved[k])
        if k not in names:
            raise ConfigError(f"{where}: unknown field {k!r}", f"use fields of {cls.__name__}: "
                              + ", ".join(sorted(names)))
        if not isinstance(v, list) or not v:
            raise ConfigError(f"{where}: {k} must be a non-empty list of values, got {v!r}")
        bad = [x for x in v if not _value_fits(x, hints[k])]
        if bad:
            raise ConfigError(f"{where}: {k} = {bad[0]!r} is not a valid {k} ({_type_name(hints[k])})",
                              f"list values like {_example(cls, k)!r}")
        shown = [_fmt(x) for x in v]
        same = sorted({s for s in shown if shown.count(s) > 1})
        if same:
            raise ConfigError(f"{where}: {k} lists {same[0]} twice (its points would share a name and a "
                              "folder)", "list each value once; floats must differ in 6 significant digits")


def _type_name(hint) -> str:
    return str(hint).replace("typing.", "").replace("<class '", "").replace("'>", "")


def _example(cls: type, name: str):
    f = next(f for f in fields(cls) if f.name == name)
    default = f.default_factory() if f.default_factory is not MISSING else f.default
    return [default]


def expand(grid: dict[str, list]) -> list[dict]:
    """Every combination of the grid's values, in a stable order."""
    keys = list(grid)
    return [dict(zip(keys, values)) for values in itertools.product(*(grid[k] for k in keys))]


def model_points(grid: dict) -> list[tuple[str, dict]]:
    """(family, ModelConfig overrides) for every point of a model grid."""
    from ombrl.models.config import ModelConfig
    from ombrl.models.registry import family, resolve_config

    out = []
    for fam, sub in grid.items():
        family(fam)
        if not isinstance(sub, dict):
            raise ConfigError(f"model grid: {fam} must map fields to lists, got {sub!r}")
        _check_fields(sub, ModelConfig, f"model grid {fam}",
                      {"kind": "the family is the grid's key: {\"darmdn\": {\"hidden\": [200]}}"})
        for p in expand(sub):
            try:  # a value out of range fails here, with its point named
                resolve_config(ModelConfig(kind=fam, **p))
            except ConfigError as e:
                raise ConfigError(f"model grid {fam}, point {p}: {e.message}", e.hint) from None
            out.append((fam, p))
    return out


def split_point(point: dict) -> tuple[dict, dict]:
    """An agent grid point's (MOPOConfig, SACConfig) fields: SAC's stabilizing options (--fixed-alpha,
    --critic-layer-norm, ...) can be swept beside MOPO's."""
    from ombrl.agents.sac import SACConfig

    sac_names = {f.name for f in fields(SACConfig)}
    return ({k: v for k, v in point.items() if k not in sac_names},
            {k: v for k, v in point.items() if k in sac_names})


def agent_points(grid: dict, ensemble: bool) -> list[dict]:
    """MOPOConfig and SACConfig overrides for every point of an agent grid (heuristics only for ensembles);
    `split_point` tells them apart."""
    from ombrl.agents.sac import SACConfig
    from ombrl.mopo.train import MOPOConfig

    seeds = "the sweep sets the seeds: the grid runs on --seed, its best point on more (--seeds)"
    mopo_part, sac_part = split_point(grid)
    names = {f.name for f in fields(MOPOConfig)} | {f.name for f in fields(SACConfig)}
    unknown = sorted(set(mopo_part) - {f.name for f in fields(MOPOConfig)})
    if unknown:
        raise ConfigError(f"agent grid: unknown field {unknown[0]!r}",
                          "use fields of MOPOConfig or SACConfig: " + ", ".join(sorted(names - {"seed"})))
    _check_fields(mopo_part, MOPOConfig, "agent grid", {"seed": seeds})
    _check_fields(sac_part, SACConfig, "agent grid")
    sub = {k: v for k, v in grid.items() if ensemble or k not in ENSEMBLE_ONLY}
    points = expand(sub)
    for p in points:
        try:  # a value out of range fails here, with its point named
            m, s = split_point(p)
            MOPOConfig(**m)
            SACConfig(**s)
        except ConfigError as e:
            raise ConfigError(f"agent grid, point {p}: {e.message}", e.hint) from None
    return points


def _fmt(v) -> str:
    """A grid value as a point's name spells it."""
    return f"{v:g}" if isinstance(v, float) else str(v)


def point_name(params: dict) -> str:
    """A folder-safe name of a grid point: lr0.001-hidden200-n_layers1."""
    return "-".join(f"{k}{_fmt(v)}" for k, v in params.items()) or "default"
