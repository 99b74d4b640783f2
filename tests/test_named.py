"""Named D4RL-protocol datasets: determinism, cache checksums, policy rollouts, medium-expert."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from ombrl.agents.io import save_actor
from ombrl.agents.sac import SAC
from ombrl.behavior import named
from ombrl.data import load_dataset, read_d4rl, validate
from ombrl.envs import get_env_spec
from ombrl.errors import ConfigError, DatasetError
from ombrl.evaluation import evaluate_policy


def test_same_seed_gives_byte_identical_file(tmp_path):
    a = named.write_with_checksum(tmp_path / "a.hdf5", named.make_named("hopper-random", 400, 3, 4, False))
    b = named.write_with_checksum(tmp_path / "b.hdf5", named.make_named("hopper-random", 400, 3, 4, False))
    c = named.write_with_checksum(tmp_path / "c.hdf5", named.make_named("hopper-random", 400, 4, 4, False))
    assert a.read_bytes() == b.read_bytes() and a.read_bytes() != c.read_bytes()
    t, spec = load_dataset(a)
    validate(t, spec)


def test_random_is_a_randomly_initialized_sac_actor():
    t = named.make_named("hopper-random", 300, 0, 2, False)
    spec = get_env_spec("hopper")
    sac = SAC(spec.obs_dim, spec.action_dim)
    actor = sac.init(jax.random.PRNGKey(0)).actor
    mean, log_std = sac.actor_net.apply(actor, t.obs)
    # actions are tanh of draws from the fresh actor's Gaussian: un-squashed, they standardize to N(0, 1)
    z = (np.arctanh(np.clip(t.actions, -1 + 1e-6, 1 - 1e-6)) - np.asarray(mean)) / np.exp(np.asarray(log_std))
    assert np.abs(t.actions).max() <= 1.0
    assert np.abs(z.mean()) < 0.1 and 0.85 < z.std() < 1.15


def test_the_cache_keeps_datasets_of_other_env_counts_apart(tmp_path):
    two = named.cached_dataset("hopper-random", 300, 0, tmp_path, 2, False)
    three = named.cached_dataset("hopper-random", 300, 0, tmp_path, 3, False)
    assert two.name == "hopper-random-n300-s0-e2.hdf5" and three.name == "hopper-random-n300-s0-e3.hdf5"
    assert not np.array_equal(read_d4rl(two).obs, read_d4rl(three).obs)  # other envs, other episodes
    assert named.cache_file_name("hopper-medium", 10, 1) == "hopper-medium-n10-s1.hdf5"  # the default: 8
    assert named.cache_file_name("hopper-medium-replay", 10, 1, 3) == "hopper-medium-replay-n10-s1.hdf5"


def test_corrupt_cache_is_detected_and_regenerated(tmp_path):
    path = named.cached_dataset("hopper-random", 300, 0, tmp_path, 2, False)
    good = path.read_bytes()
    assert named.verify_checksum(path) is True
    path.write_bytes(good[: len(good) // 2])  # truncated download / interrupted copy
    assert named.verify_checksum(path) is False
    again = named.cached_dataset("hopper-random", 300, 0, tmp_path, 2, False)
    assert again == path and path.read_bytes() == good


def test_policy_levels_roll_out_the_shipped_policy(tmp_path, monkeypatch):
    spec = get_env_spec("hopper")
    sac = SAC(spec.obs_dim, spec.action_dim)
    for i, level in enumerate(("medium", "expert")):
        (tmp_path / "hopper").mkdir(exist_ok=True)
        save_actor(tmp_path / "hopper" / f"{level}.msgpack", sac, sac.init(jax.random.PRNGKey(10 + i)).actor)
    monkeypatch.setattr(named, "POLICY_DIR", tmp_path)
    t = named.make_named("hopper-medium", 600, 0, 3, False)
    # the dataset's episodes are the policy's episodes: evaluate_policy with the same seeds replays them
    policy = named.behavior_policy(spec, "medium", 0)
    rets = evaluate_policy(spec, policy, n_episodes=3, seed=0, n_envs=3)
    data_rets = t.episode_returns()
    for r in rets:
        assert np.min(np.abs(data_rets - r)) < 1e-3
    me = named.make_named("hopper-medium-expert", 600, 0, 3, False)
    assert len(me) == 600 and np.array_equal(me.obs[:300], named.make_named("hopper-medium", 300, 0, 3,
                                                                            False).obs)
    assert np.array_equal(me.obs[300:], named.make_named("hopper-expert", 300, 0, 3, False).obs)
    # the cache builds medium-expert from its cached medium and expert files, byte for byte the same file
    cached = named.cached_dataset("hopper-medium-expert", 600, 0, tmp_path / "cache", 3, False)
    assert {p.name for p in (tmp_path / "cache").glob("*.hdf5")} == {  # 3 envs, not the default 8: -e3
        "hopper-medium-n300-s0-e3.hdf5", "hopper-expert-n300-s0-e3.hdf5",
        "hopper-medium-expert-n600-s0-e3.hdf5"}
    direct = named.write_with_checksum(tmp_path / "me.hdf5", me)
    assert cached.read_bytes() == direct.read_bytes()


def test_missing_levels_explain_themselves(tmp_path, monkeypatch):
    monkeypatch.setattr(named, "POLICY_DIR", tmp_path)
    with pytest.raises(DatasetError, match="expert behavior policy for hopper is not shipped"):
        named.make_named("hopper-expert", 10)
    with pytest.raises(DatasetError, match="replay buffer"):
        named.make_named("hopper-medium-replay", 10)


def test_a_negative_dataset_seed_is_refused_before_any_generation(monkeypatch):
    def fail(*args, **kwargs):
        raise AssertionError("generated before checking the seed")

    monkeypatch.setattr(named, "generate", fail)
    with pytest.raises(ConfigError, match=r"dataset seed must be >= 0 \(got -1\)") as e:
        named.make_named("hopper-random", 100, -1)
    assert "non-negative" in e.value.hint


def test_select_policies_by_the_d4rl_band():
    from ombrl.behavior.select import select_policies

    curve = [{"step": s, "return_mean": r} for s, r in ((10, 5.0), (20, 900.0), (30, 1250.0), (40, 3000.0),
                                                         (50, 1100.0), (60, 2900.0))]
    chosen = select_policies(curve)
    assert chosen["expert"]["step"] == 40
    assert chosen["medium"]["step"] == 30  # the first return within [1000, 1500]
    with pytest.raises(DatasetError, match="no evaluated policy has a return between"):
        select_policies([{"step": 1, "return_mean": 10.0}, {"step": 2, "return_mean": 1000.0}])


def test_ship_policies_cli(tmp_path, capsys):
    import json
    from dataclasses import replace

    from ombrl.agents.sac import SACConfig
    from ombrl.behavior.online import OnlineConfig, train_online
    from ombrl.cli import main

    run = tmp_path / "run"
    online = OnlineConfig(total_steps=300, learning_starts=100, eval_every=100, eval_episodes=1,
                          checkpoint_every=0, buffer_size=300)
    seen = []
    train_online(get_env_spec("hopper"), run, online, SACConfig(hidden=16, batch_size=32), progress=False,
                 on_eval=seen.append)
    curve = json.loads((run / "curve.json").read_text())
    assert seen == curve["curve"] and [c["step"] for c in seen] == [100, 200, 300]  # the hook saw each point
    # the CLI writes the same evaluations as TensorBoard scalars
    from ombrl.tblog import read_scalars

    main(["data", "train-behavior", "--total-steps", "200", "--learning-starts", "100", "--eval-every", "100",
          "--eval-episodes", "1", "--checkpoint-every", "0", "--buffer-size", "200", "--hidden", "16",
          "--batch-size", "32", "--out", str(tmp_path / "cli"), "--no-progress"])
    assert [s for s, _ in read_scalars(tmp_path / "cli")["eval/return_mean"]] == [100, 200]
    from ombrl.errors import ConfigError

    with pytest.raises(ConfigError, match=r"sac.hidden: 16 -> 32"):  # a folder holds one behavior run
        train_online(get_env_spec("hopper"), run, online, SACConfig(hidden=32, batch_size=32), progress=False)
    curve["curve"] = [dict(c, return_mean=r) for c, r in zip(curve["curve"], (400.0, 1000.0, 60.0))]
    (run / "curve.json").write_text(json.dumps(curve))  # make the band non-empty whatever the tiny run did
    main(["data", "ship-policies", str(run), "--dest", str(tmp_path / "ship")])
    assert json.loads((tmp_path / "ship" / "expert.json").read_text())["step"] == 200
    assert json.loads((tmp_path / "ship" / "medium.json").read_text())["step"] == 100
    assert (tmp_path / "ship" / "curve.json").exists() and (tmp_path / "ship" / "curve.png").exists()
    # medium-replay: the first 100 transitions the run collected, episodes split as the run logged them
    from ombrl.data.packed import read_packed

    replay = read_packed(tmp_path / "ship" / "medium-replay.h5")
    with np.load(run / "ckpt-300" / "buffer.npz") as z:
        assert np.array_equal(replay.obs, z["obs"][:100]) and np.array_equal(replay.next_obs,
                                                                             z["next_obs"][:100])
        assert np.array_equal(replay.terminals, z["dones"][:100] > 0)
    ends = [e["step"] for e in curve["episodes"] if e["step"] <= 100]
    assert replay.n_episodes == len(ends) + (ends[-1] != 100 if ends else 1)
    assert replay.timeouts[-1] or replay.terminals[-1]
    validate(replay, get_env_spec("hopper"))
    # --replay-only: a rerun of the run (its buffer gone) writes the same buffer beside the shipped policies
    (tmp_path / "ship" / "medium-replay.h5").unlink()
    rerun = tmp_path / "rerun"
    train_online(get_env_spec("hopper"), rerun, online, SACConfig(hidden=16, batch_size=32), progress=False)
    main(["data", "ship-policies", str(rerun), "--dest", str(tmp_path / "ship"), "--replay-only"])
    again = read_packed(tmp_path / "ship" / "medium-replay.h5")
    assert all(np.array_equal(getattr(again, k), getattr(replay, k)) for k in ("obs", "actions", "next_obs"))
    # a run that is not a rerun (another seed) is refused: its buffer did not train the shipped policy
    other = tmp_path / "other"
    train_online(get_env_spec("hopper"), other, replace(online, seed=1), SACConfig(hidden=16, batch_size=32),
                 progress=False)
    for run_, dest, says in ((other, "ship", "differs from the shipped medium policy"),
                             (rerun, "empty", "has no medium policy")):
        capsys.readouterr()
        with pytest.raises(SystemExit) as exited:
            main(["data", "ship-policies", str(run_), "--dest", str(tmp_path / dest), "--replay-only"])
        assert exited.value.code == 2 and says in capsys.readouterr().err
    assert not (tmp_path / "empty").exists()


def test_packed_round_trip_is_exact(tmp_path):
    from ombrl.data.packed import read_packed, write_packed

    t = named.make_named("hopper-random", 500, 1, 3, False)
    back = read_packed(write_packed(tmp_path / "p.h5", t))
    for k in ("obs", "actions", "rewards", "next_obs", "terminals", "timeouts", "episode_ids"):
        assert np.array_equal(getattr(back, k), getattr(t, k)), k
    shuffled = t.select(np.r_[1, 0, 2:500])  # two steps of one episode swapped
    with pytest.raises(DatasetError, match="contiguous episodes"):
        write_packed(tmp_path / "q.h5", shuffled)


def test_a_buffer_too_large_for_one_file_is_packed_in_parts_and_read_back_whole(tmp_path):
    from ombrl.data.packed import packed_exists, part_paths, read_packed_parts, write_packed_parts

    t = named.make_named("hopper-random", 3000, 1, 3, False)
    one = write_packed_parts(tmp_path / "b.h5", t)
    assert one == [tmp_path / "b.h5"]
    limit = one[0].stat().st_size // 2  # too large for one file: parts of whole episodes, each under it
    parts = write_packed_parts(tmp_path / "b.h5", t, max_bytes=limit)
    assert len(parts) >= 2 and parts == part_paths(tmp_path / "b.h5", len(parts))
    assert all(p.stat().st_size <= limit for p in parts) and not (tmp_path / "b.h5").exists()
    back = read_packed_parts(tmp_path / "b.h5")
    for k in ("obs", "actions", "rewards", "next_obs", "terminals", "timeouts", "episode_ids"):
        assert np.array_equal(getattr(back, k), getattr(t, k)), k
    parts[-1].unlink()  # a part lost: refused, not a shorter buffer
    with pytest.raises(DatasetError, match="parts, but the folder holds"):
        read_packed_parts(tmp_path / "b.h5")
    assert packed_exists(tmp_path / "b.h5") and not packed_exists(tmp_path / "c.h5")
    assert write_packed_parts(tmp_path / "b.h5", t) == [tmp_path / "b.h5"]  # rewritten whole: parts go
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.h5"]


def test_medium_replay_reads_the_shipped_buffer(tmp_path, monkeypatch):
    from ombrl.data.packed import write_packed

    t = named.make_named("hopper-random", 400, 2, 2, False)
    (tmp_path / "hopper").mkdir()
    write_packed(tmp_path / "hopper" / "medium-replay.h5", t)
    monkeypatch.setattr(named, "POLICY_DIR", tmp_path)
    full = named.make_named("hopper-medium-replay")
    assert np.array_equal(full.obs, t.obs) and full.meta["dataset"] == "hopper-medium-replay"
    cut = named.make_named("hopper-medium-replay", 150)
    assert len(cut) == 150 and (cut.timeouts[-1] or cut.terminals[-1])
    validate(cut, get_env_spec("hopper"))
    with pytest.raises(ConfigError, match="fewer than --steps 401"):
        named.make_named("hopper-medium-replay", 401)
    path = named.cached_dataset("hopper-medium-replay", None, 0, tmp_path / "cache", progress=False)
    assert path.name == "hopper-medium-replay-n400-s0.hdf5"


@pytest.mark.parametrize("env", ["hopper", "walker2d", "halfcheetah"])
def test_shipped_artifacts_are_consistent(env):
    """The committed policies and medium-replay buffer of each env agree with the run that produced them."""
    import json

    from ombrl.agents.io import load_actor
    from ombrl.data.packed import read_packed_parts

    ship = named.POLICY_DIR / env
    expert, medium = (json.loads((ship / f"{lv}.json").read_text()) for lv in ("expert", "medium"))
    run = json.loads((ship / "curve.json").read_text())
    best = max(c["return_mean"] for c in run["curve"])
    assert expert["return_mean"] == best
    assert best / 3 <= medium["return_mean"] <= best / 2
    spec = get_env_spec(env)
    for lv in ("expert", "medium"):
        sac, _, _ = load_actor(ship / f"{lv}.msgpack")
        assert (sac.obs_dim, sac.action_dim) == (spec.obs_dim, spec.action_dim)
    assert (ship / "curve.png").stat().st_size > 0
    replay = read_packed_parts(ship / "medium-replay.h5")  # one file, or parts (walker2d: 320K transitions)
    assert all(p.stat().st_size < 19 * 2**20 for p in ship.glob("medium-replay*.h5"))  # the file-size rule
    assert len(named.make_named(f"{env}-medium-replay")) == len(replay)  # what `ombrl data make` writes
    validate(replay, spec)
    assert len(replay) == medium["step"]
    # each finished episode of the buffer has the return the run logged for it
    logged = [e["return"] for e in run["episodes"] if e["step"] <= len(replay)]
    assert len(logged) > 0
    assert np.allclose(replay.episode_returns()[: len(logged)], logged, rtol=1e-5, atol=1e-3)
