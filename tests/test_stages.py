"""The stage API's preset rule: a preset fills only what the caller left unset, whatever spelled it."""

from __future__ import annotations

from pathlib import Path

import pytest

from ombrl.errors import ConfigError
from ombrl.experiments.stages import default_agent_folder, resolve_model_preset
from ombrl.models import ModelConfig
from ombrl.mopo.train import MOPO_DEFAULTS, MOPOConfig


def test_an_explicit_value_wins_over_the_preset_even_when_it_equals_the_default():
    preset = {"horizon": 100, "penalty": 0.1, "heuristic": "esd"}
    # penalty 1.0 is the built-in default; given explicitly it must still beat the preset's 0.1
    m = MOPOConfig(penalty=1.0).resolved(**preset)
    assert (m.horizon, m.penalty, m.heuristic) == (100, 1.0, "esd")
    assert MOPOConfig().resolved() == MOPOConfig(**MOPO_DEFAULTS)
    assert MOPOConfig().resolved(**preset) == MOPOConfig(**preset)
    with pytest.raises(ConfigError, match="cannot set"):
        MOPOConfig().resolved(rollout_batch=5)


def test_model_preset_fills_the_zero_fields_only(tmp_path):
    name = Path("hopper-random-n100-s0.hdf5")  # Table 4, random DARMDN: lr 1e-3, 200 units, 2 layers
    arch = resolve_model_preset(ModelConfig(kind="darmdn", hidden=16), "paper", name, env="hopper")
    assert (arch.hidden, arch.n_layers, arch.lr) == (16, 2, 1e-3)
    assert resolve_model_preset(ModelConfig(kind="darmdn"), "none", name, env="hopper") == ModelConfig()


def test_default_agent_folder_names_the_resolved_setting():
    m = MOPOConfig(seed=2).resolved(horizon=50, penalty=5.0, heuristic="std")
    assert default_agent_folder(Path("runs/models/x"), m) == Path("runs/mopo/x-h50-lam5-std-s2")


@pytest.mark.parametrize("field, value, flag", [("batch_size", 0, "--batch-size must be >= 1"),
                                                ("max_epochs", 0, "--max-epochs must be >= 1"),
                                                ("val_batch", -3, "--val-batch must be >= 1"),
                                                ("patience", -1, "--patience must be >= 0"),
                                                ("checkpoint_every", -1, "--checkpoint-every must be >= 0")])
def test_the_stage_api_refuses_a_training_config_that_cannot_train(field, value, flag):
    from dataclasses import replace

    from ombrl.models import TrainConfig

    with pytest.raises(ConfigError, match=flag) as e:
        TrainConfig(**{field: value})
    assert f"TrainConfig.{field}" in e.value.hint and "e.g." in e.value.hint
    with pytest.raises(ConfigError, match=flag):  # a config derived from a valid one is checked too
        replace(TrainConfig(), **{field: value})
    assert TrainConfig(checkpoint_every=0).checkpoint_every == 0  # 0 = never, as documented


@pytest.mark.parametrize("field, value", [("val_fraction", 0.0), ("val_fraction", 1.0),
                                          ("stop_fraction", float("nan")), ("train_subset", -1),
                                          ("split_seed", -1)])
def test_the_stage_api_refuses_a_split_that_leaves_a_part_empty(field, value):
    from ombrl.experiments.stages import DataSplit

    with pytest.raises(ConfigError, match=f"--{field.replace('_', '-')} must be") as e:
        DataSplit(**{field: value})
    assert f"DataSplit.{field}" in e.value.hint
    assert DataSplit(val_fraction=0.5, stop_fraction=0.2, train_subset=0).val_fraction == 0.5


def test_the_stages_refuse_sizes_they_cannot_run_with_before_any_work(tmp_path):
    from ombrl.agents.fqe import FQEConfig
    from ombrl.agents.sac import SACConfig
    from ombrl.behavior.online import OnlineConfig
    from ombrl.experiments.demo import run_demo
    from ombrl.experiments.evaluate import evaluate_run
    from ombrl.experiments.protocol import sweep_agents, sweep_models

    missing = tmp_path / "none"  # reading it would be a different error: the check comes first
    with pytest.raises(ConfigError, match="--n-starts >= 2"):
        evaluate_run(missing, n_starts=1)
    with pytest.raises(ConfigError, match="--ens-members must be >= 1"):
        sweep_models(missing, tmp_path / "sweep", {}, ens_members=0)
    with pytest.raises(ConfigError, match="--final-val-fraction must be in"):
        sweep_models(missing, tmp_path / "sweep", {}, final_val_fraction=1.0)
    with pytest.raises(ConfigError, match="--n-samples must be >= 1"):
        sweep_models(missing, tmp_path / "sweep", {}, evaluate={"max_horizon": 2, "n_samples": 0,
                                                                "n_starts": 4, "seed": 0})
    with pytest.raises(ConfigError, match="no model runs given"):
        sweep_agents([], tmp_path / "sweep", {}, MOPOConfig(), SACConfig())
    with pytest.raises(ConfigError, match="--steps must be >= 1"):
        run_demo(tmp_path / "demo", steps=0, seed=0)
    assert not (tmp_path / "demo").exists() and not (tmp_path / "sweep").exists()
    with pytest.raises(ConfigError, match="--buffer-size must be >= 1") as e:
        OnlineConfig(buffer_size=0)
    assert "OnlineConfig.buffer_size" in e.value.hint
    assert OnlineConfig(eval_every=0, checkpoint_every=0).eval_every == 0  # 0 = off
    with pytest.raises(ConfigError, match="gamma must be in"):
        FQEConfig(gamma=1.0)


def test_the_stage_functions_take_their_configs_by_keyword():
    import inspect

    from ombrl.experiments.stages import run_agent, run_model
    from ombrl.experiments.train_model import train_model

    for stage in (run_model, run_agent, train_model):
        kinds = {p.kind for p in inspect.signature(stage).parameters.values()}
        assert kinds == {inspect.Parameter.KEYWORD_ONLY}, stage.__name__
    with pytest.raises(TypeError):
        train_model(Path("x.hdf5"), Path("out"), ModelConfig(), None)  # type: ignore[misc]
