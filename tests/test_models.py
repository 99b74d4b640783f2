"""Dynamics models: one contract for all, closed-form checks, uncertainty formulas, resume, bad input."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ombrl.data import Transitions, split_episodes
from ombrl.errors import ConfigError, DatasetError
from ombrl.models import FittedModel, ModelConfig, TrainConfig, fit
from ombrl.models.mixture import mixture_logpdf, mixture_mean, mixture_std
from ombrl.models.registry import FAMILIES, KINDS, DynamicsNet, build_net, resolve_config
from ombrl.models.uncertainty import (
    HEURISTICS,
    ensemble_std,
    max_aleatory,
    max_pairwise_difference,
    uncertainty,
)


def synthetic(n=4000, noise=0.1, coupled=False, seed=0) -> Transitions:
    """Linear-Gaussian system: s' = s + W [s, a] + noise, r = c . [s, a] + noise (2 obs dims, 1 action).

    With `coupled`, the first state delta is a free N(0, 1) draw and the second copies it (y2 = y1 + small
    noise): a dependence between output dims that only an autoregressive model can represent.
    """
    rng = np.random.default_rng(seed)
    obs, act = rng.normal(size=(n, 2)), rng.uniform(-1, 1, (n, 1))
    x = np.concatenate([obs, act], 1)
    W, c = np.array([[0.5, -0.3], [0.2, 0.4], [1.0, -1.0]]), np.array([1.0, 0.5, -2.0])
    delta = x @ W + noise * rng.normal(size=(n, 2))
    if coupled:
        delta[:, 0] = rng.normal(size=n)
        delta[:, 1] = delta[:, 0] + 0.01 * rng.normal(size=n)
    rew = x @ c + noise * rng.normal(size=n)
    ids = np.arange(n) // 20
    ends = np.r_[ids[1:] != ids[:-1], True]
    return Transitions.from_arrays(obs, act, rew, obs + delta, np.zeros(n), ends, ids)


@pytest.fixture(scope="module")
def data():
    return split_episodes(synthetic(), 0.2, seed=0)


SMALL = dict(hidden=32, n_layers=2)
# Extra configs the contract test exercises per family (beyond its defaults); a family without an entry is
# tested at its defaults, so a new family is tested by registering it.
TEST_VARIANTS = {"darmdn": {"": {}, "2-reordered": {"n_components": 2, "order": (2, 0, 1)}},
                 "dmdn": {"": {}, "3": {"n_components": 3}},
                 "ens": {"": {"n_members": 3},
                         "bootstrap-bn-dropout": {"n_members": 2, "bootstrap": True, "batch_norm": True,
                                                  "dropout": 0.1}}}
CONFIGS = {f"{fam.name}{'-' + v if v else ''}": ModelConfig(kind=fam.name, **{**SMALL, **over})
           for fam in FAMILIES.values() for v, over in TEST_VARIANTS.get(fam.name, {"": {}}).items()}


def test_registry_is_the_only_source_of_families():
    assert set(KINDS) == {"darmdn", "dmdn", "ens"} and len(CONFIGS) >= len(KINDS)
    for fam in FAMILIES.values():
        net = build_net(ModelConfig(kind=fam.name), 3, 4)
        assert isinstance(net, DynamicsNet)
        assert net.cfg.hidden == fam.hidden and net.cfg.n_layers == fam.n_layers and net.cfg.lr == fam.lr
        assert (net.n_members > 1) == fam.ensemble
        assert fam.default_heuristic in HEURISTICS
        assert fam.derived_from is None or fam.derived_from in FAMILIES


@pytest.mark.parametrize("name", list(CONFIGS))
def test_contract(name, data, tmp_path):
    train, val = data
    cfg = CONFIGS[name]
    model, hist = fit(cfg, train, val, TrainConfig(max_epochs=6, patience=100, batch_size=128), tmp_path,
                      progress=False)
    # loss decreases
    assert hist[-1]["train_nll"] < hist[0]["train_nll"]
    assert min(h["val_nll"] for h in hist) < hist[0]["val_nll"]
    n, d = len(val), 3
    mix = model.predict(val.obs, val.actions, val.next_obs, val.rewards)
    C = cfg.n_components * resolve_config(cfg).n_members
    assert mix.means.shape == mix.stds.shape == mix.log_weights.shape == (n, d, C)
    assert np.allclose(jax.nn.logsumexp(mix.log_weights, -1), 0, atol=1e-5)
    assert np.isfinite(np.asarray(mix.means)).all() and (np.asarray(mix.stds) > 0).all()
    # a net that conditions on the true previous dims needs them; the others ignore them
    if model.net.conditions_on_targets:
        with pytest.raises(ConfigError, match="condition on the true previous dims"):
            model.predict(val.obs, val.actions)
    else:
        assert np.array_equal(model.predict(val.obs, val.actions).means, mix.means)
    key = jax.random.PRNGKey(1)
    next_obs, reward, u = model.sample(key, val.obs, val.actions)
    assert next_obs.shape == (n, 2) and reward.shape == (n,) and u.shape == (n,)
    assert np.isfinite(np.asarray(next_obs)).all() and (np.asarray(u) >= 0).all()
    # same key, same result; another key, another draw
    again = model.sample(key, val.obs, val.actions)
    assert np.array_equal(next_obs, again[0]) and np.array_equal(reward, again[1])
    assert not np.array_equal(next_obs, model.sample(jax.random.PRNGKey(2), val.obs, val.actions)[0])
    # n draws from each member's own distribution (the Bellman-inconsistency penalty's)
    draws = model.sample_members(key, val.obs, val.actions, 4)
    assert draws.shape == (4, model.net.n_members, n, 2) and np.isfinite(np.asarray(draws)).all()
    assert np.array_equal(draws, model.sample_members(key, val.obs, val.actions, 4))
    assert not np.array_equal(draws[0], draws[1])
    # save/load round trip is exact
    loaded = FittedModel.load(tmp_path)
    assert loaded.config == resolve_config(cfg)
    back = loaded.predict(val.obs, val.actions, val.next_obs, val.rewards)
    for a, b in zip(mix, back):
        assert np.array_equal(a, b)
    assert np.array_equal(loaded.sample(key, val.obs, val.actions)[0], next_obs)
    # the same seed trains the same model
    model2, _ = fit(cfg, train, val, TrainConfig(max_epochs=6, patience=100, batch_size=128), progress=False)
    assert np.array_equal(model2.predict(val.obs, val.actions, val.next_obs, val.rewards).means, mix.means)


@pytest.mark.parametrize("kind", ["dmdn", "darmdn", "ens"])
def test_recovers_linear_gaussian_mean_and_std(kind):
    train, val = split_episodes(synthetic(n=6000, noise=0.1, seed=1), 0.2)
    model, _ = fit(ModelConfig(kind=kind, hidden=64, n_layers=2, lr=3e-3), train, val,
                   TrainConfig(max_epochs=60, patience=8), progress=False)
    mix = model.predict(val.obs, val.actions, val.next_obs, val.rewards)
    true_mean = np.concatenate([val.next_obs - val.obs, val.rewards[:, None]], 1)
    x = np.concatenate([val.obs, val.actions], 1)
    noiseless = np.concatenate([x @ np.array([[0.5, -0.3], [0.2, 0.4], [1.0, -1.0]]),
                                (x @ np.array([1.0, 0.5, -2.0]))[:, None]], 1)
    err = np.abs(np.asarray(mixture_mean(mix)) - noiseless)
    assert err.mean() < 0.05, err.mean(0)
    std = np.asarray(mixture_std(mix))
    assert np.allclose(np.median(std, axis=0), 0.1, rtol=0.2), np.median(std, axis=0)
    assert np.abs(true_mean - noiseless).mean() > 0.05  # the noise really is there


def test_darmdn_captures_dependence_dmdn_cannot():
    train, val = split_episodes(synthetic(n=6000, coupled=True, seed=2), 0.2)
    nll = {}
    for kind in ("dmdn", "darmdn"):
        model, _ = fit(ModelConfig(kind=kind, hidden=64, n_layers=2, lr=3e-3), train, val,
                       TrainConfig(max_epochs=40, patience=8), progress=False)
        mix = model.predict(val.obs, val.actions, val.next_obs, val.rewards)
        y = model.targets(val.obs, val.next_obs, val.rewards)
        nll[kind] = -float(np.mean(np.sum(np.asarray(mixture_logpdf(mix, y)), axis=1)))
    # DARMDN sees y1 when predicting y2 (noise 0.01); DMDN must spread y2 over N(0, 1): ~3.6 nats worse
    assert nll["darmdn"] < nll["dmdn"] - 2.5, nll


def test_uncertainty_heuristics_by_hand():
    means = jnp.array([[[0.0, 0.0]], [[3.0, 4.0]], [[1.0, 0.0]]])  # [M=3, B=1, d=2]
    stds = jnp.array([[[1.0, 0.0]], [[0.0, 2.0]], [[2.0, 2.0]]])
    assert float(max_aleatory(means, stds)[0]) == pytest.approx(np.sqrt(8.0))
    assert float(max_pairwise_difference(means, stds)[0]) == pytest.approx(5.0)  # members 0 and 1
    # dim 0: mean_l(s^2 + mu^2) = (1 + 9 + 5) / 3 = 5, mean mu = 4/3 -> var = 5 - 16/9
    # dim 1: (0 + 20 + 4) / 3 = 8, mean mu = 4/3 -> var = 8 - 16/9
    expect = np.sqrt((5 - 16 / 9) + (8 - 16 / 9))
    assert float(ensemble_std(means, stds)[0]) == pytest.approx(expect, rel=1e-6)
    assert float(uncertainty("std", means[:1], stds[:1])[0]) == pytest.approx(1.0)
    assert float(uncertainty("mpd", means[:1], stds[:1])[0]) == 0.0
    with pytest.raises(ConfigError, match="unknown uncertainty"):
        uncertainty("bogus", means, stds)


def test_ens_uncertainty_from_model_matches_formula(data):
    train, val = data
    model, _ = fit(CONFIGS["ens"], train, val, TrainConfig(max_epochs=2), progress=False)
    mix = model.predict(val.obs[:50], val.actions[:50])
    # ESD is the std of the equal mixture of members, i.e. the marginal std of the model's own mixture;
    # by default (MOPO) over the next-state dims only, with the reward when asked
    std = np.asarray(mixture_std(mix))
    _, _, u = model.sample(jax.random.PRNGKey(0), val.obs[:50], val.actions[:50], heuristic="esd")
    assert np.allclose(u, np.linalg.norm(std[:, :2], axis=1), rtol=1e-4)
    _, _, u = model.sample(jax.random.PRNGKey(0), val.obs[:50], val.actions[:50], "esd",
                           disagreement_on_reward=True)
    assert np.allclose(u, np.linalg.norm(std, axis=1), rtol=1e-4)


def test_resume_gives_same_model_as_uninterrupted(data, tmp_path):
    train, val = data
    cfg = CONFIGS["darmdn"]

    def tc(e):
        # a larger max_epochs extends a constant-lr run (under cosine it is another schedule, another run)
        return TrainConfig(max_epochs=e, patience=100, batch_size=128, lr_schedule="constant", ema=0.0)

    fit(cfg, train, val, tc(2), tmp_path / "run", progress=False)  # "interrupted" after 2 epochs
    seen = []
    resumed, hist = fit(cfg, train, val, tc(4), tmp_path / "run", progress=False, on_epoch=seen.append)
    straight, hist2 = fit(cfg, train, val, tc(4), progress=False)
    assert [h["val_nll"] for h in hist] == [h["val_nll"] for h in hist2]
    assert seen == hist[2:]  # the hook sees the epochs this call ran, as they are logged
    assert np.array_equal(resumed.predict(val.obs, val.actions, val.next_obs, val.rewards).means,
                          straight.predict(val.obs, val.actions, val.next_obs, val.rewards).means)


def test_bad_inputs(data):
    train, val = data
    obs = train.obs.copy()
    obs[7, 1] = np.nan
    bad = Transitions(obs, train.actions, train.rewards, train.next_obs, train.terminals, train.timeouts,
                      train.episode_ids)
    with pytest.raises(DatasetError, match="NaN or inf in 1 rows"):
        fit(CONFIGS["dmdn"], bad, val, progress=False)
    model, _ = fit(CONFIGS["dmdn"], train, val, TrainConfig(max_epochs=1), progress=False)
    with pytest.raises(DatasetError, match="model expects obs dim 2"):
        model.predict(np.zeros((3, 5)), np.zeros((3, 1)))
    with pytest.raises(ConfigError, match="unknown model"):
        resolve_config(ModelConfig(kind="gp"))
    with pytest.raises(ConfigError, match="dmdn is not an ensemble"):  # not silently one member
        resolve_config(ModelConfig(kind="dmdn", n_members=5))
    assert resolve_config(ModelConfig(kind="ens")).n_members == 3
    with pytest.raises(ConfigError, match="not a permutation"):
        fit(ModelConfig(kind="darmdn", order=(0, 0, 1), **SMALL), train, val, progress=False)
    dm, _ = fit(CONFIGS["darmdn"], train, val, TrainConfig(max_epochs=1), progress=False)
    with pytest.raises(ConfigError, match="pass next_obs and reward"):
        dm.predict(val.obs, val.actions)


@pytest.mark.parametrize("kind", ["darmdn", "dmdn"])
def test_next_state_scoring_shifts_a_delta_model_and_agrees_with_the_one_step_rollout(kind, data):
    from ombrl.metrics import long_horizon_metrics, static_metrics

    train, val = data
    model, _ = fit(ModelConfig(kind=kind, **SMALL), train, val, TrainConfig(max_epochs=3), progress=False)
    delta = model.predict(val.obs, val.actions, val.next_obs, val.rewards, target="delta")
    nxt = model.predict(val.obs, val.actions, val.next_obs, val.rewards, target="next")
    shift = np.asarray(nxt.means - delta.means)[..., 0]
    assert np.allclose(shift[:, :2], val.obs, atol=1e-5) and np.allclose(shift[:, 2], 0.0)
    assert np.array_equal(nxt.stds, delta.stds)
    y_next = np.asarray(model.targets(val.obs, val.next_obs, val.rewards, "next"))
    assert np.allclose(y_next, np.c_[val.next_obs, val.rewards], atol=1e-6)
    static = static_metrics(y_next, nxt)
    # the one-step rollout predicts s' by the mean of sampled next states: the same R2 up to sampling error
    lh = long_horizon_metrics(model, val, jax.random.PRNGKey(0), max_horizon=1, n_samples=400,
                              n_starts=len(val))
    assert lh["n_starts"] == len(val)
    r2_static, r2_roll = np.array(static["per_dim"]["R2"]), np.array(lh["R2_per_dim"][0])
    # DARMDN's static metrics of dim j condition on the true y_<j (the paper's definition), its rollouts on
    # sampled ones: only its first dim is the same quantity
    same = slice(None) if kind == "dmdn" else slice(0, 1)
    assert np.allclose(r2_roll[same], r2_static[same], atol=0.01), (r2_roll, r2_static)
    # scoring the delta instead changes R2 (s' has the variance of s too), not the calibration
    r2_delta = static_metrics(np.asarray(model.targets(val.obs, val.next_obs, val.rewards, "delta")), delta)
    assert np.allclose(r2_delta["per_dim"]["KS"], static["per_dim"]["KS"], atol=1e-6)
    assert not np.allclose(r2_delta["per_dim"]["R2"][:2], static["per_dim"]["R2"][:2], atol=1e-3)
