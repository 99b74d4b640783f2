"""SAC against a hand-written reference, on a toy task, online resume, and real-env evaluation."""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ombrl.agents.sac import SAC, Batch, SACConfig, act, update, update_many
from ombrl.behavior.online import OnlineConfig, train_online
from ombrl.envs import get_env_spec
from ombrl.evaluation import evaluate_policy


def _batch(key, n=64, ds=3, da=2):
    k = jax.random.split(key, 5)
    return Batch(jax.random.normal(k[0], (n, ds)), jnp.tanh(jax.random.normal(k[1], (n, da))),
                 jax.random.normal(k[2], (n,)), jax.random.normal(k[3], (n, ds)),
                 (jax.random.uniform(k[4], (n,)) < 0.2).astype(jnp.float32))


def _reference_losses(sac: SAC, s, b: Batch, key):
    """SAC losses written out from the formulas (Haarnoja et al. 2018, SB3's order and target entropy)."""
    k_pi, k_next = jax.random.split(key)

    def pi(actor, obs, k):
        mean, log_std = sac.actor_net.apply(actor, obs)
        u = mean + jnp.exp(log_std) * jax.random.normal(k, mean.shape)
        a = jnp.tanh(u)
        logp = jax.scipy.stats.norm.logpdf(u, mean,
                                           jnp.exp(log_std)).sum(-1) - jnp.log(1 - a**2 + 1e-6).sum(-1)
        return a, logp

    def q(critic, obs, a):
        x = jnp.concatenate([obs, a], -1)
        return sac.critic_net.apply(critic, jnp.stack([x, x]))[0][..., 0]

    _, logp = pi(s.actor, b.obs, k_pi)
    alpha_loss = -(s.log_alpha * (logp - b.actions.shape[1])).mean()  # target entropy = -|A|
    return alpha_loss, pi, q, k_next, k_pi


def test_update_matches_reference_and_descends():
    sac = SAC(3, 2, SACConfig(hidden=32))
    s = sac.init(jax.random.PRNGKey(0))
    b = _batch(jax.random.PRNGKey(1))
    key = jax.random.PRNGKey(2)
    new, info = update(sac, s, b, key)
    alpha_loss, pi, q, k_next, k_pi = _reference_losses(sac, s, b, key)
    assert float(info["alpha_loss"]) == pytest.approx(float(alpha_loss), rel=1e-4, abs=1e-6)
    alpha = jnp.exp(s.log_alpha)  # the coefficient before its own update, as SB3
    a2, lp2 = pi(s.actor, b.next_obs, k_next)
    y = b.rewards + 0.99 * (1 - b.dones) * (jnp.min(q(s.target_critic, b.next_obs, a2), 0) - alpha * lp2)
    critic_loss = 0.5 * sum(((qi - y) ** 2).mean() for qi in q(s.critic, b.obs, b.actions))
    assert float(info["critic_loss"]) == pytest.approx(float(critic_loss), rel=1e-4)
    a_pi, lp_pi = pi(s.actor, b.obs, k_pi)
    actor_loss = (alpha * lp_pi - jnp.min(q(new.critic, b.obs, a_pi), 0)).mean()
    assert float(info["actor_loss"]) == pytest.approx(float(actor_loss), rel=1e-4)
    # the step moves each loss downhill on the same batch
    after_critic = 0.5 * sum(((qi - y) ** 2).mean() for qi in q(new.critic, b.obs, b.actions))
    assert float(after_critic) < float(critic_loss)
    a_new, lp_new = pi(new.actor, b.obs, k_pi)
    assert float((alpha * lp_new - jnp.min(q(new.critic, b.obs, a_new), 0)).mean()) < float(actor_loss)
    # targets move by tau toward the critics
    def leaf(t):
        return jax.tree_util.tree_leaves(t)[0]
    assert np.allclose(leaf(new.target_critic), 0.995 * leaf(s.target_critic) + 0.005 * leaf(new.critic),
                       atol=1e-6)


def test_update_many_equals_repeated_updates_and_is_deterministic():
    sac = SAC(3, 2, SACConfig(hidden=16))
    s = sac.init(jax.random.PRNGKey(0))
    batches = jax.tree_util.tree_map(lambda *x: jnp.stack(x),
                                     *[_batch(jax.random.PRNGKey(i)) for i in range(4)])
    key = jax.random.PRNGKey(9)
    scanned, _ = update_many(sac, s, batches, key)
    looped = s
    for i, k in enumerate(jax.random.split(key, 4)):
        looped, _ = update(sac, looped, jax.tree_util.tree_map(lambda x: x[i], batches), k)
    for a, b in zip(jax.tree_util.tree_leaves(scanned), jax.tree_util.tree_leaves(looped)):
        assert np.allclose(a, b, atol=1e-5)
    again, _ = update_many(sac, s, batches, key)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(scanned),
                                                    jax.tree_util.tree_leaves(again)))


def test_solves_toy_bandit():
    """One-step task: reward -(a - s/2)^2, so the optimal action is s / 2; SAC's mean action must find it."""
    rng = np.random.default_rng(0)
    n = 4096
    obs = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
    acts = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
    rew = -((acts[:, 0] - obs[:, 0] / 2) ** 2) * 10
    sac = SAC(1, 1, SACConfig(hidden=64, init_alpha=0.05, target_entropy=-3.0))
    s = sac.init(jax.random.PRNGKey(0))
    idx = rng.integers(0, n, (3000, 128))
    batches = Batch(obs[idx], acts[idx], rew[idx], obs[idx], np.ones((3000, 128), np.float32))
    s, _ = update_many(sac, s, batches, jax.random.PRNGKey(1))
    test = np.linspace(-0.9, 0.9, 19)[:, None].astype(np.float32)
    a = np.asarray(act(sac, s.actor, test, jax.random.PRNGKey(0), True))
    assert np.abs(a[:, 0] - test[:, 0] / 2).max() < 0.1


def test_online_resume_is_exact(tmp_path):
    spec = get_env_spec("hopper")
    kw = dict(learning_starts=300, buffer_size=2000, eval_every=0, seed=3)
    small = SACConfig(hidden=32, batch_size=64)
    straight = train_online(spec, tmp_path / "a", OnlineConfig(total_steps=900, checkpoint_every=450, **kw),
                            small, progress=False)
    train_online(spec, tmp_path / "b", OnlineConfig(total_steps=450, checkpoint_every=450, **kw), small,
                 progress=False)  # "killed" at 450
    resumed = train_online(spec, tmp_path / "b", OnlineConfig(total_steps=900, checkpoint_every=450, **kw),
                           small, progress=False)
    assert resumed.episodes == straight.episodes and resumed.steps == 900
    assert (tmp_path / "a" / "actor.msgpack").read_bytes() == (tmp_path / "b" / "actor.msgpack").read_bytes()
    assert len(list((tmp_path / "b").glob("ckpt-*"))) == 1


def test_evaluation_counts_episodes_like_single_envs():
    spec = get_env_spec("hopper")
    def policy(o):
        return np.tile([0.3, -0.2, 0.1], (len(o), 1))
    got = evaluate_policy(spec, policy, n_episodes=5, seed=7, n_envs=2)
    expected = {}
    for e in range(2):
        env = gym.make(spec.gym_id)
        env.reset(seed=7 + e)
        for k in range(e, 5, 2):
            ret, done = 0.0, False
            while not done:
                _, r, term, trunc, _ = env.step(np.array([0.3, -0.2, 0.1]))
                ret, done = ret + r, term or trunc
            expected[k] = ret
            env.reset()
    assert np.allclose(got, [expected[k] for k in range(5)])


def test_actor_save_load_round_trip(tmp_path):
    from ombrl.agents.io import batch_policy, load_actor, save_actor
    from ombrl.errors import DatasetError

    sac = SAC(11, 3, SACConfig(hidden=32))
    actor = sac.init(jax.random.PRNGKey(4)).actor
    save_actor(tmp_path / "p.msgpack", sac, actor, {"step": 7})
    sac2, actor2, meta = load_actor(tmp_path / "p.msgpack")
    obs = np.random.default_rng(0).normal(size=(5, 11)).astype(np.float32)
    assert sac2 == sac and meta["step"] == 7
    assert np.array_equal(batch_policy(sac, actor, True)(obs), batch_policy(sac2, actor2, True)(obs))
    a, b = batch_policy(sac, actor, False, seed=1), batch_policy(sac2, actor2, False, seed=1)
    assert np.array_equal(a(obs), b(obs)) and not np.array_equal(a(obs), batch_policy(sac, actor, True)(obs))
    with pytest.raises(DatasetError, match="no policy"):
        load_actor(tmp_path / "missing.msgpack")
