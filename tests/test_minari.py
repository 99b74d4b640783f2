"""Minari by id and as output, through the real `minari` package: ombrl writes what minari.load_dataset
opens (every episode read back), with the env spec and reference scores that get_normalized_score needs,
and reads a dataset by its id wherever a dataset is accepted."""

from __future__ import annotations

import numpy as np
import pytest

from ombrl.cli import main
from ombrl.data import load_dataset, read_d4rl
from ombrl.envs import get_env_spec
from ombrl.errors import DatasetError

minari = pytest.importorskip("minari")
DATASET_ID = "ombrl/hopper/random-v0"


@pytest.fixture()
def written(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    monkeypatch.setenv("OMBRL_DATA", str(tmp_path / "cache"))
    main(["data", "make", "hopper-random", "--steps", "400", "--format", "minari", "--no-progress"])
    d4rl = read_d4rl(tmp_path / "cache" / "hopper-random-n400-s0.hdf5")
    return d4rl


def test_minari_round_trip_through_the_real_package(written):
    ds = minari.load_dataset(DATASET_ID)
    assert ds.total_steps == len(written) and ds.total_episodes == len(np.unique(written.episode_ids))
    starts = np.r_[0, np.flatnonzero(np.diff(written.episode_ids)) + 1]
    for ep, a in zip(ds.iterate_episodes(), starts):
        b = a + len(ep.actions)
        assert np.allclose(ep.observations[:-1], written.obs[a:b]) and np.allclose(ep.observations[1:],
                                                                                   written.next_obs[a:b])
        assert np.allclose(ep.actions, written.actions[a:b]) and np.allclose(ep.rewards, written.rewards[a:b])
        assert np.array_equal(ep.terminations, written.terminals[a:b])
        assert ep.terminations[-1] or ep.truncations[-1]
    spec = get_env_spec("hopper")
    assert ds.spec.env_spec.id == spec.gym_id
    score = minari.get_normalized_score(ds, np.array([1000.0]))[0]
    assert score == pytest.approx(spec.normalized_score(1000.0) / 100.0)


@pytest.mark.parametrize("name", [DATASET_ID, "minari:" + DATASET_ID])
def test_a_minari_id_is_a_dataset_everywhere(written, name):
    t, spec = load_dataset(name)
    assert spec.name == "hopper" and t.meta["dataset_id"] == DATASET_ID
    assert np.allclose(t.obs, written.obs) and np.array_equal(t.terminals, written.terminals)
    assert spec.ref_max_score == get_env_spec("hopper").ref_max_score  # from the dataset's metadata


def test_missing_id_says_where_it_looked_and_existing_one_is_kept(written, tmp_path):
    with pytest.raises(DatasetError, match=str(tmp_path / "minari" / "mujoco" / "hopper" / "nope-v0")):
        load_dataset("mujoco/hopper/nope-v0")
    with pytest.raises(SystemExit):  # the CLI refuses to replace it without --overwrite
        main(["data", "make", "hopper-random", "--steps", "400", "--format", "minari", "--no-progress"])
    main(["data", "make", "hopper-random", "--steps", "400", "--format", "minari", "--overwrite",
          "--no-progress"])
    assert minari.load_dataset(DATASET_ID).total_steps == 400
