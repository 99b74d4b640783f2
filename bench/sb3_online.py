"""Stable-Baselines3's SAC trained online on a Gymnasium env: the learning-curve baseline for `ombrl data
train-behavior` (same defaults, 10k uniform-random steps first, the same deterministic evaluation).

    python bench/sb3_online.py --env hopper --steps 200000 --out runs/sb3-hopper-s0.jsonl
    python bench/sb3_online.py --smoke    # 200 steps, 2-episode evaluations; without SB3, a random policy

Writes one JSON line per evaluation: step, mean and std of the evaluation returns, wall seconds.
Needs the bench extra (torch==2.13.0, stable-baselines3).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from extras import have, require, skipped
from ombrl.envs import EnvSpec, get_env_spec
from ombrl.evaluation import evaluate_policy


def log_evaluation(out: Path, spec: EnvSpec, policy: Callable[[np.ndarray], np.ndarray], step: int,
                   episodes: int, t0: float) -> None:
    """Evaluate `policy` (obs [n, ds] -> actions [n, da]) and append its row to `out` (and print it)."""
    rets = evaluate_policy(spec, policy, episodes, seed=10_000 + step)
    row = {"step": step, "return_mean": float(rets.mean()), "return_std": float(rets.std()),
           "wall_s": time.perf_counter() - t0}
    with open(out, "a") as f:
        f.write(json.dumps(row) + "\n")
    print(row, flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="hopper", help="hopper, walker2d or halfcheetah")
    ap.add_argument("--steps", type=int, default=200_000, help="environment steps")
    ap.add_argument("--seed", type=int, default=0, help="seed of SB3 and the env")
    ap.add_argument("--eval-every", type=int, default=10_000, help="steps between evaluations")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--out", type=Path,
                    help="JSON-lines file of the learning curve (required unless --smoke)")
    ap.add_argument("--smoke", action="store_true",
                    help="200 steps (100 random), an evaluation of 2 episodes every 100, into a temporary "
                    "file unless --out; runs without the bench extra (CI)")
    args = ap.parse_args()
    if args.out is None and not args.smoke:
        ap.error("--out is required (unless --smoke)")
    with tempfile.TemporaryDirectory() as tmp:
        if args.out is None:
            args.out = Path(tmp) / "sb3-smoke.jsonl"
        run(args)


def run(args: argparse.Namespace) -> None:
    """Train SB3's SAC as the arguments say, evaluating into `args.out` as it goes."""
    spec = get_env_spec(args.env)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    steps, starts, every, episodes = ((200, 100, 100, 2) if args.smoke
                                      else (args.steps, 10_000, args.eval_every, 10))
    t0 = time.perf_counter()
    if args.smoke and not have("torch", "stable_baselines3"):
        rng = np.random.default_rng(args.seed)

        def uniform(obs: np.ndarray) -> np.ndarray:
            return rng.uniform(-1, 1, (len(obs), spec.action_dim)).astype(np.float32)

        log_evaluation(args.out, spec, uniform, 0, episodes, t0)
        print(skipped("SB3 training"))
        return
    require("bench/sb3_online.py")
    import gymnasium as gym
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(args.threads)

    class Eval(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % every == 0:
                def policy(obs: np.ndarray) -> np.ndarray:
                    return self.model.predict(obs, deterministic=True)[0]

                log_evaluation(args.out, spec, policy, self.num_timesteps, episodes, t0)
            return True

    model = SAC("MlpPolicy", gym.make(spec.gym_id), seed=args.seed, device="cpu", learning_starts=starts)
    model.learn(steps, callback=Eval())


if __name__ == "__main__":
    main()
