"""`ombrl select`: choose the model, the agent configuration and the checkpoint without the real environment.

The candidates are a dataset's (agent run, evaluation) pairs: every line of every MOPO run's curve.jsonl.
Each offline estimator scores a candidate from what its evaluation logged in the models alone (never its
real return):

- `own-model`: the policy's return in the model it was trained on (the obvious estimator, and the one the
  agent exploits);
- `own-model-penalized`: the same return, uncertainty-penalized (r - lambda u, the agent's own objective);
- `critic`: the agent's critic, min-Q(s, pi(s)) on dataset states;
- `cross-model`: the mean of its returns in the models it was not trained on (`--eval-model`, or the
  study's other families: curve.jsonl's `cross_model_returns`);
- `pessimistic`: over all the models it was evaluated in (its own and the others), the mean return minus
  their standard deviation: a policy the models disagree on is scored down;
- `worst-model`: the lowest of those returns.
- `fqe`: fitted Q evaluation on the dataset alone (no model): the policy's value Q(s0, pi(s0)) over the
  dataset's episode starts, from `ombrl select --fqe` on kept actors (fqe.jsonl).

Two baselines take no estimate at all: `last` (the last checkpoint of every run, ties broken at random) and
`random`. `validate` sets each pick against the real returns the runs also logged: Spearman's rho over the
candidates, and DOPE's regret@1 (the true values min-max normalized over the candidates, 1 minus the
normalized true value of the top pick; a tie at the top counts as the mean over the tied candidates, so a
tie is a random pick among them). An estimator logged for only some runs (FQE needs kept actors) is also
validated over those runs alone, beside every other estimator over the same runs. The coarser choice ranks
configurations (model run x MOPO settings, seeds pooled): its true value is the configuration's
best-agent score (the mean over seeds of each run's best evaluation, the paper's measure), its estimate the
mean over seeds of the estimator's best evaluation; its baseline is a random configuration.

Models are ranked by one static metric (`MODEL_METRIC` by default; see its comment for why); `validate` sets
every static metric's ranking of the models beside their agents' scores, to measure which one to use.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy import stats

from ombrl.errors import ConfigError, DatasetError
from ombrl.experiments.report import CORR_METRICS, collect, dataset_label, static_metric
from ombrl.runs.files import (
    ACTORS,
    CROSS,
    CURVE,
    FQE,
    append_lines,
    find_runs,
    kept_actors,
    read_config,
    read_curve,
    read_lines,
    read_results,
)
from ombrl.runs.folder import flatten, run_key

if TYPE_CHECKING:
    from ombrl.agents.fqe import FQEConfig

MODEL_METRIC = "LR"
"""The static metric models are ranked by: the paper's correlation study finds LR (and KS(1)) rank the
agents' scores at rho = 1 over its models; until the study's own correlation section has settled it, the
paper's finding stands (`--metric` picks another)."""


def _own(p: dict) -> float | None:
    return p.get("model_return")


def _own_penalized(p: dict) -> float | None:
    return p.get("model_penalized_return")


def _critic(p: dict) -> float | None:
    return p.get("q_data")


def _all_models(p: dict) -> list[float] | None:
    """The policy's returns in every model it was evaluated in (its own first); None without other models."""
    cross = p.get("cross_model_returns")
    if not cross or p.get("model_return") is None:
        return None
    return [p["model_return"], *cross.values()]


def _cross(p: dict) -> float | None:
    cross = p.get("cross_model_returns")
    return float(np.mean(list(cross.values()))) if cross else None


def _pessimistic(p: dict) -> float | None:
    r = _all_models(p)
    return float(np.mean(r) - np.std(r)) if r else None


def _worst(p: dict) -> float | None:
    r = _all_models(p)
    return float(min(r)) if r else None


def _fqe(p: dict) -> float | None:
    return p.get("fqe")


ESTIMATORS: dict[str, Callable[[dict], float | None]] = {
    "own-model": _own, "own-model-penalized": _own_penalized, "critic": _critic, "cross-model": _cross,
    "pessimistic": _pessimistic, "worst-model": _worst, "fqe": _fqe}
"""Offline estimators of a checkpoint's value, each from one curve.jsonl line (None: not logged)."""
NEEDS = {**{name: "it is logged by runs trained with model evaluation on (--model-eval-starts > 0, the "
                  "default); pick another with --estimator"
            for name in ("own-model", "own-model-penalized", "critic")},
         **{name: "it needs agents trained with --eval-model (or --cross-eval), or kept actors scored in "
                  "other models by `select --eval-model`" for name in ("cross-model", "pessimistic",
                                                                        "worst-model")},
         "fqe": "it needs kept actors (--keep-actors) fitted by `select --fqe`"}
"""What each estimator needs, for the message of a run that lacks it."""
FALLBACK = "own-model-penalized"
"""The estimator `select` ranks by where a run lacks what the one asked for needs (every run with model
evaluation on logs it)."""
BASELINES = ("last", "random")
"""Picks that use no estimate: the last checkpoint of each run, and a uniformly random candidate."""


@dataclass(frozen=True)
class Candidate:
    """One (agent run, evaluation) pair."""

    dataset: str
    """Label of the dataset (its file name without the extension)."""
    run: Path
    """The MOPO run folder."""
    config: str
    """The agent configuration it belongs to (model run, MOPO and SAC settings but the seed)."""
    label: str
    """Short name of the configuration: model family and run, h, lambda, heuristic."""
    seed: int
    """The agent's seed."""
    updates: int
    """SAC updates at the evaluation."""
    point: dict
    """The curve.jsonl line: the estimators' inputs, and the real return (validation only)."""
    model: str = ""
    """The folder name of the model run it was trained on (what returns in models are keyed by)."""
    finished: bool = True
    """Whether its run has finished (results.json written): validation leaves unfinished runs out, as their
    last checkpoint and best agent are not yet what they will be."""

    @property
    def real(self) -> float:
        """The normalized real return: the truth the picks are validated against, never an input."""
        return float(self.point["normalized"])


def candidates(root: Path, dataset: str | None = None, fqe: FQEConfig | None = None
               ) -> dict[str, list[Candidate]]:
    """{dataset label: candidates} of every MOPO run under `root` (or of the dataset `dataset`: its label or
    its path), with the FQE values fitted with the settings `fqe` (None: FQEConfig's defaults).

    Runs with the same identity (a copy of a run, or an earlier, shorter state of it) count once, by their
    longest curve. Within a dataset, estimates that would not be comparable are left out rather than
    mixed: returns in other models count only where a checkpoint has them in every model of the dataset but
    its own (`_common_models`); FQE values of other settings are not read."""
    return {ds: _comparable(cands) for ds, cands in _read_candidates(root, dataset, fqe).items()}


def _comparable(cands: list[Candidate]) -> list[Candidate]:
    """One dataset's candidates with the estimates that would not be comparable among them left out (in
    place) and the labels made distinct."""
    _common_models(cands)
    return _distinct_labels(cands)


def _read_candidates(root: Path, dataset: str | None, fqe: FQEConfig | None) -> dict[str, list[Candidate]]:
    """`candidates` as logged, before `_comparable`."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root} is not a folder", "pass the folder holding your MOPO run folders")
    wanted = None if dataset is None else dataset_label(dataset)
    settings = fqe_settings(fqe)
    runs: dict[str, tuple[Path, dict, dict, list[dict]]] = {}
    for run, info in find_runs(root, "mopo"):
        if "identity" not in info:
            continue
        config = read_config(run)
        curve, later, values = read_curve(run), _cross_lines(run), _fqe_lines(run, settings)
        for p in curve:  # returns in models scored after training join those logged during it
            if "updates" not in p or "normalized" not in p:
                raise DatasetError(f"{CURVE.path(run)} has an evaluation without updates or normalized "
                                   "return", "pass run folders written by `ombrl mopo` (or a sweep)")
            extra = later.get(int(p["updates"]))
            if extra:
                p["cross_model_returns"] = {**(p.get("cross_model_returns") or {}), **extra}
            if int(p["updates"]) in values:
                p["fqe"] = values[int(p["updates"])]
        key = run_key(info)
        if curve and (key not in runs or len(curve) > len(runs[key][3])):
            runs[key] = (run, info, config, curve)
    out: dict[str, list[Candidate]] = {}
    for run, info, config, curve in runs.values():
        label_ds = dataset_label(info.get("dataset", "unknown"))
        if wanted is not None and wanted != label_ds:
            continue
        ident = info["identity"]
        mopo = {k: v for k, v in ident["mopo"].items() if k != "seed"}
        key = json.dumps({"model": ident["inputs"].get("model_identity"), "mopo": mopo, "sac": ident["sac"]},
                         sort_keys=True)
        kind = (config.get("model") or {}).get("kind")  # config.json is not archived: then the model's name
        model_name = Path(ident["inputs"].get("model_run", "?")).name
        label = (f"{kind} ({model_name})" if kind else model_name) + (
            f" h {mopo.get('horizon')} lam {mopo.get('penalty'):g} {mopo.get('heuristic')}")
        seed = int(ident["mopo"].get("seed", 0))
        finished = read_results(run) is not None
        out.setdefault(label_ds, []).extend(
            Candidate(label_ds, run, key, label, seed, int(p["updates"]), p, model_name, finished)
            for p in curve)
    if not out:
        where = f" of dataset {dataset!r}" if dataset else ""
        raise DatasetError(f"no MOPO runs{where} with evaluations under {root}",
                           "pass a folder holding `ombrl mopo` (or sweep/reproduce) run folders")
    return out


def _distinct_labels(cands: list[Candidate]) -> list[Candidate]:
    """The candidates, with the labels of configurations that share one (they differ in settings the short
    label leaves out: rollout batch, SAC, or a model run of the same folder name) extended by what differs."""
    keys: dict[str, set[str]] = {}
    for c in cands:
        keys.setdefault(c.label, set()).add(c.config)
    extra: dict[str, str] = {}
    for label, configs in keys.items():
        if len(configs) < 2:
            continue
        flat = {k: flatten(json.loads(k)) for k in configs}
        fields = {f for d in flat.values() for f in d}
        differ = sorted(f for f in fields if len({str(d.get(f)) for d in flat.values()}) > 1)
        for k, d in flat.items():
            extra[k] = ", ".join(f"{f} {d.get(f)}" for f in differ)
    return [replace(c, label=f"{c.label} ({extra[c.config]})") if c.config in extra else c for c in cands]


def _common_models(cands: list[Candidate]) -> None:
    """Leave out, in place, the returns in other models of each checkpoint that lacks some: its set must be
    every model the dataset's checkpoints were scored in but its own, or its mean and spread would be over
    other models than its rivals' (e.g. a model scored later only in the runs that kept their actors)."""
    scored = set().union(*((c.point.get("cross_model_returns") or {}).keys() for c in cands))
    for c in cands:
        cross = c.point.get("cross_model_returns")
        if cross and set(cross) != scored - {c.model}:
            c.point["cross_model_missing"] = sorted(scored - {c.model} - set(cross))
            del c.point["cross_model_returns"]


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
            done = _cross_lines(run)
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
        have = _fqe_lines(run, settings)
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


def fqe_settings(cfg: FQEConfig | None = None) -> dict:
    """The settings FQE values are filed under in fqe.jsonl (FQEConfig's fields; None: the defaults)."""
    from dataclasses import asdict

    from ombrl.agents.fqe import FQEConfig

    return asdict(FQEConfig() if cfg is None else cfg)


def _fqe_lines(run: Path, settings: dict) -> dict[int, float]:
    """{updates: value} of a run's fqe.jsonl lines fitted with `settings` (`fqe_settings`)."""
    return {int(d["updates"]): float(d["fqe"]) for d in read_lines(run, FQE)
            if isinstance(d, dict) and {"updates", "fqe"} <= d.keys() and d.get("fqe_config") == settings}


def _cross_lines(run: Path) -> dict[int, dict[str, float]]:
    """{updates: {model: return}} of a run's cross_eval.jsonl."""
    out: dict[int, dict[str, float]] = {}
    for d in read_lines(run, CROSS):
        if isinstance(d, dict) and "updates" in d and isinstance(d.get("cross_model_returns"), dict):
            out.setdefault(int(d["updates"]), {}).update(d["cross_model_returns"])
    return out


def spearman(estimates: Sequence[float], truth: Sequence[float]) -> float | None:
    """Spearman's rho (average ranks for ties); None when either series is constant or shorter than 2."""
    x, y = np.asarray(estimates, float), np.asarray(truth, float)
    if len(x) < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    return float(stats.spearmanr(x, y).statistic)


def normalized_truth(truth: Sequence[float]) -> np.ndarray:
    """True values min-max normalized over the candidates (DOPE); all 1 when they are all equal."""
    y = np.asarray(truth, float)
    span = np.ptp(y)
    return (y - y.min()) / span if span > 0 else np.ones_like(y)


def regret_at_1(estimates: Sequence[float], truth: Sequence[float]) -> float:
    """DOPE's regret@1: 1 - the normalized true value of the estimate's top pick (a tie at the top: the mean
    over the tied candidates, i.e. the expected regret of a random pick among them)."""
    x = np.asarray(estimates, float)
    top = x == x.max()
    return float(1.0 - normalized_truth(truth)[top].mean())


def random_regret(truth: Sequence[float]) -> float:
    """The expected regret@1 of a uniformly random pick."""
    return float(1.0 - normalized_truth(truth).mean())


@dataclass(frozen=True)
class Scored:
    """One estimator's (or baseline's) picks over one candidate set, set against the truth."""

    name: str
    """Estimator or baseline name."""
    n: int
    """Candidates it scored (0: the estimator was not logged for every candidate)."""
    spearman: float | None
    """Spearman's rho of its estimates against the true values (None: random, or undefined)."""
    regret_at_1: float | None
    """DOPE's regret@1 of its top pick (None: not logged)."""
    pick: str
    """What it picked (run and updates, or the configuration), for the table."""
    pick_real: float | None
    """The pick's true value (normalized score; the mean over a tie)."""

    def to_json(self) -> dict:
        """selection.json's entry: {n, spearman, regret_at_1, pick, pick_real}."""
        return {"n": self.n, "spearman": self.spearman, "regret_at_1": self.regret_at_1, "pick": self.pick,
                "pick_real": self.pick_real}


def finite(v: float | None) -> bool:
    """Whether an estimate is there (logged, and neither nan nor infinite)."""
    return v is not None and math.isfinite(v)


def _score(name: str, estimates: list[float | None], truth: list[float], names: list[str]) -> Scored:
    if not all(finite(e) for e in estimates):
        return Scored(name, 0, None, None, "not logged", None)
    x = np.asarray(estimates, float)
    top = np.flatnonzero(x == x.max())
    pick = names[top[0]] + (f" (tie of {len(top)})" if len(top) > 1 else "")
    return Scored(name, len(x), spearman(x, truth), regret_at_1(x, truth), pick,
                  float(np.mean(np.asarray(truth)[top])))


def _last_estimates(cands: list[Candidate]) -> list[float]:
    last = {}
    for c in cands:
        last[c.run] = max(last.get(c.run, 0), c.updates)
    return [1.0 if c.updates == last[c.run] else 0.0 for c in cands]


def run_names(runs: Sequence[Path]) -> dict[Path, str]:
    """Each run folder's name, with as many of its parent folders as it takes to tell the runs apart (a
    study's families hold folders of the same names: agents/darmdn/h5-s0, agents/dmdn/h5-s0)."""
    runs = sorted(set(runs))
    for k in range(1, max((len(r.parts) for r in runs), default=1) + 1):
        names = {r: "/".join(r.parts[-k:]) for r in runs}
        if len(set(names.values())) == len(runs):
            return names
    return {r: str(r) for r in runs}


def score_checkpoints(cands: list[Candidate]) -> list[Scored]:
    """Every estimator and baseline over (run, checkpoint) candidates."""
    truth = [c.real for c in cands]
    run_name = run_names([c.run for c in cands])
    names = [f"{run_name[c.run]} @ {c.updates}" for c in cands]
    out = [_score(n, [f(c.point) for c in cands], truth, names) for n, f in ESTIMATORS.items()]
    # a 0/1 indicator has no ranking to correlate, and its pick is one checkpoint per run
    last = _score("last", _last_estimates(cands), truth, names)
    out.append(replace(last, spearman=None, pick=f"the last checkpoint of each of the {len(run_name)} runs"))
    out.append(Scored("random", len(cands), None, random_regret(truth), "uniform", float(np.mean(truth))))
    return out


def _configurations(cands: list[Candidate]) -> dict[str, dict[Path, list[Candidate]]]:
    groups: dict[str, dict[Path, list[Candidate]]] = {}
    for c in cands:
        groups.setdefault(c.config, {}).setdefault(c.run, []).append(c)
    return groups


def configuration_estimate(runs: dict[Path, list[Candidate]], f: Callable[[dict], float | None]
                           ) -> float | None:
    """A configuration's estimate: the mean over its runs (seeds) of each run's best estimate (None when a
    checkpoint lacks it or has it nan or infinite)."""
    per_run = []
    for cands in runs.values():
        vals = [f(c.point) for c in cands]
        if not all(finite(v) for v in vals):  # a nan would win or lose `max` by its place in the list
            return None
        per_run.append(max(vals))
    return float(np.mean(per_run))


def rank_configurations(cands: list[Candidate], estimator: str) -> list[tuple[str, int, float]]:
    """(configuration label, seeds, estimate) of every configuration the estimator scores, best first."""
    f = ESTIMATORS[estimator]
    groups = _configurations(cands)
    label = {c.config: c.label for c in cands}
    rows = [(label[k], len(runs), v) for k, runs in groups.items()
            if (v := configuration_estimate(runs, f)) is not None]
    return sorted(rows, key=lambda r: -r[2])


def score_configurations(cands: list[Candidate]) -> list[Scored]:
    """Every estimator and the random baseline over configurations: truth, the mean over seeds of each run's
    best real evaluation; estimate, the mean over seeds of each run's best estimate."""
    groups = _configurations(cands)
    keys = list(groups)
    label = {c.config: c.label for c in cands}
    truth = [float(np.mean([max(c.real for c in run) for run in groups[k].values()])) for k in keys]
    names = [f"{label[k]} ({len(groups[k])} seed(s))" for k in keys]

    # no "last" here: choosing a configuration has no "last" one; a random configuration is the baseline
    out = [_score(n, [configuration_estimate(groups[k], f) for k in keys], truth, names)
           for n, f in ESTIMATORS.items()]
    out.append(Scored("random", len(keys), None, random_regret(truth), "uniform", float(np.mean(truth))))
    return out


def model_scores(root: Path) -> tuple[list, dict[str, float]]:
    """(the model runs under `root`, {model identity: its best-agent score}), as the report's Table 2 and
    correlation section have them: the mean over seeds of each run's best real evaluation, in the
    configuration that ran the most seeds (a sweep's selected one; among those, by its first seed)."""
    from ombrl.experiments.report import agent_groups, best_groups

    models, agents = collect(root)
    best = best_groups(agent_groups(models, agents)[0])
    return models, {ident: float(np.mean(g.best)) for ident, g in best.items()}


def score_models(models: Sequence, truth: dict[str, float]) -> list[Scored]:
    """Every static metric (and the random baseline) as the ranking of the model runs of `models` (report
    ModelRuns) that have a score in `truth` (`model_scores`) and were scored by `ombrl evaluate`."""
    ms = [m for m in models if m.identity in truth and m.static]
    if not ms:
        return []
    names = run_names([m.path for m in ms])
    y = [truth[m.identity] for m in ms]
    out = []
    for name, path, sign in CORR_METRICS:
        values = [static_metric(m.static, path) for m in ms]
        signed = [None if v is None else sign * v for v in values]
        scored = _score(name, signed, y, [names[m.path] for m in ms])
        # two models always rank at +-1: a correlation needs three, as in the report's correlation section
        out.append(scored if len(ms) >= 3 else replace(scored, spearman=None))
    out.append(Scored("random", len(ms), None, random_regret(y), "uniform", float(np.mean(y))))
    return out


def _validation(cands: list[Candidate], models: Sequence = (), truth: dict[str, float] | None = None) -> dict:
    scored = {s.name: s.to_json() for s in score_models(models, truth or {})}
    return {"n_runs": len({c.run for c in cands}), "n_checkpoints": len(cands),
            "n_configurations": len(_configurations(cands)),
            "cross_model_incomplete": sum("cross_model_missing" in c.point for c in cands),
            "checkpoints": {s.name: s.to_json() for s in score_checkpoints(cands)},
            "configurations": {s.name: s.to_json() for s in score_configurations(cands)},
            **({"n_models": scored["random"]["n"], "models": scored} if scored else {})}


def logged_runs(cands: list[Candidate], estimator: str) -> list[Candidate]:
    """The candidates of the runs the estimator scored at every checkpoint."""
    f = ESTIMATORS[estimator]
    lacking = {c.run for c in cands if not finite(f(c.point))}
    return [c for c in cands if c.run not in lacking]


def validate(root: Path, dataset: str | None = None, fqe: FQEConfig | None = None) -> dict:
    """selection.json's content: per dataset, each estimator's and baseline's Spearman and regret@1 over the
    (run, checkpoint) candidates ("checkpoints") and over the configurations ("configurations"); and for
    each estimator logged for some runs but not all, the same over those runs alone ("subsets": {estimator:
    the same entries}), where every other estimator is set beside it on equal terms; and every static
    metric as the ranking of the dataset's models with agents ("models": truth, each model's best-agent
    score; what `--metric` should be, measured on your own runs). Unfinished runs are
    left out (their last checkpoint and best agent are not final; "unfinished_runs" counts them). FQE: the
    values fitted with `fqe`'s settings (None: the defaults)."""
    out = {}
    models, truth = model_scores(root)
    for ds, every in sorted(_read_candidates(root, dataset, fqe).items()):
        # the unfinished runs left out before the common set of other models is formed: a model only they
        # were scored in must not take the finished checkpoints' returns in other models away
        cands = _comparable([c for c in every if c.finished])
        unfinished = len({c.run for c in every if not c.finished})
        if not cands:
            raise DatasetError(f"{ds}: none of its {unfinished} MOPO run(s) under {root} has finished",
                               "validate when runs have written results.json (their last evaluation)")
        ds_models = [m for m in models if m.dataset == ds]
        out[ds] = {**_validation(cands, ds_models, truth), "unfinished_runs": unfinished}
        subsets = {}
        for name in ESTIMATORS:
            sub = logged_runs(cands, name)
            if 0 < len(sub) < len(cands) and len({c.run for c in sub}) >= 2:
                subsets[name] = _validation(sub)
        if subsets:
            out[ds]["subsets"] = subsets
    return out


@dataclass(frozen=True)
class RankedModel:
    """A model run and its static metric."""

    folder: Path
    """The model run folder."""
    kind: str
    """Its family."""
    value: float | None
    """Its value of the ranking metric (None: not scored by `ombrl evaluate`)."""


def rank_models(root: Path, metric: str = MODEL_METRIC, dataset: str | None = None
                ) -> dict[str, list[RankedModel]]:
    """{dataset label: model runs under `root`, best first by `metric`} (unscored runs last)."""
    spec = {name: (path, sign) for name, path, sign in CORR_METRICS}
    if metric not in spec:
        raise ConfigError(f"unknown static metric {metric!r}", f"use one of: {', '.join(spec)}")
    path, sign = spec[metric]
    models, _ = collect(root)
    out: dict[str, list[RankedModel]] = {}
    for m in models:
        if dataset is None or m.dataset == dataset_label(dataset):
            value = static_metric(m.static, path) if m.static else None
            out.setdefault(m.dataset, []).append(RankedModel(m.path, m.kind, value))
    for ranked in out.values():
        ranked.sort(key=lambda r: (r.value is None, -sign * (r.value or 0.0)))
    return out


def rank_checkpoints(cands: list[Candidate], estimator: str) -> list[tuple[Candidate, float]]:
    """The candidates with their estimates, best first; candidates the estimator has no value for are left
    out."""
    if estimator not in ESTIMATORS:
        raise ConfigError(f"unknown estimator {estimator!r}", f"use one of: {', '.join(ESTIMATORS)}")
    f = ESTIMATORS[estimator]
    scored = [(c, v) for c in cands if finite(v := f(c.point))]
    if not scored:
        raise DatasetError(f"no evaluation logged what the {estimator!r} estimator needs", NEEDS[estimator])
    return sorted(scored, key=lambda cv: -cv[1])
