"""MOPO: penalty math, rollouts stopping at termination, the model buffer, resume, and the CLI."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_walk_model

from ombrl.agents.sac import SAC, Batch, SACConfig
from ombrl.cli import main
from ombrl.data import Transitions
from ombrl.envs import get_env_spec
from ombrl.errors import ConfigError
from ombrl.mopo.rollout import ModelBuffer, penalized_step, rollout
from ombrl.mopo.train import MOPOConfig, train_mopo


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
    for h, expected in (("ma", np.sqrt(3) * sigma), ("mpd", 0.0), ("esd", np.sqrt(3) * sigma)):
        _, _, u = penalized_step(model, jax.random.PRNGKey(0), obs, act, 1.0, h)
        assert np.allclose(u, expected, atol=1e-5), h  # identical members: no disagreement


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
    mk = lambda vals: Batch(jnp.array(vals, float)[:, None], jnp.zeros((len(vals), 1)), jnp.array(vals, float),  # noqa: E731
                            jnp.zeros((len(vals), 1)), jnp.zeros(len(vals)))
    buf = buf.insert(mk([1, 2, 3, 4]), jnp.array([True, False, True, True]))
    assert int(buf.size) == 3 and int(buf.ptr) == 3 and buf.rewards[:3].tolist() == [1, 3, 4]
    buf = buf.insert(mk([5, 6, 7]), jnp.array([True, True, True]))  # wraps: overwrites the oldest (1)
    assert int(buf.size) == 5 and int(buf.ptr) == 1 and buf.rewards.tolist() == [7, 3, 4, 5, 6]
    sample = buf.sample(jax.random.PRNGKey(0), 100)
    assert set(np.asarray(sample.rewards).tolist()) <= {3, 4, 5, 6, 7}


def _tiny_data(n=600):
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n, 11)).astype(np.float32)
    obs[:, 0] = 1.25
    obs[:, 1:] *= 0.05
    ids = np.arange(n) // 50
    return Transitions.from_arrays(obs, rng.uniform(-1, 1, (n, 3)), rng.normal(size=n), obs + 0.01,
                                   np.zeros(n), np.r_[ids[1:] != ids[:-1], True], ids)


def test_mopo_resume_matches_uninterrupted(tmp_path):
    spec = get_env_spec("hopper")
    model, _ = random_walk_model(0.02, obs_dim=11, action_dim=3)
    data = _tiny_data()
    small = SACConfig(hidden=16, batch_size=32)
    cfg = lambda n: MOPOConfig(horizon=3, rollout_batch=64, rollout_every=20, n_updates=n, eval_every=10**6,  # noqa: E731
                               eval_episodes=1, checkpoint_every=40)
    train_mopo(model, data, spec, tmp_path / "a", cfg(80), small, progress=False)
    train_mopo(model, data, spec, tmp_path / "b", cfg(40), small, progress=False)  # "killed" after 40
    res = train_mopo(model, data, spec, tmp_path / "b", cfg(80), small, progress=False)
    assert (tmp_path / "a" / "last_actor.msgpack").read_bytes() == (tmp_path / "b" / "last_actor.msgpack").read_bytes()
    assert res["updates"] == 80 and res["best"]["return_mean"] >= res["last"]["return_mean"]
    assert (tmp_path / "b" / "curve.png").exists() and (tmp_path / "b" / "best_actor.msgpack").exists()


def test_mopo_config_errors(tmp_path):
    model, _ = random_walk_model(0.02, obs_dim=11, action_dim=3)
    with pytest.raises(ConfigError, match="needs an ensemble"):
        train_mopo(model, _tiny_data(), get_env_spec("hopper"), tmp_path, MOPOConfig(heuristic="mpd"))
    with pytest.raises(ConfigError, match="unknown uncertainty"):
        MOPOConfig(heuristic="max")


def test_mopo_cli(tmp_path):
    data = tmp_path / "hopper-random.hdf5"
    main(["data", "make", "hopper-random", "--steps", "2000", "--out", str(data), "--no-progress"])
    run = tmp_path / "model"
    main(["train-model", "--dataset", str(data), "--model", "ens", "--n-members", "2", "--hidden", "16",
          "--n-layers", "1", "--max-epochs", "1", "--out", str(run), "--no-progress"])
    out = tmp_path / "agent"
    main(["mopo", "--model", str(run), "--horizon", "2", "--penalty", "1", "--heuristic", "esd", "--rollout-batch",
          "100", "--rollout-every", "25", "--n-updates", "50", "--eval-every", "25", "--eval-episodes", "2",
          "--hidden", "16", "--batch-size", "32", "--out", str(out), "--no-progress"])
    res = json.loads((out / "results.json").read_text())
    assert res["updates"] == 50 and len((out / "curve.jsonl").read_text().splitlines()) == 2
    assert np.isfinite(res["best"]["normalized"])
