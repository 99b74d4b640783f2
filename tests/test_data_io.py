"""D4RL v0/v2 and Minari readers on files written in the real layouts; errors for bad files."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from conftest import make_episodes, write_d4rl_v0, write_d4rl_v2, write_minari
from ombrl.data import Transitions, load_dataset, read_d4rl, read_minari, validate, write_d4rl
from ombrl.envs import get_env_spec
from ombrl.errors import DatasetError


def _check_pairs(t: Transitions):
    """obs[:, 0] = 1000 * episode + t: every transition pairs step t with t+1 of the same episode."""
    assert np.array_equal(t.next_obs[:, 0], t.obs[:, 0] + 1)
    assert np.array_equal(np.floor(t.obs[:, 0] / 1000), np.floor(t.next_obs[:, 0] / 1000))


def test_v2_reads_all_transitions_and_episode_boundaries(tmp_path, episodes):
    t = read_d4rl(write_d4rl_v2(tmp_path / "v2.hdf5", episodes))
    assert len(t) == 5 + 7 + 3 + 9 and t.n_episodes == 4
    assert t.episode_lengths().tolist() == [5, 7, 3, 9]
    assert t.terminals.sum() == 2 and t.timeouts.sum() == 2
    _check_pairs(t)
    assert np.allclose(t.episode_returns(), [e["rewards"].sum() for e in episodes], atol=1e-5)
    assert t.meta["layout"] == "d4rl-v2"


def test_v0_reconstructs_next_obs_within_episodes_only(tmp_path, episodes):
    t = read_d4rl(write_d4rl_v0(tmp_path / "v0.hdf5", episodes))
    # Each episode loses its last row: its s' is not stored (the next row is another episode's start).
    assert t.episode_lengths().tolist() == [4, 6, 2, 8]
    _check_pairs(t)
    assert not t.terminals.any()
    # the row before each dropped end is now the last row of its episode, marked as cut
    assert t.timeouts.sum() == 4 and np.array_equal(np.flatnonzero(t.timeouts), np.cumsum([4, 6, 2, 8]) - 1)


def test_v0_without_timeouts_infers_time_limit(tmp_path):
    eps = make_episodes([4, 4, 2], [False, False, True])
    t = read_d4rl(write_d4rl_v0(tmp_path / "v0.hdf5", eps, with_timeouts=False), horizon=4)
    assert t.episode_lengths().tolist() == [3, 3, 1]
    _check_pairs(t)


def test_v0_with_a_timeouts_key_that_misses_cuts_infers_them(tmp_path):
    eps = make_episodes([4, 4, 2], [False, False, True])
    for e in eps:
        e["truncations"] = np.zeros_like(e["truncations"])  # the key is there, all False
    t = read_d4rl(write_d4rl_v0(tmp_path / "v0.hdf5", eps), horizon=4)
    assert t.episode_lengths().tolist() == [3, 3, 1]
    _check_pairs(t)  # no step is paired with the next episode's first observation


def test_write_read_roundtrip_is_exact(tmp_path, episodes):
    t = read_d4rl(write_d4rl_v2(tmp_path / "a.hdf5", episodes))
    back = read_d4rl(write_d4rl(tmp_path / "b.hdf5", t, attrs={"env": "hopper"}))
    for k in ("obs", "actions", "rewards", "next_obs", "terminals", "timeouts", "episode_ids"):
        assert np.array_equal(getattr(t, k), getattr(back, k)), k
    assert back.meta["env"] == "hopper"
    assert not list(tmp_path.glob(".*tmp*")), "no temporary file left behind"


def test_minari_layout(tmp_path, episodes):
    root = write_minari(tmp_path / "hopper-test-v0", episodes)
    for path in (root, root / "data", root / "data" / "main_data.hdf5"):
        t = read_minari(path)
        assert t.episode_lengths().tolist() == [5, 7, 3, 9]
        _check_pairs(t)
        assert t.terminals.sum() == 2 and t.timeouts.sum() == 2
    t2, spec = load_dataset(root)
    assert spec.name == "hopper" and len(t2) == 24


def test_minari_bad_episode_lengths(tmp_path, episodes):
    root = write_minari(tmp_path / "ds", episodes)
    with h5py.File(root / "data" / "main_data.hdf5", "a") as f:
        del f["episode_1/observations"]
        f["episode_1/observations"] = np.zeros((7, 11))  # should be T+1 = 8
    with pytest.raises(DatasetError, match="episode_1 has inconsistent lengths"):
        read_minari(root)


def test_minari_missing_dir(tmp_path):
    with pytest.raises(DatasetError, match="no Minari dataset"):
        read_minari(tmp_path)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(DatasetError, match="not found"):
        read_d4rl(tmp_path / "nope.hdf5")
    with pytest.raises(DatasetError, match="no Minari dataset"):
        load_dataset(tmp_path)


def test_not_hdf5_and_truncated(tmp_path, episodes):
    bad = tmp_path / "bad.hdf5"
    bad.write_text("hello")
    with pytest.raises(DatasetError, match="not HDF5 or is truncated"):
        read_d4rl(bad)
    good = write_d4rl_v2(tmp_path / "good.hdf5", make_episodes([400] * 5, [False] * 5))
    cut = tmp_path / "cut.hdf5"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(DatasetError, match="truncated"):
        read_d4rl(cut)


def test_missing_keys_and_mismatched_lengths(tmp_path, episodes):
    path = write_d4rl_v2(tmp_path / "x.hdf5", episodes)
    with h5py.File(path, "a") as f:
        del f["actions"]
    with pytest.raises(DatasetError, match=r"missing keys \['actions'\]"):
        read_d4rl(path)
    path = write_d4rl_v2(tmp_path / "y.hdf5", episodes)
    with h5py.File(path, "a") as f:
        del f["rewards"]
        f["rewards"] = np.zeros(3)
    with pytest.raises(DatasetError, match="different lengths"):
        read_d4rl(path)


def test_empty_dataset(tmp_path):
    with h5py.File(tmp_path / "e.hdf5", "w") as f:
        empty = (("observations", (0, 11)), ("actions", (0, 3)), ("rewards", (0,)), ("terminals", (0,)))
        for k, shape in empty:
            f[k] = np.zeros(shape)
    with pytest.raises(DatasetError, match="empty"):
        read_d4rl(tmp_path / "e.hdf5")


def test_wrong_obs_dim_for_env(tmp_path):
    eps = make_episodes([5, 5], [True, True], obs_dim=17, act_dim=6)
    path = write_d4rl_v2(tmp_path / "mystery.hdf5", eps)
    with pytest.raises(DatasetError, match="observations have 17 dims but Hopper-v5 has 11"):
        load_dataset(path, env="hopper")
    with pytest.raises(DatasetError, match="cannot tell which environment"):
        load_dataset(path)  # walker2d and halfcheetah both have 17/6
    assert load_dataset(path, env="walker2d")[1].name == "walker2d"


def test_nonfinite_rows_reported_or_dropped(tmp_path, episodes):
    t = read_d4rl(write_d4rl_v2(tmp_path / "a.hdf5", episodes))
    obs = t.obs.copy()
    obs[[2, 10], 4] = np.nan
    rewards = t.rewards.copy()
    rewards[20] = np.inf
    bad = Transitions(obs, t.actions, rewards, t.next_obs, t.terminals, t.timeouts, t.episode_ids, t.meta)
    with pytest.raises(DatasetError, match=r"3 of 24 rows contain NaN or inf \(rows 2, 10, 20\)"):
        validate(bad, get_env_spec("hopper"))
    # episodes of 5, 7, 3 and 9 steps: rows 2, 10 and 20 lie in the first, second and fourth, which go whole
    # (a row dropped alone would leave its episode's steps around it looking consecutive)
    kept = validate(bad, get_env_spec("hopper"), drop_nonfinite=True)
    assert len(kept) == 3 and kept.meta["dropped_nonfinite"] == 21
    assert kept.meta["dropped_nonfinite_episodes"] == 3
    assert np.array_equal(kept.obs, t.obs[12:15]) and np.array_equal(kept.episode_ids, t.episode_ids[12:15])
    assert np.isfinite(kept.obs).all()


def test_flags_other_than_0_and_1_are_refused(tmp_path, episodes):
    path = write_d4rl_v2(tmp_path / "a.hdf5", episodes)
    with h5py.File(path, "r+") as f:
        terminals = f["terminals"][()].astype(np.float32)
        del f["terminals"]
        f["terminals"] = terminals
    assert read_d4rl(path).terminals.sum() == int(terminals.sum())  # 0.0 / 1.0 floats read as flags
    terminals[3] = np.nan
    with h5py.File(path, "r+") as f:
        f["terminals"][...] = terminals
    with pytest.raises(DatasetError, match=r"terminals holds 1 value\(s\) other than 0 and 1 \(row 3: nan"):
        read_d4rl(path)


def test_transitions_reject_mismatched_arrays():
    with pytest.raises(DatasetError, match="mismatched lengths"):
        Transitions.from_arrays(np.zeros((3, 2)), np.zeros((2, 1)), np.zeros(3), np.zeros((3, 2)),
                                np.zeros(3), np.zeros(3), np.zeros(3))
