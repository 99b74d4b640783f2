"""FQE against closed-form values of fixed policies."""

from __future__ import annotations

import numpy as np
import pytest

from ombrl.agents.fqe import FQEConfig, fit_fqe
from ombrl.data import Transitions
from ombrl.errors import ConfigError

CFG = FQEConfig(hidden=32, gamma=0.9, batch_size=128, n_steps=6000, target_every=60, lr=1e-3)
"""gamma 0.9: 100 fitted-Q iterations leave 0.9^100 of the start's error, and an inexact inner fit less."""
N = 2000
"""Transitions of every test's data, and two policies in each: the tests share one compiled program."""


def _data(n: int, rewards, terminal: bool, seed: int = 0) -> Transitions:
    """Random 4-dim states and 1-dim actions in [-1, 1]; episodes of 20 steps cut by a time limit (which
    bootstraps) unless every step is `terminal`."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, 4))
    actions = rng.uniform(-1, 1, (n, 1))
    ids = np.arange(n) // 20
    ends = np.r_[ids[1:] != ids[:-1], True]
    r = rewards(actions) if callable(rewards) else np.full(n, rewards)
    return Transitions.from_arrays(obs, actions, r, rng.normal(size=(n, 4)), np.full(n, terminal),
                                   ends & (not terminal), ids)


def _constant(k_values, n: int, m: int = 1) -> np.ndarray:
    """[K, n, 1] actions of constant policies."""
    return np.broadcast_to(np.asarray(k_values, np.float32)[:, None, None], (len(k_values), n, m)).copy()


@pytest.mark.parametrize("terminal,expected", [(False, 10.0), (True, 1.0)])
def test_a_constant_reward_is_worth_its_discounted_sum_or_one_step_before_a_terminal(terminal, expected):
    """r = 1 everywhere: V = 1 / (1 - gamma) = 10 where time limits bootstrap; 1 where every s' is
    terminal."""
    data = _data(N, 1.0, terminal)
    s0 = np.random.default_rng(1).normal(size=(50, 4))
    res = fit_fqe(data, _constant([0.3, -0.3], N), s0, _constant([0.3, -0.3], 50), CFG)
    assert res.values == pytest.approx([expected, expected], rel=0.02)
    assert res.scale == pytest.approx(10.0)


def test_states_far_from_zero_are_normalized_alike_in_training_and_at_the_starts():
    """r = s[0] with states around 50 and every s' terminal: Q(s, a) = s[0], so V = the starts' mean s[0] (a
    fit on raw states, or starts left unnormalized, lands far off)."""
    rng = np.random.default_rng(0)
    n = N
    obs = rng.normal(50.0, 5.0, (n, 4))
    data = Transitions.from_arrays(obs, rng.uniform(-1, 1, (n, 1)), obs[:, 0], rng.normal(50.0, 5.0, (n, 4)),
                                   np.ones(n), np.zeros(n), np.arange(n))
    s0 = rng.normal(55.0, 2.0, (50, 4))
    res = fit_fqe(data, _constant([0.0, 0.5], n), s0, _constant([0.0, 0.5], 50), CFG)
    assert res.values == pytest.approx([s0[:, 0].mean()] * 2, rel=0.03)  # raw starts: 469


def test_each_policy_gets_the_value_of_its_own_actions():
    """r = a, pi_k = c_k: Q_k(s, a) = a + gamma c_k / (1 - gamma), so V_k(s0) = c_k / (1 - gamma): two
    policies fitted together on the same batches must come out at +5 and -5 (a mixed-up one would be 0)."""
    data = _data(N, lambda a: a[:, 0], False)
    s0 = np.random.default_rng(1).normal(size=(50, 4))
    res = fit_fqe(data, _constant([0.5, -0.5], N), s0, _constant([0.5, -0.5], 50), CFG)
    assert res.values == pytest.approx([5.0, -5.0], abs=0.15)
    assert res.td_loss < 1e-2  # in units of the value scale (10) squared


def test_a_policys_value_does_not_depend_on_the_policies_fitted_beside_it():
    """Shared minibatches and a network seeded by the policy's own seed: a checkpoint scored with the rest of
    its run, or alone on a rerun, gets the same value."""
    from dataclasses import replace

    data = _data(N, lambda a: a[:, 0], False)
    s0 = np.random.default_rng(1).normal(size=(50, 4))
    cfg = replace(CFG, n_steps=600)
    pair = fit_fqe(data, _constant([0.5, -0.2], N), s0, _constant([0.5, -0.2], 50), cfg, [7, 9])
    alone = fit_fqe(data, _constant([-0.2], N), s0, _constant([-0.2], 50), cfg, [9])
    other_seed = fit_fqe(data, _constant([-0.2], N), s0, _constant([-0.2], 50), cfg, [8])
    assert alone.values[0] == pytest.approx(pair.values[1], rel=1e-4)
    assert other_seed.values[0] != pytest.approx(pair.values[1], rel=1e-4)  # the seed is what is shared


def test_fqe_refuses_actions_that_do_not_match_the_data():
    data = _data(100, 1.0, False)
    s0 = np.zeros((5, 4))
    with pytest.raises(ConfigError, match="next_actions"):
        fit_fqe(data, _constant([0.0], 99), s0, _constant([0.0], 5), CFG)
    with pytest.raises(ConfigError, match="start_actions"):
        fit_fqe(data, _constant([0.0], 100), s0, _constant([0.0, 1.0], 5), CFG)
    with pytest.raises(ConfigError, match="multiple of target_every"):
        fit_fqe(data, _constant([0.0], 100), s0, _constant([0.0], 5),
                FQEConfig(n_steps=150, target_every=100))
    with pytest.raises(ConfigError, match="lr must be > 0"):
        FQEConfig(lr=0.0).check()
