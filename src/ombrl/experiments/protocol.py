"""The paper's protocol as sweeps: model HPO -> best models retrained -> agent HPO -> seeds (appendix A).

Model selection. The paper picks the best model "in terms of the aggregate validation static metrics"
without spelling the aggregate out. Ours: within a family, each trial is ranked on each one-step validation
metric (LR and R2 higher is better, OR and KS lower), and the trial with the lowest mean rank wins; ties go
to the lower early-stopping NLL. Ranks, unlike a sum of raw metrics, do not let one metric's scale dominate.

Agent selection: the grid point with the highest best-agent normalized score (seed 0; the paper's protocol),
then rerun with seeds 1..N-1.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
from scipy import stats

from ombrl.errors import ConfigError
from ombrl.experiments.grids import agent_points, model_points, point_name, split_point
from ombrl.experiments.sweep import Trial, TrialOutcome, run_trials
from ombrl.metrics.catalog import MODEL_SELECTION
from ombrl.runs.files import AGENTS_SUMMARY, MODELS_SUMMARY, write_record

EVALUATE = {"max_horizon": 10, "n_samples": 50, "n_starts": 100, "seed": 0}
"""The static metrics' settings when a sweep is given none (`ombrl evaluate`'s defaults)."""


@dataclass(frozen=True)
class SelectedPoint:
    """A model's selected agent configuration (the grid point of the highest seed-0 best-agent score) and
    its scores over the seeds it was run with (agents.json's "selected_point")."""

    point: dict
    """The MOPOConfig fields of the grid point."""
    seeds: tuple[str, ...]
    """Its run folders, seed 0 first."""
    best_agent_scores: tuple[float, ...]
    """Normalized score of each seed's best agent."""
    last_agent_scores: tuple[float, ...]
    """Normalized score of each seed's last agent."""

    @property
    def best_agent_mean(self) -> float:
        return float(np.mean(self.best_agent_scores))

    @property
    def last_agent_mean(self) -> float:
        return float(np.mean(self.last_agent_scores))

    def to_json(self) -> dict:
        return {"point": self.point, "seeds": list(self.seeds),
                "best_agent_scores": list(self.best_agent_scores),
                "last_agent_scores": list(self.last_agent_scores),
                "best_agent_mean": self.best_agent_mean, "last_agent_mean": self.last_agent_mean}

    @staticmethod
    def from_json(d: dict) -> "SelectedPoint":
        return SelectedPoint(d["point"], tuple(d["seeds"]), tuple(d["best_agent_scores"]),
                             tuple(d["last_agent_scores"]))


def mean_ranks(results: list[dict]) -> list[float]:
    """Each result's mean rank over the model-selection metrics (1 = best; ties share their average rank)."""
    ranks = [stats.rankdata([-m.sign * r[m.name] for r in results]) for m in MODEL_SELECTION]
    return np.mean(ranks, axis=0).tolist()


def _best_or_nan_last(point_outcome: tuple) -> float:
    """The key that picks a grid's best point: its best agent, nan ranked below every number."""
    best = point_outcome[1].result["best"]
    return best if math.isfinite(best) else -math.inf


def _failures(outcomes: list[TrialOutcome]) -> list[dict]:
    return [{"trial": o.trial.name, "folder": o.trial.folder, "error": o.error, "attempts": o.attempts}
            for o in outcomes if o.result is None]


def _unselected(outs: list[TrialOutcome]) -> str | None:
    """Why a group of grid trials (a family's model points, a model's agent points) with a failed trial has
    no selected point; None when every point finished. The selection is over the whole grid: picking among
    the points that happened to finish (an interruption kills some mid-run) would pick another point than
    the protocol does, and train finals or run seeds of it."""
    failed = [o.trial.name for o in outs if o.result is None]
    if not failed:
        return None
    return (f"{len(failed)} of {len(outs)} grid points failed ({', '.join(failed)}): the selection needs "
            "every point; rerun to retry them (finished points are reused), or leave the failing ones out of "
            "the grid")


def _model_trial(name: str, folder: Path, dataset: Path, cfg: dict, train: dict, val_fraction: float,
                 train_subset: int, split_seed: int, evaluate: dict) -> Trial:
    return Trial(name, "model", str(folder.resolve()),
                 {"dataset": str(dataset.resolve()), "model": cfg, "train": train,
                  "val_fraction": val_fraction,
                  "train_subset": train_subset, "split_seed": split_seed, "stop_fraction": 0.1,
                  "evaluate": evaluate})


def sweep_models(dataset: Path, out: Path, grid: dict, *, train_subset: int = 50_000,
                 hpo_val_fraction: float = 0.5, max_epochs: int = 200, patience: int = 10,
                 final: bool = True, final_epochs: int | None = None, final_val_fraction: float = 0.1,
                 ens_members: int = 3, seed: int = 0, split_seed: int = 0, evaluate: dict | None = None,
                 engine: str = "ray", address: str | None = None, cpus_per_trial: int = 1, retries: int = 1,
                 on_done: Callable[[TrialOutcome], None] | None = None, command: str | None = None) -> dict:
    """Model HPO on `dataset` into `out`: every grid point on a `train_subset` fit split, scored on a
    `hpo_val_fraction` held-out split; then each family's best retrained on all but `final_val_fraction`
    (and ENS = `ens_members` copies of the best DMDN); `final_epochs` None or 0 = `max_epochs`. Writes and
    returns `out/models.json`."""
    from ombrl.experiments.evaluate import check_scoring
    from ombrl.models.config import ModelConfig
    from ombrl.models.registry import derived_families, resolve_config

    evaluate = evaluate or EVALUATE
    # checked before any trial trains: otherwise every trial (and its retries) fails after training
    check_scoring(evaluate["max_horizon"], evaluate["n_samples"], evaluate["n_starts"])
    for name, value in (("max-epochs", max_epochs), ("ens-members", ens_members)):
        if value < 1:
            raise ConfigError(f"--{name} must be >= 1, got {value}")
    if final_epochs is not None and final_epochs < 0:
        raise ConfigError(f"--final-epochs must be >= 0 (0 = --max-epochs), got {final_epochs}")
    for name, value in (("hpo-val-fraction", hpo_val_fraction), ("final-val-fraction", final_val_fraction)):
        if not 0.0 < value < 1.0:
            raise ConfigError(f"--{name} must be in (0, 1), got {value}", "a share of the episodes")
    train = {"batch_size": 256, "max_epochs": max_epochs, "patience": patience, "seed": seed}
    trials, points = [], {}
    for fam, over in model_points(grid):
        name = f"{fam}-{point_name(over)}"
        cfg = resolve_config(ModelConfig(kind=fam, **over)).to_dict()
        points[name] = (fam, over)
        trials.append(_model_trial(name, out / "hpo" / name, dataset, cfg, train, hpo_val_fraction,
                                   train_subset, split_seed, evaluate))
    outcomes = run_trials(trials, out / "ray", "models-hpo", engine, address, cpus_per_trial, retries,
                          on_done, command)
    summary: dict = {"dataset": str(dataset), "grid": grid, "trials": [], "best": {}, "final": {},
                     "failures": _failures(outcomes),
                     "aggregate": "lowest mean rank over LR, R2 (higher better), OR, KS (lower better) "
                                  "within a family; ties to the lower early-stopping NLL"}
    by_family: dict[str, list[TrialOutcome]] = {}
    for o in outcomes:
        fam, over = points[o.trial.name]
        summary["trials"].append({"name": o.trial.name, "folder": o.trial.folder, "family": fam,
                                  "params": over, "result": o.result, "error": o.error})
        by_family.setdefault(fam, []).append(o)
    summary["unselected"] = {fam: why for fam, outs in by_family.items() if (why := _unselected(outs))}
    for fam, outs in by_family.items():
        if fam in summary["unselected"]:
            continue
        ranks = mean_ranks([o.result for o in outs])
        for o, r in zip(outs, ranks):
            next(t for t in summary["trials"] if t["name"] == o.trial.name)["mean_rank"] = r
        best = min(zip(outs, ranks), key=lambda p: (p[1], p[0].result["stop_nll"]))[0]
        summary["best"][fam] = {"trial": best.trial.name, "params": points[best.trial.name][1],
                                "model": best.trial.params["model"], "result": best.result}
    if final and summary["best"]:
        archs = {fam: b["model"] for fam, b in summary["best"].items()}
        for source, b in list(summary["best"].items()):
            for derived in derived_families(source):
                cfg = replace(ModelConfig.from_dict(b["model"]), kind=derived.name, n_members=ens_members)
                archs[derived.name] = resolve_config(cfg).to_dict()
        fin = train_finals(dataset, out, archs, {**train, "max_epochs": final_epochs or max_epochs},
                           final_val_fraction=final_val_fraction, split_seed=split_seed, evaluate=evaluate,
                           engine=engine, address=address, cpus_per_trial=cpus_per_trial, retries=retries,
                           on_done=on_done, command=command)
        summary["failures"] += fin["failures"]
        summary["final"] = fin["final"]
    write_record(out, MODELS_SUMMARY, summary)
    return summary


def train_finals(dataset: Path, out: Path, archs: dict[str, dict], train: dict, *,
                 final_val_fraction: float = 0.1, split_seed: int = 0, evaluate: dict | None = None,
                 engine: str = "ray", address: str | None = None, cpus_per_trial: int = 1, retries: int = 1,
                 on_done: Callable[[TrialOutcome], None] | None = None, command: str | None = None) -> dict:
    """Each family's final model (`archs`: family -> ModelConfig dict) trained on all the training data
    (all but `final_val_fraction`, held out for the static metrics) into `out/final/<family>`.

    Returns {"final": family -> {folder, model, result, error}, "failures": [...]}."""
    evaluate = evaluate or EVALUATE
    trials = [_model_trial(fam, out / "final" / fam, dataset, cfg, train, final_val_fraction, 0, split_seed,
                           evaluate) for fam, cfg in archs.items()]
    fin = run_trials(trials, out / "ray", "models-final", engine, address, cpus_per_trial, retries, on_done,
                     command)
    return {"final": {o.trial.name: {"folder": o.trial.folder, "model": o.trial.params["model"],
                                     "result": o.result, "error": o.error} for o in fin},
            "failures": _failures(fin)}


def fixed_models(dataset: Path, out: Path, archs: dict[str, dict], *, max_epochs: int, patience: int = 10,
                 seed: int = 0, split_seed: int = 0, final_val_fraction: float = 0.1,
                 evaluate: dict | None = None, engine: str = "ray", address: str | None = None,
                 cpus_per_trial: int = 1, retries: int = 1,
                 on_done: Callable[[TrialOutcome], None] | None = None, command: str | None = None) -> dict:
    """No model HPO: each family's final trained with a given architecture (`archs`: family -> ModelConfig
    overrides, e.g. the paper's Table 4), as the study preset does. Writes and returns `out/models.json` in
    sweep_models' layout (no trials; best = the given architecture)."""
    from ombrl.models.config import ModelConfig
    from ombrl.models.registry import resolve_config
    from ombrl.models.trainer import TrainConfig

    # every training field spelled out, so a later change of a default cannot pass these trials as finished
    train = asdict(TrainConfig(batch_size=256, max_epochs=max_epochs, patience=patience, seed=seed))
    cfgs = {}
    for fam, over in archs.items():
        try:
            cfgs[fam] = resolve_config(ModelConfig(kind=fam, **over)).to_dict()
        except (TypeError, ConfigError) as e:
            raise ConfigError(f"fixed architecture of {fam} ({over}): {e}",
                              "give ModelConfig fields with valid values") from None
    fin = train_finals(dataset, out, cfgs, train, final_val_fraction=final_val_fraction,
                       split_seed=split_seed, evaluate=evaluate, engine=engine, address=address,
                       cpus_per_trial=cpus_per_trial, retries=retries, on_done=on_done, command=command)
    summary = {"dataset": str(dataset), "grid": None, "trials": [], "failures": fin["failures"],
               "best": {fam: {"trial": None, "params": archs[fam], "model": cfgs[fam], "result": None}
                        for fam in archs},
               "final": fin["final"], "aggregate": "none: fixed architectures, no model HPO"}
    write_record(out, MODELS_SUMMARY, summary)
    return summary


def round_points(points: list[dict], round_transitions: int) -> list[dict]:
    """Each point with `rollout_batch` = round_transitions / horizon, so every point adds the same model
    transitions per round (the study: 250K = 50K starts at h = 5, 5K at h = 50); 0 leaves them as they are."""
    if not round_transitions:
        return points
    out = []
    for p in points:
        if "rollout_batch" in p:  # it would be replaced: two points of the grid, one run each
            raise ConfigError(f"agent grid point {p}: rollout_batch is set from the transitions per round",
                              "leave rollout_batch out of the grid, or pass --round-transitions 0")
        h = p.get("horizon")
        if h is None or round_transitions % h:
            raise ConfigError(f"agent grid point {p}: {round_transitions} transitions per round do not split "
                              f"into rollouts of horizon {h}",
                              "give every point a horizon that divides the transitions per round")
        out.append({**p, "rollout_batch": round_transitions // h})
    return out


def sweep_agents(model_runs: list[Path], out: Path, grid: dict, base, sac, *, seeds: int = 3,
                 round_transitions: int = 0, cross_eval: bool = False, keep_actors: bool = False,
                 engine: str = "ray", address: str | None = None, cpus_per_trial: int = 1, retries: int = 1,
                 on_done: Callable[[TrialOutcome], None] | None = None, command: str | None = None) -> dict:
    """MOPO HPO on each model run (seed `base.seed`, 0 by default), then the best point per model rerun with
    the next seeds - 1 seeds (seeds 1..seeds-1 by default). `base` (MOPOConfig) and `sac` (SACConfig) set
    everything the grid does not; `round_transitions` (when not 0) sets each point's rollout batch from its
    horizon (`round_points`). With `cross_eval`, every agent's evaluations also record its return in the
    other model runs (for `ombrl select`); with `keep_actors`, every evaluated actor is kept in its run's
    actors/ folder. Writes `out/agents.json`."""
    from ombrl.models.config import ModelConfig
    from ombrl.models.registry import family
    from ombrl.runs.folder import read_run

    if not model_runs:
        raise ConfigError("no model runs given", "pass --model RUN [RUN ...]")
    if seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {seeds}")
    names = [Path(r).name for r in model_runs]
    same = sorted({n for n in names if names.count(n) > 1})
    if same:  # their agents' folders (<out>/<name>/...) and agents.json entries would collide
        both = ", ".join(str(r) for r in model_runs if Path(r).name == same[0])
        raise ConfigError(f"--model runs share the folder name {same[0]!r} ({both}): each model's agents are "
                          "named by its folder's name",
                          "pass each model run once, under distinct folder names (a symlink under another "
                          "name will do)")
    base = base.resolved()  # trial parameters hold values, never "unset"
    summary: dict = {"grid": grid, "seeds": seeds, "models": {}, "failures": []}
    if base.seed:  # only then: the summaries of sweeps from seed 0 stay as they were
        summary["first_seed"] = base.seed
    for run in model_runs:
        info = read_run(run)
        if info.get("stage") != "model":
            raise ConfigError(f"{run} is not a model run (its run.json says stage {info.get('stage')!r})",
                              "pass folders written by `ombrl train-model` or `ombrl sweep models`")
        kind = ModelConfig.from_dict(info["model"]).kind
        ensemble = family(kind).ensemble
        tag = Path(run).name
        pts = round_points(agent_points(grid, ensemble), round_transitions)

        others = [str(Path(r).resolve()) for r in model_runs if Path(r).resolve() != Path(run).resolve()]

        def trial(point: dict, s: int) -> Trial:
            mopo_point, sac_point = split_point(point)
            mopo = {**base.params(), **mopo_point, "seed": s}
            params = {"model_run": str(Path(run).resolve()), "mopo": mopo,
                      "sac": replace(sac, **sac_point).identity()}
            if cross_eval and others:
                params["eval_models"] = others
            if keep_actors:  # only when set: trials without it keep their identities
                params["keep_actors"] = True
            return Trial(f"{tag}-{point_name(point)}-s{s}", "agent",
                         str((out / tag / f"{point_name(point)}-s{s}").resolve()), params)

        hpo = run_trials([trial(p, base.seed) for p in pts], out / "ray", f"agents-{tag}-hpo", engine,
                         address, cpus_per_trial, retries, on_done, command)
        summary["failures"] += _failures(hpo)
        grid_rows = [{"point": p, "folder": o.trial.folder, "result": o.result, "error": o.error}
                     for p, o in zip(pts, hpo)]
        entry = {"run": str(run), "kind": kind, "grid": grid_rows, "selected_point": None}
        why = _unselected(hpo)
        if why:
            entry["unselected"] = why
        elif hpo:
            # the first of equals in grid order (max keeps it), a nan best (a diverged agent) last
            best_point, best_o = max(zip(pts, hpo), key=_best_or_nan_last)
            rest = run_trials([trial(best_point, s) for s in range(base.seed + 1, base.seed + seeds)],
                              out / "ray", f"agents-{tag}-seeds", engine, address, cpus_per_trial, retries,
                              on_done, command)
            summary["failures"] += _failures(rest)
            runs = [best_o] + [o for o in rest if o.result is not None]
            entry["selected_point"] = SelectedPoint(
                best_point, tuple(o.trial.folder for o in runs), tuple(o.result["best"] for o in runs),
                tuple(o.result["last"] for o in runs)).to_json()
        summary["models"][tag] = entry
    write_record(out, AGENTS_SUMMARY, summary)
    return summary
