"""The stable-agents experiment (`ombrl run` of kind "stable"): the committed file rebuilds the committed
trials exactly, a tiny experiment runs every stage end to end and resumes, bad files are clean errors, and
the screening report recomputes from the archive."""

from __future__ import annotations

import dataclasses
import json
import shutil
import statistics
import threading
from pathlib import Path

import numpy as np
import pytest

from ombrl.cli import _every, main
from ombrl.errors import ConfigError
from ombrl.experiments.config import load_experiment, on_dataset
from ombrl.experiments.stable import block_points, block_trials, model_trials, screening_trials
from ombrl.experiments.sweep import TrialOutcome
from ombrl.report.stable import FINAL_EVALS, levers_table, screened_runs, screening_markdown
from ombrl.runs import read_curve, read_trial, result_params
from ombrl.select.block import BlockPlan, block_report

REPO = Path(__file__).resolve().parents[1]
STABLE = REPO / "experiments" / "stable.toml"
ARCHIVE = REPO / "results" / "stable" / "hopper-medium" / "runs"


def test_the_committed_file_rebuilds_the_committed_trials_exactly(tmp_path):
    tmp_runs = tmp_path / "runs"  # a final's folder is not part of its params
    # a finished trial is reused only when its params are the same: the file must give the archived ones
    spec = load_experiment(STABLE).stable
    for folder in sorted((ARCHIVE / "screening").iterdir()):
        rec = read_trial(folder)
        if rec is None:
            continue
        runs = Path(rec["params"]["model_run"]).parents[2]
        built = {t.name: t for t in screening_trials(spec, runs)}[rec["name"]]
        # up to the settings that change no result (how often a run checkpoints), as `finished_result` reuses
        assert (built.kind, result_params(built.params)) == (rec["kind"], result_params(rec["params"])), \
            rec["name"]
    for folder in sorted((ARCHIVE / "models" / "final").iterdir()):
        rec = read_trial(folder)
        built = {t.name: t for t in model_trials(spec, Path(rec["params"]["dataset"]), tmp_runs)}
        assert built[rec["name"]].params == rec["params"], rec["name"]
    # the block's runs: its grid on the choosing seed, and any grid point on the block's seeds
    for folder in sorted((ARCHIVE / "block").glob("*")) if (ARCHIVE / "block").is_dir() else []:
        rec = read_trial(folder)
        if rec is None:
            continue
        runs = Path(rec["params"]["model_run"]).parents[2]
        built = {t.name: t for t in block_trials(spec, runs, None)}
        points = {f: block_points(spec, f) for f in spec.families}
        for i in range(max(len(p) for p in points.values())):  # each family's i-th point on the block's seeds
            chosen = {f: p[min(i, len(p) - 1)] for f, p in points.items()}
            built.update({t.name: t for t in block_trials(spec, runs, chosen)})
        assert result_params(built[rec["name"]].params) == result_params(rec["params"]), rec["name"]


def _tiny_experiment(tmp_path: Path, stages: str, chosen: bool = True) -> Path:
    """A stable experiment of two families at toy sizes, on a 2000-step hopper-medium, with the study's
    finals' recipe (its run.json and static metrics settings only)."""
    recipe = tmp_path / "recipe"
    for fam in ("darmdn", "dmdn"):
        src = REPO / "results" / "study" / "runs" / "hopper-medium" / "models" / "final" / fam
        (recipe / fam).mkdir(parents=True)
        for name in ("run.json", "static_metrics.json"):
            shutil.copy(src / name, recipe / fam / name)
    tiny = "horizon = 2, rollout_batch = 16, rollout_every = 10, eval_every = 10, eval_episodes = 1, " \
           "model_eval_starts = 2, bellman_samples = 2"
    path = tmp_path / "tiny.toml"
    path.write_text(f"""
kind = "stable"
out = "{tmp_path}/runs"
archive = "{tmp_path}/archive"
report = "{tmp_path}/report"
[stable]
dataset = "hopper-medium"
steps = 2000
recipe = "{recipe}"
families = ["darmdn", "dmdn"]
stages = {stages}
model = {{hidden = 8}}
train = {{max_epochs = 1}}
evaluate = {{max_horizon = 2, n_samples = 2, n_starts = 2}}
[stable.screening]
model = "darmdn"
seeds = [0]
n_updates = 50
base = {{mopo = {{{tiny}, penalty = 1.0}}, sac = {{hidden = 8, batch_size = 16}}}}
[stable.screening.runs]
baseline = {{}}
bellman = {{mopo = {{heuristic = "bellman"}}}}
[stable.block]
seeds = [3]
choose_seed = 0
n_updates = 50
chosen = {"true" if chosen else "false"}
levers = {{mopo = {{{tiny.replace("horizon = 2, ", "")}}}, sac = {{hidden = 8, batch_size = 16}}}}
[stable.block.grid]
darmdn = [{{horizon = 2, penalty = 1.0}}, {{horizon = 2, penalty = 5.0}}]
dmdn = [{{horizon = 2, penalty = 1.0}}]
""")
    return path


@pytest.mark.slow
def test_a_tiny_experiment_runs_every_stage_archives_and_resumes(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("OMBRL_DATA", str(tmp_path / "data"))
    exp = _tiny_experiment(tmp_path, '["models", "screening", "block"]')
    main(["run", str(exp), "--no-ray", "--snapshot-every", "60"])
    out = capsys.readouterr().out
    archive = tmp_path / "archive"
    screened = sorted(p.name for p in (archive / "screening").iterdir())
    assert screened == ["baseline-s0", "bellman-s0"]
    # the grid on seed 0, then each family's chosen point on the block's seed
    block = {p.name for p in (archive / "block").iterdir()}
    grid = {"darmdn-horizon2-penalty1-s0", "darmdn-horizon2-penalty5-s0", "dmdn-horizon2-penalty1-s0"}
    chosen = block - grid
    assert grid <= block and len(chosen) == 2 and "dmdn-horizon2-penalty1-s3" in chosen
    assert "darmdn: chose" in out and "final agent" in out
    report = (tmp_path / "report" / "screening.md").read_text()
    assert "[baseline](" in report and "[bellman](" in report and "heuristic bellman" in report
    assert (tmp_path / "report" / "tiny.toml").read_bytes() == exp.read_bytes()
    # the block's report: each family's chosen point on the block's seed, its final agent from its curve
    text = (tmp_path / "report" / "block.md").read_text()
    assert "## The stable block (seeds 3)" in text and "## Targets" in text
    rows = json.loads((tmp_path / "report" / "block.json").read_text())["blocks"][0]["rows"]
    assert sorted(r["family"] for r in rows) == ["darmdn", "dmdn"]
    for r in rows:
        (run,) = r["runs"]
        scores = [p["normalized"] for p in read_curve(archive / "block" / run["run"])]
        assert run["seed"] == 3 and run["final"] == pytest.approx(np.mean(scores[-FINAL_EVALS:]))
    # rerun: every trial is reused, nothing is trained again
    main(["run", str(exp), "--no-ray"])
    again = capsys.readouterr().out
    assert "done " not in again and again.count("reused ") == 2 + 2 + 3 + 2


@pytest.mark.parametrize("edit, message", [
    (('stages = ["models", "screening", "block"]', 'stages = ["models", "screening", "blocks"]'),
     "unknown or no stages"),
    (("chosen = true", "chosen = false"), "the block's levers are not chosen yet"),
    (('bellman = {mopo = {heuristic = "bellman"}}', 'bellman = {mopo = {heuristc = "bellman"}}'),
     "unknown option(s) heuristc"),
    (('bellman = {mopo = {heuristic = "bellman"}}', 'bellman = {mopo = {heuristic = "belman"}}'),
     "stable.screening.runs.bellman"),
    (("seeds = [3]", "seeds = [0]"), "is also a block seed"),
    (("n_updates = 50\nbase", "n_updates = 600000\nbase"), "is not in 1..500000"),
    (('families = ["darmdn", "dmdn"]', 'families = ["darmdn", "gp"]'), "unknown or no families"),
    (("dmdn = [{horizon = 2, penalty = 1.0}]", ""), "no grid for ['dmdn']"),
    (("dmdn = [{horizon = 2, penalty = 1.0}]", "dmdn = [{horizon = 2, penalty = 1.0, rollout_every = 5}]"),
     "sets rollout_every, which stable.block.levers also sets"),
    (("chosen = true", "chosen = true\nround_transitions = 32"),  # rounding sets rollout_batch
     "sets rollout_batch, which stable.block.levers also sets"),
    (("seeds = [0]", "seeds = 0"), "is not a list"),
    (('model = "darmdn"', 'modle = "darmdn"'), "unknown key(s) modle"),
    (('families = ["darmdn", "dmdn"]', 'families = ["darmdn", "dmdn"]\nprotocol = "no/such/study"'),
     "no/such/study is not a folder"),
])
def test_a_bad_stable_file_is_a_clean_error(edit, message, tmp_path, capsys):
    path = _tiny_experiment(tmp_path, '["models", "screening", "block"]')
    text = path.read_text()
    assert edit[0] in text
    path.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(SystemExit) as e:
        main(["run", str(path), "--dry-run"])
    assert e.value.code == 2
    err = capsys.readouterr().err.replace("\n", " ")
    assert message in err and "hint:" in err and "Traceback" not in err and str(path) in err


def test_the_dry_run_prints_the_plan_and_runs_nothing(tmp_path, capsys, monkeypatch):
    # the file's paths are relative to the repository root: the committed results it reads are linked in
    (tmp_path / "results").symlink_to(REPO / "results")
    monkeypatch.chdir(tmp_path)
    main(["run", str(STABLE), "--dry-run"])
    out = capsys.readouterr().out.replace("\n", " ")
    spec = load_experiment(STABLE).stable
    lines = ["experiment stable", "dataset: hopper-medium", "finals: darmdn, dmdn,",
             f"stages: {', '.join(spec.stages)}", "archive: results/stable/hopper-medium"]
    if "screening" in spec.stages:
        n_runs = len(spec.screening.runs) * len(spec.screening.seeds)
        lines.append(f"screening on the darmdn final, seeds [0, 2], 200,000 updates, {n_runs} runs")
    if "block" in spec.stages:
        b = spec.block
        n_points = sum(len(b.grid[f]) for f in spec.families)
        lines += ["block: levers heuristic bellman, bellman_samples 5", f"{b.n_updates:,} updates",
                  f"the grid ({n_points} points) on seed 0, then each family's chosen point on seeds "
                  f"[3, 4, 5]: {n_points + 3 * len(spec.families)} runs",
                  "block report: beside the paper-protocol block of results/study/runs"]
    else:
        lines.append("block: not run")
    for line in lines:
        assert line in out, line
    assert [p.name for p in tmp_path.iterdir()] == ["results"]


def test_the_block_chooses_each_familys_best_final_agent_on_its_seed(tmp_path):
    spec = load_experiment(_tiny_experiment(tmp_path, '["models", "block"]')).stable
    grid = block_trials(spec, tmp_path / "runs", None)
    assert [t.name for t in grid] == ["darmdn-horizon2-penalty1-s0", "darmdn-horizon2-penalty5-s0",
                                      "dmdn-horizon2-penalty1-s0"]
    # every block agent logs its returns in the other families' finals, for `ombrl select`
    assert grid[0].params["eval_models"] == [str((tmp_path / "runs" / "models" / "final" / "dmdn").resolve())]
    chosen = block_trials(spec, tmp_path / "runs", {"darmdn": {"horizon": 2, "penalty": 5.0},
                                                    "dmdn": {"horizon": 2, "penalty": 1.0}})
    assert [t.name for t in chosen] == ["darmdn-horizon2-penalty5-s3", "dmdn-horizon2-penalty1-s3"]
    assert chosen[0].params["mopo"]["penalty"] == 5.0 and chosen[0].params["sac"]["hidden"] == 8


def test_the_snapshot_runs_while_the_block_runs_and_once_after_it_however_it_ends():
    calls = []
    gate = threading.Event()

    def job():
        calls.append(1)
        gate.set()

    with _every(0.01, job):
        assert gate.wait(5)
    assert len(calls) >= 2  # at least one in the block and the one after it
    calls.clear()
    with pytest.raises(KeyboardInterrupt), _every(3600, job):
        raise KeyboardInterrupt
    assert calls == [1]  # an interrupted run is snapshotted once more
    with _every(0, job):
        pass
    assert calls == [1]  # 0: never

    def broken():
        raise OSError("disk full")

    with pytest.raises(KeyboardInterrupt), _every(3600, broken):
        raise KeyboardInterrupt  # a failing last snapshot does not hide how the run ended


def test_the_screening_report_recomputes_from_the_committed_curves():
    runs = screened_runs(ARCHIVE)
    assert runs, "the archive holds at least the baseline's first seed"
    for r in runs:
        scores = [p["normalized"] for p in read_curve(r.path)]
        assert r.final == pytest.approx(sum(scores[-FINAL_EVALS:]) / FINAL_EVALS, abs=1e-12)
        assert r.scores == tuple(scores) and max(scores) == max(r.scores)
    text = screening_markdown(ARCHIVE, ARCHIVE)
    base = next(r for r in runs if r.lever == "baseline" and r.seed == 0)
    assert f"| {base.final:.1f} |" in text and f"{statistics.median(base.scores):.1f}" in text
    means = {lv: np.mean([r.final for r in runs if r.lever == lv]) for lv in {r.lever for r in runs}}
    assert levers_table(runs).rows[0][2] == f"{max(means.values()):.1f}"


def test_the_committed_screening_report_is_what_the_archive_builds():
    # `ombrl run experiments/stable.toml` rebuilds it as each run lands; a commit of the archive carries it
    committed = (ARCHIVE.parent / "screening.md").read_text()
    assert committed == screening_markdown(ARCHIVE, ARCHIVE.parent), \
        "rebuild it: python -c 'from ombrl.report.stable import write_stable_report as w; " \
        "w(\"results/stable/hopper-medium/runs\", \"results/stable/hopper-medium\")'"


def test_the_committed_block_report_is_what_the_archive_builds(monkeypatch):
    # `ombrl run experiments/stable.toml` writes block.md and block.json once a block seed's run lands
    monkeypatch.chdir(REPO)  # the file's paths are relative to the repository root
    exp = load_experiment(STABLE)
    built = block_report(exp.archive, exp.report, BlockPlan.of(exp.stable))
    md, js = exp.report / "block.md", exp.report / "block.json"
    if built is None:
        assert not md.exists() and not js.exists(), "no block run on the block's seeds is archived"
        return
    assert md.is_file() and js.is_file(), "a block run on the block's seeds is archived: commit its report"
    text, data = built
    assert md.read_text() == text, "rebuild it with ombrl.select.block.write_block_report"
    assert json.loads(js.read_text()) == json.loads(json.dumps(data))


def test_the_screening_report_states_each_lever_against_the_baseline(tmp_path):
    # the cosine run checkpoints more often than the baseline: that changes no result, so it is no lever
    for name, sac, n in (("baseline-s0", {}, 50000), ("cosine-s0", {"actor_lr": 0.0001}, 10000)):
        folder = tmp_path / "screening" / name
        folder.mkdir(parents=True)
        (folder / "run.json").write_text(json.dumps({"stage": "mopo"}))
        mopo = {"horizon": 50, "seed": 0, "checkpoint_every": n}
        (folder / "trial.json").write_text(json.dumps({
            "name": name, "kind": "agent", "params": {"mopo": mopo, "sac": {"lr": 0.0003, **sac}}}))
        points = [{"updates": 10 * (i + 1), "normalized": float(i)} for i in range(6)]
        if name == "cosine-s0":  # returns 1..6 real and 3, 3, ... in the model: over the last 5, 15 / 4
            points = [{**p, "return_mean": i + 1.0, "model_return": 3.0} for i, p in enumerate(points)]
        (folder / "curve.jsonl").write_text("".join(json.dumps(p) + "\n" for p in points))
    text = screening_markdown(tmp_path, tmp_path)
    assert "actor_lr 0.0001 |" in text and "(the baseline)" in text and "checkpoint_every" not in text
    assert "| 3.0 |" in text  # the mean of the last 5 of 0..5
    assert "| 0.75 |" in text and "| - |" in text  # 3 / mean(2..6); the baseline logged no returns


def test_only_runs_some_of_the_files_stages_and_only_of_a_stable_experiment(tmp_path, capsys, monkeypatch):
    (tmp_path / "results").symlink_to(REPO / "results")  # the file's protocol, relative to the repository
    monkeypatch.chdir(tmp_path)
    main(["run", str(STABLE), "--dry-run", "--only", "models"])
    assert "stages: models\n" in capsys.readouterr().out
    main(["run", str(STABLE), "--dry-run", "--only", "block"])
    assert "stages: block\n" in capsys.readouterr().out
    unchosen = tmp_path / "unchosen.toml"
    unchosen.write_text(_with_chosen(STABLE.read_text(), False))
    with pytest.raises(SystemExit) as e:
        main(["run", str(unchosen), "--dry-run", "--only", "block"])
    assert e.value.code == 2 and "not chosen yet" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["run", str(REPO / "experiments" / "study.toml"), "--dry-run", "--only", "models"])
    assert e.value.code == 2 and "--only picks stages of a stable experiment" in capsys.readouterr().err


def _named_folders(path: Path, tmp_path: Path) -> None:
    text = path.read_text()
    for key in ("out", "archive", "report"):
        text = text.replace(f'{key} = "{tmp_path}/{"runs" if key == "out" else key}"',
                            f'{key} = "{tmp_path}/{key}/hopper-medium"')
    path.write_text(text)


def test_dataset_runs_the_files_block_on_another_dataset_in_its_own_folders(tmp_path, capsys):
    path = _tiny_experiment(tmp_path, '["models", "screening", "block"]')
    _named_folders(path, tmp_path)
    # a grid for a family the file does not run counts in no plan
    path.write_text(path.read_text() + "ens = [{horizon = 2, penalty = 1.0}]\n")
    exp, text = on_dataset(path, "hopper-medium-replay")
    assert exp.stable.dataset == "hopper-medium-replay" and exp.stable.stages == ("models", "block")
    assert exp.out == tmp_path / "out" / "hopper-medium-replay"
    assert exp.archive == tmp_path / "archive" / "hopper-medium-replay"
    assert exp.report == tmp_path / "report" / "hopper-medium-replay"
    # everything else is the file's own, and the rewritten copy reads back as the same experiment
    mine = load_experiment(path)
    assert exp.stable.block == mine.stable.block and exp.stable.recipe == mine.stable.recipe
    copy = tmp_path / "copy.toml"
    copy.write_text(text)
    again = load_experiment(copy)
    assert again.stable == dataclasses.replace(exp.stable, source=copy) and again.out == exp.out
    assert text.startswith(f"# {path} on hopper-medium-replay: `ombrl run {path} --dataset")
    main(["run", str(path), "--dataset", "hopper-medium-replay", "--dry-run"])
    out = capsys.readouterr().out.replace("\n", " ")
    assert "dataset: hopper-medium-replay" in out and "stages: models, block" in out
    assert "the grid (3 points) on seed 0, then each family's chosen point on seeds [3]: 5 runs" in out
    # its own dataset: the same folders, its finals and block
    own, _ = on_dataset(path, "hopper-medium")
    assert own.out == tmp_path / "out" / "hopper-medium" and own.stable.stages == ("models", "block")


def _with_chosen(text: str, chosen: bool) -> str:
    """The stable file's text with `stable.block.chosen` set."""
    old = f"chosen = {str(not chosen).lower()}"
    return text.replace(old, f"chosen = {str(chosen).lower()}") if old in text else text


def test_dataset_retargets_the_committed_file(tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)  # its recipe and protocol are relative to the repository root
    path = tmp_path / "stable.toml"
    path.write_text(_with_chosen(STABLE.read_text(), True))
    exp, text = on_dataset(path, "hopper-expert")
    assert exp.archive == Path("results/stable/hopper-expert/runs")
    assert exp.out == Path("runs/stable/hopper-expert")
    assert exp.report == Path("results/stable/hopper-expert") and exp.stable.dataset == "hopper-expert"
    # the other dataset runs the same levers, grid, seeds and recipe
    ours = load_experiment(path).stable
    assert exp.stable.screening == ours.screening and exp.stable.block == ours.block
    assert exp.stable.recipe == ours.recipe and exp.stable.families == ours.families
    path.write_text(_with_chosen(STABLE.read_text(), False))
    with pytest.raises(ConfigError, match="not chosen yet"):  # a block whose levers await the screening
        on_dataset(path, "hopper-expert")


def test_dataset_refuses_a_file_it_cannot_rewrite_line_by_line(tmp_path):
    path = _tiny_experiment(tmp_path, '["models", "block"]')
    _named_folders(path, tmp_path)
    text = path.read_text().replace('stages = ["models", "block"]', 'stages = [\n  "models",\n  "block",\n]')
    path.write_text(text)
    with pytest.raises(ConfigError, match="could not set its dataset and folders"):
        on_dataset(path, "hopper-medium-replay")


@pytest.mark.parametrize("named, dataset, message", [
    (True, "hopper-mediun", "unknown dataset 'hopper-mediun'"),
    (False, "hopper-medium-replay", "does not have one part named after its dataset 'hopper-medium'"),
])
def test_a_bad_dataset_is_a_clean_error(named, dataset, message, tmp_path, capsys):
    path = _tiny_experiment(tmp_path, '["models", "block"]')
    if named:
        _named_folders(path, tmp_path)
    with pytest.raises(SystemExit) as e:
        main(["run", str(path), "--dataset", dataset, "--dry-run"])
    err = capsys.readouterr().err.replace("\n", " ")
    assert e.value.code == 2 and message in err and "hint:" in err
    with pytest.raises(SystemExit) as e:
        main(["run", str(REPO / "experiments" / "study.toml"), "--dataset", dataset, "--dry-run"])
    assert e.value.code == 2 and "--dataset retargets a stable experiment" in capsys.readouterr().err


def test_final_cpus_trains_every_final_first_each_with_that_many_cpus(tmp_path, monkeypatch, capsys):
    from ombrl.experiments import stable

    path = _tiny_experiment(tmp_path, '["models", "screening"]')
    calls = []

    def fake_run_all(trials, storage, name, **engine):
        calls.append((name, [t.name for t in trials], engine.get("cpus_per_trial")))
        return [TrialOutcome(t, {}) for t in trials]

    monkeypatch.setattr(stable, "run_all", fake_run_all)
    spec = load_experiment(path).stable
    stable.run_stable(spec, tmp_path / "hopper-medium-n2000-s0.hdf5", tmp_path / "runs", tmp_path / "archive",
                      {"cpus_per_trial": 1})
    # without: the screening's final first, the other between its agents, on the agents' CPUs
    assert calls == [("models", ["darmdn"], 1), ("screening", ["baseline-s0", "dmdn", "bellman-s0"], 1)]
    calls.clear()
    path.write_text(path.read_text().replace('families = ["darmdn", "dmdn"]',
                                             'families = ["darmdn", "dmdn"]\nfinal_cpus = 2'))
    spec = load_experiment(path).stable
    stable.run_stable(spec, tmp_path / "hopper-medium-n2000-s0.hdf5", tmp_path / "runs", tmp_path / "archive",
                      {"cpus_per_trial": 1})
    assert calls == [("models", ["darmdn", "dmdn"], 2), ("screening", ["baseline-s0", "bellman-s0"], 1)]
    main(["run", str(path), "--dry-run"])
    assert "each alone with 2 CPUs, before any agent" in capsys.readouterr().out


def test_a_runs_cost_takes_its_compute_record_over_all_starts_and_else_says_what_it_misses(tmp_path):
    from ombrl.report.stable import run_cost
    from ombrl.runs.records import TrainingCompute, TrialTiming
    from ombrl.select.block import ConfigScores, SeedScores, _trial_cost

    once, thrice = TrialTiming(1, "s", "f", 3600.0), TrialTiming(3, "s", "f", 1800.0)
    whole, late = TrainingCompute(7200.0, 300_000, 0, 3), TrainingCompute(3600.0, 100_000, 200_000, 1)
    c = run_cost(300_000, once, None)  # one start: its trial time is the whole run
    assert (c.seconds, c.whole, c.rate, c.note) == (3600.0, True, 300_000 / 3600, "")
    c = run_cost(300_000, thrice, None)  # without a compute record only the last start is known
    assert (c.seconds, c.whole, c.rate, c.note) == (1800.0, False, None, "last of 3 starts")
    c = run_cost(300_000, thrice, whole)  # the record covers every start
    assert (c.seconds, c.whole, c.rate, c.note) == (7200.0, True, 300_000 / 7200, "3 starts")
    c = run_cost(300_000, thrice, late)
    assert (c.whole, c.rate, c.note) == (False, 100_000 / 3600, "from 200K on, 3 starts")
    assert run_cost(300_000, None, None) is None

    def seed(timing, compute):
        return SeedScores(3, tmp_path, 1.0, 1, 1.0, 1.0, 1.0, None, None, 300_000, timing, compute)

    row = ConfigScores("darmdn", "h 50", (seed(thrice, whole), seed(once, None)), None)
    assert _trial_cost(row) == ("3.00 h (4 starts)", f"{600_000 / 10_800:.1f}")
    row = ConfigScores("darmdn", "h 50", (seed(thrice, late), seed(thrice, None)), None)
    assert _trial_cost(row) == ("at least 1.50 h (6 starts)", f"{100_000 / 3600:.1f}")
