"""SAC gradient updates/s of ombrl vs Stable-Baselines3's `SAC.train()` on a filled buffer, same machine and
run, printed as a ratio; whole online runs (env steps with one update each) against SB3's `learn()`; then
MOPO end-to-end updates/s with the share of time in rollouts vs updates.

    python bench/agents.py            # SB3 columns need the bench extra (torch==2.13.0, stable-baselines3)
    python bench/agents.py --quick    # smaller buffers and runs
    python bench/agents.py --smoke    # every code path at a tiny size, in seconds (CI); numbers meaningless
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from extras import fast_compile, have, skipped
from machine import print_machine
from ombrl.agents.sac import SAC, Batch
from ombrl.data import Normalizer
from ombrl.envs import get_env_spec
from ombrl.models import FittedModel, ModelConfig
from ombrl.models.registry import build_net, family
from ombrl.mopo import train as train_module
from ombrl.mopo.rollout import ModelBuffer, policy_return_in_model, rollout
from ombrl.mopo.train import MOPOConfig, RoundShape, mopo_round, round_updates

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


SIZES = {"full": Sizes(100_000, 2000, 4000, 1000), "quick": Sizes(100_000, 300, 1500, 500),
         "smoke": Sizes(1000, 10, 70, 50)}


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


@dataclass(frozen=True)
class Setting:
    """One of the study's MOPO settings: the same model transitions per round, split differently."""

    horizon: int
    starts: int


SETTINGS = {"h5": Setting(5, 50_000), "h50": Setting(50, 5000)}
"""The study's two settings: 250K model transitions per 1000 updates, as 50K x 5 or 5K x 50."""
STUDY_MODELS = {"darmdn": ModelConfig(kind="darmdn", hidden=200, n_layers=1),
                "dmdn": ModelConfig(kind="dmdn", hidden=500, n_layers=3),
                "ens": ModelConfig(kind="ens", hidden=500, n_layers=3, n_members=3)}
"""The study's models (the paper's Table 4 for hopper-medium)."""
SMOKE_MODELS = {k: replace(v, hidden=16, n_layers=1) for k, v in STUDY_MODELS.items()}


def _timed(fn, *args, reps: int) -> float:
    """Seconds per call of a jitted `fn` (compiled and run once before timing), mean of `reps` calls."""
    jax.block_until_ready(fn(*args))
    t = time.perf_counter()
    for _ in range(reps):
        jax.block_until_ready(fn(*args))
    return (time.perf_counter() - t) / reps


def _flops(fn, *args) -> float:
    """XLA's FLOP count of one call of `fn` (a loop body counts once, so pass loop-free steps)."""
    return float(jax.jit(fn).lower(*args).compile().cost_analysis()["flops"])


def round_inputs(model_cfg: ModelConfig, n_buf: int) -> tuple[FittedModel, SAC, object, Batch]:
    """An untrained Hopper model of `model_cfg` (identity normalizers), a fresh SAC and its state, and
    `n_buf` random real rows whose states sit near Hopper's standing height, so rollouts are not all cut
    short by its termination function."""
    net = build_net(model_cfg, DS + DA, DS + 1)

    def ident(n: int) -> Normalizer:
        return Normalizer(np.zeros(n, np.float32), np.ones(n, np.float32))

    model = FittedModel(net, net.init(jax.random.PRNGKey(0)), ident(DS + DA), ident(DS + 1), DS)
    sac = SAC(DS, DA)
    data = jax.tree_util.tree_map(jnp.asarray, random_data(n_buf))
    data = data._replace(obs=data.obs.at[:, 0].set(1.25) * 0.05 + jnp.array([1.25] + [0.0] * (DS - 1)))
    return model, sac, sac.init(jax.random.PRNGKey(0)), data


def round_config(setting: str, smoke: bool) -> MOPOConfig:
    """The MOPO config of one of the study's settings (a tiny one for --smoke)."""
    st = Setting(2, 64) if smoke else SETTINGS[setting]
    return MOPOConfig(horizon=st.horizon, rollout_batch=st.starts, rollout_every=5 if smoke else 1000,
                      retain_rounds=1 if smoke else 5)


def round_shape(cfg: MOPOConfig, model_cfg: ModelConfig) -> RoundShape:
    """The round of a resolved `cfg`, with MA as an ensemble's heuristic (what the tables measured)."""
    return replace(RoundShape.of(cfg), heuristic="ma" if family(model_cfg.kind).ensemble else cfg.heuristic)


def mopo_phases(cfg: MOPOConfig, model_cfg: ModelConfig, n_buf: int, reps: int, smoke: bool = False) -> dict:
    """Time each phase of a MOPO round (the same functions the round traces: `round_rollouts` split into
    rollout and insert, `round_updates`) and the whole round (`mopo_round`, which donates the SAC state and
    buffer, and the same program without donation), and count their FLOPs per round from one rollout step
    and one update."""
    cfg = cfg.resolved()
    spec = get_env_spec("hopper")
    model, sac, state, data = round_inputs(model_cfg, n_buf)
    net = model.net
    shape = round_shape(cfg, model_cfg)
    penalty = jnp.float32(cfg.penalty)
    full = ModelBuffer.empty(cfg.capacity, DS, DA)
    k1, k2 = jax.random.split(jax.random.PRNGKey(1))

    def roll(k_start, k_roll):
        starts = jax.random.randint(k_start, (shape.rollout_batch,), 0, n_buf)
        return rollout(sac, state.actor, model, spec.termination_fn, k_roll, data.obs[starts], shape.horizon,
                       penalty, shape.heuristic)

    t, valid, _ = jax.jit(roll)(k1, k2)
    out = {"rollout": _timed(jax.jit(roll), k1, k2, reps=reps)}
    out["insert"] = _timed(jax.jit(ModelBuffer.insert), full, t, valid, reps=reps)
    filled = jax.jit(ModelBuffer.insert)(full, t, valid)
    upd = jax.jit(partial(round_updates, sac, shape))
    out["updates"] = _timed(upd, state, filled, data, jax.random.PRNGKey(3), reps=reps)
    # the round as train_mopo runs it (`mopo_round`: the state and buffer donated), and the same program
    # without donation
    kept = jax.jit(train_module._round.__wrapped__, static_argnums=(0, 1, 2))
    out["round_kept"] = _timed(lambda: kept(sac, shape, spec.termination_fn, model, state, filled, data, k1,
                                            penalty), reps=reps)
    mopo_round(sac, shape, spec.termination_fn, model, *jax.tree_util.tree_map(jnp.copy, (state, filled)),
               data, k1, penalty)  # compiles
    tot = 0.0
    for i in range(reps):  # each call consumes (donates) its inputs: time fresh copies
        st, bf = jax.block_until_ready(jax.tree_util.tree_map(jnp.copy, (state, filled)))
        t0 = time.perf_counter()
        jax.block_until_ready(mopo_round(sac, shape, spec.termination_fn, model, st, bf, data, k1, penalty))
        tot += time.perf_counter() - t0
    out["round"] = tot / reps
    # the termination function on a round's rows, alone (the rollout calls it once a step)
    term = jax.jit(lambda t: spec.termination_fn(t.obs, t.actions, t.next_obs))
    out["termination"] = _timed(term, t, reps=reps)
    # the model side of one evaluation (`ombrl mopo` runs it every 10 rounds): the deterministic policy from
    # 50 episode starts for a whole episode, and discounted from 50 dataset states (to 1% of gamma^t)
    starts, steps = (2, 10) if smoke else (cfg.model_eval_starts, spec.horizon)
    disc = 10 if smoke else int(np.ceil(np.log(0.01) / np.log(sac.cfg.gamma)))
    s0 = data.obs[:starts]

    def model_eval(key):
        ret = policy_return_in_model(sac, state.actor, model, spec.termination_fn, key, s0, steps, penalty,
                                     shape.heuristic)[0]
        val = policy_return_in_model(sac, state.actor, model, spec.termination_fn, key, s0, disc, penalty,
                                     shape.heuristic, sac.cfg.gamma)[1]
        return ret, val

    out["evaluation"] = _timed(jax.jit(model_eval), k1, reps=reps)

    def actor_step(obs, k):
        return sac.sample_action(state.actor, obs, k)[0]

    def model_nets(x, y):
        # every net of the model on every row: a DARMDN samples its dims one net at a time inside a scan,
        # which XLA's count would take once; teacher-forced, the same nets run on the same rows in one pass
        return net.mixture(model.variables, x, y)

    n = shape.rollout_batch
    batch = jax.tree_util.tree_map(lambda a: a[:sac.cfg.batch_size], data)
    per_step = (_flops(actor_step, data.obs[:n], k1)
                + _flops(model_nets, jnp.zeros((n, DS + DA)), jnp.zeros((n, DS + 1))))
    out["rollout_gflop"] = shape.horizon * per_step / 1e9
    out["updates_gflop"] = shape.rollout_every * _flops(partial(sac.update), state, batch, k1) / 1e9
    out["updates_per_s"] = shape.rollout_every / out["round"]
    out["updates_only_per_s"] = shape.rollout_every / out["updates"]
    return out


def print_phases(families: list[str], settings: list[str], smoke: bool, reps: int) -> list[dict]:
    """The per-phase table of MOPO rounds for each family and setting; returns its rows."""
    rows = []
    models = SMOKE_MODELS if smoke else STUDY_MODELS
    print("| model | setting | rollout | (its termination) | insert | updates | round | round, not donated "
          "| rollout share of time | rollout share of FLOPs | end to end / updates only "
          "| model evaluation / 10 rounds |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for fam in families:
        for name in settings[:1] if smoke else settings:  # a smoke run has one (tiny) setting
            cfg = round_config(name, smoke)
            r = mopo_phases(cfg, models[fam], 1000 if smoke else 100_000, reps, smoke)
            r.update(model=fam, setting=name)
            rows.append(r)
            share_t = r["rollout"] / r["round"]
            share_f = r["rollout_gflop"] / (r["rollout_gflop"] + r["updates_gflop"])
            print(f"| {model_name(models[fam])} | h={cfg.horizon}, {cfg.rollout_batch} starts | "
                  f"{r['rollout']:.2f} s | {r['termination']:.3f} s | {r['insert']:.3f} s | "
                  f"{r['updates']:.2f} s | {r['round']:.2f} s | {r['round_kept']:.2f} s | "
                  f"{100 * share_t:.0f}% | {100 * share_f:.0f}% | "
                  f"{r['updates_per_s'] / r['updates_only_per_s']:.2f}x | "
                  f"{100 * r['evaluation'] / (10 * r['round']):.1f}% ({r['evaluation']:.2f} s) |", flush=True)
    return rows


def rounds_per_s_worker(family_name: str, setting: str, rounds: int, smoke: bool) -> None:
    """One MOPO process of the scheduling measurement: `rounds` jitted rounds (after one to compile);
    prints {"updates_per_s": ...} as its last line."""
    model_cfg = (SMOKE_MODELS if smoke else STUDY_MODELS)[family_name]
    cfg = round_config(setting, smoke).resolved()
    spec = get_env_spec("hopper")
    model, sac, state, data = round_inputs(model_cfg, 1000 if smoke else 100_000)
    shape = round_shape(cfg, model_cfg)
    buf = ModelBuffer.empty(cfg.capacity, DS, DA)
    state, buf, _ = jax.block_until_ready(mopo_round(sac, shape, spec.termination_fn, model, state, buf, data,
                                                     jax.random.PRNGKey(0), cfg.penalty))
    t = time.perf_counter()
    for i in range(rounds):
        state, buf, _ = mopo_round(sac, shape, spec.termination_fn, model, state, buf, data,
                                   jax.random.PRNGKey(i + 1), cfg.penalty)
    jax.block_until_ready(state)
    print(json.dumps({"updates_per_s": rounds * shape.rollout_every / (time.perf_counter() - t)}))


def scheduling(family_name: str, setting: str, rounds: int, smoke: bool) -> dict:
    """Aggregate MOPO updates/s of the machine's cores run as one process against one process per core,
    side by side in the same run, each pinned to its core as a one-CPU Ray trial pins itself (affinity only:
    XLA then sizes its thread pool to the one schedulable core)."""
    import os
    import subprocess
    import sys

    cores = sorted(os.sched_getaffinity(0))[:1 if smoke else None]  # a smoke run checks the path, once
    cmd = ([sys.executable, __file__, "--rounds-worker", family_name, setting, str(rounds)]
           + ["--smoke"] * smoke)

    def launch(core: int | None) -> subprocess.Popen:
        pre = ["taskset", "-c", str(core)] if core is not None else []
        return subprocess.Popen(pre + cmd, stdout=subprocess.PIPE, text=True)

    def rate(proc: subprocess.Popen) -> float:
        out, _ = proc.communicate()
        if proc.returncode:
            raise SystemExit(f"a scheduling worker failed (exit {proc.returncode})")
        return json.loads(out.strip().splitlines()[-1])["updates_per_s"]

    one = rate(launch(None))
    each = [rate(p) for p in [launch(c) for c in cores]]
    return {"cores": len(cores), "one_process": one, "per_core": each, "per_core_total": sum(each)}


def model_name(cfg: ModelConfig) -> str:
    """E.g. "DARMDN 12 x 2x200": nets x layers x hidden units of a Hopper model."""
    net = build_net(cfg, DS + DA, DS + 1)
    r = net.cfg
    nets = DS + 1 if net.conditions_on_targets else net.n_members
    return f"{r.kind.upper()} {nets} x {r.n_layers}x{r.hidden}"


def sac_and_online(z: Sizes) -> None:
    """SAC updates/s and whole online runs, ours against SB3's, printed."""
    ours = ours_updates_per_s(z.updates, z.buffer)
    sb3 = sb3_updates_per_s(z.updates, z.buffer)
    vs = f", SB3 train() {sb3:.0f}, ratio {ours / sb3:.2f}x" if sb3 else f"; {skipped('SB3 train()')}"
    print(f"SAC updates/s (batch 256, 256x256 nets): ombrl {ours:.0f}{vs}")
    on, on_sb3 = online_steps_per_s(z.online_total, z.online_starts)
    vs = f", SB3 learn() {on_sb3:.0f}, ratio {on / on_sb3:.2f}x" if on_sb3 else f"; {skipped('SB3 learn()')}"
    print(f"online SAC on Hopper-v5, {z.online_total} env steps ({z.online_starts} random, then one update "
          f"each): ombrl {on:.0f} steps/s{vs}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="smaller buffers and runs")
    size.add_argument("--smoke", action="store_true", help="tiny sizes: every code path in seconds (CI)")
    ap.add_argument("--families", nargs="*", default=list(STUDY_MODELS), choices=list(STUDY_MODELS),
                    help="families of the per-phase profile (none: no profile)")
    ap.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    ap.add_argument("--mopo-only", action="store_true", help="only the MOPO round profile")
    ap.add_argument("--json", type=Path, help="also write the profile's rows here")
    ap.add_argument("--scheduling", nargs="*", metavar="FAMILY/SETTING",
                    help="also measure one process on all cores against one pinned process per core, for "
                         "these family/setting pairs (e.g. darmdn/h5 ens/h50; none given = darmdn/h5)")
    ap.add_argument("--rounds", type=int, default=8, help="rounds each scheduling process times")
    ap.add_argument("--rounds-worker", nargs=3, metavar=("FAMILY", "SETTING", "ROUNDS"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.rounds_worker:
        fam, setting, n = args.rounds_worker
        return rounds_per_s_worker(fam, setting, int(n), args.smoke)
    if args.smoke:
        fast_compile()
    z = SIZES["smoke" if args.smoke else "quick" if args.quick else "full"]
    print_machine(256 if args.smoke else 2048)
    if not args.mopo_only:
        sac_and_online(z)
    reps = 1 if args.smoke else 2
    families = args.families[:1] if args.smoke else args.families  # a smoke run: one family's code paths
    rows = print_phases(families, args.settings, args.smoke, reps) if families else []
    sched = []
    pairs = (args.scheduling or ["darmdn/h5"]) if args.scheduling is not None or args.smoke else []
    if pairs:
        print("| model | setting | one process, all cores | one pinned process per core (sum) | ratio |")
        print("|---|---|---|---|---|")
    for pair in pairs:
        fam, setting = pair.split("/")
        r = scheduling(fam, setting, 1 if args.smoke else args.rounds, args.smoke)
        r.update(model=fam, setting=setting)
        sched.append(r)
        each = " + ".join(f"{x:.0f}" for x in r["per_core"])
        print(f"| {fam} | {setting} | {r['one_process']:.0f} updates/s | {r['per_core_total']:.0f} updates/s "
              f"({each}) | {r['per_core_total'] / r['one_process']:.2f}x |", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"phases": rows, "scheduling": sched}, indent=2))

if __name__ == "__main__":
    main()
