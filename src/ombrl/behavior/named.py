"""D4RL-protocol datasets by name (`hopper-random`, `hopper-medium`, ...), generated on demand and cached.

random: a randomly initialized SAC actor (D4RL's definition, not uniform actions; PyTorch's default
initialization, as D4RL's policies had); medium / expert: the
shipped behavior policies (`ombrl/policies/<env>/<level>.msgpack`); medium-expert: medium then expert,
half the steps each with the same seed (D4RL concatenates its two files; the cache reuses them);
medium-replay: the shipped replay buffer of the run that trained the medium policy, up to that policy
(`ombrl/policies/<env>/medium-replay.h5`; fixed data, the seed does not enter). Actions are sampled from
the stochastic policy in fixed-order arithmetic with seeded noise (behavior/exact.py) and envs are seeded,
so a name, step count and seed give the same data on every x86-64 CPU with FMA (MuJoCo's maths follow the C
library's FMA variants); the file records the machine that made it (`machine_*` attributes), which the
dataset's content checksum leaves out. Cached files carry a SHA-256 sidecar, so a
truncated or corrupted cache file is detected and regenerated.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Callable

import numpy as np

from ombrl.agents.io import load_actor
from ombrl.agents.sac import SACConfig
from ombrl.behavior.exact import ExactActor, random_actor_params
from ombrl.behavior.generate import generate
from ombrl.data.cache import verify_checksum, write_with_checksum
from ombrl.data.d4rl import read_d4rl
from ombrl.data.packed import packed_exists, read_packed_parts
from ombrl.data.transitions import Transitions
from ombrl.digest import machine_attrs
from ombrl.envs import EnvSpec, get_env_spec
from ombrl.errors import ConfigError, DatasetError

LEVELS = ("random", "medium", "medium-replay", "expert", "medium-expert")
POLICY_DIR = Path(__file__).resolve().parent.parent / "policies"
"""Where the shipped behavior policies and replay buffers live (package data)."""
logger = logging.getLogger(__name__)


def default_steps(level: str) -> int | None:
    """D4RL's sizes: 2M for medium-expert, the whole shipped buffer (None) for medium-replay, else 1M."""
    return {"medium-expert": 2_000_000, "medium-replay": None}.get(level, 1_000_000)


def medium_replay(spec: EnvSpec, steps: int | None = None) -> Transitions:
    """The shipped medium-replay buffer, or its first `steps` transitions (the cut episode ends in a
    timeout)."""
    path = POLICY_DIR / spec.name / "medium-replay.h5"
    if not packed_exists(path):
        raise DatasetError(f"{spec.name}-medium-replay is the replay buffer of the run that trained the "
                           f"medium policy, which is not in the package ({path} is missing)",
                           f"use {spec.name}-medium, or a D4RL/Minari file you have")
    t = read_packed_parts(path)
    if steps is None or steps == len(t):
        return t
    if steps > len(t):
        raise ConfigError(f"{spec.name}-medium-replay has {len(t)} transitions (the buffer up to the medium "
                          f"policy), fewer than --steps {steps}", "leave --steps out to get all of it")
    cut = t.select(np.arange(steps))
    timeouts = cut.timeouts.copy()
    timeouts[-1] = not cut.terminals[-1]
    return dataclasses.replace(cut, timeouts=timeouts)


GENERATOR = "ombrl fixed-order policy arithmetic (behavior/exact.py)"
"""Recorded in every generated file: how its actions were computed (files made before carry none)."""
DEFAULT_N_ENVS = 8
"""Environments stepped together when generating, unless told (`ombrl data make --n-envs`)."""


def parse_name(name: str) -> tuple[EnvSpec, str]:
    """'hopper-medium-replay' -> (hopper spec, 'medium-replay')."""
    env_name, _, level = name.partition("-")
    spec = get_env_spec(env_name)
    if level not in LEVELS:
        raise ConfigError(f"unknown dataset {name!r}", f"use <env>-<level> with level in {', '.join(LEVELS)}")
    return spec, level


def behavior_policy(spec: EnvSpec, level: str, seed: int) -> ExactActor:
    """The stochastic batch policy of a level: a fresh SAC actor for random, else the shipped one, in
    machine-independent arithmetic (the same dataset bytes on every x86 CPU)."""
    if level == "random":
        cfg = SACConfig()
        return ExactActor(random_actor_params(spec.obs_dim, spec.action_dim, cfg.hidden, cfg.n_layers, seed),
                          seed)
    path = POLICY_DIR / spec.name / f"{level}.msgpack"
    if not path.is_file():
        raise DatasetError(f"the {level} behavior policy for {spec.name} is not shipped yet ({path} is "
                           "missing)",
                           "train one with `ombrl data train-behavior`, or use a D4RL/Minari file you have")
    _, actor, _ = load_actor(path)
    return ExactActor(actor, seed)


def make_named(name: str, steps: int | None = None, seed: int = 0, n_envs: int = DEFAULT_N_ENVS,
               progress: bool = True, part: Callable[[str, int], Transitions] | None = None) -> Transitions:
    """Generate the dataset `name` (D4RL protocol) with `steps` transitions.

    medium-expert is, as in D4RL, the medium dataset followed by the expert one (same seed, half the steps
    each); `part(name, steps)` supplies them (default: generate them; the cache passes its cached files).
    """
    if seed < 0:  # numpy's generators would refuse it with a bare ValueError deep in the generation
        raise ConfigError(f"dataset seed must be >= 0 (got {seed})", "give the dataset a non-negative seed")
    spec, level = parse_name(name)
    steps = steps or default_steps(level)
    if level == "medium-replay":
        t = medium_replay(spec, steps)
    elif level == "medium-expert":
        part = part or (lambda nm, n: make_named(nm, n, seed, n_envs, progress))
        half = steps // 2
        t = Transitions.concatenate([part(f"{spec.name}-medium", half), part(f"{spec.name}-expert",
                                                                             steps - half)])
        t = dataclasses.replace(t, meta={"env": spec.name,
                                         "gym_id": spec.gym_id})  # not the parts' provenance
    else:
        t = generate(spec, behavior_policy(spec, level, seed), steps, n_envs, seed, progress)
    t.meta.update({"dataset": name, "policy": level, "seed": seed})
    if level != "medium-replay":  # the shipped buffer was not generated here
        t.meta.update({"generator": GENERATOR, **machine_attrs()})
    return t


def cache_file_name(name: str, steps: int, seed: int, n_envs: int = DEFAULT_N_ENVS) -> str:
    """The cache's file name of a generated dataset: `<name>-n<steps>-s<seed>.hdf5`, with `-e<n_envs>` before
    the suffix when the envs stepped together are not the default's, since they give other episodes
    (medium-replay is the shipped buffer, whatever the count)."""
    envs = "" if n_envs == DEFAULT_N_ENVS or parse_name(name)[1] == "medium-replay" else f"-e{n_envs}"
    return f"{name}-n{steps}-s{seed}{envs}.hdf5"


def resolved_steps(spec: EnvSpec, level: str, steps: int | None) -> int:
    """The transitions a dataset of `level` has when `steps` is given (None: the default size)."""
    return steps or default_steps(level) or len(medium_replay(spec))


def cached_dataset(name: str, steps: int | None, seed: int, cache: Path, n_envs: int = DEFAULT_N_ENVS,
                   progress: bool = True) -> Path:
    """The cache file of (name, steps, seed, n_envs), generated if absent or failing its checksum."""
    spec, level = parse_name(name)
    steps = resolved_steps(spec, level, steps)
    path = cache / cache_file_name(name, steps, seed, n_envs)
    ok = verify_checksum(path) if path.is_file() else None
    if ok:
        return path
    if ok is False:
        logger.warning(f"cached {path} fails its checksum (truncated or corrupt): regenerating")

    def part(part_name: str, n: int) -> Transitions:
        return read_d4rl(cached_dataset(part_name, n, seed, cache, n_envs, progress))

    return write_with_checksum(path, make_named(name, steps, seed, n_envs, progress, part))
