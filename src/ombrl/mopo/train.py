"""The MOPO loop: every `rollout_every` SAC updates, refresh the model buffer with h-step penalized
rollouts from dataset states; SAC trains on model data plus a `real_ratio` share of real data.

One jitted call runs a whole round (rollouts, buffer insert, `rollout_every` updates in a `lax.scan`);
Python only loops over rounds, evaluates in the real env every `eval_every` updates and checkpoints.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, replace
from datetime import datetime, timezone
from functools import partial
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ombrl.agents.io import batch_policy, save_actor
from ombrl.agents.sac import SAC, Batch, SACConfig, SACState
from ombrl.checkpoint import Checkpointer
from ombrl.data.transitions import Transitions
from ombrl.envs import EnvSpec
from ombrl.errors import ConfigError
from ombrl.evaluation import evaluate_policy
from ombrl.models.fitted import FittedModel
from ombrl.models.uncertainty import DISAGREEMENT, HEURISTICS
from ombrl.mopo import portable
from ombrl.mopo.bellman import bellman_penalty
from ombrl.mopo.rollout import ModelBuffer, policy_return_in_model, rollout
from ombrl.progress import progress_bar
from ombrl.runs.files import (
    BEST_ACTOR,
    CHECKPOINT,
    COMPUTE,
    CONFIG,
    CURVE,
    LAST_ACTOR,
    PORTABLE,
    REPLAYS,
    ROUNDS,
    actor_file,
    append_lines,
    write_record,
)
from ombrl.runs.folder import claim_run
from ombrl.runs.log import RunLog, Stream
from ombrl.runs.records import AgentResult, EvalPoint

logger = logging.getLogger(__name__)


MOPO_DEFAULTS = {"horizon": 5, "penalty": 1.0, "heuristic": "std"}
BELLMAN = "bellman"
"""The heuristic applied in the critics' target (mopo/bellman.py), not in the rollouts."""
MOPO_HEURISTICS = (*HEURISTICS, BELLMAN)
"""Values of the fields a preset may set (left None in a config), when neither the config nor a preset
does."""


@dataclass(frozen=True)
class MOPOConfig:
    """MOPO hyperparameters and schedule (defaults: MOPO's public configs, the paper's 1M-update budget)."""

    horizon: int | None = None
    """h, model rollout length; default 5, or Table 4's under `mopo --preset paper` (a sweep's grid sets it
    per point)."""
    penalty: float | None = None
    """lambda, weight of the uncertainty penalty: r - lambda u(s, a); default 1, or Table 4's under `mopo
    --preset paper` (a sweep's grid sets it per point)."""
    heuristic: str | None = None
    """u(s, a): std (learned std; single models), ma, mpd or esd (ensembles), or bellman (MOBILE's
    Bellman inconsistency, applied in the critics' target to model rows, not in the rollouts); default std,
    or Table 4's under `mopo --preset paper` (a sweep's grid sets it per point)."""
    disagreement_on_reward: bool = False
    """mpd/esd: measure the members' disagreement on the reward too (MOPO: on the next state only)."""
    rollout_batch: int = 50_000
    """Start states per rollout round."""
    rollout_every: int = 1000
    """SAC updates between rollout rounds."""
    retain_rounds: int = 5
    """The model buffer holds the last this many rounds: retain_rounds x rollout_batch x horizon transitions
    (MOPO's size; 25M, about 2.7 GB, at h = 100)."""
    max_buffer: int = 0
    """Cap on the model buffer's transitions (0 = no cap, MOPO's size); a smaller buffer keeps the newest
    rows."""
    real_ratio: float = 0.05
    """Share of each SAC batch drawn from the real dataset."""
    n_updates: int = 1_000_000
    """SAC updates in all."""
    eval_every: int = 10_000
    """Evaluate in the real env every this many updates (rounded up to whole rounds)."""
    eval_episodes: int = 10
    """Episodes per evaluation."""
    model_eval_starts: int = 50
    """At each evaluation, also run the deterministic policy in the model from this many dataset episode
    starts (0 = off): its model return beside its real return shows model exploitation."""
    checkpoint_every: int = 50_000
    """Save a resumable checkpoint every this many updates (rounded up to whole rounds)."""
    seed: int = 0
    """Seed of SAC initialization, rollouts and minibatches."""
    bellman_samples: int = 10
    """heuristic bellman: next-state draws per member (MOBILE: 10); each update evaluates the actor and the
    target critics on batch x members x this many rows."""

    def __post_init__(self) -> None:
        if self.heuristic is not None and self.heuristic not in MOPO_HEURISTICS:
            raise ConfigError(f"unknown uncertainty heuristic {self.heuristic!r}",
                              f"use one of {MOPO_HEURISTICS}")
        if self.bellman_samples < 2:
            raise ConfigError(f"bellman_samples must be >= 2 (a standard deviation needs two draws), got "
                              f"{self.bellman_samples}")
        if not 0.0 <= self.real_ratio <= 1.0:
            raise ConfigError(f"real_ratio must be in [0, 1], got {self.real_ratio}")
        counts = {"horizon": 1 if self.horizon is None else self.horizon, "rollout_batch": self.rollout_batch,
                  "rollout_every": self.rollout_every, "retain_rounds": self.retain_rounds,
                  "n_updates": self.n_updates, "eval_every": self.eval_every,
                  "eval_episodes": self.eval_episodes, "checkpoint_every": self.checkpoint_every}
        low = {k: v for k, v in counts.items() if v < 1}
        if low:
            raise ConfigError(f"{', '.join(f'{k} {v}' for k, v in low.items())}: must be >= 1",
                              "an evaluation needs at least one episode; rounds, rollouts and schedules at "
                              "least one step")
        if self.penalty is not None and not (math.isfinite(self.penalty) and self.penalty >= 0):
            raise ConfigError(f"penalty (lambda) must be a finite number >= 0, got {self.penalty}",
                              "MOPO subtracts lambda u(s, a) from the reward: 0 turns the penalty off")
        if self.max_buffer < 0 or self.model_eval_starts < 0:
            raise ConfigError("max_buffer and model_eval_starts must be >= 0 (0 = off), got "
                              f"{self.max_buffer} and {self.model_eval_starts}")

    def params(self) -> dict:
        """The config as a dict, without the options that are off (at their defaults): what trials and run
        identities record, so those made before an option existed keep theirs."""
        d = asdict(self)
        if d["heuristic"] != "bellman" and d["bellman_samples"] == 10:
            del d["bellman_samples"]
        return d

    def resolved(self, **preset) -> "MOPOConfig":
        """This config with its unset (None) fields taken from `preset` (e.g. the paper's Table 4 row:
        horizon, penalty, heuristic), then from the built-in defaults; fields set explicitly always win."""
        unknown = set(preset) - set(MOPO_DEFAULTS)
        if unknown:
            raise ConfigError(f"a preset cannot set {sorted(unknown)}",
                              f"presets set {sorted(MOPO_DEFAULTS)}")
        return replace(self, **{k: preset.get(k, d) if getattr(self, k) is None else getattr(self, k)
                                for k, d in MOPO_DEFAULTS.items()})

    @property
    def capacity(self) -> int:
        full = self.retain_rounds * self.rollout_batch * self.resolved().horizon
        return min(full, self.max_buffer) if self.max_buffer > 0 else full


def available_memory() -> int | None:
    """Bytes free on the default JAX device (an accelerator's free memory, or the host's MemAvailable)."""
    dev = jax.devices()[0]
    stats = dev.memory_stats() if dev.platform != "cpu" else None
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"] - stats.get("bytes_in_use", 0))
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def check_buffer_fits(cfg: MOPOConfig, obs_dim: int, action_dim: int, available: int | None) -> str:
    """A line on the model buffer's size; a ConfigError naming a size that fits when it cannot be allocated.

    The buffer needs about twice its size at peak (a round's insert and a checkpoint each hold a copy)."""
    need = ModelBuffer.nbytes(cfg.capacity, obs_dim, action_dim)
    line = (f"model buffer: {cfg.capacity:,} transitions ({cfg.retain_rounds} rounds x "
            f"{cfg.rollout_batch:,} starts x h {cfg.horizon}{', capped' if cfg.max_buffer else ''}), "
            f"{need / 2**30:.2f} GiB")
    if available is not None and 2 * need > available:
        fits = available // (2 * ModelBuffer.nbytes(1, obs_dim, action_dim))
        raise ConfigError(f"{line} cannot be allocated: {available / 2**30:.2f} GiB free, about twice the "
                          "buffer is needed", f"pass --max-buffer {fits} (or fewer) to cap it, or a smaller "
                          "--rollout-batch or --retain-rounds")
    return line


def _real_batch(data: Batch, key, n: int) -> Batch:
    idx = jax.random.randint(key, (n,), 0, data.rewards.shape[0])
    return jax.tree_util.tree_map(lambda a: a[idx], data)


@dataclass(frozen=True)
class RoundShape:
    """What shapes (or branches) the jitted MOPO round: its static part. The penalty and the seed are not in
    it, so other lambdas and seeds reuse one compilation (and can be vmapped)."""

    horizon: int
    """h, model rollout length (the rollout scan's length)."""
    rollout_batch: int
    """Start states per round (the rollout's batch)."""
    rollout_every: int
    """SAC updates per round (the update scan's length)."""
    heuristic: str
    """u(s, a) by name (a different computation each)."""
    disagreement_on_reward: bool
    """mpd/esd over the reward too (a different slice)."""
    real_ratio: float
    """Share of real rows in a SAC batch: it splits the batch into two gathers of fixed sizes."""
    bellman_samples: int = 0
    """heuristic bellman: next-state draws per member in each update's penalty (0 otherwise)."""

    @staticmethod
    def of(cfg: MOPOConfig) -> "RoundShape":
        """The shape of a resolved config's round (`cfg.resolved()`: horizon and heuristic set)."""
        return RoundShape(cfg.horizon, cfg.rollout_batch, cfg.rollout_every, cfg.heuristic,
                          cfg.disagreement_on_reward, cfg.real_ratio,
                          cfg.bellman_samples if cfg.heuristic == BELLMAN else 0)

    @property
    def rollout_heuristic(self) -> str:
        """The u(s, a) the rollouts compute: the bellman penalty's rollouts record the models' aleatory
        std (a diagnostic; they are not penalized)."""
        return "ma" if self.heuristic == BELLMAN else self.heuristic


def round_rollouts(sac: SAC, cfg: RoundShape, termination_fn, model: FittedModel, actor, buffer: ModelBuffer,
                   data: Batch, k_start, k_roll, penalty
                   ) -> tuple[ModelBuffer, tuple[Batch, jax.Array, jax.Array]]:
    """A round's model data: `cfg.rollout_batch` rollouts of `cfg.horizon` steps from rows of `data` drawn
    with `k_start`, inserted into `buffer`. Returns the new buffer and the rollouts (transitions [h*B],
    validity [h*B], uncertainties [h*B]). Traced inside `_round`; the benchmarks jit it alone to time the
    phase."""
    starts = jax.random.randint(k_start, (cfg.rollout_batch,), 0, data.rewards.shape[0])
    if cfg.heuristic == BELLMAN:  # the penalty enters the critics' target instead
        penalty = jnp.zeros_like(penalty)
    t, valid, u = rollout(sac, actor, model, termination_fn, k_roll, data.obs[starts], cfg.horizon, penalty,
                          cfg.rollout_heuristic, cfg.disagreement_on_reward)
    return buffer.insert(t, valid), (t, valid, u)


def round_updates(sac: SAC, cfg: RoundShape, sac_state, buffer: ModelBuffer, data: Batch, key,
                  model: FittedModel | None = None, penalty=None) -> tuple[SACState, dict[str, jax.Array]]:
    """A round's `cfg.rollout_every` SAC updates, each on a batch of model rows from `buffer` and a
    `cfg.real_ratio` share of real rows from `data`. Returns the new state and the per-update infos
    [rollout_every]. Under the bellman heuristic, `model` and `penalty` (lambda) make each update's
    Bellman-inconsistency penalty of its model rows. Traced inside `_round`; the benchmarks jit it alone to
    time the phase."""
    n_real = int(round(cfg.real_ratio * sac.cfg.batch_size))
    n_model = sac.cfg.batch_size - n_real

    def step(state, k):
        k_m, k_r, k_u = jax.random.split(k, 3)
        parts = [buffer.sample(k_m, n_model), _real_batch(data, k_r, n_real)]
        batch = jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *parts)
        if cfg.heuristic != BELLMAN:
            return sac.update(state, batch, k_u)
        k_u, k_b = jax.random.split(k_u)
        u = bellman_penalty(sac, state.actor, state.target_critic, model, k_b, batch.obs[:n_model],
                            batch.actions[:n_model], cfg.bellman_samples)
        u = jnp.concatenate([u, jnp.zeros(n_real, u.dtype)])  # real rows are not penalized
        state, info = sac.update(state, batch, k_u, penalty * u, clip_target=True)
        return state, {**info, "bellman_u": jnp.mean(u[:n_model])}

    return jax.lax.scan(step, sac_state, jax.random.split(key, cfg.rollout_every))


# the SAC state and the buffer are donated: the round writes their successors into the same memory (the
# same program, so the same numbers; bench/agents.py measures what it saves)
@partial(jax.jit, static_argnums=(0, 1, 2), donate_argnums=(4, 5))
def _round(sac: SAC, cfg: RoundShape, termination_fn, model: FittedModel, sac_state,
           buffer: ModelBuffer, data: Batch, key, penalty):
    """One MOPO round: rollouts into the buffer, then `rollout_every` SAC updates. `penalty` (lambda) is a
    traced scalar; `sac_state` and `buffer` are consumed."""
    k_start, k_roll, k_upd = jax.random.split(key, 3)
    buffer, (t, valid, u) = round_rollouts(sac, cfg, termination_fn, model, sac_state.actor, buffer, data,
                                           k_start, k_roll, penalty)
    sac_state, infos = round_updates(sac, cfg, sac_state, buffer, data, k_upd, model, penalty)
    info = jax.tree_util.tree_map(jnp.mean, infos)
    info["q_max"] = jnp.max(infos["q_max"])
    n_real = int(round(cfg.real_ratio * sac.cfg.batch_size))
    info.update(_diagnostics(t, valid, u, buffer, data, sac.cfg.gamma, n_real > 0))
    # a soft Q also collects -alpha log pi, at most alpha * da * log 2 a step (uniform actions on [-1, 1]^da)
    entropy_max = info["alpha"] * sac.action_dim * jnp.log(2.0)
    info["q_bound_soft"] = info["q_bound"] + entropy_max / (1.0 - sac.cfg.gamma)
    return sac_state, buffer, info


@partial(jax.jit, static_argnums=(0, 1, 2), donate_argnums=(5,))
def _replay(sac: SAC, cfg: RoundShape, termination_fn, model: FittedModel, actor, buffer: ModelBuffer,
            data: Batch, key, penalty) -> ModelBuffer:
    """A round's rollouts into `buffer` alone, drawn as `_round` draws them from the same round key: what
    rebuilds the model buffer from a portable checkpoint."""
    k_start, k_roll, _ = jax.random.split(key, 3)
    buffer, _ = round_rollouts(sac, cfg, termination_fn, model, actor, buffer, data, k_start, k_roll, penalty)
    return buffer


def mopo_round(sac: SAC, shape: RoundShape, termination_fn: Callable, model: FittedModel,
               sac_state: SACState, buffer: ModelBuffer, data: Batch, key: jax.Array,
               penalty: float | jax.Array) -> tuple[SACState, ModelBuffer, dict[str, jax.Array]]:
    """One MOPO round exactly as `train_mopo` runs it (same jitted program): `shape.rollout_batch` rollouts
    of `shape.horizon` steps from random rows of `data` into `buffer`, then `shape.rollout_every` SAC
    updates. Returns the new SAC state, the new buffer and the round's diagnostics (averaged over updates).

    `termination_fn` must be hashable (it is static); `penalty` is traced, so other lambdas reuse the
    compiled round. `sac_state` and `buffer` are donated to the round: use the returned ones, never these
    again (copy them first to run a round twice from the same inputs)."""
    # as train_mopo passes it, so a Python float does not compile a second (weakly typed) program
    return _round(sac, shape, termination_fn, model, sac_state, buffer, data, key,
                  jnp.asarray(penalty, jnp.float32))


def _diagnostics(t: Batch, valid, u, buffer: ModelBuffer, data: Batch, gamma: float, real: bool) -> dict:
    """What shows model exploitation and critic divergence: rollout statistics, the share of rollout states
    outside the dataset's per-dim range, and the value bound r_max / (1 - gamma) of the buffers' rewards."""
    n_valid = jnp.maximum(jnp.sum(valid), 1)
    lo, hi = jnp.min(data.next_obs, axis=0), jnp.max(data.next_obs, axis=0)
    outside = jnp.any((t.next_obs < lo) | (t.next_obs > hi), axis=-1)
    in_buf = jnp.arange(buffer.rewards.shape[0]) < buffer.size
    r_max = jnp.max(jnp.where(in_buf, buffer.rewards, -jnp.inf))
    if real:  # SAC batches hold real rows too
        r_max = jnp.maximum(r_max, jnp.max(data.rewards))
    return {"rollout_u": jnp.sum(u * valid) / n_valid, "rollout_u_max": jnp.max(jnp.where(valid, u, 0.0)),
            "rollout_reward": jnp.sum(t.rewards * valid) / n_valid,
            "rollout_reward_max": jnp.max(jnp.where(valid, t.rewards, -jnp.inf)),
            "rollout_done": jnp.sum(t.dones * valid) / n_valid,
            "rollout_outside_data": jnp.sum(outside * valid) / n_valid,
            "buffer_size": buffer.size, "q_bound": r_max / (1.0 - gamma)}


@partial(jax.jit, static_argnums=(0, 3, 6, 8, 9, 10))
def _model_return(sac: SAC, actor, model: FittedModel, termination_fn, key, start_obs, horizon: int, penalty,
                  heuristic: str, gamma: float, on_reward: bool):
    return policy_return_in_model(sac, actor, model, termination_fn, key, start_obs, horizon, penalty,
                                  heuristic, gamma, on_reward)


@partial(jax.jit, static_argnums=0)
def _q_of_policy(sac: SAC, state, obs):
    """[B] min of the twin critics at (s, pi(s)) for the deterministic policy."""
    return jnp.min(sac.q_values(state.critic, obs, sac.act(state.actor, obs)), axis=0)


def episode_starts(t: Transitions) -> np.ndarray:
    """[n_episodes, ds] first observation of every episode (the starts of the model evaluations)."""
    first = np.r_[True, t.episode_ids[1:] != t.episode_ids[:-1]]
    return t.obs[first]


def _data_batch(t: Transitions) -> Batch:
    return Batch(jnp.asarray(t.obs), jnp.asarray(t.actions), jnp.asarray(t.rewards), jnp.asarray(t.next_obs),
                 jnp.asarray(t.terminals, jnp.float32))


MOPO_STREAMS = {"curve": Stream(CURVE, "updates", "eval"), "rounds": Stream(ROUNDS, "updates", "mopo")}
"""A MOPO run's logs: evaluations in curve.jsonl (TensorBoard eval/...), rounds in rounds.jsonl (mopo/...)."""


@dataclass(frozen=True)
class _Progress:
    """How far a run got, as its checkpoint's metadata ("log") holds it."""

    curve: tuple[EvalPoint, ...]
    """The evaluations so far."""
    rounds: tuple[dict, ...]
    """The rounds' diagnostics so far."""
    best: EvalPoint | None
    """The best evaluation so far (None before the first)."""
    updates: int
    """SAC updates trained."""

    def to_json(self) -> dict:
        """The checkpoint's "log": {"curve", "rounds", "best", "updates"}, as ombrl always wrote it."""
        return {"curve": [c.to_json() for c in self.curve], "rounds": list(self.rounds),
                "best": self.best.to_json() if self.best is not None else None, "updates": self.updates}

    @staticmethod
    def from_json(d: dict) -> "_Progress":
        """The progress a checkpoint's "log" records."""
        return _Progress(tuple(EvalPoint.from_json(c) for c in d["curve"]), tuple(d["rounds"]),
                         EvalPoint.from_json(d["best"]) if d["best"] is not None else None, int(d["updates"]))


def train_mopo(model: FittedModel, data: Transitions, env: EnvSpec, run: Path, cfg: MOPOConfig = MOPOConfig(),
               sac_cfg: SACConfig = SACConfig(), *, progress: bool = True,
               on_round: Callable[[dict], None] | None = None,
               on_eval: Callable[[dict], None] | None = None, inputs: dict | None = None,
               overwrite: bool = False, tensorboard: bool = False,
               eval_models: dict[str, FittedModel] | None = None, keep_actors: bool = False,
               command: str | None = None) -> AgentResult:
    """Train a MOPO agent into `run` (resuming from its checkpoint); returns best/last results and the curve.

    `on_round` gets each round's diagnostics (SAC losses, Q statistics and bound, rollout statistics) and
    `on_eval` each evaluation point (real and model return), as rounds.jsonl and curve.jsonl hold them, when
    they are logged; with `tensorboard` both are also written as event files into `run`/tensorboard. `inputs`
    names what the agent was trained from (model run, dataset and their hashes); with the configs it is the
    run's identity, so a rerun into `run` resumes only the same run and refuses another one unless
    `overwrite`. `eval_models` (name -> model) are models the agent is not trained on: each evaluation also
    records the policy's return in each of them (curve.jsonl's `cross_model_returns`), for offline selection
    (`ombrl select`); they never change what is trained. With `keep_actors`, every evaluated actor is also
    kept, as `run`/actors/<updates>.msgpack (with its .json), so models trained later can score it too.
    `command` (the command line that started the run) is recorded in a new run's run.json."""
    clock = time.monotonic()  # this start's cost, its start-up (a resume's replay, compiling) included
    began = datetime.now(timezone.utc).isoformat(timespec="milliseconds")
    cfg = cfg.resolved()
    eval_models = dict(eval_models or {})
    if eval_models and cfg.model_eval_starts <= 0:
        raise ConfigError("evaluation in other models needs model evaluation on",
                          "set --model-eval-starts above 0, or pass no --eval-model")
    if model.net.n_members < 2 and cfg.heuristic in DISAGREEMENT:
        raise ConfigError(f"heuristic {cfg.heuristic!r} measures the disagreement of ensemble members; this "
                          f"{model.config.kind} model has one member",
                          "use --heuristic std (or ma) with single models")
    logger.info(check_buffer_fits(cfg, env.obs_dim, env.action_dim, available_memory()))
    inputs = inputs if inputs is not None else {"model": model.config.to_dict(), "n_data": len(data)}
    # the budget (n_updates) may grow on a rerun: that extends the same run
    if sac_cfg.actor_lr_schedule == "cosine" and sac_cfg.schedule_updates == 0:  # over this run
        sac_cfg = replace(sac_cfg, schedule_updates=cfg.n_updates)
    mopo_id = {k: v for k, v in cfg.params().items() if k not in ("checkpoint_every", "n_updates")}
    identity = {"env": env.name, "inputs": inputs, "mopo": mopo_id, "sac": sac_cfg.identity()}
    claim_run(run, "mopo", identity, overwrite, info={"env": env.name, **inputs}, command=command)
    sac = SAC(env.obs_dim, env.action_dim, sac_cfg)
    key = jax.random.PRNGKey(cfg.seed)
    key, k_init = jax.random.split(key)
    state = sac.init(k_init)
    buffer = ModelBuffer.empty(cfg.capacity, env.obs_dim, env.action_dim)
    data_b = _data_batch(data)
    starts = episode_starts(data)
    ckpt = Checkpointer.file(CHECKPOINT.path(run), meta_key="log")
    done = _Progress((), (), None, 0)
    shape, penalty = RoundShape.of(cfg), jnp.float32(cfg.penalty)
    window = portable.Window(cfg.capacity)
    restored = ckpt.load({"state": state, "buffer": buffer, "key": key}, parse=_Progress.from_json)
    if restored is not None:
        done = restored.meta
        state, buffer, key = (restored.tree["state"], restored.tree["buffer"],
                              jnp.asarray(restored.tree["key"]))
        # the window saved with it, if any: the portable checkpoints go on from the next one
        window = portable.read_window(PORTABLE.path(run), state, key, done.updates, buffer) or window
    else:  # a run moved to another machine: its committed portable checkpoint, the buffer replayed
        back = _load_portable(sac, shape, env, model, data_b, run, state, key, buffer, penalty)
        if back is not None:
            state, buffer, key, done, window = back.state, back.buffer, back.key, back.progress, back.window
            _record_replay(run, done.updates, back.replay)
    curve, rounds, best, done_updates = list(done.curve), list(done.rounds), done.best, done.updates
    stretch_from = done_updates
    write_record(run, CONFIG, {"env": env.name, "model": model.config.to_dict(), "mopo": asdict(cfg),
                               "sac": asdict(sac_cfg)})
    rounds_per_eval = max(1, -(-cfg.eval_every // cfg.rollout_every))
    rounds_per_ckpt = max(1, -(-cfg.checkpoint_every // cfg.rollout_every))
    n_rounds = -(-cfg.n_updates // cfg.rollout_every)
    with (RunLog(run, MOPO_STREAMS, tensorboard) as log,
          progress_bar(n_rounds * cfg.rollout_every, "MOPO", progress) as advance):
        log.restore(curve=[c.to_json() for c in curve], rounds=rounds)
        advance(done_updates)
        for r in range(done_updates // cfg.rollout_every, n_rounds):
            key, k = jax.random.split(key)
            before = window.before(state.actor, k, buffer)  # copies: the round consumes state and buffer
            state, buffer, info = _round(sac, shape, env.termination_fn, model, state, buffer, data_b, k,
                                         penalty)
            window.add(before, buffer)
            done_updates += cfg.rollout_every
            rounds.append({"updates": done_updates, **{k: float(v) for k, v in info.items()}})
            log.append("rounds", rounds[-1])
            if on_round is not None:
                on_round(dict(rounds[-1]))
            if (r + 1) % rounds_per_eval == 0 or r + 1 == n_rounds:
                point = _evaluate(sac, state, env, cfg, done_updates, model, starts, data.obs, eval_models)
                if keep_actors:
                    save_actor(actor_file(run, done_updates), sac, state.actor, point.to_json())
                if best is None or point.return_mean > best.return_mean:  # the paper's best agent
                    best = point
                    save_actor(BEST_ACTOR.path(run), sac, state.actor, best.to_json())
                # both curves: the score of the current agent and of the best agent kept so far
                curve.append(replace(point, best_normalized=best.normalized))
                log.append("curve", curve[-1].to_json())
                if on_eval is not None:
                    on_eval(curve[-1].to_json())
                advance(0, eval_return=point.return_mean)
            if (r + 1) % rounds_per_ckpt == 0 or r + 1 == n_rounds:
                progress_log = _Progress(tuple(curve), tuple(rounds), best, done_updates).to_json()
                ckpt.save({"state": state, "buffer": buffer, "key": key}, progress_log)
                if window.complete:  # (a run resumed from an older full checkpoint refills its window first)
                    portable.save(PORTABLE.path(run), state, key, window, buffer, progress_log)
                log.write()  # the logs on disk end where the checkpoint does, so a resume appends to them
                # what the run cost so far, across machines: the record travels with the portable checkpoint
                now = time.monotonic()
                append_lines(run, COMPUTE, [{"start": began, "from": stretch_from, "updates": done_updates,
                                             "seconds": round(now - clock, 2)}])
                clock, stretch_from = now, done_updates
            advance(cfg.rollout_every, critic=float(info["critic_loss"]), u=float(info["rollout_u"]))
        result = AgentResult(best, curve[-1], done_updates, tuple(curve), tuple(rounds))
        save_actor(LAST_ACTOR.path(run), sac, state.actor, result.last.to_json())
        result.write(run)
        log.write()
    return result


def _load_portable(sac: SAC, shape: RoundShape, env: EnvSpec, model: FittedModel, data_b: Batch, run: Path,
                   state: SACState, key: jax.Array, buffer: ModelBuffer, penalty) -> portable.Resumed | None:
    def replay(actor, buf: ModelBuffer, k) -> ModelBuffer:
        return _replay(sac, shape, env.termination_fn, model, actor, buf, data_b, k, penalty)

    return portable.load(PORTABLE.path(run), state, key, buffer, replay, _Progress.from_json)


def replay_portable(model: FittedModel, data: Transitions, env: EnvSpec, run: Path, cfg: MOPOConfig,
                    sac_cfg: SACConfig) -> portable.Resumed | None:
    """The MOPO run in `run` read back from its portable checkpoint with its model buffer replayed (None when
    it has none), as a resume without the full checkpoint starts; `.replay` says whether the buffer came back
    bit for bit. Nothing in `run` is written."""
    cfg = cfg.resolved()
    sac = SAC(env.obs_dim, env.action_dim, sac_cfg)
    key, k_init = jax.random.split(jax.random.PRNGKey(cfg.seed))
    return _load_portable(sac, RoundShape.of(cfg), env, model, _data_batch(data), run, sac.init(k_init), key,
                          ModelBuffer.empty(cfg.capacity, env.obs_dim, env.action_dim),
                          jnp.float32(cfg.penalty))


def _record_replay(run: Path, updates: int, replay: dict) -> None:
    """Append the replay's record to the run's replays.jsonl and say how it went."""
    append_lines(run, REPLAYS, [{"updates": updates, **replay}])
    where = f"{run} at {updates:,} updates from {PORTABLE.name} ({replay['rounds']} rounds replayed"
    if replay["exact"]:
        logger.info(f"resumed {where}: the model buffer is back bit for bit)")
    else:
        logger.warning(f"resumed {where}): the model buffer is not back bit for bit (this machine rounds the "
                       f"rollouts differently; write position and size "
                       f"{'equal' if replay['same_write_position'] else 'DIFFER'}, largest difference over "
                       f"{portable.SAMPLE_ROWS} sampled rows {replay['sample_max_abs_diff']:.3g}); recorded "
                       f"in {REPLAYS.name}")


def _evaluate(sac: SAC, state, env: EnvSpec, cfg: MOPOConfig, updates: int, model: FittedModel,
              starts: np.ndarray, data_obs: np.ndarray, eval_models: dict[str, FittedModel] | None = None
              ) -> EvalPoint:
    """Real-env evaluation of the deterministic policy, of its return and value in the model, and of its
    return in each of `eval_models` (from the same starts, with the same key: their differences are the
    models')."""
    seed = evaluation_seed(cfg.seed, updates)
    rets, lengths = evaluate_policy(env, batch_policy(sac, state.actor, True), cfg.eval_episodes, seed=seed,
                                    with_lengths=True)
    point = EvalPoint(updates, float(rets.mean()), float(rets.std()),
                      float(env.normalized_score(rets.mean())), float(lengths.mean()))
    if cfg.model_eval_starts <= 0:
        return point
    rng, s0 = model_eval_starts(starts, seed, cfg.model_eval_starts)
    # the bellman penalty lives in the critics' target: the model's returns are then unpenalized
    heuristic = RoundShape.of(cfg).rollout_heuristic
    lam = 0.0 if cfg.heuristic == BELLMAN else cfg.penalty
    m_ret, m_pen, m_len = _model_return(sac, state.actor, model, env.termination_fn, jax.random.PRNGKey(seed),
                                        jnp.asarray(s0), env.horizon, lam, heuristic, 1.0,
                                        cfg.disagreement_on_reward)
    # critic vs the policy's discounted penalized return in the model from dataset states (its Q target)
    s = data_obs[rng.choice(len(data_obs), cfg.model_eval_starts, replace=False)]
    gamma = sac.cfg.gamma
    steps = int(np.ceil(np.log(0.01) / np.log(gamma)))  # gamma^steps = 1%: the rest is negligible
    _, v_pen, _ = _model_return(sac, state.actor, model, env.termination_fn, jax.random.PRNGKey(seed + 1),
                                jnp.asarray(s), steps, lam, heuristic, gamma,
                                cfg.disagreement_on_reward)
    cross = None
    if eval_models:
        cross = {name: return_in_model(sac, state.actor, other, env, seed, s0)
                 for name, other in eval_models.items()}
    return replace(point, model_return=float(jnp.mean(m_ret)), model_penalized_return=float(jnp.mean(m_pen)),
                   model_length=float(jnp.mean(m_len)),
                   q_data=float(jnp.mean(_q_of_policy(sac, state, jnp.asarray(s)))),
                   model_value_data=float(jnp.mean(v_pen)), cross_model_returns=cross)


def evaluation_seed(seed: int, updates: int) -> int:
    """The seed of the evaluation after `updates` updates of a run of seed `seed` (env resets, model starts
    and the model's key)."""
    return seed * 1_000_003 + updates


def model_eval_starts(starts: np.ndarray, seed: int, n: int) -> tuple[np.random.Generator, np.ndarray]:
    """The generator of the evaluation of `seed` and the [min(n, E), ds] episode starts (of `starts`, [E,
    ds]) its model returns are measured from; the generator goes on to draw the value states."""
    rng = np.random.default_rng(seed)
    return rng, starts[rng.choice(len(starts), min(n, len(starts)), replace=False)]


def return_in_model(sac: SAC, actor, model: FittedModel, env: EnvSpec, seed: int, s0: np.ndarray) -> float:
    """The deterministic policy's mean undiscounted, unpenalized return in `model` from `s0` over one
    episode, with the key of evaluation `seed`: what `cross_model_returns` records for a model."""
    # lambda = 0: the return the model predicts, whatever its uncertainty measure
    ret, _, _ = _model_return(sac, actor, model, env.termination_fn, jax.random.PRNGKey(seed),
                              jnp.asarray(s0), env.horizon, 0.0, "std", 1.0, False)
    return float(jnp.mean(ret))


EXPLOIT_RATIO = 1.5
"""Model exploitation: the policy's return in the model over this many times its real return."""
OVERESTIMATE_RATIO = 1.3
"""Critic overestimation: Q(s, pi(s)) on dataset states over this many times the policy's discounted
penalized return in the model from them."""


def exploits_model(point: dict, ratio: float = EXPLOIT_RATIO) -> bool:
    """Whether an evaluation point (a line of curve.jsonl) shows model exploitation (False where the run
    logged no model return)."""
    return point.get("model_return") is not None and point["model_return"] > ratio * max(
        point["return_mean"], 1.0)


def overestimates(point: dict, ratio: float = OVERESTIMATE_RATIO) -> bool:
    """Whether an evaluation point shows critic overestimation (False where the run logged no Q)."""
    return point.get("q_data") is not None and point["q_data"] > ratio * max(point["model_value_data"], 1.0)


def diagnose(point: EvalPoint | dict, exploit_ratio: float = EXPLOIT_RATIO,
             overestimate_ratio: float = OVERESTIMATE_RATIO) -> list[str]:
    """Plain-language warnings from one evaluation point (or a line of `curve.jsonl`): the policy exploiting
    the model (`exploits_model`) and the critic overestimating (`overestimates`)."""
    point = point.to_json() if isinstance(point, EvalPoint) else point
    notes = []
    real = max(point["return_mean"], 1.0)
    if exploits_model(point, exploit_ratio):
        notes.append(f"model exploitation: the policy's return in the model ({point['model_return']:.0f}, "
                     f"{point.get('model_length', float('nan')):.0f} steps) is "
                     f"{point['model_return'] / real:.1f}x its real return ({point['return_mean']:.0f}, "
                     f"{point.get('length', float('nan')):.0f} steps); a larger --penalty or a "
                     "better-calibrated model may help")
    if overestimates(point, overestimate_ratio):
        notes.append(f"critic overestimation: Q(s, pi(s)) on dataset states is {point['q_data']:.0f}, the "
                     "policy's discounted penalized return in the model from them "
                     f"{point['model_value_data']:.0f}; longer rollouts (--horizon) let the critic see where "
                     "the policy goes")
    return notes
