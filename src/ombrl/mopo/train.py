"""The MOPO loop: every `rollout_every` SAC updates, refresh the model buffer with h-step penalized
rollouts from dataset states; SAC trains on model data plus a `real_ratio` share of real data.

One jitted call runs a whole round (rollouts, buffer insert, `rollout_every` updates in a `lax.scan`);
Python only loops over rounds, evaluates in the real env every `eval_every` updates and checkpoints.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from ombrl.agents.io import batch_policy, save_actor
from ombrl.agents.sac import SAC, Batch, SACConfig
from ombrl.atomic import atomic_write_bytes
from ombrl.data.transitions import Transitions
from ombrl.envs import EnvSpec
from ombrl.errors import ConfigError
from ombrl.evaluation import evaluate_policy
from ombrl.models.fitted import FittedModel
from ombrl.models.uncertainty import HEURISTICS
from ombrl.mopo.rollout import ModelBuffer, rollout
from ombrl.progress import progress_bar

MAX_BUFFER = 2_000_000  # model transitions kept at most, whatever h (long horizons would need GBs)


@dataclass(frozen=True)
class MOPOConfig:
    """MOPO hyperparameters and schedule (defaults: MOPO's public configs, the paper's 1M-update budget)."""

    horizon: int = 5
    """h, model rollout length."""
    penalty: float = 1.0
    """lambda, weight of the uncertainty penalty: r - lambda u(s, a)."""
    heuristic: str = "std"
    """u(s, a): std (learned std; single models), ma, mpd or esd (ensembles)."""
    rollout_batch: int = 50_000
    """Start states per rollout round."""
    rollout_every: int = 1000
    """SAC updates between rollout rounds."""
    retain_rounds: int = 5
    """The model buffer holds about the last this many rounds (at most 2M transitions)."""
    real_ratio: float = 0.05
    """Share of each SAC batch drawn from the real dataset."""
    n_updates: int = 1_000_000
    """SAC updates in all."""
    eval_every: int = 10_000
    """Evaluate in the real env every this many updates (rounded up to whole rounds)."""
    eval_episodes: int = 10
    """Episodes per evaluation."""
    checkpoint_every: int = 50_000
    """Save a resumable checkpoint every this many updates (rounded up to whole rounds)."""
    seed: int = 0
    """Seed of SAC initialization, rollouts and minibatches."""

    def __post_init__(self) -> None:
        if self.heuristic not in HEURISTICS:
            raise ConfigError(f"unknown uncertainty heuristic {self.heuristic!r}", f"use one of {HEURISTICS}")
        if not 0.0 <= self.real_ratio <= 1.0:
            raise ConfigError(f"real_ratio must be in [0, 1], got {self.real_ratio}")
        if min(self.horizon, self.rollout_batch, self.rollout_every, self.n_updates) < 1:
            raise ConfigError("horizon, rollout_batch, rollout_every and n_updates must be >= 1")

    @property
    def capacity(self) -> int:
        return min(self.retain_rounds * self.rollout_batch * self.horizon, MAX_BUFFER)


def _real_batch(data: Batch, key, n: int) -> Batch:
    idx = jax.random.randint(key, (n,), 0, data.rewards.shape[0])
    return jax.tree_util.tree_map(lambda a: a[idx], data)


@partial(jax.jit, static_argnums=(0, 1, 2))
def _round(sac: SAC, cfg: MOPOConfig, termination_fn, model: FittedModel, sac_state,
           buffer: ModelBuffer, data: Batch, key):
    """One MOPO round: rollouts into the buffer, then `rollout_every` SAC updates."""
    k_start, k_roll, k_upd = jax.random.split(key, 3)
    starts = jax.random.randint(k_start, (cfg.rollout_batch,), 0, data.rewards.shape[0])
    t, valid, u = rollout(sac, sac_state.actor, model, termination_fn, k_roll, data.obs[starts], cfg.horizon,
                          cfg.penalty, cfg.heuristic)
    buffer = buffer.insert(t, valid)
    n_real = int(round(cfg.real_ratio * sac.cfg.batch_size))
    n_model = sac.cfg.batch_size - n_real

    def step(state, k):
        k_m, k_r, k_u = jax.random.split(k, 3)
        parts = [buffer.sample(k_m, n_model), _real_batch(data, k_r, n_real)]
        batch = jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *parts)
        return sac.update(state, batch, k_u)

    sac_state, infos = jax.lax.scan(step, sac_state, jax.random.split(k_upd, cfg.rollout_every))
    info = jax.tree_util.tree_map(jnp.mean, infos)
    n_valid = jnp.maximum(jnp.sum(valid), 1)
    info.update(rollout_u=jnp.sum(u * valid) / n_valid, rollout_reward=jnp.sum(t.rewards * valid) / n_valid,
                rollout_done=jnp.sum(t.dones * valid) / n_valid, buffer_size=buffer.size)
    return sac_state, buffer, info


def _data_batch(t: Transitions) -> Batch:
    return Batch(jnp.asarray(t.obs), jnp.asarray(t.actions), jnp.asarray(t.rewards), jnp.asarray(t.next_obs),
                 jnp.asarray(t.terminals, jnp.float32))


def train_mopo(model: FittedModel, data: Transitions, env: EnvSpec, run: Path, cfg: MOPOConfig = MOPOConfig(),
               sac_cfg: SACConfig = SACConfig(), progress: bool = True) -> dict:
    """Train a MOPO agent into `run` (resuming from its checkpoint); returns best/last results and the curve."""
    if model.config.kind != "ens" and cfg.heuristic in ("mpd", "esd"):
        raise ConfigError(f"heuristic {cfg.heuristic!r} needs an ensemble; {model.config.kind} has one member",
                          "use --heuristic std (or ma) with single models")
    run.mkdir(parents=True, exist_ok=True)
    sac = SAC(env.obs_dim, env.action_dim, sac_cfg)
    key = jax.random.PRNGKey(cfg.seed)
    key, k_init = jax.random.split(key)
    state = sac.init(k_init)
    buffer = ModelBuffer.empty(cfg.capacity, env.obs_dim, env.action_dim)
    data_b = _data_batch(data)
    log = {"curve": [], "rounds": [], "best": None}
    done_updates = 0
    ckpt = run / "checkpoint.msgpack"
    template = {"state": state, "buffer": buffer, "key": key}
    if ckpt.is_file():
        raw = flax.serialization.msgpack_restore(ckpt.read_bytes())
        log = json.loads(raw.pop("log"))
        done_updates = log["updates"]
        restored = flax.serialization.from_state_dict(template, raw)
        state, buffer, key = restored["state"], restored["buffer"], jnp.asarray(restored["key"])
    (run / "config.json").write_text(json.dumps({"env": env.name, "model": model.config.to_dict(),
                                                 "mopo": asdict(cfg), "sac": asdict(sac_cfg)}, indent=2))
    rounds_per_eval = max(1, -(-cfg.eval_every // cfg.rollout_every))
    rounds_per_ckpt = max(1, -(-cfg.checkpoint_every // cfg.rollout_every))
    n_rounds = -(-cfg.n_updates // cfg.rollout_every)
    with progress_bar(n_rounds * cfg.rollout_every, "MOPO", progress) as advance:
        advance(done_updates)
        for r in range(done_updates // cfg.rollout_every, n_rounds):
            key, k = jax.random.split(key)
            state, buffer, info = _round(sac, cfg, env.termination_fn, model, state, buffer, data_b, k)
            done_updates += cfg.rollout_every
            log["rounds"].append({"updates": done_updates, **{k: float(v) for k, v in info.items()}})
            if (r + 1) % rounds_per_eval == 0 or r + 1 == n_rounds:
                _evaluate(sac, state, env, cfg, done_updates, log, run)
                advance(0, eval_return=log["curve"][-1]["return_mean"])
            if (r + 1) % rounds_per_ckpt == 0 or r + 1 == n_rounds:
                log["updates"] = done_updates
                d = jax.tree_util.tree_map(np.asarray, flax.serialization.to_state_dict(
                    {"state": state, "buffer": buffer, "key": key}))
                d["log"] = json.dumps(log)
                atomic_write_bytes(ckpt, flax.serialization.msgpack_serialize(d))
            advance(cfg.rollout_every, critic=float(info["critic_loss"]), u=float(info["rollout_u"]))
    save_actor(run / "last_actor.msgpack", sac, state.actor, log["curve"][-1])
    results = {"best": log["best"], "last": log["curve"][-1], "updates": done_updates}
    (run / "results.json").write_text(json.dumps(results, indent=2))
    with open(run / "curve.jsonl", "w") as f:
        f.writelines(json.dumps(c) + "\n" for c in log["curve"])
    from ombrl.experiments.figures import plot_learning_curve

    plot_learning_curve(log["curve"], run / "curve.png")
    return {**results, "curve": log["curve"], "rounds": log["rounds"]}


def _evaluate(sac: SAC, state, env: EnvSpec, cfg: MOPOConfig, updates: int, log: dict, run: Path) -> None:
    """Real-env evaluation of the deterministic policy; keeps the best agent (the paper's protocol)."""
    rets = evaluate_policy(env, batch_policy(sac, state.actor, True), cfg.eval_episodes,
                           seed=cfg.seed * 1_000_003 + updates)
    point = {"updates": updates, "return_mean": float(rets.mean()), "return_std": float(rets.std()),
             "normalized": float(env.normalized_score(rets.mean()))}
    if log["best"] is None or point["return_mean"] > log["best"]["return_mean"]:
        log["best"] = dict(point)
        save_actor(run / "best_actor.msgpack", sac, state.actor, point)
    # both curves: the score of the current agent and of the best agent kept so far
    point["best_normalized"] = log["best"]["normalized"]
    log["curve"].append(point)
