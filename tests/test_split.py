"""Episode-wise split, subsampling, normalizer, model inputs/targets."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import make_episodes, write_d4rl_v2
from ombrl.data import Normalizer, model_inputs, model_targets, read_d4rl, split_episodes, subsample
from ombrl.errors import ConfigError


@pytest.fixture
def data(tmp_path):
    lengths = np.random.default_rng(3).integers(5, 60, size=80)
    return read_d4rl(write_d4rl_v2(tmp_path / "d.hdf5", make_episodes(lengths, [True] * 80)))


def test_split_is_episode_wise_seeded_and_close_to_fraction(data):
    train, val = split_episodes(data, 0.1, seed=0)
    assert len(train) + len(val) == len(data)
    assert not set(train.episode_ids) & set(val.episode_ids)
    assert abs(len(val) / len(data) - 0.1) < 0.03
    again = split_episodes(data, 0.1, seed=0)[1]
    assert np.array_equal(val.episode_ids, again.episode_ids)
    other = split_episodes(data, 0.1, seed=1)[1]
    assert not np.array_equal(val.episode_ids, other.episode_ids)


def test_split_needs_two_episodes_and_valid_fraction(tmp_path, data):
    one = read_d4rl(write_d4rl_v2(tmp_path / "one.hdf5", make_episodes([5], [True])))
    with pytest.raises(ConfigError, match="cannot split 1 episode"):
        split_episodes(one)
    with pytest.raises(ConfigError, match="val_fraction"):
        split_episodes(data, 1.5)


def test_subsample(data):
    sub = subsample(data, 100, seed=0)
    assert len(sub) == 100 and np.all(np.diff(sub.episode_ids) >= 0)
    assert np.array_equal(sub.obs, subsample(data, 100, seed=0).obs)
    assert subsample(data, 10**9) is data


def test_normalizer_uses_given_statistics_only(data):
    train, val = split_episodes(data)
    x = model_inputs(train)
    norm = Normalizer.fit(x)
    z = norm.apply(x)
    assert np.allclose(z.mean(0), 0, atol=1e-4) and np.allclose(z.std(0), 1, atol=1e-4)
    assert np.allclose(norm.invert(norm.apply(model_inputs(val))), model_inputs(val), atol=1e-4)
    const = Normalizer.fit(np.ones((10, 2)))
    assert np.array_equal(const.std, [1.0, 1.0])
    assert np.array_equal(Normalizer.from_dict(norm.to_dict()).mean, norm.mean)


def test_targets_are_delta_state_then_reward(data):
    y = model_targets(data, delta=True)
    assert y.shape == (len(data), data.obs_dim + 1)
    assert np.allclose(y[:, 0], 1.0) and np.array_equal(y[:, -1], data.rewards)
    assert np.array_equal(model_targets(data, delta=False)[:, :-1], data.next_obs)
