"""Online SAC in the real environment: one update per env step (SB3's default), evaluation, exact resume.

Used to train behavior policies for dataset generation, and as a correctness check of SAC. A checkpoint
holds the agent, the replay buffer, the env's physical state and every random generator, so a run killed
at any point resumes and ends exactly as an uninterrupted run would.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import jax
import mujoco
import numpy as np

from ombrl.agents.buffer import ReplayBuffer
from ombrl.agents.io import batch_policy, save_actor
from ombrl.agents.sac import SAC, SACConfig, act, update
from ombrl.checkpoint import Checkpointer
from ombrl.envs import EnvSpec
from ombrl.errors import ConfigError
from ombrl.evaluation import evaluate_policy
from ombrl.progress import progress_bar
from ombrl.runs.files import (
    CONFIG,
    FINAL_ACTOR,
    ONLINE_CURVE,
    ONLINE_STATE,
    ONLINE_TRAINER,
    POLICIES,
    online_actor_file,
    write_record,
)
from ombrl.runs.folder import claim_run
from ombrl.runs.log import RunLog, Stream


@dataclass(frozen=True)
class OnlineConfig:
    """Schedule of an online SAC run."""

    total_steps: int = 1_000_000
    """Environment steps (one gradient update each after learning_starts)."""
    learning_starts: int = 10_000
    """Uniform-random steps that fill the buffer before learning (RL-Zoo's Hopper setting)."""
    buffer_size: int = 1_000_000
    """Replay buffer capacity."""
    eval_every: int = 10_000
    """Evaluate the deterministic policy every this many steps (and keep its parameters)."""
    eval_episodes: int = 10
    """Episodes per evaluation."""
    checkpoint_every: int = 50_000
    """Save a resumable checkpoint every this many steps."""
    seed: int = 0
    """Seed of everything: env, exploration, minibatches, initialization."""

    def __post_init__(self) -> None:
        for name in ("total_steps", "buffer_size", "eval_episodes"):
            if getattr(self, name) < 1:
                raise ConfigError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}",
                                  f"OnlineConfig.{name}: e.g. {getattr(OnlineConfig, name)}")
        for name in ("learning_starts", "eval_every", "checkpoint_every"):
            if getattr(self, name) < 0:  # 0: learning from the first step, no evaluations, no checkpoints
                raise ConfigError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(self, name)}",
                                  f"OnlineConfig.{name}: e.g. {getattr(OnlineConfig, name)}")


_FULL = mujoco.mjtState.mjSTATE_INTEGRATION


class _Env:
    """The raw MuJoCo env with the time limit counted here, so its whole state can be saved and restored."""

    def __init__(self, spec: EnvSpec, seed: int) -> None:
        self.spec, self.env = spec, spec.make().unwrapped
        self.obs, _ = self.env.reset(seed=seed)
        self.t, self.ret = 0, 0.0

    def step(self, action):
        next_obs, r, term, _, _ = self.env.step(action)
        self.t += 1
        self.ret += float(r)
        trunc = self.t >= self.spec.horizon
        return next_obs, float(r), bool(term), bool(trunc)

    def reset(self):
        self.obs, _ = self.env.reset()
        self.t, self.ret = 0, 0.0

    def state(self) -> dict:
        # the full integration state (time, qpos, qvel, act, warm-start, ...): qpos/qvel alone would change
        # the solver's warm start and so the next steps, slightly
        m, d = self.env.model, self.env.data
        full = np.zeros(mujoco.mj_stateSize(m, _FULL))
        mujoco.mj_getState(m, d, full, _FULL)
        return {"mj_state": full.tolist(), "obs": np.asarray(self.obs).tolist(), "t": self.t, "ret": self.ret,
                "rng": self.env.np_random.bit_generator.state}

    def restore(self, s: dict) -> None:
        m, d = self.env.model, self.env.data
        mujoco.mj_setState(m, d, np.array(s["mj_state"]), _FULL)
        mujoco.mj_forward(m, d)
        self.env.np_random.bit_generator.state = s["rng"]
        self.obs, self.t, self.ret = np.array(s["obs"]), s["t"], s["ret"]


def _identity(env: str | None, online: dict, sac: dict | None) -> dict:
    """A behavior run's identity; the budget and checkpoint spacing may change on a rerun (same run)."""
    kept = {k: v for k, v in online.items() if k not in ("total_steps", "checkpoint_every")}
    return {"env": env, "online": kept, "sac": sac}


ONLINE_STREAMS = {"curve": Stream(step="step", prefix="eval"), "episodes": Stream()}
"""Its logs: evaluation points (TensorBoard eval/...) and finished training episodes."""


@dataclass(frozen=True)
class OnlinePoint:
    """One evaluation of the deterministic policy in the real env (an entry of curve.json's curve)."""

    step: int
    """Environment steps taken when it was evaluated."""
    return_mean: float
    """Mean undiscounted return over the evaluation episodes."""
    return_std: float
    """Their standard deviation."""
    normalized: float
    """D4RL normalized score of the mean return."""

    def to_json(self) -> dict:
        """The point as curve.json (and the evaluated actor's description) holds it."""
        return asdict(self)


@dataclass(frozen=True)
class OnlineResult:
    """What `train_online` returns: its learning curve and training episodes (curve.json)."""

    curve: tuple[OnlinePoint, ...]
    """Every evaluation, in order."""
    episodes: tuple[dict, ...]
    """Every finished training episode {step, return, length}, in order."""
    steps: int
    """Environment steps taken."""

    @property
    def best(self) -> OnlinePoint | None:
        """The evaluation with the highest mean return (None without evaluations)."""
        return max(self.curve, key=lambda c: c.return_mean, default=None)


def checkpointer(run: Path) -> Checkpointer:
    """An online run's checkpoints: ckpt-<step>/ folders holding the SAC state, the trainer's progress and
    the replay buffer (buffer.npz), and the `latest` pointer."""
    return Checkpointer.steps(run, tree_file=ONLINE_STATE.name, meta_file=ONLINE_TRAINER.name)


def train_online(env_spec: EnvSpec, run: Path, cfg: OnlineConfig = OnlineConfig(),
                 sac_cfg: SACConfig = SACConfig(), *, progress: bool = True, overwrite: bool = False,
                 on_eval: Callable[[dict], None] | None = None, tensorboard: bool = False,
                 command: str | None = None) -> OnlineResult:
    """Train SAC online into `run` (resuming from its latest checkpoint); returns the learning curve.

    A folder holding a run of another configuration is refused unless `overwrite`; a longer `total_steps`
    extends the same run. `on_eval` gets each evaluation point {step, return_mean, return_std, normalized}
    as it is logged; with `tensorboard` they are also written as event files into `run`/tensorboard.
    `command` (the command line that started the run) is recorded in a new run's run.json."""
    claim_run(run, "behavior", _identity(env_spec.name, asdict(cfg), sac_cfg.identity()), overwrite,
              command=command)
    sac = SAC(env_spec.obs_dim, env_spec.action_dim, sac_cfg)
    key = jax.random.PRNGKey(cfg.seed)
    key, k_init = jax.random.split(key)
    state = sac.init(k_init)
    buffer = ReplayBuffer(cfg.buffer_size, env_spec.obs_dim, env_spec.action_dim)
    env = _Env(env_spec, cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    ckpt = checkpointer(run)
    restored = ckpt.load(state)
    with RunLog(run, ONLINE_STREAMS, tensorboard, document=ONLINE_CURVE) as log:
        step = 0
        if restored is not None:
            state, meta = restored.tree, restored.meta
            buffer.load(restored.path / "buffer.npz")
            env.restore(meta["env"])
            step = meta["step"]
            key = jax.numpy.asarray(np.array(meta["key"], dtype=np.uint32))
            rng.bit_generator.state = meta["rng"]
            log.restore(curve=meta["curve"], episodes=meta["episodes"])
        write_record(run, CONFIG, {"env": env_spec.name, "online": asdict(cfg), "sac": asdict(sac_cfg)})
        POLICIES.path(run).mkdir(exist_ok=True)

        def save(step: int) -> None:
            meta = {"step": step, "env": env.state(), "key": np.asarray(key).tolist(),
                    "rng": rng.bit_generator.state, "curve": log.records("curve"),
                    "episodes": log.records("episodes")}
            ckpt.save(state, meta, step=step, extra={"buffer.npz": buffer.save})

        with progress_bar(cfg.total_steps, f"SAC {env_spec.gym_id}", progress) as advance:
            advance(step)
            while step < cfg.total_steps:
                key, k_act, k_upd = jax.random.split(key, 3)
                if step < cfg.learning_starts:
                    a = rng.uniform(-1.0, 1.0, env_spec.action_dim).astype(np.float32)
                else:
                    a = np.asarray(act(sac, state.actor, env.obs[None].astype(np.float32), k_act, False))[0]
                next_obs, r, term, trunc = env.step(a)
                buffer.add(env.obs, a, r, next_obs, float(term))
                env.obs = next_obs
                if term or trunc:
                    log.append("episodes", {"step": step + 1, "return": env.ret, "length": env.t})
                    env.reset()
                if step >= cfg.learning_starts:
                    state, _ = update(sac, state, buffer.sample(rng, sac_cfg.batch_size), k_upd)
                step += 1
                if cfg.eval_every and step % cfg.eval_every == 0:
                    rets = evaluate_policy(env_spec, batch_policy(sac, state.actor, True), cfg.eval_episodes,
                                           seed=10_000 + step)
                    point = OnlinePoint(step, float(rets.mean()), float(rets.std()),
                                        float(env_spec.normalized_score(rets.mean())))
                    log.append("curve", point.to_json())
                    save_actor(online_actor_file(run, step), sac, state.actor, point.to_json())
                    log.write()  # watchable progress
                    advance(0, eval_return=point.return_mean)
                    if on_eval is not None:
                        on_eval(point.to_json())
                if cfg.checkpoint_every and step % cfg.checkpoint_every == 0:
                    save(step)
                advance(1)
        save(step)
        save_actor(FINAL_ACTOR.path(run), sac, state.actor, {"step": step})
        log.write()
        return OnlineResult(tuple(OnlinePoint(**c) for c in log.records("curve")),
                            tuple(log.records("episodes")), step)
