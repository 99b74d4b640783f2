"""End-to-end runs of every CLI command, including its error paths (no tracebacks)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from ombrl.cli import main
from ombrl.tblog import read_scalars


def test_top_level_help(capsys):
    main(["--help"])
    out = capsys.readouterr().out
    assert "data" in out and "demo" in out


def test_data_make_then_info(tmp_path, capsys):
    out = tmp_path / "hr.hdf5"
    main(["data", "make", "hopper-random", "--steps", "300", "--n-envs", "2", "--out", str(out),
          "--no-progress"])
    assert out.exists()
    capsys.readouterr()
    main(["data", "info", str(out), "--json"])
    info = json.loads(capsys.readouterr().out)
    assert info["transitions"] == 300 and info["env"] == "Hopper-v5"
    assert info["normalized_score_mean"] < 10


def test_data_make_uses_data_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("OMBRL_DATA", str(tmp_path / "cache"))
    main(["data", "make", "hopper-random", "--steps", "50", "--no-progress"])
    assert (tmp_path / "cache" / "hopper-random-n50-s0.hdf5").exists()
    assert (tmp_path / "cache" / "hopper-random-n50-s0.hdf5.sha256").exists()


@pytest.mark.parametrize("argv, message", [
    (["data", "info", "/nonexistent/x.hdf5"], "dataset file not found"),
    (["data", "make", "walker2d-expert", "--out", "/tmp/x.hdf5"],
     "behavior policy for walker2d is not shipped"),
    (["data", "make", "walker2d-medium-replay"], "walker2d-medium-replay is the replay buffer"),
    (["data", "make", "hopper-best"], "unknown dataset"),
    (["data", "make", "ant-random"], "unknown environment"),
    (["data", "make", "hopper-random", "--format", "minari", "--out", "/tmp/x"], "--out is for --format"),
    (["data", "make", "hopper-random", "--minari-id", "me/hopper-v0"], "are for --format minari"),
    (["frobnicate"], "unknown command"),
    (["reproduce", "--preset", "study", "--snapshot"], "no --archive is given"),
    (["reproduce", "--snapshot", "--out", "/nonexistent/runs", "--archive", "/tmp/a"], "does not exist"),
])
def test_errors_are_clean(argv, message, capsys, tmp_path, monkeypatch):
    from ombrl.behavior import named

    monkeypatch.setattr(named, "POLICY_DIR", tmp_path / "none-shipped")  # every env's policies missing
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert message in err.replace("\n", " ") and "Traceback" not in err


@pytest.mark.parametrize("argv, message", [
    (["train-model", "--dataset", "x.hdf5", "--batch-size", "0"], "--batch-size must be >= 1, got 0"),
    (["mopo", "--model", "m", "--eval-episodes", "0"], "eval_episodes 0: must be >= 1"),
    (["select", "runs", "--fqe-config.gamma", "1.0"], "FQE's gamma must be in (0, 1), got 1.0"),
])
def test_a_config_refusing_its_value_while_the_cli_parses_is_a_clean_error(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert message in err.replace("\n", " ") and "hint:" in err
    assert "Traceback" not in err and "usage:" not in err.lower()


def test_reproduce_snapshot_copies_the_unfinished_trials(tmp_path, capsys):
    from test_sweep import portable_bytes

    run = tmp_path / "runs" / "hopper-medium" / "agents" / "ens" / "h50"
    run.mkdir(parents=True)
    (run / "run.json").write_text("{}")
    (run / "portable.msgpack").write_bytes(portable_bytes(10000, None))
    argv = ["reproduce", "--preset", "study", "--out", str(tmp_path / "runs"), "--archive",
            str(tmp_path / "study" / "runs"), "--snapshot"]
    done = tmp_path / "runs" / "hopper-medium" / "agents" / "dmdn" / "h5"
    done.mkdir(parents=True)
    (done / "run.json").write_text("{}")
    (done / "trial.json").write_text("{}")
    main(argv)
    assert "2 file(s) of unfinished trials written" in capsys.readouterr().out
    (done / "fqe.jsonl").write_text("{}\n")  # `ombrl select --fqe` scored a finished trial's actors
    main(argv)
    assert "0 file(s) of unfinished trials written" in capsys.readouterr().out.replace("\n", "")
    assert (tmp_path / "study" / "runs" / "hopper-medium" / "agents" / "dmdn" / "h5" / "fqe.jsonl").is_file()
    copied = tmp_path / "study" / "runs-inflight" / "hopper-medium" / "agents" / "ens" / "h50"
    assert (copied / "portable.msgpack").read_bytes() == portable_bytes(10000, None)
    assert (copied / "run.json").is_file()
    main(argv)
    assert "nothing changed" in capsys.readouterr().out


@pytest.mark.slow  # over 20 s on 2 cores; `pytest -m 'not slow'` skips it
def test_demo(tmp_path):
    # small SAC nets: with SB3's 256-unit ones this test took 240 CPU s, with these 127 (pytest's CPU table)
    main(["demo", "--out", str(tmp_path), "--steps", "1500", "--epochs", "2", "--mopo-updates", "500",
          "--hidden", "32", "--batch-size", "64"])
    report = (tmp_path / "report.md").read_text()
    assert "500 SAC updates of 2 x 32-unit nets on batches of 64" in report
    assert json.loads((tmp_path / "mopo" / "ens" / "config.json").read_text())["sac"]["hidden"] == 32
    assert "Round trip write/read identical: True" in report
    assert "| darmdn | std |" in report and "| ens | esd |" in report
    # a clip of the best agent, or the reason there is none (no offscreen OpenGL)
    assert ("![best agent](best_agent.gif)" in report) == (tmp_path / "best_agent.gif").is_file()
    assert "best agent" in report
    for name in ("darmdn", "dmdn", "ens"):
        assert (tmp_path / "mopo" / name / "results.json").exists()
        info = json.loads((tmp_path / "mopo" / name / "run.json").read_text())  # joins the agent to its model
        assert info["model_run"].endswith(f"models/{name}") and len(info["dataset_sha256"]) == 64


@pytest.fixture(scope="module")
def hopper_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("d") / "hopper-random.hdf5"
    main(["data", "make", "hopper-random", "--steps", "3000", "--out", str(out), "--no-progress"])
    return out


@pytest.mark.slow  # over 20 s on 2 cores; `pytest -m 'not slow'` skips it
def test_train_evaluate_compare(hopper_file, tmp_path, capsys):
    runs = []
    for kind in ("darmdn", "ens"):
        run = tmp_path / kind
        main(["train-model", "--dataset", str(hopper_file), "--model", kind, "--hidden", "16", "--n-layers",
              "1", "--max-epochs", "2", "--out", str(run), "--no-progress"])
        assert (run / "model.msgpack").exists() and (run / "metrics.jsonl").exists()
        # TensorBoard event files hold every epoch's NLLs, as metrics.jsonl does
        scalars = read_scalars(run)
        history = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
        assert [v for _, v in scalars["model/val_nll"]] == pytest.approx([h["val_nll"] for h in history])
        assert [s for s, _ in scalars["model/train_nll"]] == [h["epoch"] for h in history]
        main(["evaluate", "--model", str(run), "--max-horizon", "10", "--n-samples", "8", "--n-starts", "20"])
        result = json.loads((run / "static_metrics.json").read_text())
        assert result["dims"][-1] == "reward" and len(result["per_dim"]["KS"]) == 12
        assert len(result["long_horizon"]["R2"]) == 10
        # the PIT histograms' data: every held-out point once per dim
        counts = np.array(result["pit_histogram"]["counts"])
        assert counts.shape == (12, 20) and (counts.sum(axis=1) == result["n_val"]).all()
        for fig in ("per_dim_metrics.png", "pit_histograms.png", "long_horizon.png"):
            assert (run / "figures" / fig).stat().st_size > 1000
        runs.append(run)
    # an evaluation from before the histograms were kept is the same evaluation, redone to add them
    old = {k: v for k, v in result.items() if k != "pit_histogram"}
    (runs[-1] / "static_metrics.json").write_text(json.dumps(old))
    main(["evaluate", "--model", str(runs[-1]), "--max-horizon", "10", "--n-samples", "8",
          "--n-starts", "20"])
    assert json.loads((runs[-1] / "static_metrics.json").read_text()) == result
    # one that scored other weights (the run extended since) is redone; so is one whose figures are missing
    (runs[-1] / "static_metrics.json").write_text(json.dumps({**result, "model_sha256": "0" * 64}))
    shutil.rmtree(runs[-1] / "figures")
    main(["evaluate", "--model", str(runs[-1]), "--max-horizon", "10", "--n-samples", "8",
          "--n-starts", "20"])
    assert json.loads((runs[-1] / "static_metrics.json").read_text()) == result
    assert (runs[-1] / "figures" / "pit_histograms.png").is_file()
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:  # no held-out episode is that long
        main(["evaluate", "--model", str(runs[-1]), "--max-horizon", "100000", "--overwrite"])
    err = capsys.readouterr().err.replace("\n", " ")
    assert e.value.code == 2 and "pass a smaller --max-horizon" in err and "Traceback" not in err
    main(["compare", *map(str, runs), "--out", str(tmp_path / "cmp")])
    md = capsys.readouterr().out
    assert "| darmdn |" in md and "| ens |" in md and "KS(10)/1e-3" in md
    shutil.copytree(runs[0], tmp_path / "again" / "darmdn")  # another run of the same folder name
    main(["compare", str(runs[0]), str(tmp_path / "again" / "darmdn")])
    md = capsys.readouterr().out
    assert f"| {tmp_path.name}/darmdn |" in md and "| again/darmdn |" in md  # two rows, told apart
    assert "\\begin{tabular}" in (tmp_path / "cmp" / "compare.tex").read_text()


def test_evaluate_and_train_errors(tmp_path, hopper_file, capsys):
    for argv, msg in ((["evaluate", "--model", str(tmp_path)], "not an ombrl run folder"),
                      (["compare", str(tmp_path)], "has no static_metrics.json"),
                      (["compare"], "no run folders to compare"),
                      (["train-model", "--dataset", str(hopper_file), "--max-epochs", "0"],
                       "--max-epochs must be >= 1"),
                      (["train-model", "--dataset", str(hopper_file), "--stop-fraction", "0"],
                       "--stop-fraction must be in (0, 1)"),
                      (["train-model", "--dataset", str(hopper_file), "--batch-size", "0"],
                       "--batch-size must be >= 1"),
                      (["demo", "--steps", "0", "--out", str(tmp_path / "demo")], "--steps must be >= 1"),
                      (["sweep", "models", "--dataset", str(hopper_file), "--n-starts", "1", "--out",
                        str(tmp_path / "sw")], "--n-starts >= 2"),
                      (["sweep", "models", "--dataset", str(hopper_file), "--ens-members", "0", "--out",
                        str(tmp_path / "sw")], "--ens-members must be >= 1"),
                      (["train-model", "--dataset", str(hopper_file), "--model", "gp"], "unknown model"),
                      (["train-model", "--dataset", str(tmp_path / "none.hdf5")], "dataset file not found")):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2
        assert msg in capsys.readouterr().err.replace("\n", " ")


def _train(hopper_file, run, *extra):
    main(["train-model", "--dataset", str(hopper_file), "--model", "darmdn", "--hidden", "16", "--n-layers",
          "1", "--max-epochs", "1", "--out", str(run), "--no-progress", *extra])


def test_a_run_folder_is_one_run(hopper_file, tmp_path, capsys):
    run = tmp_path / "m"
    _train(hopper_file, run)
    first = json.loads((run / "run.json").read_text())
    _train(hopper_file, run)  # the same run: resumes (nothing left to do), same identity
    assert json.loads((run / "run.json").read_text())["identity_hash"] == first["identity_hash"]
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(["train-model", "--dataset", str(hopper_file), "--model", "darmdn", "--hidden", "32",
              "--n-layers", "1", "--max-epochs", "1", "--out", str(run), "--no-progress"])
    err = capsys.readouterr().err.replace("\n", " ")
    assert e.value.code == 2 and "model.hidden: 16 -> 32" in err and "--overwrite" in err
    assert "Traceback" not in err
    main(["train-model", "--dataset", str(hopper_file), "--model", "darmdn", "--hidden", "32", "--n-layers",
          "1", "--max-epochs", "1", "--out", str(run), "--no-progress", "--overwrite"])
    assert json.loads((run / "run.json").read_text())["model"]["hidden"] == 32


def test_every_model_of_a_dataset_is_scored_on_the_same_held_out_episodes(hopper_file, tmp_path):
    from ombrl.experiments.train_model import load_run_data

    vals, stops = [], []
    for seed in (0, 1):
        run = tmp_path / f"s{seed}"
        _train(hopper_file, run, "--seed", str(seed))
        info = json.loads((run / "run.json").read_text())
        assert info["split_seed"] == 0 and info["n_stop"] > 0
        _, train, val, _ = load_run_data(run)
        vals.append(val.obs)
        stops.append(info["n_stop"])
        # held-out rows never reach training or early stopping
        assert not (set(map(bytes, val.obs)) & set(map(bytes, train.obs)))
    assert vals[0].shape == vals[1].shape and (vals[0] == vals[1]).all()


@pytest.mark.slow  # over 20 s on 2 cores; `pytest -m 'not slow'` skips it
def test_paper_presets_fill_what_is_not_given(hopper_file, tmp_path, capsys):
    run = tmp_path / "hopper-random-darmdn"
    main(["train-model", "--dataset", str(hopper_file), "--model", "darmdn", "--preset", "paper", "--hidden",
          "16", "--max-epochs", "1", "--train-subset", "500", "--out", str(run), "--no-progress"])
    model = json.loads((run / "run.json").read_text())["model"]
    assert (model["hidden"], model["n_layers"], model["lr"]) == (16, 2, 1e-3)  # Table 4: random DARMDN
    out = tmp_path / "agent"
    # random DARMDN: h = 100, lambda = 1 -- the long-horizon configuration end to end, at a tiny batch
    main(["mopo", "--model", str(run), "--preset", "paper", "--rollout-batch", "20", "--rollout-every", "25",
          "--n-updates", "50", "--eval-every", "50", "--eval-episodes", "1", "--hidden", "16",
          "--batch-size", "32", "--model-eval-starts", "2", "--out", str(out), "--no-progress"])
    cfg = json.loads((out / "config.json").read_text())["mopo"]
    assert (cfg["horizon"], cfg["penalty"], cfg["heuristic"]) == (100, 1.0, "std")
    assert json.loads((out / "results.json").read_text())["updates"] == 50
    assert "model buffer: 10,000 transitions" in capsys.readouterr().err  # logged by the library
    scalars = read_scalars(out)
    assert [s for s, _ in scalars["eval/normalized"]] == [50] and len(scalars["mopo/q_mean"]) == 2
    main(["mopo", "--model", str(run), "--preset", "paper", "--horizon", "3", "--rollout-batch", "20",
          "--rollout-every", "25", "--n-updates", "25", "--eval-every", "25", "--eval-episodes", "1",
          "--hidden", "16",
          "--batch-size", "32", "--model-eval-starts", "0", "--out", str(tmp_path / "a2"), "--no-progress"])
    assert json.loads((tmp_path / "a2" / "config.json").read_text())["mopo"]["horizon"] == 3  # explicit wins
    with pytest.raises(SystemExit):
        main(["train-model", "--dataset", str(hopper_file.parent / "x.hdf5"), "--preset", "paper"])


def test_paper_preset_errors():
    from ombrl.errors import ConfigError
    from ombrl.experiments.presets import paper_setting

    with pytest.raises(ConfigError, match="no paper preset"):
        paper_setting("hopper-expert-v2.hdf5", "darmdn", "hopper")
    with pytest.raises(ConfigError, match="no dmdn setting for medium-expert"):
        paper_setting("hopper-medium-expert-v2.hdf5", "dmdn", "hopper")
    # the paper tuned Hopper only: its Hopper rows are not silently applied to another env's level
    with pytest.raises(ConfigError, match="no paper preset for walker2d"):
        paper_setting("walker2d-medium-v2.hdf5", "darmdn", "walker2d")
    assert paper_setting("hopper-medium-replay-v2.hdf5", "ens", "hopper").heuristic == "mpd"
    assert paper_setting("hopper-medium-n1000000-s0.hdf5", "darmdn", "hopper").n_layers == 1
