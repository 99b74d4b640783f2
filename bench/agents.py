"""SAC gradient updates/s of ombrl vs Stable-Baselines3's `SAC.train()` on a filled buffer, same machine and
run, printed as a ratio; whole online runs (env steps with one update each) against SB3's `learn()`; then
MOPO end-to-end updates/s with the share of time in rollouts vs updates.

    python bench/agents.py            # needs the bench extra (torch==2.13.0, stable-baselines3)
    python bench/agents.py --quick
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from machine import print_machine
from ombrl.agents.sac import SAC, Batch
from ombrl.data import Normalizer
from ombrl.envs import get_env_spec
from ombrl.models import FittedModel, ModelConfig
from ombrl.models.registry import build_net
from ombrl.mopo.rollout import ModelBuffer, rollout
from ombrl.mopo.train import MOPOConfig, _round

DS, DA, N_BUF = 11, 3, 100_000


def random_data(n: int) -> Batch:
    rng = np.random.default_rng(0)
    return Batch(rng.normal(size=(n, DS)).astype(np.float32), rng.uniform(-1, 1, (n, DA)).astype(np.float32),
                 rng.normal(size=n).astype(np.float32), rng.normal(size=(n, DS)).astype(np.float32),
                 (rng.random(n) < 0.01).astype(np.float32))


def ours_updates_per_s(n_updates: int) -> float:
    """Updates sampled from a device buffer inside one lax.scan (how MOPO runs them)."""
    sac = SAC(DS, DA)
    data = jax.tree_util.tree_map(jnp.asarray, random_data(N_BUF))

    @jax.jit
    def run(state, key):
        def step(s, k):
            k1, k2 = jax.random.split(k)
            idx = jax.random.randint(k1, (256,), 0, N_BUF)
            return sac.update(s, jax.tree_util.tree_map(lambda a: a[idx], data), k2)[0], None

        return jax.lax.scan(step, state, jax.random.split(key, n_updates))[0]

    state = sac.init(jax.random.PRNGKey(0))
    jax.block_until_ready(run(state, jax.random.PRNGKey(1)))
    t = time.perf_counter()
    jax.block_until_ready(run(state, jax.random.PRNGKey(2)))
    return n_updates / (time.perf_counter() - t)


def sb3_updates_per_s(n_updates: int) -> float | None:
    try:
        import gymnasium as gym
        import torch
        from stable_baselines3 import SAC as SB3SAC
        from stable_baselines3.common.logger import configure
    except ImportError:
        return None
    torch.set_num_threads(2)
    model = SB3SAC("MlpPolicy", gym.make("Hopper-v5"), device="cpu", buffer_size=N_BUF, seed=0)
    model.set_logger(configure(None, []))
    d = random_data(N_BUF)
    for i in range(N_BUF):
        model.replay_buffer.add(d.obs[i:i + 1], d.next_obs[i:i + 1], d.actions[i:i + 1], d.rewards[i:i + 1],
                                d.dones[i:i + 1], [{}])
    model.train(gradient_steps=20, batch_size=256)  # warm-up
    t = time.perf_counter()
    model.train(gradient_steps=n_updates, batch_size=256)
    return n_updates / (time.perf_counter() - t)


def online_steps_per_s(total: int, starts: int) -> tuple[float, float | None]:
    """Env steps/s of whole online runs on Hopper-v5 (one update per step after `starts` random steps):
    `ombrl data train-behavior`'s loop vs SB3's `learn()`, both compiled/warmed up before timing."""
    import tempfile
    from pathlib import Path

    from ombrl.behavior.online import OnlineConfig, train_online

    spec = get_env_spec("hopper")
    cfg = OnlineConfig(total_steps=total, learning_starts=starts, eval_every=0, checkpoint_every=0,
                       buffer_size=total)
    with tempfile.TemporaryDirectory() as d:
        train_online(spec, Path(d) / "warm", OnlineConfig(total_steps=starts + 10, learning_starts=starts,
                                                          eval_every=0, checkpoint_every=0), progress=False)
        t = time.perf_counter()
        train_online(spec, Path(d) / "run", cfg, progress=False)
        ours = total / (time.perf_counter() - t)
    try:
        import gymnasium as gym
        import torch
        from stable_baselines3 import SAC as SB3SAC
    except ImportError:
        return ours, None
    torch.set_num_threads(2)
    model = SB3SAC("MlpPolicy", gym.make(spec.gym_id), device="cpu", learning_starts=starts, seed=0)
    model.learn(starts + 10)
    model = SB3SAC("MlpPolicy", gym.make(spec.gym_id), device="cpu", learning_starts=starts, seed=0)
    t = time.perf_counter()
    model.learn(total)
    return ours, total / (time.perf_counter() - t)


def mopo_profile(cfg: MOPOConfig) -> tuple[float, float]:
    """(end-to-end updates/s, share of round time in rollouts) with a paper-size DARMDN (12 x 2x200)."""
    spec = get_env_spec("hopper")
    net = build_net(ModelConfig(kind="darmdn"), DS + DA, DS + 1)
    def ident(n):
        return Normalizer(np.zeros(n, np.float32), np.ones(n, np.float32))
    model = FittedModel(net, net.init(jax.random.PRNGKey(0)), ident(DS + DA), ident(DS + 1), DS)
    sac = SAC(DS, DA)
    state = sac.init(jax.random.PRNGKey(0))
    data = jax.tree_util.tree_map(jnp.asarray, random_data(N_BUF))
    data = data._replace(obs=data.obs.at[:, 0].set(1.25) * 0.05 + jnp.array([1.25] + [0.0] * (DS - 1)))
    buf = ModelBuffer.empty(cfg.capacity, DS, DA)
    roll = jax.jit(lambda k: rollout(sac, state.actor, model, spec.termination_fn, k,
                                     data.obs[:cfg.rollout_batch], cfg.horizon, cfg.penalty, cfg.heuristic))
    jax.block_until_ready(roll(jax.random.PRNGKey(0)))
    t = time.perf_counter()
    jax.block_until_ready(roll(jax.random.PRNGKey(1)))
    t_roll = time.perf_counter() - t
    out = _round(sac, cfg, spec.termination_fn, model, state, buf, data, jax.random.PRNGKey(0))
    jax.block_until_ready(out)
    t = time.perf_counter()
    out = _round(sac, cfg, spec.termination_fn, model, out[0], out[1], data, jax.random.PRNGKey(1))
    jax.block_until_ready(out)
    t_round = time.perf_counter() - t
    return cfg.rollout_every / t_round, t_roll / t_round


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    print_machine()
    n = 300 if args.quick else 2000
    ours = ours_updates_per_s(n)
    sb3 = sb3_updates_per_s(n)
    print(f"SAC updates/s (batch 256, 256x256 nets): ombrl {ours:.0f}"
          + (f", SB3 train() {sb3:.0f}, ratio {ours / sb3:.2f}x" if sb3 else ", SB3 not installed"))
    total, starts = (1500, 500) if args.quick else (4000, 1000)
    on, on_sb3 = online_steps_per_s(total, starts)
    vs = f", SB3 learn() {on_sb3:.0f}, ratio {on / on_sb3:.2f}x" if on_sb3 else ", SB3 not installed"
    print(f"online SAC on Hopper-v5, {total} env steps ({starts} random, then one update each): "
          f"ombrl {on:.0f} steps/s{vs}")
    cfg = MOPOConfig(horizon=5, rollout_batch=10_000 if args.quick else 50_000, rollout_every=1000)
    ups, share = mopo_profile(cfg)
    print(f"MOPO (DARMDN 12x2x200, h={cfg.horizon}, {cfg.rollout_batch} starts per {cfg.rollout_every} "
          f"updates): {ups:.0f} updates/s end to end; rollouts {100 * share:.0f}% of the time, "
          f"updates {100 * (1 - share):.0f}%")


if __name__ == "__main__":
    main()
