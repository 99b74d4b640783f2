"""MOPO: penalty math, rollouts stopping at termination, the model buffer, resume, and the CLI."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import random_walk_model, tiny_data
from ombrl.agents.sac import SAC, Batch, SACConfig
from ombrl.envs import get_env_spec
from ombrl.errors import ConfigError
from ombrl.mopo.rollout import ModelBuffer, penalized_step, rollout
from ombrl.mopo.train import MOPOConfig, check_buffer_fits, train_mopo
from ombrl.runs.files import COMPUTE, read_lines
from ombrl.runs.records import AgentResult, EvalPoint, TrainingCompute


def test_penalty_is_lambda_times_uncertainty():
    model, sigma = random_walk_model(0.1, obs_dim=2, action_dim=1)
    obs, act = jnp.zeros((5, 2)), jnp.zeros((5, 1))
    key = jax.random.PRNGKey(0)
    s0, r0, u0 = penalized_step(model, key, obs, act, 0.0, "std")
    s2, r2, u2 = penalized_step(model, key, obs, act, 2.5, "std")
    assert np.allclose(u0, np.sqrt(3) * sigma, rtol=1e-5)  # ||(sigma, sigma, sigma)||
    assert np.allclose(r2, r0 - 2.5 * u0, atol=1e-6) and np.array_equal(s0, s2)


def test_ensemble_heuristics_in_rollouts():
    model, sigma = random_walk_model(0.1, obs_dim=2, action_dim=1, kind="ens", n_members=3)
    obs, act = jnp.zeros((4, 2)), jnp.zeros((4, 1))
    # identical members: no disagreement. MA covers every dim (2 state dims and the reward); MPD and ESD the
    # next-state dims, as MOPO's code does, unless the reward is asked for
    for h, expected in (("ma", np.sqrt(3) * sigma), ("mpd", 0.0), ("esd", np.sqrt(2) * sigma)):
        _, _, u = penalized_step(model, jax.random.PRNGKey(0), obs, act, 1.0, h)
        assert np.allclose(u, expected, atol=1e-5), h
    _, _, u = penalized_step(model, jax.random.PRNGKey(0), obs, act, 1.0, "esd", disagreement_on_reward=True)
    assert np.allclose(u, np.sqrt(3) * sigma, atol=1e-5)


def test_rollouts_stop_at_termination():
    spec = get_env_spec("hopper")
    model, _ = random_walk_model(0.05, obs_dim=11, action_dim=3)
    sac = SAC(11, 3, SACConfig(hidden=16))
    actor = sac.init(jax.random.PRNGKey(0)).actor
    start = jnp.zeros((200, 11)).at[:, 0].set(0.75)  # z just above the 0.7 limit: many fall within h steps
    h = 8
    t, valid, u = rollout(sac, actor, model, spec.termination_fn, jax.random.PRNGKey(1), start, h, 1.0, "std")
    done = np.asarray(t.dones).reshape(h, 200)
    valid = np.asarray(valid).reshape(h, 200)
    assert np.array_equal(done, np.asarray(spec.termination_fn(t.obs, t.actions, t.next_obs)).reshape(h, 200))
    first_done = np.where(done.any(0), done.argmax(0), h)
    assert 0 < (first_done < h).mean() < 1
    for b in range(200):  # valid up to and including the terminal step, invalid after it
        assert valid[: first_done[b] + 1, b].all() and not valid[first_done[b] + 1:, b].any()
    # consecutive steps chain: s' of step k is s of step k+1
    nxt, obs = np.asarray(t.next_obs).reshape(h, 200, 11), np.asarray(t.obs).reshape(h, 200, 11)
    assert np.array_equal(nxt[:-1], obs[1:])


def test_model_buffer_ring():
    buf = ModelBuffer.empty(5, 1, 1)

    def mk(vals):
        v = jnp.array(vals, float)
        return Batch(v[:, None], jnp.zeros((len(vals), 1)), v, jnp.zeros((len(vals), 1)),
                     jnp.zeros(len(vals)))

    buf = buf.insert(mk([1, 2, 3, 4]), jnp.array([True, False, True, True]))
    assert int(buf.size) == 3 and int(buf.ptr) == 3 and buf.rewards[:3].tolist() == [1, 3, 4]
    buf = buf.insert(mk([5, 6, 7]), jnp.array([True, True, True]))  # wraps: overwrites the oldest (1)
    assert int(buf.size) == 5 and int(buf.ptr) == 1 and buf.rewards.tolist() == [7, 3, 4, 5, 6]
    sample = buf.sample(jax.random.PRNGKey(0), 100)
    assert set(np.asarray(sample.rewards).tolist()) <= {3, 4, 5, 6, 7}


def _rows(vals):
    v = jnp.array(vals, jnp.float32)
    return Batch(v[:, None], jnp.zeros((len(vals), 1)), v, v[:, None] + 0.5, jnp.zeros(len(vals)))


def _ring_contents(buf: ModelBuffer) -> list[float]:
    """The buffer's rewards from oldest to newest."""
    cap, size, ptr = buf.rewards.shape[0], int(buf.size), int(buf.ptr)
    order = [(ptr - size + i) % cap for i in range(size)]
    return [float(buf.rewards[i]) for i in order]


def test_model_buffer_insert_larger_than_capacity_keeps_the_newest_rows():
    buf = ModelBuffer.empty(5, 1, 1).insert(_rows([1, 2]), jnp.array([True, True]))
    vals = list(range(10, 20))
    valid = jnp.array([True, False, True, True, True, False, True, True, True, True])
    buf = buf.insert(_rows(vals), valid)
    kept = [v for v, ok in zip(vals, valid.tolist()) if ok][-5:]
    assert _ring_contents(buf) == kept and int(buf.size) == 5
    # every field of a slot comes from the same transition
    assert np.allclose(np.asarray(buf.next_obs[:, 0]), np.asarray(buf.rewards) + 0.5)
    assert np.allclose(np.asarray(buf.obs[:, 0]), np.asarray(buf.rewards))


@settings(max_examples=40, deadline=None)
@given(cap=st.integers(1, 7), inserts=st.lists(st.lists(st.booleans(), min_size=1, max_size=12), max_size=5))
def test_model_buffer_matches_a_fifo_of_valid_rows(cap, inserts):
    buf, ref, counter = ModelBuffer.empty(cap, 1, 1), [], 0
    for mask in inserts:
        vals = list(range(counter, counter + len(mask)))
        counter += len(mask)
        buf = buf.insert(_rows(vals), jnp.array(mask))
        ref = (ref + [v for v, ok in zip(vals, mask) if ok])[-cap:]
        assert _ring_contents(buf) == ref


def test_buffer_is_mopo_sized_and_refused_when_it_cannot_fit():
    cfg = MOPOConfig(horizon=100)
    assert cfg.capacity == 5 * 50_000 * 100
    line = check_buffer_fits(cfg, 11, 3, available=None)
    assert "25,000,000 transitions" in line and "2.51 GiB" in line
    with pytest.raises(ConfigError, match="cannot be allocated") as e:
        check_buffer_fits(cfg, 11, 3, available=2**30)
    fits = int(e.value.hint.split("--max-buffer ")[1].split()[0])
    check_buffer_fits(MOPOConfig(horizon=100, max_buffer=fits), 11, 3,
                      available=2**30)  # the hint's size fits
    assert MOPOConfig(horizon=100, max_buffer=1000).capacity == 1000


@pytest.mark.slow  # over 20 s on 2 cores; `pytest -m 'not slow'` skips it
def test_mopo_resume_matches_uninterrupted(tmp_path):
    spec = get_env_spec("hopper")
    model, _ = random_walk_model(0.02, obs_dim=11, action_dim=3)
    data = tiny_data()
    small = SACConfig(hidden=16, batch_size=32)

    def cfg(n):
        return MOPOConfig(horizon=3, rollout_batch=64, rollout_every=20, n_updates=n, eval_every=10**6,
                          eval_episodes=1, checkpoint_every=40)

    # "a" is also evaluated in other models (for `ombrl select`), which must not change what it trains
    other, _ = random_walk_model(0.5, obs_dim=11, action_dim=3, kind="ens", n_members=2)
    res_a = train_mopo(model, data, spec, tmp_path / "a", cfg(80), small, progress=False,
                       eval_models={"ens": other, "same": model})
    train_mopo(model, data, spec, tmp_path / "b", cfg(40), small, progress=False)  # "killed" after 40
    res = train_mopo(model, data, spec, tmp_path / "b", cfg(80), small, progress=False)
    last_a, last_b = (tmp_path / run / "last_actor.msgpack" for run in ("a", "b"))
    assert last_a.read_bytes() == last_b.read_bytes()
    cross = res_a.last.cross_model_returns
    assert res.last.cross_model_returns is None and set(cross) == {"ens", "same"}
    assert res_a.last.return_mean == res.last.return_mean and res_a.last.model_return == res.last.model_return
    # the same model from the same starts with the same key: its own model return (up to the round-off of
    # adding lambda u back)
    assert cross["same"] == pytest.approx(res.last.model_return, rel=1e-4, abs=1e-6)
    line = json.loads((tmp_path / "a" / "curve.jsonl").read_text().splitlines()[-1])
    assert line["cross_model_returns"] == cross
    assert res.updates == 80
    # the best agent is the evaluation with the highest return on the curve, the last the final one
    assert res.best.return_mean == max(c.return_mean for c in res.curve)
    assert res.best.updates == max(res.curve, key=lambda c: c.return_mean).updates
    assert res.last == res.curve[-1]
    assert AgentResult.read(tmp_path / "b") == res  # the files hold exactly what was returned
    assert (tmp_path / "b" / "best_actor.msgpack").exists()
    # what the training cost: a line at every checkpoint, over both starts of "b"
    lines = read_lines(tmp_path / "b", COMPUTE)
    assert [(r["from"], r["updates"]) for r in lines] == [(0, 40), (40, 80)]
    assert lines[0]["start"] < lines[1]["start"] and all(r["seconds"] > 0 for r in lines)
    whole, resumed = TrainingCompute.read(tmp_path / "a"), TrainingCompute.read(tmp_path / "b")
    assert (whole.first, whole.updates, whole.starts) == (0, 80, 1)
    assert (resumed.first, resumed.updates, resumed.starts) == (0, 80, 2)
    assert resumed.seconds == pytest.approx(sum(r["seconds"] for r in lines))
    train_mopo(model, data, spec, tmp_path / "b", cfg(80), small, progress=False)  # finished: costs nothing
    assert read_lines(tmp_path / "b", COMPUTE) == lines


def test_mopo_config_errors(tmp_path):
    model, _ = random_walk_model(0.02, obs_dim=11, action_dim=3)
    with pytest.raises(ConfigError, match="disagreement of ensemble members"):
        train_mopo(model, tiny_data(), get_env_spec("hopper"), tmp_path, MOPOConfig(heuristic="mpd"))
    with pytest.raises(ConfigError, match="unknown uncertainty"):
        MOPOConfig(heuristic="max")


@pytest.mark.parametrize("field, value, message", [
    ("horizon", 0, "horizon 0: must be >= 1"), ("eval_episodes", 0, "eval_episodes 0: must be >= 1"),
    ("checkpoint_every", -5, "checkpoint_every -5"), ("eval_every", 0, "eval_every 0"),
    ("penalty", float("nan"), "finite number >= 0"), ("penalty", -1.0, "finite number >= 0"),
    ("model_eval_starts", -1, "model_eval_starts must be >= 0"),
])
def test_mopo_configs_that_cannot_mean_anything_are_refused(field, value, message):
    with pytest.raises(ConfigError, match=message):
        MOPOConfig(**{field: value})
    MOPOConfig(penalty=0.0, model_eval_starts=0)  # no penalty, no model evaluation: both meaningful


def test_critic_converges_to_the_closed_form_value_of_a_constant_reward_model(tmp_path):
    """A model MDP with reward c, std sigma on every dim and no terminations: with the entropy bonus off,
    every Q(s, a) is (c - lambda ||sigma||) / (1 - gamma). The loop's critic must reach it and stay there."""
    model, sigma = random_walk_model(0.01, obs_dim=11, action_dim=3)
    mean_head = sorted(k for k in model.variables["params"] if k.startswith("StackedDense"))[-3]
    params = dict(model.variables["params"])
    c = 1.0
    params[mean_head] = {**params[mean_head], "bias": params[mean_head]["bias"].at[..., -1].set(c)}
    model = type(model)(model.net, {**model.variables, "params": params}, model.x_norm, model.y_norm, 11)
    gamma, lam = 0.9, 0.5
    value = (c - lam * np.sqrt(12) * sigma) / (1 - gamma)
    sac = SACConfig(hidden=32, batch_size=64, gamma=gamma, tau=0.05, init_alpha=1e-8, alpha_lr=0.0)
    cfg = MOPOConfig(horizon=3, penalty=lam, rollout_batch=64, rollout_every=100, n_updates=3000,
                     real_ratio=0.0, eval_every=10**6, eval_episodes=1, model_eval_starts=8)
    res = train_mopo(model, tiny_data(), get_env_spec("hopper"), tmp_path, cfg, sac, progress=False)
    last = res.rounds[-1]
    # the overestimation diagnostic: the critic at dataset states beside the policy's discounted penalized
    # return in the model from them (truncated where gamma^t < 1%)
    point = res.curve[-1]
    assert point.model_value_data == pytest.approx(0.99 * value, rel=0.01)
    assert point.q_data == pytest.approx(value, rel=0.03)
    # undiscounted, unpenalized return from episode starts: c per step until the random walk trips Hopper's
    # termination (its angle leaves +-0.2)
    assert point.model_return == pytest.approx(c * point.model_length, rel=0.01)
    # the bound is r_max / (1 - gamma) of the buffer: c - lambda u plus the largest noise draw (sigma 0.01)
    assert value < last["q_bound"] < 1.05 * value
    assert last["q_mean"] == pytest.approx(value, rel=0.03)
    assert max(r["q_max"] for r in res.rounds) < 1.1 * value


def test_mopo_folder_holds_one_run(tmp_path):
    spec = get_env_spec("hopper")
    model, _ = random_walk_model(0.02, obs_dim=11, action_dim=3)
    small = SACConfig(hidden=16, batch_size=32)
    cfg = MOPOConfig(horizon=2, rollout_batch=32, rollout_every=20, n_updates=20, eval_every=20,
                     eval_episodes=1, model_eval_starts=0)
    train_mopo(model, tiny_data(), spec, tmp_path, cfg, small, progress=False)
    with pytest.raises(ConfigError, match=r"mopo.penalty: 1.0 -> 2.0"):
        train_mopo(model, tiny_data(), spec, tmp_path, MOPOConfig(**{**cfg.__dict__, "penalty": 2.0}), small,
                   progress=False)
    res = train_mopo(model, tiny_data(), spec, tmp_path, MOPOConfig(**{**cfg.__dict__, "penalty": 2.0}),
                     small, progress=False, overwrite=True)
    assert res.updates == 20
    assert json.loads((tmp_path / "config.json").read_text())["mopo"]["penalty"] == 2.0
    # the diagnostics of every round are kept
    rounds = [json.loads(line) for line in (tmp_path / "rounds.jsonl").read_text().splitlines()]
    assert {"q_mean", "q_max", "q_bound", "rollout_outside_data"} <= set(rounds[0])


def test_other_lambdas_and_seeds_reuse_one_compiled_round(tmp_path):
    from ombrl.mopo import train as mopo_train

    spec = get_env_spec("hopper")
    model, _ = random_walk_model(0.02, obs_dim=11, action_dim=3)
    small = SACConfig(hidden=16, batch_size=32)
    cfg = MOPOConfig(horizon=2, rollout_batch=32, rollout_every=20, n_updates=20, eval_every=10**6,
                     eval_episodes=1, model_eval_starts=0)
    train_mopo(model, tiny_data(), spec, tmp_path / "a", cfg, small, progress=False)
    compiled = mopo_train._round._cache_size()
    for i, (lam, seed) in enumerate([(5.0, 0), (0.1, 3)]):
        cfg_i = MOPOConfig(**{**cfg.__dict__, "penalty": lam, "seed": seed})
        train_mopo(model, tiny_data(), spec, tmp_path / f"b{i}", cfg_i, small, progress=False)
    # and so do other SAC learning rates (they live in the optimizer states)
    faster = SACConfig(hidden=16, batch_size=32, lr=1e-3, actor_lr=5e-4)
    train_mopo(model, tiny_data(), spec, tmp_path / "lr", cfg, faster, progress=False)
    assert mopo_train._round._cache_size() == compiled
    # a new horizon changes the rollout's shapes: that one compiles anew
    train_mopo(model, tiny_data(), spec, tmp_path / "c", MOPOConfig(**{**cfg.__dict__, "horizon": 3}), small,
               progress=False)
    assert mopo_train._round._cache_size() == compiled + 1


def test_learning_rates_are_read_from_the_optimizer_state():
    sac = SAC(11, 3, SACConfig(hidden=16, batch_size=8))
    state = sac.init(jax.random.PRNGKey(0))
    assert float(state.critic_opt.hyperparams["learning_rate"]) == pytest.approx(3e-4)
    frozen = SAC(11, 3, SACConfig(hidden=16, batch_size=8, lr=0.0))
    assert frozen == sac and hash(frozen) == hash(sac)  # one compilation for both
    rng = np.random.default_rng(0)
    batch = Batch(*(jnp.asarray(rng.normal(size=s), jnp.float32) for s in ((8, 11), (8, 3), (8,), (8, 11))),
                  jnp.zeros(8))
    moved, _ = sac.update(state, batch, jax.random.PRNGKey(1))
    still, _ = frozen.update(frozen.init(jax.random.PRNGKey(0)), batch, jax.random.PRNGKey(1))
    leaves = jax.tree_util.tree_leaves
    assert all(np.array_equal(a, b) for a, b in zip(leaves(still.critic), leaves(state.critic)))
    assert not all(np.array_equal(a, b) for a, b in zip(leaves(moved.critic), leaves(state.critic)))


def test_a_checkpoint_of_another_layout_is_refused_with_advice(tmp_path):
    import flax.serialization

    spec = get_env_spec("hopper")
    model, _ = random_walk_model(0.02, obs_dim=11, action_dim=3)
    small = SACConfig(hidden=16, batch_size=32)
    cfg = MOPOConfig(horizon=2, rollout_batch=32, rollout_every=20, n_updates=40, eval_every=10**6,
                     eval_episodes=1, model_eval_starts=0, checkpoint_every=20)
    train_mopo(model, tiny_data(), spec, tmp_path, MOPOConfig(**{**cfg.__dict__, "n_updates": 20}), small,
               progress=False)
    ckpt = tmp_path / "checkpoint.msgpack"
    raw = flax.serialization.msgpack_restore(ckpt.read_bytes())
    raw["state"] = {"actor": raw["state"]["actor"]}  # as if written with other optimizer states
    ckpt.write_bytes(flax.serialization.msgpack_serialize(raw))
    with pytest.raises(ConfigError, match="another layout"):
        train_mopo(model, tiny_data(), spec, tmp_path, cfg, small, progress=False)


def test_diagnose_names_exploitation_and_overestimation():
    from ombrl.mopo.train import diagnose

    # the learning check's last agent and an h = 5 probe's agent (README)
    exploited = {"return_mean": 220, "length": 92, "model_return": 1117, "model_length": 265, "q_data": 265,
                 "model_value_data": 271}
    overestimated = {"return_mean": 171, "length": 87, "model_return": 212, "model_length": 70, "q_data": 181,
                     "model_value_data": 123}
    (only,) = diagnose(exploited)
    assert only.startswith("model exploitation") and "5.1x" in only
    (only,) = diagnose(overestimated)
    assert only.startswith("critic overestimation") and "--horizon" in only
    assert diagnose({"return_mean": 171}) == []  # no model evaluation: nothing to say
    typed = EvalPoint(updates=1000, return_mean=220, return_std=0, normalized=7, **{
        k: v for k, v in exploited.items() if k != "return_mean"})
    assert diagnose(typed) == diagnose(exploited)  # an evaluation point as train_mopo returns it


def test_the_donating_round_computes_what_the_same_program_without_donation_does():
    from functools import partial

    from ombrl.mopo import train as mopo_train
    from ombrl.mopo.train import RoundShape, _data_batch, mopo_round

    spec = get_env_spec("hopper")
    model, _ = random_walk_model(0.05, obs_dim=11, action_dim=3)
    sac = SAC(11, 3, SACConfig(hidden=16, batch_size=32))
    cfg = MOPOConfig(horizon=3, rollout_batch=64, rollout_every=20).resolved()
    shape, data = RoundShape.of(cfg), _data_batch(tiny_data())
    kept = jax.jit(partial(mopo_train._round.__wrapped__, sac, shape, spec.termination_fn))
    state, buf = sac.init(jax.random.PRNGKey(0)), ModelBuffer.empty(cfg.capacity, 11, 3)
    for i in range(2):  # the second round starts from a part-filled buffer
        key = jax.random.PRNGKey(i + 1)
        ref = kept(model, state, buf, data, key, jnp.float32(1.0))
        out = mopo_round(sac, shape, spec.termination_fn, model,
                         *jax.tree_util.tree_map(jnp.copy, (state, buf)), data, key, 1.0)
        for a, b in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(out)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        state, buf = ref[0], ref[1]
