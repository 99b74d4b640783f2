"""The buffer-free MOPO checkpoint: a run resumed from it on a "fresh machine" (no full checkpoint) trains
exactly as the uninterrupted run does; a replay that does not rebuild the buffer exactly goes on and is
recorded; a checkpoint of another buffer size is refused."""

from __future__ import annotations

import json

import flax.serialization
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import random_walk_model, tiny_data
from ombrl.agents.sac import Batch, SACConfig
from ombrl.envs import get_env_spec
from ombrl.errors import ConfigError
from ombrl.experiments.archive import archive_inflight, restore_inflight
from ombrl.mopo import portable
from ombrl.mopo.rollout import ModelBuffer
from ombrl.mopo.train import MOPOConfig, train_mopo
from ombrl.runs import CHECKPOINT, PORTABLE, REPLAYS, TrainingCompute

SMALL = SACConfig(hidden=16, batch_size=32)


def _cfg(n: int, max_buffer: int, retain_rounds: int = 5) -> MOPOConfig:
    # z near hopper's limit in tiny_data's states: rollouts end early, so rounds write unequal row counts
    return MOPOConfig(horizon=4, rollout_batch=64, rollout_every=20, n_updates=n, eval_every=40,
                      eval_episodes=1, model_eval_starts=4, checkpoint_every=40, max_buffer=max_buffer,
                      retain_rounds=retain_rounds)


def _fresh_machine(run) -> None:
    CHECKPOINT.path(run).unlink()  # what a commit keeps of a run in flight: the portable checkpoint


# a buffer wrapped many times over (the window is the last rounds); one smaller than a round's rollouts (a
# round overwrites it whole: the window is one round); one never full (all rounds)
@pytest.mark.parametrize("max_buffer,retain", [(300, 5), (100, 5), (0, 10)])
def test_a_run_resumed_from_its_portable_checkpoint_is_the_uninterrupted_run(tmp_path, max_buffer, retain):
    spec = get_env_spec("hopper")
    model, _ = random_walk_model(0.05, obs_dim=11, action_dim=3)
    data = tiny_data()
    train_mopo(model, data, spec, tmp_path / "a", _cfg(160, max_buffer, retain), SMALL, progress=False)
    # "b" stops at 80 on one machine; its in-flight copy is committed and restored on a fresh one
    train_mopo(model, data, spec, tmp_path / "runs" / "b", _cfg(80, max_buffer, retain), SMALL,
               progress=False)
    archive_inflight(tmp_path / "runs", tmp_path / "arch")
    assert restore_inflight(tmp_path / "arch", tmp_path / "fresh") == [tmp_path / "fresh" / "b"]
    assert not CHECKPOINT.path(tmp_path / "fresh" / "b").exists()
    res = train_mopo(model, data, spec, tmp_path / "fresh" / "b", _cfg(160, max_buffer, retain), SMALL,
                     progress=False)
    assert res.updates == 160
    for f in ("last_actor.msgpack", "best_actor.msgpack", "curve.jsonl", "rounds.jsonl", "portable.msgpack"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "fresh" / "b" / f).read_bytes(), f
    # its compute record went with it: both machines' stretches, 0 to 160
    moved = TrainingCompute.read(tmp_path / "fresh" / "b")
    assert (moved.first, moved.updates, moved.starts) == (0, 160, 2)
    rows = flax.serialization.msgpack_restore((tmp_path / "a" / "portable.msgpack").read_bytes())
    n_window = rows["keys"].shape[0]
    assert n_window == {300: n_window if 1 < n_window < 8 else -1, 100: 1, 0: 8}[max_buffer]


def test_a_run_resumed_from_its_full_checkpoint_writes_portable_ones_at_once(tmp_path):
    # a buffer never full: without the window saved at 40, the rounds after a resume could never cover it
    spec = get_env_spec("hopper")
    model, _ = random_walk_model(0.05, obs_dim=11, action_dim=3)
    data = tiny_data()
    train_mopo(model, data, spec, tmp_path / "a", _cfg(80, 0, 10), SMALL, progress=False)
    train_mopo(model, data, spec, tmp_path / "b", _cfg(40, 0, 10), SMALL, progress=False)
    train_mopo(model, data, spec, tmp_path / "b", _cfg(80, 0, 10), SMALL, progress=False)  # the full one
    assert (tmp_path / "a" / "portable.msgpack").read_bytes() == (tmp_path / "b" / "portable.msgpack"
                                                                   ).read_bytes()


def test_the_window_keeps_the_rounds_that_cover_the_buffer():
    cap = 10
    w = portable.Window(cap)
    buf = ModelBuffer.empty(cap, 1, 1)
    assert not w.complete
    written = []
    for n in (4, 7, 3, 10, 12, 2):  # valid rows per round; 12 > cap writes the newest 10 only
        before = w.before({"w": jnp.zeros(1)}, jnp.zeros(2, jnp.uint32), buf)
        buf = buf.insert(Batch(*ModelBuffer.empty(n, 1, 1)[:5]), jnp.ones(n, bool))
        w.add(before, buf)
        written.append(min(n, cap))
        assert w.complete
        rows = [r.rows for r in w.rounds]
        assert rows == written[-len(rows):]
        assert sum(rows) >= cap or w.rounds[0].size == 0  # it covers every slot...
        assert len(rows) == 1 or sum(rows[1:]) < cap  # ...and no round can be dropped
    assert [r.rows for r in w.rounds] == [10, 2]


def _trained(tmp_path):
    spec = get_env_spec("hopper")
    model, _ = random_walk_model(0.05, obs_dim=11, action_dim=3)
    train_mopo(model, tiny_data(), spec, tmp_path, _cfg(40, 300), SMALL, progress=False)
    _fresh_machine(tmp_path)
    return model, spec


def test_an_inexact_replay_goes_on_and_is_recorded(tmp_path, caplog):
    model, spec = _trained(tmp_path)
    path = PORTABLE.path(tmp_path)
    raw = flax.serialization.msgpack_restore(path.read_bytes())
    # as if another CPU had rounded the saved rollouts differently
    raw["sample"] = raw["sample"] + 0.25
    log = json.loads(raw["log"])
    log["buffer"]["sha256"] = "0" * 64
    raw["log"] = json.dumps(log)
    path.write_bytes(flax.serialization.msgpack_serialize(raw))
    with caplog.at_level("WARNING"):
        train_mopo(model, tiny_data(), spec, tmp_path, _cfg(80, 300), SMALL, progress=False)
    assert "not back bit for bit" in caplog.text
    (line,) = [json.loads(x) for x in REPLAYS.path(tmp_path).read_text().splitlines()]
    assert line["updates"] == 40 and not line["exact"] and line["same_write_position"]
    assert line["sample_max_abs_diff"] == pytest.approx(0.25, rel=1e-5) and line["rounds"] >= 2


def test_an_exact_replay_is_recorded(tmp_path):
    model, spec = _trained(tmp_path)
    train_mopo(model, tiny_data(), spec, tmp_path, _cfg(80, 300), SMALL, progress=False)
    (line,) = [json.loads(x) for x in REPLAYS.path(tmp_path).read_text().splitlines()]
    assert line["exact"] and line["sample_max_abs_diff"] == 0.0 and line["updates"] == 40


def test_a_portable_checkpoint_of_another_buffer_size_is_refused(tmp_path):
    model, spec = _trained(tmp_path)
    with pytest.raises(ConfigError, match="300 transitions, this run's 400"):
        # max_buffer is in the run's identity: only a run folder edited by hand gets here
        portable.load(PORTABLE.path(tmp_path), *_templates(400), replay=None, parse=dict)


def _templates(cap: int):
    import jax

    from ombrl.agents.sac import SAC

    sac = SAC(11, 3, SMALL)
    return sac.init(jax.random.PRNGKey(0)), jax.random.PRNGKey(0), ModelBuffer.empty(cap, 11, 3)


def test_the_buffer_digest_sees_every_row_and_the_write_position():
    buf = ModelBuffer.empty(4, 2, 1)
    d = portable.buffer_digest(buf)
    assert portable.buffer_digest(buf._replace(ptr=jnp.ones((), jnp.int32))) != d
    assert portable.buffer_digest(buf._replace(rewards=buf.rewards.at[3].set(1e-30))) != d
    assert portable.buffer_digest(ModelBuffer(*(np.asarray(a) for a in buf))) == d
