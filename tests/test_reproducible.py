"""Datasets that are the same bytes on every machine, and runs that never mix two datasets silently."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from conftest import make_episodes, write_d4rl_v2
from ombrl.behavior.canonical import verdict
from ombrl.behavior.exact import ExactActor, NormalStream, cos_2pi, dense, exp64, log64, tanh64
from ombrl.digest import MACHINE_PREFIX, dataset_checksum, dataset_matches, file_checksum
from ombrl.errors import DatasetError

ROOT = Path(__file__).resolve().parent.parent


def test_fixed_order_functions_match_numpy_to_the_last_bits():
    x = np.linspace(-40, 5, 20001)
    assert np.max(np.abs(exp64(x) / np.exp(x) - 1)) < 1e-15
    y = np.concatenate([np.geomspace(1e-300, 1, 5000), np.linspace(1e-3, 1, 5000)])
    assert np.max(np.abs(log64(y) - np.log(y)) / np.maximum(1, np.abs(np.log(y)))) < 1e-15
    u = np.linspace(0, 1, 20001)
    assert np.max(np.abs(cos_2pi(u) - np.cos(2 * np.pi * u))) < 1e-14
    t = np.linspace(-20, 20, 20001)
    assert np.max(np.abs(tanh64(t) - np.tanh(t))) < 1e-15


def test_dense_sums_in_a_fixed_pairwise_tree():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4, 5)).astype(np.float32)
    w = rng.normal(size=(5, 3)).astype(np.float32)
    b = rng.normal(size=3).astype(np.float32)
    p = x[:, :, None] * w[None]
    # ((p0 + p1) + (p2 + p3)) + (p4 + 0), then the bias: the tree written out by hand
    tree = ((p[:, 0] + p[:, 1]) + (p[:, 2] + p[:, 3])) + (p[:, 4] + np.float32(0))
    assert np.array_equal(dense(x, w, b), tree + b)
    assert np.allclose(dense(x, w, b), x.astype(np.float64) @ w + b, rtol=1e-5)


def test_normal_stream_is_standard_normal_and_seeded():
    z = NormalStream(3).normal((200_000,))
    assert z.dtype == np.float32 and abs(z.mean()) < 0.01 and abs(z.std() - 1) < 0.01
    assert abs(np.mean(np.abs(z) > 1.96) - 0.05) < 0.003
    assert np.array_equal(z, NormalStream(3).normal((200_000,)))
    assert not np.array_equal(z[:10], NormalStream(4).normal((10,)))


def test_the_fixed_order_actor_is_the_sac_actor():
    from ombrl.agents.io import load_actor
    from ombrl.behavior.named import POLICY_DIR

    sac, actor, _ = load_actor(POLICY_DIR / "hopper" / "medium.msgpack")
    obs = np.random.default_rng(0).normal(size=(64, 11)).astype(np.float32)
    exact = ExactActor(actor, 0)
    x = obs
    for kernel, bias in exact.layers[:-2]:
        x = np.maximum(dense(x, kernel, bias), 0)
    mean, log_std = sac.actor_net.apply(actor, obs)
    assert np.allclose(dense(x, *exact.layers[-2]), mean, atol=1e-5)
    # its samples: tanh of the Gaussian the SAC actor defines (mean and std of the pre-squash sample; the
    # std is about 0.55, so the mean's tolerance is 3.4 standard errors of 5000 draws, the std's 7)
    many = np.repeat(obs[:1], 5_000, axis=0)
    u = np.arctanh(np.clip(ExactActor(actor, 1)(many).astype(np.float64), -1 + 1e-7, 1 - 1e-7))
    assert np.allclose(u.mean(0), np.asarray(mean[0]), atol=0.03)
    assert np.allclose(u.std(0), np.exp(np.asarray(log_std[0])), rtol=0.05)


def _make(out: Path, env: dict, name: str = "hopper-medium", steps: int = 1500) -> str:
    proc = subprocess.run([sys.executable, "-m", "ombrl.cli", "data", "make", name, "--steps", str(steps),
                           "--no-progress", "--out", str(out)], cwd=ROOT, capture_output=True, text=True,
                          env={**os.environ, **env}, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return hashlib.sha256(out.read_bytes()).hexdigest()


@pytest.mark.slow  # three generations in fresh processes
def test_generation_is_byte_identical_across_instruction_set_settings(tmp_path):
    # XLA compiles for the host's instruction set and numpy dispatches its loops by CPU feature: neither
    # may reach the data. (MuJoCo's maths follow the C library's FMA variants: every x86-64 CPU with FMA.)
    base = _make(tmp_path / "default.hdf5", {})
    avx = _make(tmp_path / "avx.hdf5", {"XLA_FLAGS": "--xla_cpu_max_isa=AVX"})
    sse = _make(tmp_path / "sse.hdf5", {"XLA_FLAGS": "--xla_cpu_max_isa=SSE4_2",
                                        "NPY_DISABLE_CPU_FEATURES": "AVX512F AVX512_SKX AVX2 FMA3 F16C AVX"},
               )
    assert base == avx == sse
    with h5py.File(tmp_path / "default.hdf5") as f:
        assert f.attrs["machine_arch"] and "generator" in f.attrs


def test_the_random_level_is_the_same_bytes_under_other_xla_flags(tmp_path):
    assert (_make(tmp_path / "a.hdf5", {}, "hopper-random", 300)
            == _make(tmp_path / "b.hdf5", {"XLA_FLAGS": "--xla_cpu_max_isa=AVX"}, "hopper-random", 300))


def _toy(path: Path, attrs: dict, shift: float = 0.0) -> Path:
    write_d4rl_v2(path, make_episodes([30, 20], [True, False]))
    with h5py.File(path, "a") as f:
        f["rewards"][0] += shift
        for k, v in attrs.items():
            f.attrs[k] = v
    return path


def test_the_content_checksum_leaves_out_only_the_machine(tmp_path):
    a = _toy(tmp_path / "a.hdf5", {"env": "hopper", f"{MACHINE_PREFIX}cpu": "one"})
    b = _toy(tmp_path / "b.hdf5", {"env": "hopper", f"{MACHINE_PREFIX}cpu": "another"})
    assert file_checksum(a) != file_checksum(b)  # the files differ in the machine's attributes
    assert dataset_checksum(a) == dataset_checksum(b)  # their data do not
    assert dataset_checksum(_toy(tmp_path / "c.hdf5", {"env": "walker2d"})) != dataset_checksum(a)
    assert dataset_checksum(_toy(tmp_path / "d.hdf5", {"env": "hopper"}, shift=1.0)) != dataset_checksum(a)
    # a run that recorded a file's sha256 (before content checksums) still matches its own file
    assert dataset_matches(file_checksum(a), a) and dataset_matches(dataset_checksum(a), b)
    assert not dataset_matches(dataset_checksum(a), tmp_path / "d.hdf5")


def test_the_canonical_table_names_a_match_a_mismatch_and_what_it_cannot_compare():
    table = {"machine": {"machine_cpu": "CPU X", "machine_isa": "avx2", "machine_libc": "glibc-2.36"},
             "datasets": {"hopper-medium": {"steps": 1000, "seed": 0, "n_envs": 8, "sha256": "ab" * 32}}}
    ok = verdict("hopper-medium", 1000, 0, 8, "ab" * 32, table)
    assert ok.matches and "reproduced" in ok.message
    bad = verdict("hopper-medium", 1000, 0, 8, "cd" * 32, table)
    assert not bad.matches and bad.canonical == "ab" * 32 and "CPU X" in bad.message
    assert verdict("hopper-medium", 500, 0, 8, "ab" * 32, table).canonical is None
    assert verdict("walker2d-medium", 1000, 0, 8, "ab" * 32, table).canonical is None


def test_the_shipped_table_holds_every_named_dataset():
    from ombrl.behavior.canonical import load_table
    from ombrl.behavior.named import LEVELS, default_steps

    table = load_table()
    names = {f"{e}-{lvl}" for e in ("hopper", "walker2d", "halfcheetah") for lvl in LEVELS}
    assert set(table["datasets"]) == names
    for name, entry in table["datasets"].items():
        steps = default_steps(name.split("-", 1)[1])
        assert entry["seed"] == 0 and entry["n_envs"] == 8 and len(entry["sha256"]) == 64
        assert steps is None or entry["steps"] == steps
    assert table["machine"]["machine_isa"]


def test_data_make_and_info_say_what_machine_and_which_data(tmp_path, capsys):
    from ombrl.cli import main

    out = tmp_path / "r.hdf5"
    main(["data", "make", "hopper-random", "--steps", "300", "--no-progress", "--out", str(out)])
    said = capsys.readouterr().out
    assert "canonical checksum is of 1000000 steps" in said  # another size: nothing to compare with
    main(["data", "info", str(out), "--json"])
    info = json.loads(capsys.readouterr().out)
    assert info["machine_arch"] and info["machine_isa"] and info["content_sha256"] == dataset_checksum(out)


@pytest.fixture(scope="module")
def two_datasets_and_a_model(tmp_path_factory):
    """A model run trained on dataset A, and a dataset B of the same shape and other content."""
    from ombrl.experiments.train_model import train_model
    from ombrl.models import ModelConfig, TrainConfig

    tmp = tmp_path_factory.mktemp("mix")
    eps = make_episodes([60] * 6, [False] * 6)
    a = write_d4rl_v2(tmp / "a.hdf5", eps)
    b = write_d4rl_v2(tmp / "b.hdf5", make_episodes([60] * 6, [False] * 6, seed=1))
    train_model(dataset=a, out=tmp / "model", arch=ModelConfig(kind="dmdn", hidden=8, n_layers=1),
                train=TrainConfig(max_epochs=1, batch_size=32), env="hopper", progress=False)
    return tmp, a, b


def _agent(tmp: Path, model: Path, out: str, dataset: Path | None, allow: bool = False):
    from ombrl.agents.sac import SACConfig
    from ombrl.experiments.stages import run_agent
    from ombrl.mopo.train import MOPOConfig

    mopo = MOPOConfig(horizon=2, rollout_batch=16, rollout_every=10, n_updates=10, eval_every=10,
                      eval_episodes=1, model_eval_starts=0)
    return run_agent(model_run=model, mopo=mopo, sac=SACConfig(hidden=8, batch_size=16), out=tmp / out,
                     dataset=dataset, progress=False, tensorboard=False, figures=False,
                     allow_other_dataset=allow)


def test_an_agent_on_another_dataset_than_its_model_s_is_refused_or_recorded(two_datasets_and_a_model):
    tmp, a, b = two_datasets_and_a_model
    with pytest.raises(DatasetError) as e:
        _agent(tmp, tmp / "model", "refused", b)
    assert dataset_checksum(a) in e.value.message and dataset_checksum(b) in e.value.message
    assert "--allow-other-dataset" in e.value.hint
    assert not (tmp / "refused").exists()
    _agent(tmp, tmp / "model", "same", a)  # its own dataset, named or not: no mismatch recorded
    assert "other_dataset" not in json.loads((tmp / "same" / "run.json").read_text())["identity"]["inputs"]
    _agent(tmp, tmp / "model", "allowed", b, allow=True)
    inputs = json.loads((tmp / "allowed" / "run.json").read_text())["identity"]["inputs"]
    assert inputs["other_dataset"] == {"model_dataset_sha256": dataset_checksum(a),
                                       "dataset_sha256": dataset_checksum(b)}


def test_a_model_whose_dataset_file_changed_is_not_evaluated_on_it(two_datasets_and_a_model, tmp_path):
    from ombrl.experiments.evaluate import evaluate_run

    tmp, a, b = two_datasets_and_a_model
    run = tmp_path / "model"
    shutil.copytree(tmp / "model", run)
    moved = tmp_path / "a.hdf5"
    shutil.copy(b, moved)  # the path the run names now holds other data (regenerated elsewhere, say)
    info = json.loads((run / "run.json").read_text())
    (run / "run.json").write_text(json.dumps({**info, "dataset": str(moved)}))
    with pytest.raises(DatasetError, match="no longer the dataset"):
        evaluate_run(run, max_horizon=2, n_samples=2, n_starts=2, figures=False, show=False)


def test_eval_models_of_another_dataset_are_refused(two_datasets_and_a_model):
    from ombrl.experiments.train_model import train_model
    from ombrl.models import ModelConfig, TrainConfig

    tmp, a, b = two_datasets_and_a_model
    train_model(dataset=b, out=tmp / "model-b", arch=ModelConfig(kind="dmdn", hidden=8, n_layers=1),
                train=TrainConfig(max_epochs=1, batch_size=32), env="hopper", progress=False)
    from ombrl.experiments.stages import load_eval_models

    with pytest.raises(DatasetError, match="trained on dataset sha256"):
        load_eval_models((tmp / "model-b",), "hopper", tmp / "model", a)


def test_a_trial_whose_dataset_changed_is_set_aside_and_run_again(two_datasets_and_a_model, tmp_path,
                                                                  monkeypatch):
    from ombrl.experiments import sweep

    tmp, a, b = two_datasets_and_a_model
    data = tmp_path / "d.hdf5"
    shutil.copy(a, data)
    ran = []

    def runner(p: dict, folder: Path, command: str | None) -> dict:  # a run folder as train-model writes it
        ran.append(folder)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "run.json").write_text(json.dumps({"stage": "model", "identity": {
            "dataset_sha256": dataset_checksum(p["dataset"])}}))
        return {"nll": float(len(ran))}

    monkeypatch.setitem(sweep.RUNNERS, "model", runner)
    trial = sweep.Trial("t", "model", str(tmp_path / "t"), {"dataset": str(data), "train": {"seed": 0}})
    assert sweep.execute_trial(trial) == {"nll": 1.0}
    assert sweep.finished_result(trial) == {"nll": 1.0}  # same data: reused
    shutil.copy(b, data)  # regenerated on a machine that gives other data
    assert sweep.dataset_change(trial) and sweep.finished_result(trial) is None
    assert sweep.execute_trial(trial) == {"nll": 2.0}
    aside = tmp_path / "t.other-dataset-0"
    assert json.loads((aside / "trial.json").read_text())["result"] == {"nll": 1.0}  # nothing lost
    assert sweep.finished_result(trial) == {"nll": 2.0}
