"""Stable-Baselines3's SAC trained online on a Gymnasium env: the learning-curve baseline for `ombrl data
train-behavior` (same defaults, 10k uniform-random steps first, the same deterministic evaluation).

    python bench/sb3_online.py --env hopper --steps 200000 --out runs/sb3-hopper-s0.jsonl

Writes one JSON line per evaluation: step, mean and std of the evaluation returns, wall seconds.
Needs the bench extra (torch==2.13.0, stable-baselines3).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ombrl.envs import get_env_spec
from ombrl.evaluation import evaluate_policy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="hopper", help="hopper, walker2d or halfcheetah")
    ap.add_argument("--steps", type=int, default=200_000, help="environment steps")
    ap.add_argument("--seed", type=int, default=0, help="seed of SB3 and the env")
    ap.add_argument("--eval-every", type=int, default=10_000, help="steps between evaluations")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--out", type=Path, required=True, help="JSON-lines file of the learning curve")
    args = ap.parse_args()
    import gymnasium as gym
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(args.threads)
    spec = get_env_spec(args.env)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    class Eval(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % args.eval_every == 0:
                def policy(obs: np.ndarray) -> np.ndarray:
                    return self.model.predict(obs, deterministic=True)[0]

                rets = evaluate_policy(spec, policy, 10, seed=10_000 + self.num_timesteps)
                row = {"step": self.num_timesteps, "return_mean": float(rets.mean()),
                       "return_std": float(rets.std()), "wall_s": time.perf_counter() - t0}
                with open(args.out, "a") as f:
                    f.write(json.dumps(row) + "\n")
                print(row, flush=True)
            return True

    model = SAC("MlpPolicy", gym.make(spec.gym_id), seed=args.seed, device="cpu", learning_starts=10_000)
    model.learn(args.steps, callback=Eval())


if __name__ == "__main__":
    main()
