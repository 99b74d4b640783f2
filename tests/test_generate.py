"""Dataset generation in the real env: exact size, clean episodes, correct flags, determinism."""

from __future__ import annotations

import numpy as np

from ombrl.behavior.generate import generate, random_policy
from ombrl.data import read_d4rl, write_d4rl
from ombrl.envs import get_env_spec


def _check_episodes(t):
    same = t.episode_ids[1:] == t.episode_ids[:-1]
    assert np.array_equal(t.next_obs[:-1][same], t.obs[1:][same]), "s' of a step is s of the next step"
    ends = t.terminals | t.timeouts
    last = np.r_[~same, True]
    assert np.array_equal(ends, last), "exactly the last step of each episode is flagged"
    assert not (t.terminals & t.timeouts).any()


def test_random_hopper_dataset():
    spec = get_env_spec("hopper")
    t = generate(spec, random_policy(3, 0), 2000, n_envs=4, seed=0, progress=False)
    assert len(t) == 2000
    _check_episodes(t)
    assert np.array_equal(np.asarray(spec.termination_fn(t.obs, t.actions, t.next_obs)), t.terminals)
    assert t.terminals.sum() > 50  # random hopper falls within ~20 steps


def test_time_limit_sets_timeouts_not_terminals():
    spec = get_env_spec("halfcheetah")  # never terminates: every episode ends by the 1000-step limit
    t = generate(spec, random_policy(6, 0), 2500, n_envs=2, seed=0, progress=False)
    _check_episodes(t)
    assert not t.terminals.any()
    assert t.episode_lengths().tolist() == [1000, 1000, 250, 250]  # two cut at the end of collection


def test_same_seed_same_file(tmp_path):
    spec = get_env_spec("hopper")
    a = generate(spec, random_policy(3, 5), 500, n_envs=3, seed=5, progress=False)
    b = generate(spec, random_policy(3, 5), 500, n_envs=3, seed=5, progress=False)
    c = generate(spec, random_policy(3, 6), 500, n_envs=3, seed=6, progress=False)
    assert np.array_equal(a.obs, b.obs) and np.array_equal(a.actions, b.actions)
    assert not np.array_equal(a.obs, c.obs)
    back = read_d4rl(write_d4rl(tmp_path / "a.hdf5", a))
    assert np.array_equal(back.next_obs, a.next_obs) and np.array_equal(back.episode_ids, a.episode_ids)
