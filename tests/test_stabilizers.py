"""The stabilizing options of SAC and MOPO: each off by default, each checked against what it must do."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import random_walk_model, tiny_data
from ombrl.agents.sac import SAC, STABILIZERS, Batch, SACConfig, cosine_factor, update_many
from ombrl.envs import get_env_spec
from ombrl.errors import ConfigError
from ombrl.mopo.bellman import bellman_penalty, inconsistency
from ombrl.mopo.train import MOPOConfig, train_mopo

ROOT = Path(__file__).resolve().parent.parent
STUDY_AGENT = (ROOT / "results/study/runs/hopper-medium/agents/darmdn/horizon50-penalty1-rollout_batch5000-s0"
               / "run.json")


def _batches(n: int, b: int = 32, ds: int = 4, da: int = 2, seed: int = 0) -> Batch:
    rng = np.random.default_rng(seed)
    return Batch(jnp.asarray(rng.normal(size=(n, b, ds)), jnp.float32),
                 jnp.asarray(rng.uniform(-1, 1, (n, b, da)), jnp.float32),
                 jnp.asarray(rng.normal(size=(n, b)), jnp.float32),
                 jnp.asarray(rng.normal(size=(n, b, ds)), jnp.float32), jnp.zeros((n, b), jnp.float32))


def test_the_options_off_leave_the_identities_of_runs_made_before_them():
    ident = json.loads(STUDY_AGENT.read_text())["identity"]
    assert SACConfig().identity() == ident["sac"]
    mopo = MOPOConfig(horizon=50, penalty=1.0, heuristic="std", rollout_batch=5000,
                      eval_every=10_000).params()
    assert {k: v for k, v in mopo.items() if k not in ("checkpoint_every", "n_updates")} == ident["mopo"]
    on = SACConfig(fixed_alpha=0.2, critic_layer_norm=True).identity()
    assert on["fixed_alpha"] == 0.2 and on["critic_layer_norm"] is True
    assert MOPOConfig(heuristic="bellman").params()["bellman_samples"] == 10
    assert set(STABILIZERS) <= set(asdict(SACConfig()))


def test_the_cosine_schedule_starts_at_the_rate_and_ends_at_zero():
    assert float(cosine_factor(0, 100)) == 1.0
    assert float(cosine_factor(50, 100)) == pytest.approx(0.5, abs=1e-6)
    assert float(cosine_factor(100, 100)) == pytest.approx(0.0, abs=1e-7)
    assert float(cosine_factor(250, 100)) == pytest.approx(0.0, abs=1e-7)
    # the actor's steps: Adam's, scaled by the factor; after the schedule's end the actor no longer moves
    sac = SAC(4, 2, SACConfig(hidden=8, batch_size=32, actor_lr_schedule="cosine", schedule_updates=3))
    state = sac.init(jax.random.PRNGKey(0))
    after3, _ = update_many(sac, state, _batches(3), jax.random.PRNGKey(1))
    after5, _ = update_many(sac, after3, _batches(2, seed=1), jax.random.PRNGKey(2))
    moved = jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda a, b: jnp.max(jnp.abs(a - b)),
                                                             state.actor, after3.actor))
    assert max(float(x) for x in moved) > 0
    for a, b in zip(jax.tree_util.tree_leaves(after3.actor), jax.tree_util.tree_leaves(after5.actor)):
        assert np.array_equal(a, b)
    # the critics keep their constant rate
    assert any(not np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(after3.critic),
                                                        jax.tree_util.tree_leaves(after5.critic)))
    with pytest.raises(ConfigError, match="run's length"):
        _ = SAC(4, 2, SACConfig(actor_lr_schedule="cosine")).actor_opt


def test_a_fixed_alpha_stays_where_it_is_set():
    sac = SAC(4, 2, SACConfig(hidden=8, batch_size=32, fixed_alpha=0.2))
    state, info = update_many(sac, sac.init(jax.random.PRNGKey(0)), _batches(5), jax.random.PRNGKey(1))
    assert float(jnp.exp(state.log_alpha)) == pytest.approx(0.2, rel=1e-6)
    assert float(info["alpha"]) == pytest.approx(0.2, rel=1e-6)
    tuned, _ = update_many(SAC(4, 2, SACConfig(hidden=8, batch_size=32)), SAC(4, 2, SACConfig(
        hidden=8, batch_size=32)).init(jax.random.PRNGKey(0)), _batches(5), jax.random.PRNGKey(1))
    assert float(jnp.exp(tuned.log_alpha)) != pytest.approx(1.0)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ConfigError, match="fixed_alpha"):
            SACConfig(fixed_alpha=bad)


def test_layer_norm_critics_have_a_scale_and_bias_per_twin_and_normalize_each_row():
    from ombrl.nn import StackedLayerNorm

    sac = SAC(4, 2, SACConfig(hidden=8, critic_layer_norm=True))
    params = sac.init(jax.random.PRNGKey(0)).critic["params"]
    norms = sorted(k for k in params if k.startswith("StackedLayerNorm"))
    assert norms == ["StackedLayerNorm_0", "StackedLayerNorm_1"]  # one per hidden layer
    assert params["StackedLayerNorm_0"]["scale"].shape == (2, 1, 8)
    assert params["StackedLayerNorm_0"]["bias"].shape == (2, 1, 8)
    q = sac.q_values(sac.init(jax.random.PRNGKey(0)).critic, jnp.ones((5, 4)), jnp.zeros((5, 2)))
    assert q.shape == (2, 5)
    x = jax.random.normal(jax.random.PRNGKey(1), (2, 6, 8)) * 5 + 3
    ln = StackedLayerNorm(2)
    y = ln.apply(ln.init(jax.random.PRNGKey(0), x), x)
    assert np.allclose(y.mean(-1), 0, atol=1e-5) and np.allclose(y.var(-1), 1, atol=1e-3)
    plain = SAC(4, 2, SACConfig(hidden=8)).init(jax.random.PRNGKey(0)).critic["params"]
    assert "StackedLayerNorm_0" not in plain


class _Draws:
    """A model whose next-state draws are given: [n, M, B, ds]."""

    def __init__(self, draws: np.ndarray) -> None:
        self.draws = jnp.asarray(draws, jnp.float32)

    def sample_members(self, key, obs, actions, n):
        assert n == self.draws.shape[0]
        return self.draws


def _linear_critic_sac(ds: int = 2, da: int = 1):
    """A SAC whose twin critics are Q1(s, a) = s_0 and Q2 = 2 s_0 for s_0 > 0: min Q = s_0."""
    sac = SAC(ds, da, SACConfig(hidden=4, n_layers=2))
    state = sac.init(jax.random.PRNGKey(0))
    c = jax.tree_util.tree_map(jnp.zeros_like, state.critic)
    p = c["params"]
    p["StackedDense_0"]["kernel"] = p["StackedDense_0"]["kernel"].at[:, 0, 0].set(1.0)
    p["StackedDense_1"]["kernel"] = p["StackedDense_1"]["kernel"].at[:, 0, 0].set(1.0)
    p["StackedDense_2"]["kernel"] = p["StackedDense_2"]["kernel"].at[:, 0, 0].set(jnp.array([1.0, 2.0]))
    return sac, state.actor, c


def test_the_bellman_penalty_by_hand_on_a_toy_model():
    sac, actor, critic = _linear_critic_sac()
    obs, act = jnp.ones((2, 2)), jnp.zeros((2, 1))
    # 3 draws x 2 members x 2 rows of s'_0 (s'_1 plays no part: Q reads s_0 only)
    s0 = np.array([[[1.0, 2.0], [3.0, 2.0]],
                   [[2.0, 2.0], [5.0, 2.0]],
                   [[3.0, 2.0], [4.0, 2.0]]])
    draws = np.stack([s0, np.zeros_like(s0)], -1)
    pen = bellman_penalty(sac, actor, critic, _Draws(draws), jax.random.PRNGKey(0), obs, act, 3)
    # row 0: member means 2 and 4 -> unbiased std sqrt(2); row 1: means 2 and 2 -> 0
    assert np.allclose(pen, [np.sqrt(2.0), 0.0], atol=1e-5)
    # a single model: the std across its own draws, row 0: 1, 2, 3 -> 1; row 1: 2, 2, 2 -> 0
    single = bellman_penalty(sac, actor, critic, _Draws(draws[:, :1]), jax.random.PRNGKey(0), obs, act, 3)
    assert np.allclose(single, [1.0, 0.0], atol=1e-5)
    assert np.allclose(inconsistency(jnp.asarray(s0)), [np.sqrt(2.0), 0.0])


def test_the_bellman_penalty_of_a_random_walk_model_is_its_noise():
    sac, actor, critic = _linear_critic_sac(ds=2, da=1)
    obs, act = jnp.full((3, 2), 5.0), jnp.zeros((3, 1))
    single, sigma = random_walk_model(0.5, obs_dim=2, action_dim=1)
    pen = bellman_penalty(sac, actor, critic, single, jax.random.PRNGKey(0), obs, act, 4000)
    assert np.allclose(pen, sigma, rtol=0.05)  # s'_0 = s_0 + N(0, sigma): Q's std is sigma
    ens, sigma = random_walk_model(0.5, obs_dim=2, action_dim=1, kind="ens", n_members=5)
    pen = bellman_penalty(sac, actor, critic, ens, jax.random.PRNGKey(0), obs, act, 400)
    # identical members: their means over n draws differ only by sampling noise, sigma / sqrt(n)
    assert np.all(np.asarray(pen) < 3 * sigma / np.sqrt(400)) and np.all(np.asarray(pen) > 0)


def test_members_draw_from_their_own_distributions():
    ens, sigma = random_walk_model(0.3, obs_dim=2, action_dim=1, kind="ens", n_members=3)
    obs, act = jnp.zeros((4, 2)), jnp.zeros((4, 1))
    draws = ens.sample_members(jax.random.PRNGKey(0), obs, act, 5)
    assert draws.shape == (5, 3, 4, 2)
    assert np.array_equal(draws, ens.sample_members(jax.random.PRNGKey(0), obs, act, 5))
    big = ens.sample_members(jax.random.PRNGKey(1), obs, act, 3000)
    assert np.allclose(np.asarray(big).std(0), sigma, rtol=0.1)


def test_a_mopo_run_with_every_option_on_trains_and_records_the_penalty(tmp_path):
    spec = get_env_spec("hopper")
    model, _ = random_walk_model(0.05, obs_dim=11, action_dim=3, kind="ens", n_members=2)
    cfg = MOPOConfig(horizon=2, penalty=1.0, heuristic="bellman", bellman_samples=3, rollout_batch=32,
                     rollout_every=10, n_updates=20, eval_every=10, eval_episodes=1, model_eval_starts=4)
    sac_cfg = SACConfig(hidden=8, batch_size=32, actor_lr_schedule="cosine", fixed_alpha=0.2,
                        critic_layer_norm=True)
    res = train_mopo(model, tiny_data(), spec, tmp_path / "run", cfg, sac_cfg, progress=False)
    assert res.updates == 20
    rounds = [json.loads(x) for x in (tmp_path / "run" / "rounds.jsonl").read_text().splitlines()]
    assert all(r["bellman_u"] > 0 for r in rounds) and all(r["alpha"] == pytest.approx(0.2) for r in rounds)
    ident = json.loads((tmp_path / "run" / "run.json").read_text())["identity"]
    assert ident["sac"]["schedule_updates"] == 20  # the cosine spans this run
    assert ident["mopo"]["heuristic"] == "bellman" and ident["mopo"]["bellman_samples"] == 3
    with pytest.raises(ConfigError, match="bellman_samples"):
        MOPOConfig(heuristic="bellman", bellman_samples=1)


def test_bellman_rollouts_are_the_unpenalized_rollouts():
    from ombrl.mopo.rollout import ModelBuffer
    from ombrl.mopo.train import RoundShape, _data_batch, round_rollouts

    spec = get_env_spec("hopper")
    model, _ = random_walk_model(0.05, obs_dim=11, action_dim=3)
    sac = SAC(11, 3, SACConfig(hidden=8))
    actor = sac.init(jax.random.PRNGKey(0)).actor
    data = _data_batch(tiny_data())
    k1, k2 = jax.random.PRNGKey(1), jax.random.PRNGKey(2)

    def rewards(heuristic: str, lam: float) -> np.ndarray:
        shape = RoundShape.of(MOPOConfig(horizon=3, penalty=lam, heuristic=heuristic, rollout_batch=16))
        buf = ModelBuffer.empty(48, 11, 3)
        _, (t, _, _) = round_rollouts(sac, shape, spec.termination_fn, model, actor, buf, data, k1, k2,
                                      jnp.float32(lam))
        return np.asarray(t.rewards)

    assert np.array_equal(rewards("bellman", 5.0), rewards("ma", 0.0))
    assert not np.array_equal(rewards("ma", 5.0), rewards("ma", 0.0))


def test_the_agent_grid_sweeps_sac_options_beside_mopo_s():
    from ombrl.experiments.grids import agent_points, split_point

    pts = agent_points({"penalty": [1.0], "fixed_alpha": [0.1, 0.2], "critic_layer_norm": [True]}, False)
    assert len(pts) == 2
    mopo, sac = split_point(pts[0])
    assert mopo == {"penalty": 1.0} and sac == {"fixed_alpha": 0.1, "critic_layer_norm": True}
    with pytest.raises(ConfigError, match="SACConfig"):
        agent_points({"fixed_alpah": [0.2]}, False)
    with pytest.raises(ConfigError, match="fixed_alpha"):
        agent_points({"fixed_alpha": [-1.0]}, False)
