"""Experiments of listed runs (`ombrl run` of kind "runs"): the committed files restate the committed runs'
settings, a tiny experiment runs its models then its agents, archives, reports and resumes, and bad files are
clean errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ombrl.cli import main
from ombrl.experiments.config import load_experiment
from ombrl.experiments.listed import agent_trials, model_trials
from ombrl.models import TrainConfig
from ombrl.runs import RUN, read_record, read_static

REPO = Path(__file__).resolve().parents[1]


def _identity(folder: Path) -> dict:
    return read_record(folder, RUN)["identity"]


@pytest.mark.parametrize("name, archive", [("learning-check", "results/learning-check/runs"),
                                           ("calibration", "results/calibration/full/runs"),
                                           ("recipes", "results/calibration/runs"),
                                           ("regularizers", "results/study/regularizers/runs")])
def test_the_committed_files_restate_the_committed_runs(name, archive):
    spec = load_experiment(REPO / "experiments" / f"{name}.toml").runs
    models = model_trials(spec, Path("data.hdf5"), Path("runs"))
    agents = agent_trials(spec, Path("runs"))
    assert models
    archived = {p.parent.name for p in (REPO / archive).glob("*/run.json")}
    assert {t.name for t in models + agents} <= archived
    for t in models:
        committed = _identity(REPO / archive / t.name)
        scored = read_static(REPO / archive / t.name)["identity"]
        assert t.params["evaluate"] == {k: scored[k] for k in t.params["evaluate"]}, t.name
        assert json.loads(json.dumps(t.params["model"])) == committed["model"], t.name
        assert t.params["train_subset"] == committed["train_subset"], t.name
        # the identity leaves out the recipe options at constant lr without EMA, and then the run's length
        train = dict(committed["train"])
        if "lr_schedule" not in train:
            train.pop("max_epochs", None)
        assert TrainConfig(**t.params["train"]).identity() == train, t.name
    for t in agents:
        committed = _identity(REPO / archive / t.name)
        # a run's length and checkpoint spacing are not part of its identity
        mopo = {k: v for k, v in t.params["mopo"].items() if k not in ("n_updates", "checkpoint_every")}
        assert mopo == committed["mopo"] and t.params["sac"] == committed["sac"], t.name


def _tiny(tmp_path: Path, extra: str = "") -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(f"""
kind = "runs"
out = "{tmp_path}/runs"
archive = "{tmp_path}/archive"
report = "{tmp_path}/report"
[runs]
dataset = "hopper-medium"
steps = 2000
seeds = [0, 1]
[runs.models.m]
model = {{kind = "dmdn", hidden = 8, n_layers = 1}}
train = {{max_epochs = 1}}
evaluate = {{max_horizon = 2, n_samples = 2, n_starts = 2}}
[runs.agents.a]
model = "m"
[runs.agents.a.mopo]
horizon = 2
rollout_batch = 16
rollout_every = 10
eval_every = 10
eval_episodes = 1
model_eval_starts = 2
n_updates = 20
[runs.agents.a.sac]
hidden = 8
batch_size = 16
{extra}""")
    return path


def test_seeds_name_each_run_and_pair_each_agent_with_its_own_seeds_model(tmp_path):
    spec = load_experiment(_tiny(tmp_path)).runs
    models = model_trials(spec, tmp_path / "d.hdf5", tmp_path / "runs")
    agents = agent_trials(spec, tmp_path / "runs")
    assert [t.name for t in models] == ["m-s0", "m-s1"] and [t.name for t in agents] == ["a-s0", "a-s1"]
    assert [t.params["train"]["seed"] for t in models] == [0, 1]
    assert [t.params["mopo"]["seed"] for t in agents] == [0, 1]
    assert [Path(t.params["model_run"]).name for t in agents] == ["m-s0", "m-s1"]
    # every field spelled out: a later change of a default cannot pass a finished trial as this one
    assert models[0].params["model"]["n_components"] == 1 and "lr_schedule" in models[0].params["train"]
    assert agents[0].params["mopo"]["heuristic"] == "std" and agents[0].params["mopo"]["penalty"] == 1.0


@pytest.mark.slow
def test_a_tiny_experiment_runs_archives_reports_and_resumes(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("OMBRL_DATA", str(tmp_path / "data"))
    exp = _tiny(tmp_path)
    main(["run", str(exp), "--no-ray"])
    archive = tmp_path / "archive"
    assert sorted(p.name for p in archive.iterdir() if p.is_dir()) == ["a-s0", "a-s1", "m-s0", "m-s1"]
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report and (tmp_path / "report" / "tiny.toml").read_bytes() == exp.read_bytes()
    capsys.readouterr()
    main(["run", str(exp), "--no-ray"])
    assert capsys.readouterr().out.count("reused") == 4  # nothing trained again


@pytest.mark.parametrize("extra, edit, message", [
    ("", ('model = "m"', 'model = "n"'), "'n' is no model of this file"),
    ("", ("n_updates = 20", "n_updatez = 20"), "unknown option(s) n_updatez"),
    ("", ("seeds = [0, 1]", "seeds = 1"), "is not a list of distinct seeds"),
    ("", ('kind = "dmdn"', 'kind = "gp"'), "runs.models.m"),
    ("", ("hidden = 8\nbatch_size", "hiden = 8\nbatch_size"), "runs.agents.a"),
    ("[runs.agents.m]\nmodel = \"m\"\nmopo = {}\n", ("", ""), "name both a model and an agent"),
    ("", ("max_horizon = 2", "max_horizont = 2"), "unknown key(s) max_horizont"),
])
def test_a_bad_runs_file_is_a_clean_error(extra, edit, message, tmp_path, capsys):
    path = _tiny(tmp_path, extra)
    text = path.read_text()
    assert edit[0] in text
    path.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(SystemExit) as e:
        main(["run", str(path), "--dry-run"])
    assert e.value.code == 2
    err = capsys.readouterr().err.replace("\n", " ")
    assert message in err and "hint:" in err and "Traceback" not in err and str(path) in err


@pytest.mark.parametrize("report", ["results/calibration", "results/study/regularizers"])
def test_the_committed_seed_tables_are_what_their_archives_build(report):
    from ombrl.report.over_seeds import seed_groups, seeds_markdown, summary

    entries = summary(seed_groups(REPO / report / "runs"))
    assert (REPO / report / "seeds.md").read_text() == seeds_markdown(entries)
    assert json.loads((REPO / report / "seeds.json").read_text()) == json.loads(json.dumps(entries))


def test_a_seed_group_is_the_mean_and_spread_of_its_runs_static_metrics():
    from ombrl.report.over_seeds import seed_groups, summary

    archive = REPO / "results" / "calibration" / "runs"
    entry = next(e for e in summary(seed_groups(archive)) if e["name"] == "darmdn-constant")
    lr = [read_static(archive / f"darmdn-constant-s{s}")["aggregate"]["LR"] for s in (0, 1, 2)]
    mean = sum(lr) / 3
    std = (sum((x - mean) ** 2 for x in lr) / 2) ** 0.5
    assert entry["seeds"] == [0, 1, 2]
    assert entry["metrics"]["LR"]["mean"] == pytest.approx(mean) and entry["metrics"]["LR"]["std"] == \
        pytest.approx(std)
    assert entry["metrics"]["LR"]["min"] == min(lr) and entry["metrics"]["LR"]["max"] == max(lr)
