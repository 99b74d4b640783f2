"""`make demo`: the newest complete pipeline at a small scale, ending in a Markdown report.

Stages: generate hopper-random by D4RL's protocol (D4RL layout), read it back and check the round trip,
train DARMDN, DMDN and ENS on an episode-wise split, score them with the static metrics, train a short
MOPO agent on each model's penalized rollouts, evaluate it in the real env, and write the report. Every stage
runs the same code as the CLI commands, only with small sizes.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from ombrl.agents.sac import SACConfig
from ombrl.behavior.named import make_named
from ombrl.data import load_dataset, write_d4rl
from ombrl.data.summary import summarize
from ombrl.envs import get_env_spec
from ombrl.errors import ConfigError
from ombrl.experiments.evaluate import evaluate_run
from ombrl.experiments.stages import run_agent, run_model
from ombrl.models import ModelConfig, TrainConfig
from ombrl.models.registry import FAMILIES
from ombrl.mopo.train import MOPOConfig
from ombrl.report import render
from ombrl.report.figures import plot_long_horizon
from ombrl.report.static_table import markdown_table
from ombrl.runs.records import AgentResult

console = Console()
# A short MOPO run per model: the real loop (rollouts, penalty, SAC, real-env evaluation), tiny budget.
DEMO_MOPO = MOPOConfig(horizon=5, penalty=1.0, rollout_batch=5000, rollout_every=500, n_updates=2000,
                       eval_every=1000, eval_episodes=5)


def demo_models() -> dict[str, ModelConfig]:
    """The demo's model of every registered family: its registry entry's small net (`Family.demo`)."""
    return {name: ModelConfig(kind=name, **f.demo) for name, f in FAMILIES.items()}


def _best_agent_clip(out: Path, agents: dict[str, AgentResult], seed: int) -> str:
    """A short offscreen clip of the demo's best agent, as a Markdown line (or why there is none)."""
    from ombrl.errors import ConfigError
    from ombrl.experiments.play import play

    best = max(agents, key=lambda k: agents[k].best.normalized)
    try:
        play(out / "mopo" / best, episodes=1, seed=seed, video=out / "best_agent.gif")
    except ConfigError as e:
        return f"No clip of the best agent ({best}): {e.message}"
    return f"The best agent ({best}, one episode in the real env):\n\n![best agent](best_agent.gif)"


def run_demo(out: Path, *, steps: int, seed: int, epochs: int = 15, mopo_updates: int = 2000,
             overwrite: bool = False, sac: SACConfig = SACConfig(), command: str | None = None) -> Path:
    """Run every available stage into `out` and write `out/report.md`; returns the report path. `sac` is
    every MOPO agent's SAC; the runs record `command`, the command line that started the demo.

    Rerunning with the same settings reuses the finished stages; other settings into the same `out` are
    refused by the first stage that differs, unless `overwrite`."""
    sizes = (("steps", steps, "transitions of the demo's dataset, e.g. 20000"),
             ("epochs", epochs, "training epochs of each model, e.g. 15"),
             ("mopo-updates", mopo_updates, "SAC updates of each agent, e.g. 2000"))
    for name, value, hint in sizes:
        if value < 1:  # steps 0 would generate D4RL's 1M transitions
            raise ConfigError(f"--{name} must be >= 1, got {value}", hint)
    out.mkdir(parents=True, exist_ok=True)
    spec = get_env_spec("hopper")
    console.rule("1. generate hopper-random (D4RL protocol: a randomly initialized SAC actor) on Hopper-v5")
    t = make_named("hopper-random", steps, seed)
    path = write_d4rl(out / "hopper-random.hdf5", t)
    console.rule("2. load it back and validate")
    loaded, _ = load_dataset(path)
    same = all(np.array_equal(getattr(t, k), getattr(loaded, k))
               for k in ("obs", "actions", "rewards", "next_obs", "terminals", "timeouts", "episode_ids"))
    console.print(f"dataset {path}: round trip identical: {same}")
    results = {}
    models = demo_models()
    for i, (name, cfg) in enumerate(models.items()):
        console.rule(f"{3 + i}. train and evaluate {name}")
        run = out / "models" / name
        run_model(dataset=path, arch=cfg, train=TrainConfig(max_epochs=epochs, seed=seed), out=run,
                  overwrite=overwrite, tensorboard=False, command=command)
        results[name] = evaluate_run(run, max_horizon=10, n_samples=50, n_starts=100, seed=seed,
                                     overwrite=overwrite)
    plot_long_horizon({k: v["long_horizon"] for k, v in results.items()}, out / "long_horizon.png")
    agents: dict[str, AgentResult] = {}
    heuristics = {name: FAMILIES[name].default_heuristic for name in models}
    for name in models:
        console.rule(f"MOPO on {name} ({mopo_updates} SAC updates, real-env evaluation)")
        cfg = replace(DEMO_MOPO, heuristic=heuristics[name], seed=seed, n_updates=mopo_updates)
        res = run_agent(model_run=out / "models" / name, mopo=cfg, sac=sac, out=out / "mopo" / name,
                        dataset=path, overwrite=overwrite, tensorboard=False, title=f"demo MOPO on {name}",
                        command=command)
        agents[name] = res.result
    summary = summarize(loaded, spec)
    mopo_table = render.Table.of(
        ["model", "heuristic", "best return", "best normalized", "last return", "last normalized"],
        ([k, heuristics[k], f"{a.best.return_mean:.1f}", f"{a.best.normalized:.1f}",
          f"{a.last.return_mean:.1f}", f"{a.last.normalized:.1f}"] for k, a in agents.items()))
    dataset_table = render.Table.of(["quantity", "value"],
                                    ([k, f"{v:.2f}" if isinstance(v, float) else f"{v}"]
                                     for k, v in summary.items()))
    lines = ["# ombrl demo report", "",
             f"Dataset `{path}`: hopper-random (a randomly initialized SAC actor) on Hopper-v5, seed "
             f"{seed}.", "", render.markdown(dataset_table)]
    lines += ["", f"Round trip write/read identical: {same}.", "",
              f"## Static metrics on the held-out split ({epochs} epochs, small nets)", "",
              markdown_table(results), "",
              "Units as in the paper: OR and R2 x 10^-4, KS x 10^-3. Per-model figures: "
              "`models/<model>/figures/`; long-horizon curves: `long_horizon.png`.", "",
              f"## MOPO ({mopo_updates} SAC updates of {sac.n_layers} x {sac.hidden}-unit nets on batches "
              f"of {sac.batch_size}, h={DEMO_MOPO.horizon}, lambda={DEMO_MOPO.penalty}, "
              f"{DEMO_MOPO.eval_episodes} real-env episodes per evaluation)", "",
              render.markdown(mopo_table)]
    lines += ["",
              "A demo-sized budget (the paper trains 1M updates): these agents are not expected to be good; "
              "learning curves are in `mopo/<model>/curve.png`."]
    lines += ["", _best_agent_clip(out, agents, seed)]
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    console.rule("results")
    console.print(markdown_table(results), highlight=False)
    agent_table = Table(title=f"MOPO agents ({mopo_updates} SAC updates), D4RL normalized score")
    for col in ("model", "heuristic", "best", "last"):
        agent_table.add_column(col, justify="right")
    for k, a in agents.items():
        agent_table.add_row(k, heuristics[k], f"{a.best.normalized:.1f}", f"{a.last.normalized:.1f}")
    console.print(agent_table)
    console.print(f"report: {report}")
    return report
