"""Checkpoints and run logs: one Checkpointer for models, MOPO and online SAC; checkpoints written before it
(no version entry) resume to the uninterrupted result; anything else is refused with one message."""

from __future__ import annotations

import json

import flax.serialization
import jax
import numpy as np
import pytest

from conftest import random_walk_model, tiny_data
from ombrl.agents.sac import SACConfig
from ombrl.behavior.online import OnlineConfig, train_online
from ombrl.checkpoint import VERSION, Checkpointer
from ombrl.data import split_episodes
from ombrl.envs import get_env_spec
from ombrl.errors import ConfigError
from ombrl.models import ModelConfig, TrainConfig, fit
from ombrl.mopo.train import MOPOConfig, train_mopo
from ombrl.runs import RunFile
from ombrl.runs.log import RunLog, Stream
from ombrl.runs.records import AgentResult, EvalPoint
from ombrl.tblog import read_scalars
from test_models import synthetic

REFUSAL = r"holds a checkpoint in another layout .*so this run cannot be resumed\n  hint: pass --overwrite"


# The writers of ombrl before the Checkpointer, line for line (git show bfdc000:src/ombrl/...), so the old
# layouts are built here exactly as runs made before it hold them.
def _old_single_file(tree: dict, meta_key: str, meta: dict) -> bytes:
    """mopo/train.py's checkpoint.msgpack ("log") and models/trainer.py's train_state.msgpack ("meta")."""
    d = jax.tree_util.tree_map(np.asarray, flax.serialization.to_state_dict(tree))
    d[meta_key] = json.dumps(meta)
    return flax.serialization.msgpack_serialize(d)


def _as_old_layout(path, meta_key: str) -> dict:
    """Rewrite a single-file checkpoint as the old writer wrote it (no version); returns its metadata."""
    raw = flax.serialization.msgpack_restore(path.read_bytes())
    meta = json.loads(raw.pop(meta_key))
    assert meta.pop("version") == VERSION
    path.write_bytes(_old_single_file(raw, meta_key, meta))
    return meta


def test_the_layouts_are_the_old_ones_plus_a_version(tmp_path):
    tree = {"w": np.arange(6.0).reshape(2, 3), "key": np.array([0, 7], np.uint32), "n": {"b": np.ones(2)}}
    meta = {"epoch": 3, "history": [{"epoch": 0, "val_nll": 1.5}]}
    Checkpointer.file(tmp_path / "a.msgpack", "meta").save(tree, meta)
    new = flax.serialization.msgpack_restore((tmp_path / "a.msgpack").read_bytes())
    old = flax.serialization.msgpack_restore(_old_single_file(tree, "meta", meta))
    assert json.loads(new.pop("meta")) == {**meta, "version": VERSION}
    assert json.dumps(json.loads(old.pop("meta"))) == json.dumps(meta)
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(np.array_equal, new, old))
    (tmp_path / "a.msgpack").write_bytes(_old_single_file(tree, "meta", meta))  # no version: read as 1
    back = Checkpointer.file(tmp_path / "a.msgpack", "meta").load(tree)
    assert back.version == 1 and back.meta == meta and np.array_equal(back.tree["w"], tree["w"])
    # step folders: the tree as flax bytes, the metadata as JSON, the pointer last, older steps removed
    ck = Checkpointer.steps(tmp_path / "run", "sac.msgpack", "trainer.json")
    assert ck.load(tree) is None
    for step in (10, 20):
        ck.save(tree, {"step": step}, step=step, extra={"x.txt": lambda p: p.write_text("x")})
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["ckpt-20", "latest"]
    # flax bytes of the key-sorted tree (what a jitted update returns); before, of the tree as given
    saved = tmp_path / "run" / "ckpt-20" / "sac.msgpack"
    assert saved.read_bytes() == flax.serialization.to_bytes({k: tree[k] for k in sorted(tree)})
    meta_file = tmp_path / "run" / "ckpt-20" / "trainer.json"
    assert json.loads(meta_file.read_text()) == {"step": 20, "version": 1}
    back = ck.load(tree)
    assert back.meta == {"step": 20} and back.path == tmp_path / "run" / "ckpt-20"
    saved.write_bytes(flax.serialization.to_bytes(tree))  # the older writer's key order loads alike
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(np.array_equal, ck.load(tree).tree, tree))


def test_an_unknown_layout_is_refused_with_one_message_and_advice(tmp_path):
    tree = {"w": np.zeros(3)}
    f = Checkpointer.file(tmp_path / "c.msgpack", "log")
    cases = {"garbage": b"\x00not msgpack at all\xff",
             "no metadata": flax.serialization.msgpack_serialize({"w": np.zeros(3)}),
             "other arrays": _old_single_file({"v": np.zeros(3)}, "log", {}),
             "newer": _old_single_file(tree, "log", {"version": VERSION + 1})}
    for name, data in cases.items():
        (tmp_path / "c.msgpack").write_bytes(data)
        with pytest.raises(ConfigError, match=REFUSAL):
            f.load(tree)
    with pytest.raises(ConfigError, match="newer ombrl"):
        f.load(tree)
    (tmp_path / "c.msgpack").write_bytes(_old_single_file(tree, "log", {"curve": []}))
    with pytest.raises(ConfigError, match=REFUSAL):  # metadata the caller cannot read
        f.load(tree, parse=lambda m: m["updates"])
    steps = Checkpointer.steps(tmp_path / "run", "sac.msgpack", "trainer.json")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "latest").write_text("30")  # pointing at a folder that is not there
    with pytest.raises(ConfigError, match=REFUSAL):
        steps.load(tree)
    # the model trainer refuses its train_state.msgpack with the same message
    train, val = split_episodes(synthetic(n=600, seed=1), 0.25)
    (tmp_path / "model").mkdir()
    (tmp_path / "model" / "train_state.msgpack").write_bytes(cases["garbage"])
    with pytest.raises(ConfigError, match=REFUSAL):
        fit(ModelConfig(kind="dmdn", hidden=8, n_layers=1), train, val, TrainConfig(max_epochs=1),
            tmp_path / "model", progress=False)


def test_old_model_train_state_resumes_to_the_uninterrupted_model(tmp_path):
    train, val = split_episodes(synthetic(n=1200, seed=3), 0.25)
    cfg = ModelConfig(kind="darmdn", hidden=16, n_layers=1, lr=3e-3)
    # recipes whose schedule does not depend on max_epochs, so the 2-epoch run is the 4-epoch run stopped
    for recipe in ({"lr_schedule": "constant", "ema": 0.0},
                   {"lr_schedule": "plateau", "plateau_patience": 1, "ema": 0.99}):
        run = tmp_path / f"run{recipe['lr_schedule']}"

        def tc(e):
            return TrainConfig(max_epochs=e, patience=100, batch_size=128, **recipe)

        fit(cfg, train, val, tc(2), run, progress=False)  # "interrupted" after 2 epochs
        meta = _as_old_layout(run / "train_state.msgpack", "meta")
        assert list(meta) == ["epoch", "best_val", "best_epoch", "history"] and meta["epoch"] == 2
        resumed, hist = fit(cfg, train, val, tc(4), run, progress=False)
        straight, hist2 = fit(cfg, train, val, tc(4), progress=False)
        assert hist == hist2
        assert np.array_equal(resumed.predict(val.obs, val.actions, val.next_obs, val.rewards).means,
                              straight.predict(val.obs, val.actions, val.next_obs, val.rewards).means)


@pytest.mark.slow  # over 20 s on 2 cores; `pytest -m 'not slow'` skips it
def test_old_mopo_checkpoint_resumes_to_the_uninterrupted_result(tmp_path):
    spec = get_env_spec("hopper")
    model, _ = random_walk_model(0.02, obs_dim=11, action_dim=3)
    data = tiny_data()
    small = SACConfig(hidden=16, batch_size=32)

    def cfg(n):
        return MOPOConfig(horizon=3, rollout_batch=64, rollout_every=20, n_updates=n, eval_every=20,
                          eval_episodes=1, model_eval_starts=4, checkpoint_every=40)

    straight = train_mopo(model, data, spec, tmp_path / "a", cfg(80), small, progress=False)
    train_mopo(model, data, spec, tmp_path / "b", cfg(40), small, progress=False)  # "killed" after 40
    meta = _as_old_layout(tmp_path / "b" / "checkpoint.msgpack", "log")
    assert list(meta) == ["curve", "rounds", "best", "updates"] and meta["updates"] == 40
    resumed = train_mopo(model, data, spec, tmp_path / "b", cfg(80), small, progress=False)
    assert resumed == straight
    for name in ("best_actor.msgpack", "best_actor.json", "last_actor.msgpack", "last_actor.json",
                 "results.json", "curve.jsonl", "rounds.jsonl"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    assert AgentResult.read(tmp_path / "b") == resumed


def test_old_behavior_checkpoint_resumes_to_the_uninterrupted_run(tmp_path):
    spec = get_env_spec("hopper")
    kw = dict(learning_starts=100, buffer_size=500, eval_every=150, eval_episodes=1, seed=1)
    small = SACConfig(hidden=16, batch_size=32)
    straight = train_online(spec, tmp_path / "a", OnlineConfig(total_steps=300, checkpoint_every=150, **kw),
                            small, progress=False)
    train_online(spec, tmp_path / "b", OnlineConfig(total_steps=150, checkpoint_every=150, **kw), small,
                 progress=False)  # "killed" at 150
    meta_path = tmp_path / "b" / "ckpt-150" / "trainer.json"
    meta = json.loads(meta_path.read_text())
    assert meta.pop("version") == VERSION
    assert list(meta) == ["step", "env", "key", "rng", "curve", "episodes"]
    meta_path.write_bytes(json.dumps(meta).encode())  # as the old _save_checkpoint wrote it
    resumed = train_online(spec, tmp_path / "b", OnlineConfig(total_steps=300, checkpoint_every=150, **kw),
                           small, progress=False)
    assert resumed == straight and resumed.steps == 300 and [c.step for c in resumed.curve] == [150, 300]
    for name in ("actor.msgpack", "curve.json", "policies/actor-300.msgpack", "ckpt-300/sac.msgpack"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


def test_eval_points_and_results_serialize_as_before():
    line = {"updates": 500, "return_mean": 12.5, "return_std": 1.0, "normalized": 1.25, "length": 20.0,
            "model_return": 30.0, "model_penalized_return": 28.0, "model_length": 21.0, "q_data": 5.0,
            "model_value_data": 4.5, "best_normalized": 1.5}
    p = EvalPoint.from_json(line)
    assert json.dumps(p.to_json()) == json.dumps(line)  # same keys in the same order
    short = {"updates": 0, "return_mean": 1.0, "return_std": 0.0, "normalized": 0.1, "length": 9.0}
    assert EvalPoint.from_json(short).to_json() == short and EvalPoint.from_json(short).model_return is None
    with pytest.raises(ValueError, match="unknown"):
        EvalPoint.from_json({**short, "surprise": 1})
    res = AgentResult(EvalPoint.from_json(short), p, 500, (p,), ({"updates": 500, "q_mean": 1.0},))
    assert list(res.to_json()) == ["best", "last", "updates"] and res.to_json()["last"] == line
    from ombrl.experiments.sweep import AgentTrialResult

    trial = AgentTrialResult(best_agent_score=1.25, last_agent_score=0.1, best_updates=500, updates=900)
    assert json.dumps(trial.to_json()) == json.dumps({"best": 1.25, "last": 0.1, "best_updates": 500,
                                                      "updates": 900})  # trial.json as before
    assert AgentTrialResult.from_json(trial.to_json()) == trial


def test_run_log_writes_its_files_and_closes_its_events_on_error(tmp_path):
    streams = {"curve": Stream(RunFile("curve.jsonl", "evaluations"), "updates", "eval"), "notes": Stream()}
    with pytest.raises(RuntimeError):
        with RunLog(tmp_path, streams, tensorboard=True, document=RunFile("all.json", "every stream")) as log:
            log.restore(curve=[{"updates": 1, "x": 1.0}])
            log.append("curve", {"updates": 2, "x": 2.0})
            log.append("notes", {"text": "hi"})
            log.write()
            raise RuntimeError("the loop failed")
    assert [json.loads(s) for s in (tmp_path / "curve.jsonl").read_text().splitlines()] == [
        {"updates": 1, "x": 1.0}, {"updates": 2, "x": 2.0}]
    assert json.loads((tmp_path / "all.json").read_text())["notes"] == [{"text": "hi"}]
    assert read_scalars(tmp_path) == {"eval/x": [(2, 2.0)]}  # flushed although the block raised; restored
    # records were logged by the run that made them


def test_a_saved_tree_has_the_same_bytes_whatever_order_its_dicts_were_built_in(tmp_path):
    from ombrl.checkpoint import tree_bytes

    w = {"kernel": np.ones((2, 3), np.float32), "bias": np.zeros(3, np.float32)}
    init_order = {"params": {"Dense_1": dict(w), "Dense_0": {k: w[k] for k in ("kernel", "bias")}}}
    jit_order = jax.jit(lambda t: t)(init_order)  # a jitted update returns every dict key-sorted
    assert list(init_order["params"]) != list(jit_order["params"])
    assert tree_bytes(init_order) == tree_bytes(jit_order) == flax.serialization.to_bytes(jit_order)
    restored = flax.serialization.from_bytes(init_order, tree_bytes(init_order))
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(np.array_equal, restored, init_order))
