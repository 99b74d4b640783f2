"""Runs repeated over seeds, summarized: every archived run folder named NAME-sSEED joins NAME's group, and
each group's metrics are given as mean ± std over its seeds [min, max] (`seeds.md`, `seeds.json`; an
experiment of listed runs writes them when its runs end). Model runs: the held-out LR, KS and KS(10), the
early-stopping NLL and its epoch, and each seed's worst dimension; MOPO runs: best, final (the mean of the
last 5 evaluations), last and median agent."""

from __future__ import annotations

import json
import re
import statistics
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ombrl.atomic import atomic_write_bytes
from ombrl.report.render import Table, markdown
from ombrl.report.stable import final_score
from ombrl.runs import HISTORY, find_runs, read_curve, read_lines, read_static

SEEDED = re.compile(r"(?P<name>.+)-s(?P<seed>\d+)")
"""A run folder's name as NAME-sSEED."""

MODEL_METRICS = {"LR": 1.0, "KS": 1e3, "KS(10)": 1e3, "early-stopping NLL": 1.0, "best epoch": 1.0}
"""The model metrics over seeds and the scale each is shown at (KS x 1e-3, as the paper's tables)."""

AGENT_METRICS = ("best agent", "final agent", "last agent", "median evaluation")
"""The MOPO metrics over seeds (D4RL normalized)."""


@dataclass(frozen=True)
class SeedRun:
    """One seed's run of a group."""

    seed: int
    """Its seed (from its folder's name)."""
    path: Path
    """Its folder."""
    kind: str
    """The model family, or "mopo"."""
    values: dict[str, float]
    """Its metrics, unscaled."""
    worst: tuple[str, float] | None = None
    """A model run's dimension of the highest one-step KS, and that KS."""


def _model_run(folder: Path, info: dict, seed: int) -> SeedRun | None:
    static, history = read_static(folder), read_lines(folder, HISTORY)
    if static is None or not history:
        return None
    best = min(history, key=lambda h: h["val_nll"])
    per_dim = dict(zip(static["dims"], static["per_dim"]["KS"]))
    worst = max(per_dim.items(), key=lambda kv: kv[1])
    return SeedRun(seed, folder, info["model"]["kind"],
                   {"LR": static["aggregate"]["LR"], "KS": static["aggregate"]["KS"],
                    "KS(10)": static["long_horizon"]["KS"][-1], "early-stopping NLL": best["val_nll"],
                    "best epoch": float(best["epoch"])}, worst)


def _agent_run(folder: Path, seed: int) -> SeedRun | None:
    scores = [p["normalized"] for p in read_curve(folder)]
    final = final_score(read_curve(folder))
    if final is None:
        return None
    return SeedRun(seed, folder, "mopo", {"best agent": max(scores), "final agent": final,
                                          "last agent": scores[-1],
                                          "median evaluation": statistics.median(scores)})


def seed_groups(archive: Path) -> dict[str, list[SeedRun]]:
    """Every group under `archive` (a run of one seed is a group of one), by name, each seed's run in seed
    order."""
    groups: dict[str, list[SeedRun]] = {}
    for folder, info in find_runs(archive):
        m = SEEDED.fullmatch(folder.name)
        if m is None or info.get("stage") not in ("model", "mopo"):
            continue
        seed = int(m["seed"])
        run = _model_run(folder, info, seed) if info["stage"] == "model" else _agent_run(folder, seed)
        if run is not None:
            groups.setdefault(str(folder.relative_to(archive).parent / m["name"]), []).append(run)
    return {name: sorted(rs, key=lambda r: r.seed) for name, rs in sorted(groups.items())}


def spread(values: list[float]) -> dict:
    """mean, std (n - 1), min, max and the values."""
    v = np.asarray(values, float)
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
            "min": float(v.min()), "max": float(v.max()), "values": v.tolist()}


def _cell(s: dict, scale: float, digits: int) -> str:
    return (f"{s['mean'] * scale:.{digits}f} ± {s['std'] * scale:.{digits}f} "
            f"[{s['min'] * scale:.{digits}f}, {s['max'] * scale:.{digits}f}]")


def summary(groups: dict[str, list[SeedRun]]) -> list[dict]:
    """seeds.json: per group, its kind, seeds and each metric's spread over them (unscaled)."""
    out = []
    for name, rs in groups.items():
        entry = {"name": name, "kind": rs[0].kind, "seeds": [r.seed for r in rs],
                 "metrics": {k: spread([r.values[k] for r in rs]) for k in rs[0].values}}
        if rs[0].worst is not None:
            entry["worst_dim_KS"] = [{"seed": r.seed, "dim": r.worst[0], "KS": r.worst[1]} for r in rs]
        out.append(entry)
    return out


def model_table(entries: list[dict]) -> Table:
    """The model groups: each metric as mean ± std [min, max] over seeds, and each seed's worst dim."""
    rows = []
    for e in (e for e in entries if e["kind"] != "mopo"):
        worst = ", ".join(f"s{w['seed']} {w['dim']} {w['KS'] * 1e3:.0f}" for w in e["worst_dim_KS"])
        rows.append([e["name"], e["kind"], str(len(e["seeds"])),
                     *(_cell(e["metrics"][k], scale, 1 if k == "early-stopping NLL" else 0)
                       for k, scale in MODEL_METRICS.items()), worst])
    head = ["run", "model", "seeds", "LR", "KS/1e-3", "KS(10)/1e-3", "early-stopping NLL", "best epoch",
            "worst dim per seed (KS/1e-3)"]
    return Table.of(head, rows)


def agent_table(entries: list[dict]) -> Table:
    """The MOPO groups: each score as mean ± std [min, max] over seeds."""
    return Table.of(["run", "seeds", *AGENT_METRICS],
                    ([e["name"], str(len(e["seeds"])),
                      *(_cell(e["metrics"][k], 1.0, 1) for k in AGENT_METRICS)]
                     for e in entries if e["kind"] == "mopo"))


def seeds_markdown(entries: list[dict]) -> str:
    """seeds.md from `summary`'s entries."""
    parts = ["# Runs over seeds", "",
             "Mean ± std over seeds [min, max]. Model runs: LR and KS on the held-out split (one step), "
             "KS(10) at 10 steps, the early-stopping NLL at its best epoch. MOPO runs: D4RL normalized "
             "scores; the final agent is the mean of the last 5 evaluations.", ""]
    if any(e["kind"] != "mopo" for e in entries):
        parts += ["## Models", "", markdown(model_table(entries)), ""]
    if any(e["kind"] == "mopo" for e in entries):
        parts += ["## Agents", "", markdown(agent_table(entries)), ""]
    if not entries:
        parts += ["No run named NAME-sSEED has finished yet.", ""]
    return "\n".join(parts)


def write_seeds_report(archive: Path, out: Path) -> list[Path]:
    """Write `out`/seeds.md and seeds.json from the runs under `archive`; returns their paths."""
    entries = summary(seed_groups(Path(archive)))
    md, js = Path(out) / "seeds.md", Path(out) / "seeds.json"
    atomic_write_bytes(md, seeds_markdown(entries).encode())
    atomic_write_bytes(js, (json.dumps(entries, indent=2) + "\n").encode())
    return [md, js]
