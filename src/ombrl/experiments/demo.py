"""`make demo`: the newest complete pipeline at a small scale, ending in a Markdown report.

Current stages: generate a random-policy Hopper dataset, write it in the D4RL layout, read it back,
check the round trip, split it episode-wise and summarize it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rich.console import Console

from ombrl.data import load_dataset, split_episodes, write_d4rl
from ombrl.data.generate import generate, random_policy
from ombrl.data.summary import summarize
from ombrl.envs import get_env_spec

console = Console()


def run_demo(out: Path, steps: int, seed: int) -> Path:
    """Run every available stage into `out` and write `out/report.md`; returns the report path."""
    out.mkdir(parents=True, exist_ok=True)
    spec = get_env_spec("hopper")
    console.rule("1. generate a random-policy Hopper-v5 dataset")
    t = generate(spec, random_policy(spec.action_dim, seed), steps, n_envs=8, seed=seed)
    path = write_d4rl(out / "hopper-random.hdf5", t, attrs={"dataset": "hopper-random", "policy": "random"})
    console.print(f"dataset: {path}")
    console.rule("2. load it back and validate")
    loaded, _ = load_dataset(path)
    same = all(np.array_equal(getattr(t, k), getattr(loaded, k))
               for k in ("obs", "actions", "rewards", "next_obs", "terminals", "timeouts", "episode_ids"))
    console.print(f"round trip identical: {same}")
    train, val = split_episodes(loaded, 0.1, seed)
    console.print(f"episode-wise split: {len(train)} train / {len(val)} validation transitions")
    summary = summarize(loaded, spec)
    lines = ["# ombrl demo report", "", f"Dataset `{path}` (random policy, seed {seed}).", "",
             "| quantity | value |", "|---|---|"]
    lines += [f"| {k} | {v:.2f} |" if isinstance(v, float) else f"| {k} | {v} |" for k, v in summary.items()]
    lines += ["", f"Round trip write/read identical: {same}.",
              f"Episode-wise split: {len(train)} train, {len(val)} validation transitions."]
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    console.rule("report")
    console.print(f"report: {report}")
    return report
