"""Scoring kept actors after training (`ombrl select --eval-model`, `--fqe`): their returns in model runs
they were not trained on, and fitted Q evaluation on the dataset alone. Each appends to its run's own file
(cross_eval.jsonl, fqe.jsonl), which `candidates` joins to the evaluations."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ombrl.errors import ConfigError, DatasetError
from ombrl.report.runs_index import dataset_label
from ombrl.runs.files import ACTORS, CROSS, FQE, append_lines, find_runs, kept_actors, read_config, read_curve
from ombrl.select.candidates import cross_lines, fqe_lines, fqe_settings

if TYPE_CHECKING:
    from ombrl.agents.fqe import FQEConfig


def _kept_actor_runs(root: Path, dataset: str | None = None) -> list[tuple[Path, dict, list[Path]]]:
    """(run folder, run.json, its kept actors by updates) of every MOPO run under `root` (on the dataset
    `dataset`, a label or path, if given) that kept them."""
    jobs = []
    for run, info in find_runs(root, "mopo"):
        if not ACTORS.path(run).is_dir():
            continue
        if dataset is not None and dataset_label(info.get("dataset", "")) != dataset_label(dataset):
            continue
        actors = kept_actors(run)
        if actors:
            if "dataset" not in info:
                raise DatasetError(f"{run}'s run.json names no dataset, so its evaluation starts cannot be "
                                   "rebuilt", "score runs made by `ombrl mopo` or a sweep")
            jobs.append((run, info, actors))
    if not jobs:
        where = f" on dataset {dataset!r}" if dataset else ""
        raise DatasetError(f"no MOPO run under {root}{where} kept its actors",
                           "train agents with --keep-actors (the study preset does) to score them in models "
                           "trained later")
    return jobs


def _run_data(info: dict, cache: dict) -> tuple:
    """(the dataset, its [E, ds] episode starts) of the MOPO run whose run.json is `info`; `cache` keeps the
    last dataset loaded (runs are visited folder by folder, so a dataset's runs mostly come together)."""
    from ombrl.data import load_dataset
    from ombrl.mopo.train import episode_starts

    if info["dataset"] not in cache:
        data, _ = load_dataset(info["dataset"], info["env"])
        cache.clear()
        cache[info["dataset"]] = (data, episode_starts(data))
    return cache[info["dataset"]]


def cross_evaluate(root: Path, eval_models: Sequence[Path], progress: bool = True,
                   dataset: str | None = None) -> int:
    """Score every kept actor (a MOPO run's actors/, `--keep-actors`) under `root` (of the dataset `dataset`
    only, if given) in each model run of `eval_models` trained on its dataset that it has no return in yet
    (never its own model): from the same episode starts, with the same key, as its evaluation during
    training. Appends to each run's cross_eval.jsonl (a rerun adds only what is missing); returns how many
    returns it added."""
    from ombrl.agents.io import load_actor
    from ombrl.envs import get_env_spec
    from ombrl.experiments.stages import eval_model_runs, recorded_dataset
    from ombrl.models import FittedModel
    from ombrl.mopo.train import evaluation_seed, model_eval_starts, return_in_model
    from ombrl.progress import progress_bar

    infos = eval_model_runs(tuple(eval_models))
    loaded: dict[str, object] = {}
    jobs = _kept_actor_runs(root, dataset)
    added, cache = 0, {}
    total = sum(len(a) for _, _, a in jobs)
    with progress_bar(total, "cross-model evaluation", progress) as advance:
        for run, info, actors in jobs:
            env = get_env_spec(info["env"])
            own = info["identity"]["inputs"].get("model_identity")
            models = {}
            # other models of the same env and dataset (another dataset's model is no rival estimate of
            # this one's agents), loaded once
            for name, (folder, minfo) in infos.items():
                theirs = dataset_label(minfo.get("dataset", info["dataset"]))
                same_data = theirs == dataset_label(info["dataset"])
                ours_sha, theirs_sha = recorded_dataset(info), recorded_dataset(minfo)
                if same_data and ours_sha and theirs_sha and ours_sha != theirs_sha:
                    raise DatasetError(
                        f"--eval-model {folder} was trained on dataset sha256 {theirs_sha}, the agents of "
                        f"{run} on a file of the same name with sha256 {ours_sha}: another dataset, so its "
                        "returns would score these agents on other data",
                        "pass model runs trained on the agents' dataset (retrain it on that file)")
                if minfo.get("identity_hash") != own and minfo.get("env") == env.name and same_data:
                    if name not in loaded:
                        loaded[name] = FittedModel.load(folder)
                    models[name] = loaded[name]
            done = cross_lines(run)
            curve = {int(p["updates"]): p for p in read_curve(run)}
            cfg = read_config(run).get("mopo", {})
            _, starts = _run_data(info, cache)
            for path in actors:
                updates = int(path.stem)
                have = {**(curve.get(updates, {}).get("cross_model_returns") or {}), **done.get(updates, {})}
                todo = {n: m for n, m in models.items() if n not in have}
                if todo:
                    sac, actor, _ = load_actor(path)
                    seed = evaluation_seed(int(cfg.get("seed", 0)), updates)
                    _, s0 = model_eval_starts(starts, seed, int(cfg.get("model_eval_starts", 50)))
                    line = {"updates": updates, "cross_model_returns": {
                        n: return_in_model(sac, actor, m, env, seed, s0) for n, m in todo.items()}}
                    append_lines(run, CROSS, [line])
                    added += len(todo)
                advance(1)
    return added


FQE_GROUP = 20
"""Kept actors fitted together in one FQE program (a MOPO run's evaluations at 200K updates: 20)."""


DIVERGED = 1.5
"""An FQE value beyond this many times the value scale max|r| / (1 - gamma) (which bounds every value
function) counts as diverged (some slack: a fit near the bound may overshoot it a little)."""


def _policy_actions(sac, actor, obs: np.ndarray, chunk: int = 65_536) -> np.ndarray:
    """[N, da] the deterministic policy's actions (the ones evaluated in the real env), in chunks."""
    from ombrl.agents.sac import act

    return np.concatenate([np.asarray(act(sac, actor, obs[i:i + chunk], None, True))
                           for i in range(0, len(obs), chunk)])


def fqe_evaluate(root: Path, cfg: FQEConfig | None = None, progress: bool = True,
                 dataset: str | None = None) -> int:
    """Fit FQE for every kept actor (a MOPO run's actors/, `--keep-actors`) under `root` (of the dataset
    `dataset` only, if given) that has no FQE value yet, on its run's dataset, from that dataset's episode
    starts; the actors of one run are fitted together, up to FQE_GROUP at a time. Appends to each run's
    fqe.jsonl, each line with its settings (a rerun adds only what is missing for these settings; values of
    other settings stay beside them, each read only with its own); returns how many values it added."""
    from ombrl.agents.fqe import FQEConfig, fit_fqe
    from ombrl.agents.io import load_actor
    from ombrl.progress import progress_bar

    cfg = FQEConfig() if cfg is None else cfg
    cfg.check()
    settings = fqe_settings(cfg)
    jobs = []
    for run, info, actors in _kept_actor_runs(root, dataset):
        have = fqe_lines(run, settings)
        todo = [a for a in actors if int(a.stem) not in have]
        jobs += [(run, info, todo[i:i + FQE_GROUP]) for i in range(0, len(todo), FQE_GROUP)]
    added, cache, diverged = 0, {}, []
    with progress_bar(len(jobs) * cfg.n_steps, "FQE", progress) as advance:
        for run, info, group in jobs:
            data, starts = _run_data(info, cache)
            loaded = [load_actor(a)[:2] for a in group]
            res = fit_fqe(data, np.stack([_policy_actions(s, a, data.next_obs) for s, a in loaded]), starts,
                          np.stack([_policy_actions(s, a, starts) for s, a in loaded]), cfg,
                          policy_seeds=[int(a.stem) for a in group], advance=advance)
            # nothing written: a rerun fits them again; no value function exceeds the scale
            # max|r| / (1 - gamma), so a value well beyond it has diverged as surely as a nan; the other
            # runs are fitted still (hours of CPU on a study), and their values kept
            if not (np.isfinite(res.values).all() and (np.abs(res.values) <= DIVERGED * res.scale).all()):
                values = ", ".join(f"{v:.4g}" for v in res.values)
                diverged.append(f"{run} (actors {group[0].stem}-{group[-1].stem}: values {values}; none can "
                                f"exceed max|r| / (1 - gamma) = {res.scale:.4g})")
                continue
            append_lines(run, FQE, [{"updates": int(a.stem), "fqe": float(v), "td_loss": res.td_loss,
                                     "fqe_config": settings} for a, v in zip(group, res.values)])
            added += len(group)
    if diverged:
        raise ConfigError(f"FQE diverged on {len(diverged)} of {len(jobs)} fit(s), which were not written "
                          f"({added} value(s) of the others were): " + "; ".join(diverged),
                          "lower --fqe-config.lr, or refresh the target less often "
                          "(--fqe-config.target-every); values of other settings are kept apart, so runs "
                          "already fitted with these ones are not mixed with them; or rerun without --fqe "
                          "(a rerun with it fits the diverged runs again) to rank or validate on the values "
                          "written so far")
    return added
