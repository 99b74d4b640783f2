"""Stable agents: the finals, the levers' screening and the stable block, as sweep trials from one plan.

The plan (bench/plans/stable.json) names the model recipe (a committed study's finals: their model and
training configs and static-metrics settings are reused exactly), the screening (levers on one family's
final, a few agent seeds) and the block (every family, a small h/lambda grid chosen on one seed, then
the block's seeds). Every run is a trial of ombrl's sweep (Ray Tune, one core each; --no-ray runs them here
one after another), so a rerun resumes interrupted runs and skips finished ones, a trial whose dataset
changed is run again, and each finished run's summary is archived under results/stable/<dataset>/ as it
lands (commit it). `--snapshot` also copies the unfinished agents' portable checkpoints to the archive's
-inflight folder, which a fresh machine resumes from.

Usage: nice python bench/stable.py models|screening|block [--dataset hopper-medium] [--no-ray] [--smoke]
The dataset is the named one, generated (or taken from the cache) at its default size, seed 0.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from ombrl.agents.sac import SACConfig
from ombrl.behavior.named import cached_dataset
from ombrl.data.cache import cache_dir
from ombrl.experiments.archive import archive_inflight, archive_trial, restore, restore_inflight
from ombrl.experiments.grids import point_name
from ombrl.experiments.presets import dataset_level, paper_setting
from ombrl.experiments.protocol import EVALUATE, _model_trial, round_points
from ombrl.experiments.sweep import Trial, TrialOutcome, run_trials
from ombrl.mopo.train import MOPOConfig
from ombrl.runs import RUN, read_curve, read_record, read_static

ROOT = Path(__file__).resolve().parent.parent
PLAN = ROOT / "bench" / "plans" / "stable.json"
FINAL_EVALS = 5
"""An agent's final score: the mean of its last this many evaluations."""


def final_score(folder: Path, n: int = FINAL_EVALS) -> float | None:
    """The mean normalized score of a MOPO run's last `n` evaluations (None before it has `n`)."""
    curve = read_curve(folder)
    return float(np.mean([p["normalized"] for p in curve[-n:]])) if len(curve) >= n else None


def model_trials(plan: dict, dataset: Path, runs: Path, smoke: bool) -> list[Trial]:
    """Each family's final, with the recipe's exact model and training configs, on `dataset`; on another
    dataset than the recipe's, with the architecture of the paper's Table 4 for that dataset's level."""
    out = []
    for fam in plan["families"]:
        rec = read_record(ROOT / plan["recipe"] / fam, RUN)
        ev = (read_static(ROOT / plan["recipe"] / fam) or {}).get("identity", {})
        evaluate = {k: ev.get(k, v) for k, v in EVALUATE.items()}
        model, train = dict(rec["model"]), dict(rec["train"])
        if dataset_level(Path(rec["dataset"]).name) != dataset_level(dataset.name):
            p = paper_setting(dataset.name, fam, rec["env"])
            model.update(lr=p.lr, hidden=p.hidden, n_layers=p.n_layers)
        if smoke:
            model.update(hidden=8, n_members=min(model.get("n_members", 1), 2))
            train.update(max_epochs=1)
            evaluate.update(max_horizon=2, n_samples=2, n_starts=2)
        out.append(_model_trial(fam, runs / "models" / "final" / fam, dataset, model, train,
                                rec["val_fraction"], rec["train_subset"], rec["split_seed"], evaluate))
    return out


def agent_trial(name: str, model_run: Path, folder: Path, mopo: dict, sac: dict, seed: int,
                n_updates: int, eval_models: list[Path]) -> Trial:
    """One MOPO run as a sweep trial (the levers are MOPOConfig / SACConfig fields)."""
    m = MOPOConfig(**{**mopo, "n_updates": n_updates, "seed": seed})
    params = {"model_run": str(model_run.resolve()), "mopo": m.params(),
              "sac": replace(SACConfig(), **sac).identity(), "keep_actors": True}
    if eval_models:
        params["eval_models"] = [str(p.resolve()) for p in eval_models]
    return Trial(f"{name}-s{seed}", "agent", str((folder / f"{name}-s{seed}").resolve()), params)


def screening_trials(plan: dict, runs: Path, smoke: bool) -> list[Trial]:
    s = plan["screening"]
    model_run = runs / "models" / "final" / s["model"]
    base_m, base_s = s["base"].get("mopo", {}), s["base"].get("sac", {})
    trials = []
    for seed in s["seeds"]:  # seed-major: every lever's first seed lands before any second seed
        for name, over in s["runs"].items():
            mopo, sac = {**base_m, **over.get("mopo", {})}, {**base_s, **over.get("sac", {})}
            if smoke:
                mopo.update(horizon=2, rollout_batch=16, rollout_every=10, eval_every=10, eval_episodes=1,
                            model_eval_starts=2, bellman_samples=2)
                sac.update(hidden=8, batch_size=16)
            trials.append(agent_trial(name, model_run, runs / "screening", mopo, sac, seed,
                                      20 if smoke else s["n_updates"], []))
    return trials


def block_points(plan: dict, fam: str, smoke: bool) -> list[dict]:
    """A family's grid points, each with the rollout batch that gives every point the same model
    transitions per round."""
    b = plan["block"]
    return round_points([dict(p) for p in b["grid"][fam]], 0 if smoke else b["round_transitions"])


def block_trials(plan: dict, runs: Path, choose: dict[str, dict] | None, smoke: bool) -> list[Trial]:
    """The block's grid on its choosing seed (`choose` None), or the chosen point of each family on the
    block's seeds."""
    b = plan["block"]
    if not b.get("chosen"):
        raise SystemExit("the block's levers are not chosen yet: set block.levers from the screening table "
                         f"and block.chosen to true in {PLAN.relative_to(ROOT)}")
    finals = {fam: runs / "models" / "final" / fam for fam in plan["families"]}
    trials = []
    for fam in b["grid"]:
        base_m = {"heuristic": "esd" if fam == "ens" else "std", **b["levers"].get("mopo", {})}
        chosen = [choose[fam]] if choose is not None else block_points(plan, fam, smoke)
        seeds = b["seeds"] if choose is not None else [b["choose_seed"]]
        others = [f for f2, f in finals.items() if f2 != fam]
        for p in chosen:
            mopo, sac = {**base_m, **p}, dict(b["levers"].get("sac", {}))
            if smoke:
                mopo.update(horizon=2, rollout_batch=16, rollout_every=10, eval_every=10, eval_episodes=1,
                            model_eval_starts=2, bellman_samples=2)
                sac.update(hidden=8, batch_size=16)
            for seed in seeds:
                trials.append(agent_trial(f"{fam}-{point_name(p)}", finals[fam], runs / "block", mopo, sac,
                                          seed, 20 if smoke else b["n_updates"], others))
    return trials


def run(trials: list[Trial], runs: Path, archive: Path, name: str, ray: bool) -> list[TrialOutcome]:
    """Run the trials (2 at a time on Ray), archiving each finished one as it lands."""

    def done(o: TrialOutcome) -> None:
        state = "reused" if o.reused else ("failed" if o.error else "done")
        score = final_score(Path(o.trial.folder)) if o.trial.kind == "agent" and not o.error else None
        extra = f", final agent {score:.1f}" if score is not None else ""
        print(f"{state} {o.trial.name}: {o.result}{extra}" + (f"\n{o.error}" if o.error else ""), flush=True)
        if not o.error:
            for f in archive_trial(Path(o.trial.folder), runs, archive):
                print(f"  archived {f.relative_to(ROOT) if f.is_relative_to(ROOT) else f}", flush=True)

    return run_trials(trials, runs / "ray", name, "ray" if ray else "sequential", on_done=done)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("stage", nargs="?", default="models", choices=("models", "screening", "block"),
                   help="models: the finals; screening: the finals, then the levers; block: the finals, then "
                        "the block (default models; --smoke runs every stage)")
    p.add_argument("--dataset", default="hopper-medium", help="a named dataset (default hopper-medium)")
    p.add_argument("--no-ray", dest="ray", action="store_false", help="run the trials here, one at a time")
    p.add_argument("--snapshot", action="store_true",
                   help="only copy the unfinished agents' portable checkpoints to the archive and stop")
    p.add_argument("--smoke", action="store_true", help="tiny runs in a temporary folder, nothing archived")
    args = p.parse_args()
    plan = json.loads(PLAN.read_text())
    if args.smoke:  # one final, two levers on one seed, one point per family: every code path, quickly
        args.ray = False
        plan["families"] = ["darmdn", "dmdn"]
        plan["screening"].update(seeds=[0], runs={k: plan["screening"]["runs"][k]
                                                  for k in ("baseline", "bellman")})
        plan["block"].update(chosen=True, seeds=plan["block"]["seeds"][:1],
                             grid={f: plan["block"]["grid"][f][:1] for f in plan["families"]})
    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(tmp) / "runs" if args.smoke else ROOT / "runs" / "stable" / args.dataset
        archive = Path(tmp) / "archive" if args.smoke else ROOT / "results" / "stable" / args.dataset
        if args.snapshot:
            for f in archive_inflight(runs, archive):
                print("snapshot:", f)
            return
        for f in restore(archive, runs) + restore_inflight(archive, runs):  # a fresh machine goes on
            print("restored", f)
        steps = 2000 if args.smoke else None
        data = cached_dataset(args.dataset, steps, 0, Path(tmp) / "data" if args.smoke else cache_dir(),
                              progress=False)
        finals = model_trials(plan, data, runs, args.smoke)
        screened = plan["screening"]["model"]
        # the screening needs its family's final first; the other finals (the block's) share the cores
        # with its agents, one final after each agent in the queue
        first = [t for t in finals if t.name == screened or args.stage != "screening"]
        if any(o.error for o in run(first, runs, archive, "models", args.ray)):
            sys.exit("a final failed: its error is above")
        if args.stage == "screening" or args.smoke:
            queue, rest = [], [t for t in finals if t not in first]
            for t in screening_trials(plan, runs, args.smoke):
                queue += [t] + ([rest.pop(0)] if rest else [])
            outcomes = run(queue, runs, archive, "screening", args.ray)
            if any(o.error for o in outcomes):
                sys.exit("a run failed: its error is above (rerun to retry it)")
        if args.stage == "block" or args.smoke:
            grid = run(block_trials(plan, runs, None, args.smoke), runs, archive, "block-grid", args.ray)
            choose = {}
            for fam in plan["block"]["grid"]:  # the point of the best final agent on the choosing seed
                pts = block_points(plan, fam, args.smoke)
                by_name = {o.trial.name: o for o in grid if not o.error}
                seed = plan["block"]["choose_seed"]
                scores = [final_score(Path(by_name[n].trial.folder), 1 if args.smoke else FINAL_EVALS)
                          if (n := f"{fam}-{point_name(q)}-s{seed}") in by_name else None for q in pts]
                if all(x is None for x in scores):
                    sys.exit(f"{fam}: no grid point finished on seed {seed}: rerun to retry")
                choose[fam] = pts[int(np.nanargmax([np.nan if x is None else x for x in scores]))]
                print(f"{fam}: chose {choose[fam]} (final agents {scores})")
            run(block_trials(plan, runs, choose, args.smoke), runs, archive, "block", args.ray)


if __name__ == "__main__":
    main()
