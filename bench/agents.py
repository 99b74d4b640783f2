"""SAC gradient updates/s of ombrl vs Stable-Baselines3's `SAC.train()` on a filled buffer, same machine and
run, printed as a ratio; whole online runs (env steps with one update each) against SB3's `learn()`; then
MOPO end-to-end updates/s with the share of time in rollouts vs updates.

    python bench/agents.py            # SB3 columns need the bench extra (torch==2.13.0, stable-baselines3)
    python bench/agents.py --quick    # smaller buffers and runs
    python bench/agents.py --smoke    # every code path at a tiny size, in seconds (CI); numbers meaningless
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from extras import fast_compile, have, skipped
from machine import print_machine
from ombrl.agents.sac import SAC, Batch
from ombrl.data import Normalizer
from ombrl.envs import get_env_spec
from ombrl.models import FittedModel, ModelConfig
from ombrl.models.registry import build_net
from ombrl.mopo.rollout import ModelBuffer, rollout
from ombrl.mopo.train import MOPOConfig, RoundShape, mopo_round

DS, DA = 11, 3


@dataclass(frozen=True)
class Sizes:
    """How large each measurement is."""

    buffer: int
    """Rows of the random replay buffer that updates sample from (and of MOPO's real data)."""
    updates: int
    """SAC updates timed."""
    online_total: int
    """Env steps of each whole online run."""
    online_starts: int
    """Of them, uniform-random steps before the first update."""
    rollout_batch: int
    """MOPO start states per round."""
    rollout_every: int
    """MOPO SAC updates per round."""
    model: ModelConfig
    """MOPO's dynamics model."""


SIZES = {"full": Sizes(100_000, 2000, 4000, 1000, 50_000, 1000, ModelConfig(kind="darmdn")),
         "quick": Sizes(100_000, 300, 1500, 500, 10_000, 1000, ModelConfig(kind="darmdn")),
         "smoke": Sizes(1000, 10, 70, 50, 64, 5, ModelConfig(kind="darmdn", hidden=16, n_layers=1))}


def random_data(n: int) -> Batch:
    rng = np.random.default_rng(0)
    return Batch(rng.normal(size=(n, DS)).astype(np.float32), rng.uniform(-1, 1, (n, DA)).astype(np.float32),
                 rng.normal(size=n).astype(np.float32), rng.normal(size=(n, DS)).astype(np.float32),
                 (rng.random(n) < 0.01).astype(np.float32))


def ours_updates_per_s(n_updates: int, n_buf: int) -> float:
    """Updates sampled from a device buffer inside one lax.scan (how MOPO runs them)."""
    sac = SAC(DS, DA)
    data = jax.tree_util.tree_map(jnp.asarray, random_data(n_buf))

    @jax.jit
    def run(state, key):
        def step(s, k):
            k1, k2 = jax.random.split(k)
            idx = jax.random.randint(k1, (256,), 0, n_buf)
            return sac.update(s, jax.tree_util.tree_map(lambda a: a[idx], data), k2)[0], None

        return jax.lax.scan(step, state, jax.random.split(key, n_updates))[0]

    state = sac.init(jax.random.PRNGKey(0))
    jax.block_until_ready(run(state, jax.random.PRNGKey(1)))
    t = time.perf_counter()
    jax.block_until_ready(run(state, jax.random.PRNGKey(2)))
    return n_updates / (time.perf_counter() - t)


def sb3_updates_per_s(n_updates: int, n_buf: int) -> float | None:
    """SB3's `SAC.train()` updates/s on a filled buffer (None without the bench extra)."""
    if not have("torch", "stable_baselines3"):
        return None
    import gymnasium as gym
    import torch
    from stable_baselines3 import SAC as SB3SAC
    from stable_baselines3.common.logger import configure

    torch.set_num_threads(2)
    model = SB3SAC("MlpPolicy", gym.make("Hopper-v5"), device="cpu", buffer_size=n_buf, seed=0)
    model.set_logger(configure(None, []))
    d = random_data(n_buf)
    for i in range(n_buf):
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
    if not have("torch", "stable_baselines3"):
        return ours, None
    import gymnasium as gym
    import torch
    from stable_baselines3 import SAC as SB3SAC

    torch.set_num_threads(2)
    model = SB3SAC("MlpPolicy", gym.make(spec.gym_id), device="cpu", learning_starts=starts, seed=0)
    model.learn(starts + 10)
    model = SB3SAC("MlpPolicy", gym.make(spec.gym_id), device="cpu", learning_starts=starts, seed=0)
    t = time.perf_counter()
    model.learn(total)
    return ours, total / (time.perf_counter() - t)


def mopo_profile(cfg: MOPOConfig, model_cfg: ModelConfig, n_buf: int) -> tuple[float, float]:
    """(end-to-end updates/s, share of round time in rollouts) of `train_mopo`'s jitted round."""
    cfg = cfg.resolved()
    spec = get_env_spec("hopper")
    net = build_net(model_cfg, DS + DA, DS + 1)

    def ident(n: int) -> Normalizer:
        return Normalizer(np.zeros(n, np.float32), np.ones(n, np.float32))

    model = FittedModel(net, net.init(jax.random.PRNGKey(0)), ident(DS + DA), ident(DS + 1), DS)
    sac = SAC(DS, DA)
    state = sac.init(jax.random.PRNGKey(0))
    data = jax.tree_util.tree_map(jnp.asarray, random_data(n_buf))
    # states near Hopper's standing height, so rollouts are not all cut short by its termination function
    data = data._replace(obs=data.obs.at[:, 0].set(1.25) * 0.05 + jnp.array([1.25] + [0.0] * (DS - 1)))
    buf = ModelBuffer.empty(cfg.capacity, DS, DA)

    @jax.jit
    def roll(key: jax.Array):
        return rollout(sac, state.actor, model, spec.termination_fn, key, data.obs[:cfg.rollout_batch],
                       cfg.horizon, cfg.penalty, cfg.heuristic)

    jax.block_until_ready(roll(jax.random.PRNGKey(0)))
    t = time.perf_counter()
    jax.block_until_ready(roll(jax.random.PRNGKey(1)))
    t_roll = time.perf_counter() - t
    shape = RoundShape.of(cfg)
    out = mopo_round(sac, shape, spec.termination_fn, model, state, buf, data, jax.random.PRNGKey(0),
                     cfg.penalty)
    jax.block_until_ready(out)
    t = time.perf_counter()
    out = mopo_round(sac, shape, spec.termination_fn, model, out[0], out[1], data, jax.random.PRNGKey(1),
                     cfg.penalty)
    jax.block_until_ready(out)
    t_round = time.perf_counter() - t
    return cfg.rollout_every / t_round, t_roll / t_round


def model_name(cfg: ModelConfig) -> str:
    """E.g. "DARMDN 12 x 2x200": nets x layers x hidden units of a Hopper model."""
    net = build_net(cfg, DS + DA, DS + 1)
    r = net.cfg
    nets = DS + 1 if net.conditions_on_targets else net.n_members
    return f"{r.kind.upper()} {nets} x {r.n_layers}x{r.hidden}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="smaller buffers and runs")
    size.add_argument("--smoke", action="store_true", help="tiny sizes: every code path in seconds (CI)")
    args = ap.parse_args()
    if args.smoke:
        fast_compile()
    z = SIZES["smoke" if args.smoke else "quick" if args.quick else "full"]
    print_machine(256 if args.smoke else 2048)
    ours = ours_updates_per_s(z.updates, z.buffer)
    sb3 = sb3_updates_per_s(z.updates, z.buffer)
    vs = f", SB3 train() {sb3:.0f}, ratio {ours / sb3:.2f}x" if sb3 else f"; {skipped('SB3 train()')}"
    print(f"SAC updates/s (batch 256, 256x256 nets): ombrl {ours:.0f}{vs}")
    on, on_sb3 = online_steps_per_s(z.online_total, z.online_starts)
    vs = f", SB3 learn() {on_sb3:.0f}, ratio {on / on_sb3:.2f}x" if on_sb3 else f"; {skipped('SB3 learn()')}"
    print(f"online SAC on Hopper-v5, {z.online_total} env steps ({z.online_starts} random, then one update "
          f"each): ombrl {on:.0f} steps/s{vs}")
    cfg = MOPOConfig(horizon=2 if args.smoke else 5, rollout_batch=z.rollout_batch,
                     rollout_every=z.rollout_every, retain_rounds=1 if args.smoke else 5)
    ups, share = mopo_profile(cfg, z.model, z.buffer)
    print(f"MOPO ({model_name(z.model)}, h={cfg.horizon}, {cfg.rollout_batch} starts per {cfg.rollout_every} "
          f"updates): {ups:.0f} updates/s end to end; rollouts {100 * share:.0f}% of the time, "
          f"updates {100 * (1 - share):.0f}%")


if __name__ == "__main__":
    main()
