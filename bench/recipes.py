"""Model-training recipes compared (docs/experiments/calibration.md): constant lr, cosine decay,
reduce-on-plateau, a moving average of the weights, and their combinations, each trained on the same training
subset of a dataset with several seeds and scored on the held-out split by LR, KS and per-dim KS.

Every run is an ordinary `ombrl train-model` + `ombrl evaluate` run folder under --runs (resumable: a rerun
continues unfinished runs and skips finished ones); each finished run's small summary (run.json,
metrics.jsonl, static_metrics.json, PIT histograms) is copied under --results, and --summarize turns those
into recipes.md / recipes.json, the table with the spread over seeds. Several workers can share a list of
runs (--worker i --workers n takes every n-th run), one core each.

    python bench/recipes.py --dataset D.hdf5 --worker 0 --workers 2   # and --worker 1 beside it
    python bench/recipes.py --summarize
    python bench/recipes.py --smoke                                    # seconds: a tiny generated dataset
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from ombrl.experiments.evaluate import evaluate_run
from ombrl.experiments.presets import TABLE4
from ombrl.experiments.train_model import train_model
from ombrl.models import ModelConfig, TrainConfig
from ombrl.runs import HISTORY, RUN, STATIC, TRAIN_CONFIG

RECIPES: dict[str, dict] = {  # every field spelled out: the comparison must not follow a changed default
    "constant": dict(lr_schedule="constant", ema=0.0),
    "cosine": dict(lr_schedule="cosine", ema=0.0),
    "plateau": dict(lr_schedule="plateau", ema=0.0),
    "ema": dict(lr_schedule="constant", ema=0.999),
    "cosine+ema": dict(lr_schedule="cosine", ema=0.999),
    "plateau+ema": dict(lr_schedule="plateau", ema=0.999),
    # the study's regularization comparison (batch norm x dropout) under the default recipe
    "cosine+ema+bn": dict(lr_schedule="cosine", ema=0.999, model=dict(batch_norm=True, dropout=0.0)),
    "cosine+ema+do0.1": dict(lr_schedule="cosine", ema=0.999, model=dict(batch_norm=False, dropout=0.1)),
    "cosine+ema+bn+do0.1": dict(lr_schedule="cosine", ema=0.999, model=dict(batch_norm=True, dropout=0.1)),
}
REGULARIZERS = ["cosine+ema", "cosine+ema+bn", "cosine+ema+do0.1", "cosine+ema+bn+do0.1"]
"""The study's batch norm x dropout {0, 0.1} comparison, each under the default recipe (cosine+ema has
neither)."""
DEFAULT_RECIPES = ["constant", "cosine", "ema", "cosine+ema", "plateau"]
"""The comparison's recipes: the paper's constant lr, a decaying lr (cosine, and plateau: it needs no epoch
budget), EMA and the two combined; plateau+ema is there for a second pass."""
SUMMARY_FILES = (RUN, HISTORY, STATIC, TRAIN_CONFIG)
SUMMARY_FIGURES = ("pit_histograms.png", "per_dim_metrics.png")


def arch(kind: str) -> ModelConfig:
    """The paper's Table 4 hopper-medium architecture of a family."""
    p = TABLE4["medium"][kind]
    return ModelConfig(kind=kind, hidden=p.hidden, n_layers=p.n_layers, lr=p.lr)


def plan(kinds: list[str], recipes: list[str], seeds: list[int]) -> list[tuple[str, str, int]]:
    """(kind, recipe, seed) in the order the runs are taken: seed-major, so early stops still cover every
    recipe."""
    return [(k, r, s) for s in seeds for k in kinds for r in recipes]


def run_name(kind: str, recipe: str, seed: int) -> str:
    return f"{kind}-{recipe}-s{seed}"


def one_run(dataset: Path, runs: Path, results: Path, kind: str, recipe: str, seed: int, subset: int,
            base: TrainConfig, max_horizon: int) -> dict:
    """Train (or resume) and evaluate one run; copy its summary under `results`; return its row."""
    name = run_name(kind, recipe, seed)
    folder = runs / name
    spec = dict(RECIPES[recipe])
    cfg = replace(arch(kind), **spec.pop("model", {}))
    tcfg = replace(base, seed=seed, **spec)
    t0 = time.perf_counter()
    trained = train_model(dataset=dataset, out=folder, arch=cfg, train=tcfg, train_subset=subset,
                          progress=False)
    metrics = evaluate_run(folder, max_horizon=max_horizon, show=False)
    seconds = time.perf_counter() - t0
    out = results / "runs" / name
    out.mkdir(parents=True, exist_ok=True)
    for f in SUMMARY_FILES:
        if f.path(folder).is_file():
            shutil.copy2(f.path(folder), f.path(out))
    for f in SUMMARY_FIGURES:
        if (folder / "figures" / f).is_file():
            shutil.copy2(folder / "figures" / f, out / f)
    hist, best = trained.history, trained.best
    row = {"name": name, "kind": kind, "recipe": recipe, "seed": seed, "train": asdict(tcfg),
           "model": {"batch_norm": cfg.batch_norm, "dropout": cfg.dropout},
           "epochs": len(hist), "best_epoch": best["epoch"], "best_stop_nll": best["val_nll"],
           **{m: metrics["aggregate"][m] for m in ("LR", "KS", "R2")},
           "per_dim_KS": dict(zip(metrics["dims"], metrics["per_dim"]["KS"])),
           "KS_10": metrics["long_horizon"]["KS"][-1],
           "seconds_this_call": seconds}
    (out / "row.json").write_text(json.dumps(row, indent=2))
    return row


def summarize(results: Path) -> dict:
    """recipes.json / recipes.md from the committed rows: mean and spread (std, min-max) over seeds."""
    rows = [json.loads(p.read_text()) for p in sorted((results / "runs").glob("*/row.json"))]
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["kind"], r["recipe"]), []).append(r)
    table = []
    order = list(RECIPES)
    for (kind, recipe), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], order.index(kv[0][1]))):
        entry = {"kind": kind, "recipe": recipe, "seeds": sorted(r["seed"] for r in rs)}
        for m in ("LR", "KS", "KS_10", "best_stop_nll", "best_epoch"):
            v = np.array([r[m] for r in rs if r[m] is not None], float)
            entry[m] = {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
                        "min": float(v.min()), "max": float(v.max()), "values": v.tolist()}
        dims = list(rs[0]["per_dim_KS"])
        worst = [max(r["per_dim_KS"].items(), key=lambda kv: kv[1]) for r in rs]
        entry["worst_dim_KS"] = [{"seed": r["seed"], "dim": d, "KS": k} for r, (d, k) in zip(rs, worst)]
        entry["per_dim_KS_mean"] = {d: float(np.mean([r["per_dim_KS"][d] for r in rs])) for d in dims}
        table.append(entry)
    (results / "recipes.json").write_text(json.dumps(table, indent=2))
    lines = ["| model | recipe | seeds | LR | KS/1e-3 | KS(10)/1e-3 | early-stopping NLL | best epoch | "
             "worst dim per seed (KS/1e-3) |", "|---|---|---|---|---|---|---|---|---|"]

    def cell(e, m, scale=1.0, digits=0):
        s = e[m]
        return (f"{s['mean'] * scale:.{digits}f} ± {s['std'] * scale:.{digits}f} "
                f"[{s['min'] * scale:.{digits}f}, {s['max'] * scale:.{digits}f}]")

    for e in table:
        worst = ", ".join(f"s{w['seed']} {w['dim']} {w['KS'] * 1e3:.0f}" for w in e["worst_dim_KS"])
        lines.append(f"| {e['kind']} | {e['recipe']} | {len(e['seeds'])} | {cell(e, 'LR')} | "
                     f"{cell(e, 'KS', 1e3)} | {cell(e, 'KS_10', 1e3)} | {cell(e, 'best_stop_nll', 1, 1)} | "
                     f"{cell(e, 'best_epoch')} | {worst} |")
    (results / "recipes.md").write_text(
        "Mean ± std over seeds [min, max]; LR and KS on the held-out split (one step), KS(10) at 10 "
        "steps.\n\n"
        + "\n".join(lines) + "\n")
    print("\n".join(lines))
    return {"rows": len(rows), "table": table}


def smoke() -> None:
    """Every path at a tiny size: a small generated dataset, two recipes, one seed, one epoch each."""
    from ombrl.behavior.named import cached_dataset

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = cached_dataset("hopper-random", 3000, 0, tmp, progress=False)
        base = TrainConfig(max_epochs=1, patience=10, batch_size=256)
        for recipe in ("constant", "cosine+ema+bn+do0.1"):
            one_run(Path(data), tmp / "runs", tmp / "results", "darmdn", recipe, 0, 0, base, max_horizon=2)
        s = summarize(tmp / "results")
        assert s["rows"] == 2, s
    print("smoke ok")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", type=Path, help="HDF5 dataset (e.g. the cached hopper-medium-n1000000-s0)")
    ap.add_argument("--kinds", nargs="+", default=["darmdn"])
    ap.add_argument("--recipes", nargs="+", default=DEFAULT_RECIPES, choices=list(RECIPES))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--subset", type=int, default=300_000, help="training transitions per run (0 = all)")
    ap.add_argument("--max-epochs", type=int, default=20)
    ap.add_argument("--patience", type=int, default=10)
    ap.add_argument("--max-horizon", type=int, default=10)
    ap.add_argument("--runs", type=Path, default=Path("runs/recipes"))
    ap.add_argument("--results", type=Path, default=Path("results/calibration"))
    ap.add_argument("--worker", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--summarize", action="store_true", help="only rebuild recipes.md/json from --results")
    ap.add_argument("--smoke", action="store_true", help="a seconds-long run of every path")
    a = ap.parse_args()
    if a.smoke:
        return smoke()
    if a.summarize:
        summarize(a.results)
        return
    if a.dataset is None:
        ap.error("--dataset is required (e.g. ~/.cache/ombrl/datasets/hopper-medium-n1000000-s0.hdf5)")
    base = TrainConfig(max_epochs=a.max_epochs, patience=a.patience)
    todo = plan(a.kinds, a.recipes, a.seeds)[a.worker::a.workers]
    for kind, recipe, seed in todo:
        if (a.results / "runs" / run_name(kind, recipe, seed) / "row.json").is_file():
            print(f"{run_name(kind, recipe, seed)}: done (summary committed)", flush=True)
            continue
        row = one_run(a.dataset, a.runs, a.results, kind, recipe, seed, a.subset, base, a.max_horizon)
        print(f"{row['name']}: LR {row['LR']:.0f} KS {row['KS'] * 1e3:.0f} best epoch {row['best_epoch']} "
              f"({row['seconds_this_call']:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
