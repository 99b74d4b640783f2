"""The model-training recipe: the lr schedules decay as specified, the EMA matches a hand computation, every
recipe resumes exactly, and runs trained before the recipe options keep their identity."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np
import pytest

from ombrl.data import split_episodes
from ombrl.errors import ConfigError
from ombrl.models import ModelConfig, TrainConfig, fit
from ombrl.models.registry import build_net, resolve_config
from ombrl.models.trainer import (
    PLATEAU_ATOL,
    _optimizer,
    _train_epoch,
    averaged_variables,
    validation_nll,
)
from test_models import synthetic

SMALL = ModelConfig(kind="darmdn", hidden=16, n_layers=1, lr=3e-3)
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def data():
    return split_episodes(synthetic(n=1200, noise=0.1, seed=3), 0.25)


def test_cosine_lr_decays_to_its_floor(data):
    train, val = data
    tc = TrainConfig(max_epochs=6, patience=100, batch_size=128, lr_schedule="cosine", lr_floor=0.05)
    _, hist = fit(SMALL, train, val, tc, progress=False)
    lrs = [h["lr"] for h in hist]
    assert all(a > b for a, b in zip(lrs, lrs[1:]))  # strictly decaying
    steps = len(train) // 128
    total = 6 * steps
    for e, lr in enumerate(lrs):  # the closed form at each epoch's last update
        t = ((e + 1) * steps - 1) / total
        want = 3e-3 * (0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * t)))
        assert lr == pytest.approx(want, rel=1e-5)
    assert lrs[-1] < 0.06 * 3e-3


def test_constant_lr_is_logged_constant(data):
    train, val = data
    _, hist = fit(SMALL, train, val, TrainConfig(max_epochs=3, batch_size=128, lr_schedule="constant"),
                  progress=False)
    assert [h["lr"] for h in hist] == [3e-3] * 3


def test_plateau_cuts_the_lr_after_patience_epochs_without_a_better_nll(data):
    train, val = data
    # a large lr makes the early-stopping NLL stall and bounce, so the rule fires
    cfg = ModelConfig(kind="dmdn", hidden=16, n_layers=1, lr=3e-2)
    tc = TrainConfig(max_epochs=16, patience=100, batch_size=128, lr_schedule="plateau", plateau_factor=0.5,
                     plateau_patience=2, ema=0.0)  # raw weights: their NLL bounces, so the rule fires
    _, hist = fit(cfg, train, val, tc, progress=False)
    # replay the rule by hand on the logged NLLs
    best, count, scale, want = np.inf, 0, 1.0, []
    for h in hist:
        want.append(3e-2 * scale)
        v = np.float32(h["val_nll"])
        if v < best - PLATEAU_ATOL:
            best, count = v, 0
        else:
            count += 1
        if count == 2:
            scale, count = scale * 0.5, 0
    assert [h["lr"] for h in hist] == pytest.approx(want, rel=1e-6)
    assert min(want) < 3e-2  # the schedule did cut at least once on this run


def test_ema_matches_a_hand_computation(data):
    train, _ = data
    import optax

    from ombrl.data.normalize import Normalizer, model_inputs, model_targets
    x, y = model_inputs(train), model_targets(train, True)
    xs = jax.numpy.asarray(Normalizer.fit(x).apply(x))
    ys = jax.numpy.asarray(Normalizer.fit(y).apply(y))
    net = build_net(resolve_config(SMALL), xs.shape[1], ys.shape[1])
    opt = _optimizer(net.cfg)
    v0 = net.init(jax.random.PRNGKey(0))
    batch = len(xs)  # one update per epoch, so every step's weights are visible
    decay = 0.7
    # raw weights after each update, without EMA
    v, s, raw = v0, opt.init(v0["params"]), []
    for e in range(5):
        v, s, _, _ = _train_epoch(net, opt, batch, v, s, jax.random.PRNGKey(e), xs, ys)
        raw.append(v["params"])
    # the same updates with EMA tracking
    v, s, es = v0, opt.init(v0["params"]), optax.ema(decay).init(v0["params"])
    for e in range(5):
        v, s, _, es = _train_epoch(net, opt, batch, v, s, jax.random.PRNGKey(e), xs, ys, ema=decay,
                                   ema_state=es)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(v["params"]),
                                                    jax.tree_util.tree_leaves(raw[-1])))
    got = averaged_variables(v, es, decay)["params"]
    # m_t = d m_{t-1} + (1 - d) p_t from m_0 = 0, debiased by 1 - d^t
    leaves = [np.stack([np.asarray(leaf, np.float64) for leaf in ls])
              for ls in zip(*[jax.tree_util.tree_leaves(p) for p in raw])]
    for stack, g in zip(leaves, jax.tree_util.tree_leaves(got)):
        m = np.zeros_like(stack[0])
        for p in stack:
            m = decay * m + (1 - decay) * p
        assert np.allclose(g, m / (1 - decay ** len(stack)), rtol=1e-5, atol=1e-6)


def test_ema_weights_are_the_ones_stopped_on_and_saved(data, tmp_path):
    train, val = data
    tc = TrainConfig(max_epochs=4, patience=100, batch_size=128, ema=0.9)
    model, hist = fit(SMALL, train, val, tc, tmp_path, progress=False)
    _, plain = fit(SMALL, train, val, TrainConfig(max_epochs=4, patience=100, batch_size=128, ema=0.0),
                   progress=False)
    assert [h["train_nll"] for h in hist] == [h["train_nll"] for h in plain]  # same raw trajectory
    assert [h["val_nll"] for h in hist] != [h["val_nll"] for h in plain]  # scored on the average
    from ombrl.data.normalize import model_inputs, model_targets
    xv = jax.numpy.asarray(model.x_norm.apply(model_inputs(val)))
    yv = jax.numpy.asarray(model.y_norm.apply(model_targets(val, True)))
    assert validation_nll(model.net, model.variables, xv, yv, 8192) == pytest.approx(
        min(h["val_nll"] for h in hist), rel=1e-6)


# cosine alone is the cosine+EMA path without the average; plateau+EMA resumes in test_checkpoint
@pytest.mark.parametrize("recipe", [dict(lr_schedule="plateau", plateau_patience=1, ema=0.0),
                                    dict(lr_schedule="cosine", ema=0.99)])
def test_every_recipe_resumes_exactly(recipe, data, tmp_path):
    train, val = data

    # cosine's schedule depends on max_epochs, so the interrupted run is the 4-epoch run killed at 2
    tcfg = TrainConfig(max_epochs=4, patience=100, batch_size=128, checkpoint_every=1, **recipe)
    first = fit(SMALL, train, val, tcfg, tmp_path / "full", progress=False)
    # interrupt by hand: run 2 epochs' worth through a state file, then resume to 4
    _interrupted_fit(SMALL, train, val, tcfg, tmp_path / "run", stop_after=2)
    # the per-epoch log is written with each checkpoint: a killed run shows the epochs it will keep
    logged = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [h["val_nll"] for h in logged] == [h["val_nll"] for h in first[1][:2]]
    resumed, hist = fit(SMALL, train, val, tcfg, tmp_path / "run", progress=False)
    logged = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert logged == hist
    assert [h["val_nll"] for h in hist] == [h["val_nll"] for h in first[1]]
    assert np.array_equal(resumed.predict(val.obs, val.actions, val.next_obs, val.rewards).means,
                          first[0].predict(val.obs, val.actions, val.next_obs, val.rewards).means)


class _Stop(Exception):
    pass


def _interrupted_fit(cfg, train, val, tcfg, run, stop_after):
    """fit, killed after `stop_after` epochs (their checkpoints written)."""
    def hook(h):
        if h["epoch"] == stop_after:
            raise _Stop

    with pytest.raises(_Stop):
        fit(cfg, train, val, tcfg, run, progress=False, on_epoch=hook)


def test_pre_recipe_runs_keep_their_identity():
    run = json.loads((REPO / "results/learning-check/runs/darmdn-full/run.json").read_text())
    old = run["identity"]["train"]
    assert TrainConfig(lr_schedule="constant", ema=0.0, **old).identity() == old
    # any other recipe is another run
    assert TrainConfig(lr_schedule="cosine", **old).identity() != old
    assert TrainConfig(ema=0.999, lr_schedule="constant", **old).identity() != old


def test_the_default_recipe_is_cosine_with_ema():
    tc = TrainConfig()
    assert (tc.lr_schedule, tc.ema) == ("cosine", 0.999)
    assert tc.identity()["max_epochs"] == tc.max_epochs  # the schedule's length is part of the run


def test_bad_recipe_options_are_refused():
    with pytest.raises(ConfigError, match="lr_schedule"):
        TrainConfig(lr_schedule="step")
    with pytest.raises(ConfigError, match="ema"):
        TrainConfig(ema=1.0)
    with pytest.raises(ConfigError, match="plateau_patience >= 1; got 0.01, 0.5 and 0"):
        TrainConfig(lr_schedule="plateau", plateau_patience=0, plateau_factor=0.5)


def test_bad_model_configs_name_the_values_given():
    from ombrl.models import ModelConfig

    with pytest.raises(ConfigError, match="got n_components 0, n_members 0, hidden 200"):
        ModelConfig(n_components=0, hidden=200)
    with pytest.raises(ConfigError, match="below max_logstd, got 3.0 and 2.0"):
        ModelConfig(min_logstd=3.0, max_logstd=2.0)
