"""Sweeps and `reproduce`: grids, the selection aggregate, a failing trial retried and reported, Ray Tune on a
two-node cluster (every node's disk checked, a node lost mid-trial) agreeing with the sequential engine.
Killed sweeps and `reproduce` are in test_faults."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ombrl.behavior.named import make_named
from ombrl.data.cache import write_with_checksum
from ombrl.errors import ConfigError
from ombrl.experiments.grids import PAPER_AGENT_GRID, PAPER_MODEL_GRID, agent_points, load_grid, model_points
from ombrl.experiments.protocol import mean_ranks, sweep_models
from ombrl.experiments.sweep import attempts_log

TINY = ["--train-subset", "1000", "--max-epochs", "2", "--max-horizon", "3", "--n-samples", "5",
        "--n-starts", "10"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "hopper-random-tiny.hdf5"
    return write_with_checksum(path, make_named("hopper-random", 3000, 0, 4, False))


def _grid(tmp_path, grid) -> Path:
    path = tmp_path / "grid.json"
    path.write_text(json.dumps(grid))
    return path


def test_paper_grids_and_files(tmp_path):
    assert len(model_points(PAPER_MODEL_GRID)) == 12 + 18  # appendix A
    assert len(agent_points(PAPER_AGENT_GRID, ensemble=False)) == 16
    assert len(agent_points(PAPER_AGENT_GRID, ensemble=True)) == 48
    assert load_grid(str(_grid(tmp_path, {"darmdn": {"hidden": [8]}})), {}) == {"darmdn": {"hidden": [8]}}
    with pytest.raises(ConfigError, match="unknown field 'width'"):
        model_points({"darmdn": {"width": [8]}})
    with pytest.raises(ConfigError, match="unknown model"):
        model_points({"gp": {"hidden": [8]}})
    with pytest.raises(ConfigError, match="neither 'paper' nor a file"):
        load_grid("nope.json", {})
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ConfigError, match="not valid JSON at line 1, column 2"):
        load_grid(str(tmp_path / "bad.json"), {})


def test_selection_aggregate_is_the_mean_rank():
    a = {"LR": 10.0, "R2": 0.99, "OR": 0.0, "KS": 0.05}  # best on every metric
    b = {"LR": 5.0, "R2": 0.98, "OR": 0.0, "KS": 0.10}
    c = {"LR": 7.0, "R2": 0.97, "OR": 0.0, "KS": 0.20}
    assert mean_ranks([a, b, c]) == pytest.approx([(1 + 1 + 2 + 1) / 4, (3 + 2 + 2 + 2) / 4,
                                                   (2 + 3 + 2 + 3) / 4])


def _sweep_cmd(tiny, grid, out, *extra):
    return [sys.executable, "-m", "ombrl.cli", "sweep", "models", "--dataset", str(tiny), "--grid", str(grid),
            "--out", str(out), "--no-final", *TINY, *extra]


def fail_in(monkeypatch, folder: Path) -> None:
    """Make the sweep's trials in `folder` raise (each of its attempts), the others run as they would."""
    from ombrl.experiments import sweep

    for kind, run in list(sweep.RUNNERS.items()):
        def failing(params: dict, at: Path, command: str | None, run=run) -> dict:
            if Path(at).resolve() == Path(folder).resolve():
                raise RuntimeError(f"the trial in {at} failed on purpose")
            return run(params, at, command)

        monkeypatch.setitem(sweep.RUNNERS, kind, failing)


INJECT = Path(__file__).parent / "inject"
"""tests/inject/sitecustomize.py: what the processes a test starts (Ray's workers) are made to do."""


def test_a_failing_trial_is_retried_then_reported(tiny, tmp_path, monkeypatch):
    fail_in(monkeypatch, tmp_path / "s" / "hpo" / "darmdn-hidden8-n_layers1")
    summary = sweep_models(tiny, tmp_path / "s", {"darmdn": {"hidden": [8, 12], "n_layers": [1]}},
                           train_subset=1000, max_epochs=1, final=False, engine="sequential", retries=1,
                           evaluate={"max_horizon": 2, "n_samples": 3, "n_starts": 4, "seed": 0})
    assert [f["trial"] for f in summary["failures"]] == ["darmdn-hidden8-n_layers1"]
    assert summary["failures"][0]["attempts"] == 2 and "failed on purpose" in summary["failures"][0]["error"]
    ok = [t for t in summary["trials"] if t["result"] is not None]
    assert [t["name"] for t in ok] == ["darmdn-hidden12-n_layers1"]  # the others still ran
    # but no best is picked from them: the whole grid's could be the one that failed
    assert "darmdn" not in summary["best"]
    assert summary["unselected"]["darmdn"].startswith("1 of 2 grid points failed (darmdn-hidden8-n_layers1)")


def test_a_ray_result_without_config_is_matched_to_its_trial_by_folder():
    # Ray gives a trial killed before it reported (as an interrupted study's pair was) a result whose
    # metrics hold only its id: no config; the sweep must not crash there.
    Result = pytest.importorskip("ray.air.result").Result

    from ombrl.experiments.sweep import _result_trial_name

    lost = Result(metrics={"trial_id": "a1"}, checkpoint=None, error=RuntimeError("actor died"),
                  path="/s/ray/agents-dmdn-hpo/dmdn-horizon50-penalty1-rollout_batch5000-s0")
    assert lost.config is None and _result_trial_name(lost) == "dmdn-horizon50-penalty1-rollout_batch5000-s0"
    done = Result(metrics={"trial_id": "b2", "config": {"trial": {"name": "darmdn-h8"}}}, checkpoint=None,
                  error=None, path="/s/ray/x/elsewhere")
    assert _result_trial_name(done) == "darmdn-h8"


def test_a_node_sees_a_folder_only_when_it_reads_the_drivers_token_there(tmp_path, monkeypatch):
    from ombrl.experiments import cluster

    monkeypatch.setattr(cluster, "ANSWER_WAIT_S", 0.6)
    shared, other, lone = tmp_path / "shared", tmp_path / "other", tmp_path / "lone"
    for folder, text in ((shared, "t0k3n"), (other, "stale"), (lone, None)):
        (folder / cluster.PROBE_DIR).mkdir(parents=True)
        if text:
            (folder / cluster.PROBE_DIR / "t0k3n.token").write_text(text)
    data = tmp_path / "data.hdf5"
    data.write_bytes(b"")
    rep = cluster._probe([str(shared), str(other), str(lone)], "t0k3n", [str(data), str(tmp_path / "no")],
                         "t0k3n.node.answer")
    # another sweep's token, or none, is a folder this node does not share with the driver
    assert rep["unseen"] == [str(other), str(lone)] and rep["unwritable"] == []
    assert rep["missing"] == [str(tmp_path / "no")]
    assert (shared / cluster.PROBE_DIR / "t0k3n.node.answer").is_file()  # what the driver reads back
    sees = cluster.node_sees
    monkeypatch.setattr(cluster, "node_sees", lambda p: not p.startswith(str(shared)) and sees(p))
    rep = cluster._probe([str(shared)], "t0k3n", [str(shared / "x"), str(data)], "t0k3n.node.answer")
    assert rep["unseen"] == [str(shared)] and rep["missing"] == [str(shared / "x")]


def test_an_attempt_outlived_by_a_later_one_leaves_the_record_to_it(tmp_path, monkeypatch):
    # a node lost mid-trial whose process lives on: while it runs, the sweep starts the trial again elsewhere,
    # and that attempt finishes first; the outlived one must not overwrite its record when it ends
    from ombrl.experiments import sweep

    trial = sweep.Trial("t", "model", str(tmp_path / "t"), {"x": 1})
    depth = []

    def runner(params: dict, folder: Path, command: str | None) -> dict:
        depth.append(1)
        if len(depth) == 1:  # the first attempt: the later one starts, runs and finishes inside it
            assert sweep.execute_trial(trial) == {"by": "second"}
            return {"by": "first"}
        return {"by": "second"}

    monkeypatch.setitem(sweep.RUNNERS, "model", runner)
    assert sweep.execute_trial(trial) == {"by": "first"}
    rec = json.loads((tmp_path / "t" / "trial.json").read_text())
    assert rec["result"] == {"by": "second"} and rec["timing"]["starts"] == 2
    assert len(attempts_log(trial.folder).read_text().splitlines()) == 2
    assert sweep.execute_trial(trial) == {"by": "second"} and len(depth) == 2  # finished: not run again


def test_a_finished_trial_is_reused_whatever_its_checkpoint_interval(tmp_path, monkeypatch):
    # how often a MOPO run checkpoints does not change its result: a study that checkpoints more often
    # from some point on reuses the trials it finished before, and reruns a trial whose result would differ
    from ombrl.experiments import sweep

    params = {"model_run": "/m", "mopo": {"penalty": 1.0, "checkpoint_every": 50_000, "seed": 0}}
    ran = []

    def runner(p: dict, folder: Path, command: str | None) -> dict:
        ran.append(p.get("mopo"))
        return {"best": 1.0}

    monkeypatch.setitem(sweep.RUNNERS, "agent", runner)
    folder = str(tmp_path / "t")
    sweep.execute_trial(sweep.Trial("t", "agent", folder, params))
    often = {**params, "mopo": {**params["mopo"], "checkpoint_every": 10_000}}
    assert sweep.finished_result(sweep.Trial("t", "agent", folder, often)) == {"best": 1.0}
    sweep.execute_trial(sweep.Trial("t", "agent", folder, often))
    assert len(ran) == 1  # reused, not run again
    other = {**often, "mopo": {**often["mopo"], "penalty": 5.0}}
    assert sweep.finished_result(sweep.Trial("t", "agent", folder, other)) is None
    # a model trial likewise, whatever its training's checkpoint interval (epochs between checkpoints)
    model = {"dataset": "/d.hdf5", "train": {"max_epochs": 40, "checkpoint_every": 1, "seed": 0}}
    monkeypatch.setitem(sweep.RUNNERS, "model", runner)
    mfolder = str(tmp_path / "m")
    sweep.execute_trial(sweep.Trial("m", "model", mfolder, model))
    rarely = {**model, "train": {**model["train"], "checkpoint_every": 5}}
    assert sweep.finished_result(sweep.Trial("m", "model", mfolder, rarely)) == {"best": 1.0}
    longer = {**model, "train": {**model["train"], "max_epochs": 80}}
    assert sweep.finished_result(sweep.Trial("m", "model", mfolder, longer)) is None


def _descendants(pid: int) -> list[int]:
    """The processes below `pid` (Linux /proc): a test node's Ray workers, which outlive its raylet."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue  # a process that ended while being read
        children.setdefault(ppid, []).append(int(stat.parent.name))
    out, todo = [], [pid]
    while todo:
        kids = children.get(todo.pop(), [])
        out += kids
        todo += kids
    return out


@pytest.mark.slow  # a two-node Ray cluster on this machine
def test_a_cluster_sweep_checks_its_nodes_survives_losing_one_and_equals_the_sequential_sweep(tiny, tmp_path,
                                                                                             monkeypatch):
    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    release = tmp_path / "release"  # every trial waits, once started, until it exists
    # before the cluster starts: its nodes' workers inherit them
    monkeypatch.setenv("OMBRL_INJECT_HOLD", str(release))
    path = os.environ.get("PYTHONPATH")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(INJECT), path] if path else [str(INJECT)]))

    grid = _grid(tmp_path, {"dmdn": {"hidden": [8, 16], "n_layers": [1]}})
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    proc = None
    try:
        # a node whose disk lacks the sweep's folder (the stand-in for a second machine without the mount)
        hidden = os.path.commonpath([tmp_path, tiny.resolve()])  # the sweep's folder and its dataset
        blind = cluster.add_node(num_cpus=1, env_vars={"OMBRL_INJECT_UNSEEN": hidden})
        try:  # in this process (the CLI's exit 2 for a ConfigError is checked for every command elsewhere)
            with pytest.raises(ConfigError, match="1 of the cluster's 2 nodes cannot see") as refused:
                sweep_models(tiny, tmp_path / "blind", {"dmdn": {"hidden": [8], "n_layers": [1]}},
                             train_subset=1000, max_epochs=1, final=False, engine="ray",
                             address=cluster.address)
        finally:
            ray.shutdown()  # leaves the cluster; the sweep below has its own driver
        assert str((tmp_path / "blind" / "hpo").resolve()) in refused.value.message
        assert f"{tiny.resolve()} (an input of the trials)" in refused.value.message
        assert "mount" in refused.value.hint
        assert not list((tmp_path / "blind").rglob("*.attempts.log"))  # refused before any trial started
        cluster.remove_node(blind)
        worker = cluster.add_node(num_cpus=1)
        out = tmp_path / "ray"
        proc = subprocess.Popen(_sweep_cmd(tiny, grid, out, "--address", cluster.address),
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
        logs = [attempts_log(out / "hpo" / f"dmdn-hidden{h}-n_layers1") for h in (8, 16)]
        deadline = time.time() + 300
        while not all(p.is_file() for p in logs) and time.time() < deadline and proc.poll() is None:
            time.sleep(0.1)
        assert all(p.is_file() for p in logs), f"the trials did not both start: {proc.poll()=}"
        # both trials are started and held (unfinished, however loaded the machine): one loses its node, the
        # whole machine: its raylet and, as Ray's test cluster leaves them running, its workers; a replacement
        # node joins, where that trial starts again; then the trials go on
        lost = _descendants(worker.all_processes["raylet"][0].process.pid)
        cluster.remove_node(worker, allow_graceful=False)
        for pid in lost:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        cluster.add_node(num_cpus=1)
        release.touch()
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err[-3000:]
        summary = json.loads((out / "models.json").read_text())
        assert all(t["result"] is not None for t in summary["trials"]) and not summary["failures"]
        # the trial on the lost node started again and finished; the other ran once
        assert sorted(len(p.read_text().splitlines()) for p in logs) == [1, 2]
        folders = [p.with_name(p.name.removesuffix(".attempts.log")) for p in logs]
        timings = [json.loads((f / "trial.json").read_text())["timing"] for f in folders]
        assert sorted(t["starts"] for t in timings) == [1, 2]  # the record counts the restart
    finally:
        if proc is not None and proc.poll() is None:  # a failed check: the driver must not outlive the test
            proc.kill()
            proc.communicate()
        cluster.shutdown()
    from ombrl.cli import main

    main(_sweep_cmd(tiny, grid, tmp_path / "seq", "--no-ray")[3:])  # in this process: no second start-up
    seq, ray = (json.loads((tmp_path / d / "models.json").read_text()) for d in ("seq", "ray"))
    assert [t["result"] for t in seq["trials"]] == [t["result"] for t in ray["trials"]]
    # each run folder records the command that made it, from a Ray worker as from this process
    for d in ("seq", "ray"):
        commands = {json.loads(p.read_text()).get("command") for p in (tmp_path / d).rglob("run.json")}
        assert len(commands) == 1 and commands.pop().startswith("ombrl sweep models --dataset")
    # Ray's own records, TensorBoard event files included, are kept in the sweep folder
    assert list((tmp_path / "ray" / "ray" / "models-hpo").rglob("events.out.tfevents*"))


def test_round_points_give_every_point_the_same_model_transitions():
    from ombrl.experiments.protocol import round_points

    pts = round_points([{"horizon": 5, "penalty": 1.0}, {"horizon": 50, "penalty": 5.0}], 250_000)
    assert [p["rollout_batch"] for p in pts] == [50_000, 5000]
    assert [p["penalty"] for p in pts] == [1.0, 5.0]
    with pytest.raises(ConfigError, match="do not split"):
        round_points([{"horizon": 7}], 250_000)
    with pytest.raises(ConfigError, match="do not split"):
        round_points([{"penalty": 1.0}], 250_000)  # no horizon: no rollout batch to derive
    with pytest.raises(ConfigError, match="rollout_batch is set from the transitions per round"):
        round_points([{"horizon": 5, "rollout_batch": 100}, {"horizon": 5, "rollout_batch": 200}], 250_000)
    assert round_points(pts, 0) == pts


@pytest.mark.slow  # three families' finals at toy size
def test_study_preset_trains_table4_finals_without_hpo_and_stops_after_models(tmp_path, monkeypatch):
    from dataclasses import replace

    from ombrl.experiments.presets import TABLE4
    from ombrl.experiments.reproduce import PRESETS, reproduce

    monkeypatch.setenv("OMBRL_DATA", str(tmp_path / "cache"))
    preset = replace(PRESETS["study"], steps=3000, final_epochs=1, model_overrides={"ens": {"dropout": 0.1}},
                     evaluate={"max_horizon": 2, "n_samples": 3, "n_starts": 5, "seed": 0})
    out, archive = tmp_path / "rep", tmp_path / "committed"

    class Interrupted(Exception):
        pass

    def interrupt(stage: str) -> None:
        raise Interrupted(stage)

    # a call interrupted at its first stage has already archived what it is
    with pytest.raises(Interrupted):
        reproduce("study", out, models=("darmdn",), preset=preset, stop_after="models",
                  engine_args={"engine": "sequential"}, archive=archive, on_stage=interrupt)
    assert json.loads((archive / "reproduce.json").read_text())["families"] == ["darmdn"]
    reproduce("study", out, models=("darmdn", "ens"), preset=preset, stop_after="models",
              engine_args={"engine": "sequential"}, archive=archive)
    assert json.loads((archive / "reproduce.json").read_text())["families"] == ["darmdn", "ens"]
    models = out / "hopper-medium" / "models"
    ms = json.loads((models / "models.json").read_text())
    assert not (models / "hpo").exists() and ms["trials"] == []
    assert sorted(ms["final"]) == ["darmdn", "ens"]
    for fam, f in ms["final"].items():
        paper = TABLE4["medium"][fam]
        m = f["model"]
        assert (m["hidden"], m["n_layers"], m["lr"]) == (paper.hidden, paper.n_layers, paper.lr), fam
        assert m["dropout"] == (0.1 if fam == "ens" else 0.0)
        assert m["n_members"] == (3 if fam == "ens" else 1)
        assert f["result"] is not None
        train = json.loads((Path(f["folder"]) / "trial.json").read_text())["params"]["train"]
        assert train["lr_schedule"] == "cosine" and train["ema"] == 0.999  # the recipe spelled out
    assert not (out / "hopper-medium" / "agents").exists()  # stopped after the models
    # the archive holds each finished trial's summary and the finals' parameters, no checkpoints
    final = archive / "hopper-medium" / "models" / "final" / "darmdn"
    assert (final / "trial.json").is_file() and (final / "model.msgpack").is_file()
    assert not list(archive.rglob("train_state.msgpack")) and not list(archive.rglob("events.out*"))
    assert json.loads((archive / "hopper-medium" / "models" / "models.json").read_text())["final"]["darmdn"][
        "folder"] == "final/darmdn"  # relative to the summary, so the report finds the archived folder
    # a call that goes on to the agents, interrupted as their stage starts: the models'
    # summary is archived already (the agents' rate is not what this checks: not measured)
    from ombrl.experiments import reproduce as reproduce_module

    def at_agents(stage: str) -> None:
        if "agent sweeps" in stage:
            raise Interrupted(stage)

    def no_estimate(*args, **kwargs) -> str:
        return "compute estimate: not measured in this test"

    (archive / "hopper-medium" / "models" / "models.json").unlink()
    monkeypatch.setattr(reproduce_module, "estimate", no_estimate)
    with pytest.raises(Interrupted):
        reproduce("study", out, models=("darmdn", "ens"), preset=preset, engine_args={"engine": "sequential"},
                  archive=archive, on_stage=at_agents)
    summary = json.loads((archive / "hopper-medium" / "models" / "models.json").read_text())
    assert sorted(summary["final"]) == ["darmdn", "ens"]
    # a fresh machine, its clone and dataset cache elsewhere: the archive restores the run folders (their
    # paths moved to this machine's) and nothing trains again
    from ombrl.report import build_report

    shutil.rmtree(out)
    out = tmp_path / "elsewhere" / "rep"
    monkeypatch.setenv("OMBRL_DATA", str(tmp_path / "another-cache"))
    measured = {**json.loads((archive / "reproduce.json").read_text()), "estimate": "estimate: 9 updates/s"}
    (archive / "reproduce.json").write_text(json.dumps(measured))  # as the call that ran the agents left it
    reproduce("study", out, models=("darmdn", "ens"), preset=preset, stop_after="models",
              engine_args={"engine": "sequential"}, archive=archive)
    # a call that stops after the models keeps the rate the study measured, in the archive too
    assert json.loads((archive / "reproduce.json").read_text())["estimate"] == "estimate: 9 updates/s"
    assert not list(out.rglob("*.attempts.log"))  # no trial started
    assert (out / "hopper-medium" / "models" / "final" / "ens" / "model.msgpack").is_file()
    restored = json.loads((out / "hopper-medium" / "models" / "final" / "ens" / "trial.json").read_text())
    assert restored["params"]["dataset"].startswith(str(tmp_path / "another-cache"))
    # the report from the archive alone knows the finals as finals
    build_report(archive, tmp_path / "report", figures=False)
    assert (tmp_path / "report" / "report.md").read_text().count(" | final | ") == 2


@pytest.mark.slow  # a model and five tiny MOPO runs (then one grid point made to fail)
def test_sweep_agents_cli_selects_a_point_and_reruns_it_with_seeds(tiny, tmp_path, monkeypatch, capsys):
    from ombrl.cli import main

    model = tmp_path / "model"  # in this process: the runs share their compiled functions
    main(["train-model", "--dataset", str(tiny), "--out", str(model), "--hidden", "8", "--n-layers", "1",
          "--max-epochs", "1", "--no-progress", "--no-tensorboard"])
    grid = _grid(tmp_path, {"horizon": [1, 2], "penalty": [1.0]})
    out = tmp_path / "agents"

    def sweep(out: Path) -> list[str]:
        return ["sweep", "agents", "--model", str(model), "--grid", str(grid), "--round-transitions", "64",
                "--seeds", "2", "--out", str(out), "--no-ray", "--n-updates", "100", "--rollout-every", "50",
                "--eval-every", "50", "--eval-episodes", "1", "--model-eval-starts", "2", "--hidden", "16",
                "--batch-size", "32"]

    main(sweep(out))
    entry = json.loads((out / "agents.json").read_text())["models"]["model"]
    # each point's rollout batch makes 64 model transitions a round
    assert [(r["point"]["horizon"], r["point"]["rollout_batch"]) for r in entry["grid"]] == [(1, 64), (2, 32)]
    sel = entry["selected_point"]
    seed0 = max(entry["grid"], key=lambda r: r["result"]["best"])
    assert sel["point"] == seed0["point"] and len(sel["seeds"]) == 2 and sel["seeds"][0] == seed0["folder"]
    records = [json.loads((Path(f) / "trial.json").read_text()) for f in sel["seeds"]]
    trials = [r["result"] for r in records]
    for r in records:  # when each ran: started once, finished after it started
        t = r["timing"]
        assert t["starts"] == 1 and t["last_start"] <= t["finished"] and 0 < t["last_attempt_s"] < 600
    assert sel["best_agent_scores"] == [t["best"] for t in trials]
    assert sel["last_agent_scores"] == [t["last"] for t in trials]
    assert sel["best_agent_mean"] == pytest.approx(sum(sel["best_agent_scores"]) / 2)
    # a grid point that fails (as an interruption kills points mid-run): no point is selected from the rest,
    # which could be another than the whole grid's, and no seed of it runs
    failing = "model-" + Path(entry["grid"][1]["folder"]).name
    fail_in(monkeypatch, tmp_path / "partial" / "model" / Path(entry["grid"][1]["folder"]).name)
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        main(sweep(tmp_path / "partial"))
    assert exit_.value.code == 1
    part = json.loads((tmp_path / "partial" / "agents.json").read_text())["models"]["model"]
    assert part["selected_point"] is None and f"1 of 2 grid points failed ({failing})" in part["unselected"]
    assert part["grid"][0]["result"] is not None  # the other point ran
    assert not list((tmp_path / "partial" / "model").glob("*-s1"))
    assert "no point selected" in capsys.readouterr().out


def test_archive_keeps_summaries_only_and_restore_never_touches_a_run(tmp_path, caplog):
    from ombrl.experiments import archive
    from ombrl.experiments.archive import archive_all, restore

    runs, arch = tmp_path / "runs", tmp_path / "arch"
    for name in ("a", "b"):
        (runs / name / "figures").mkdir(parents=True)
        (runs / name / "run.json").write_text(json.dumps({"run": name}))
        (runs / name / "trial.json").write_text(json.dumps({"result": {"best": 1.0}}))
        (runs / name / "figures" / "curve.png").write_bytes(b"png")
        (runs / name / "train_state.msgpack").write_bytes(b"x" * 1000)  # a checkpoint: never archived
    (runs / "c").mkdir()
    (runs / "c" / "run.json").write_text("{}")  # unfinished (no trial.json): not archived
    (runs / "b" / "model.msgpack").write_bytes(b"")
    os.truncate(runs / "b" / "model.msgpack", archive.MAX_BYTES + 1)  # too large to commit: named, not copied
    (runs / "models.json").write_text(json.dumps({"final": {"a": {"folder": str((runs / "a").resolve())}}}))
    archive_all(runs, arch)
    assert "not archived: " in caplog.text and "model.msgpack is 16.0 MiB" in caplog.text
    assert sorted(str(p.relative_to(arch)) for p in arch.rglob("*") if p.is_file()) == [
        "a/figures/curve.png", "a/run.json", "a/trial.json", "b/figures/curve.png", "b/run.json",
        "b/trial.json", "models.json", "roots.json"]  # roots.json: where they were archived from
    assert json.loads((arch / "models.json").read_text())["final"]["a"]["folder"] == "a"
    assert archive_all(runs, arch) == []  # nothing changed: nothing written
    # a summary redone in the archive after the run's copy is kept; one redone in the run folder later wins
    os.utime(runs / "a" / "trial.json", (1e9, 1e9))
    (arch / "a" / "trial.json").write_text(json.dumps({"result": {"best": 2.0}}))
    assert archive_all(runs, arch) == [] and "2.0" in (arch / "a" / "trial.json").read_text()
    (runs / "a" / "trial.json").write_text(json.dumps({"result": {"best": 3.0}}))
    assert archive_all(runs, arch) == [arch / "a" / "trial.json"]
    assert "3.0" in (arch / "a" / "trial.json").read_text()
    fresh = tmp_path / "fresh"
    (fresh / "a").mkdir(parents=True)
    (fresh / "a" / "run.json").write_text(json.dumps({"run": "another"}))  # a run here: left alone
    assert restore(arch, fresh) == [fresh / "b"]
    assert json.loads((fresh / "a" / "run.json").read_text()) == {"run": "another"}
    assert (fresh / "b" / "trial.json").is_file() and (fresh / "b" / "figures" / "curve.png").is_file()
    # a restore cut short (the archived run.json there, no trial.json yet) is finished by the next one
    (fresh / "b" / "trial.json").unlink()
    (fresh / "b" / "figures" / "curve.png").unlink()
    assert restore(arch, fresh) == [fresh / "b"] and (fresh / "b" / "figures" / "curve.png").is_file()
    assert restore(arch, fresh) == []  # finished: left alone


def test_sweep_agents_refuses_model_runs_of_one_folder_name(tmp_path):
    from ombrl.agents.sac import SACConfig
    from ombrl.experiments.protocol import sweep_agents
    from ombrl.mopo.train import MOPOConfig

    runs = []
    for parent in ("a", "b"):
        run = tmp_path / parent / "ens"
        run.mkdir(parents=True)
        (run / "run.json").write_text(json.dumps({"stage": "model", "model": {"kind": "ens"}}))
        runs.append(run)
    with pytest.raises(ConfigError, match="share the folder name 'ens'") as e:
        sweep_agents(runs, tmp_path / "out", {"horizon": [5]}, MOPOConfig(), SACConfig())
    assert "distinct folder names" in e.value.hint and not (tmp_path / "out").exists()


def portable_bytes(updates: int, best: int | None, pad: int = 0) -> bytes:
    """A portable checkpoint as the archive reads it: msgpack with its progress log under "log"."""
    import flax.serialization
    import numpy as np

    log = {"updates": updates, "best": None if best is None else {"updates": best}}
    return flax.serialization.msgpack_serialize({"state": {"w": np.zeros(pad, np.uint8)},
                                                 "log": json.dumps(log)})


def test_an_unfinished_trial_travels_in_its_portable_checkpoint_and_leaves_when_finished(tmp_path):
    from ombrl.experiments.archive import archive_all, archive_inflight, archive_trial, restore_inflight

    runs, arch = tmp_path / "runs", tmp_path / "study" / "runs"
    flying = tmp_path / "study" / "runs-inflight"
    for name in ("a", "b", "done"):
        (runs / "agents" / name).mkdir(parents=True)
        (runs / "agents" / name / "run.json").write_text(json.dumps({"run": name}))
        (runs / "agents" / name / "portable.msgpack").write_bytes(portable_bytes(20000, None))
        (runs / "agents" / name / "checkpoint.msgpack").write_bytes(b"x" * 1000)  # with the buffer: stays
        (runs / "agents" / f"{name}.attempts.log").write_text("2026-12-19T23:07:43Z pid 1\n")
    (runs / "agents" / "done" / "trial.json").write_text("{}")  # finished: archived as a summary instead
    (runs / "agents" / "b" / "replays.jsonl").write_text('{"updates": 40}\n')
    a = runs / "agents" / "a"
    (a / "portable.msgpack").write_bytes(portable_bytes(20000, 10000))
    (a / "config.json").write_text("{}")  # what `bench/portable_replay.py` reads of a restored folder
    (a / "actors").mkdir()  # kept actors: only this machine has them until FQE
    for u in (10000, 20000, 30000):  # 30000: saved after the portable checkpoint was read, left out
        (a / "actors" / f"{u}.msgpack").write_bytes(b"actor%d" % u)
        (a / "actors" / f"{u}.json").write_text(json.dumps({"updates": u}))
    (a / "actors" / ".40000.msgpack.tmp7").write_bytes(b"half")  # a save in progress: never copied
    # the best actor on disk is newer (30000) than the log's (10000): its copy is the kept actor of 10000
    (a / "best_actor.msgpack").write_bytes(b"newer")
    (a / "best_actor.json").write_text(json.dumps({"updates": 30000}))
    written = archive_inflight(runs, arch)
    assert sorted(str(p.relative_to(flying)) for p in written) == [
        "agents/a.attempts.log", "agents/a/actors/10000.json", "agents/a/actors/10000.msgpack",
        "agents/a/actors/20000.json", "agents/a/actors/20000.msgpack", "agents/a/best_actor.json",
        "agents/a/best_actor.msgpack", "agents/a/config.json", "agents/a/portable.msgpack",
        "agents/a/run.json", "agents/b.attempts.log", "agents/b/portable.msgpack", "agents/b/replays.jsonl",
        "agents/b/run.json"]
    assert (flying / "agents" / "a" / "best_actor.msgpack").read_bytes() == b"actor10000"
    assert archive_inflight(runs, arch) == []  # nothing changed: nothing written
    assert not (arch / "agents" / "a").exists()  # the report's tree holds finished trials only
    fresh = tmp_path / "fresh"
    (fresh / "agents" / "b").mkdir(parents=True)
    (fresh / "agents" / "b" / "run.json").write_text(json.dumps({"run": "another"}))  # left alone
    assert restore_inflight(arch, fresh) == [fresh / "agents" / "a"]
    restored = fresh / "agents" / "a"
    assert (restored / "portable.msgpack").read_bytes() == (a / "portable.msgpack").read_bytes()
    assert sorted(p.name for p in (restored / "actors").iterdir()) == [
        "10000.json", "10000.msgpack", "20000.json", "20000.msgpack"]
    assert (restored / "best_actor.msgpack").read_bytes() == b"actor10000"
    assert (fresh / "agents" / "a.attempts.log").read_text().count("\n") == 1  # its starts go on counting
    assert not (restored / "checkpoint.msgpack").exists()
    assert restore_inflight(arch, fresh) == []  # restored already: its portable checkpoint is there
    (restored / "portable.msgpack").unlink()
    (restored / "checkpoint.msgpack").write_bytes(b"its own")  # it ran on here: never overwritten
    assert restore_inflight(arch, fresh) == [] and not (restored / "portable.msgpack").exists()
    # finished: its summary is archived, and its in-flight copy goes
    (a / "trial.json").write_text("{}")
    archive_trial(a, runs, arch)
    assert not (flying / "agents" / "a").exists() and not (flying / "agents" / "a.attempts.log").exists()
    assert (flying / "agents" / "b" / "portable.msgpack").is_file()
    archive_all(runs, arch)
    assert not (flying / "agents" / "a").exists()  # not copied again


def _machine(tmp_path: Path, name: str, monkeypatch) -> tuple[Path, Path]:
    """A machine's study folder and dataset cache ($OMBRL_DATA), each in a place of its own."""
    runs, data = tmp_path / name / "clone" / "runs", tmp_path / name / "home" / "datasets"
    monkeypatch.setenv("OMBRL_DATA", str(data))
    return runs, data


def _agent_identity(runs: Path, data: Path, seed: int) -> dict:
    """A MOPO run's identity as `ombrl mopo` records it: its model run and dataset by absolute path."""
    from ombrl.runs import agent_inputs

    return {"env": "hopper", "inputs": agent_inputs(runs / "models" / "ens", data / "d.hdf5"),
            "mopo": {"horizon": 50, "seed": seed}}


def _agent_params(runs: Path, seed: int) -> dict:
    """An agent trial's parameters as the study's protocol builds them."""
    return {"model_run": str(runs / "models" / "ens"), "eval_models": [str(runs / "models" / "dmdn")],
            "mopo": {"horizon": 50, "seed": seed}}


def _finish(run: Path, params: dict, best: float) -> None:
    TRIAL_FILE = "trial.json"
    from ombrl.runs import identity_hash, write_json

    write_json(run / TRIAL_FILE, {"name": run.name, "kind": "agent", "params": params,
                                  "params_hash": identity_hash(params), "result": {"best": best}})


def test_a_study_archived_on_one_machine_goes_on_where_its_folders_are_elsewhere(tmp_path, monkeypatch):
    from ombrl.experiments.archive import ROOTS_FILE, archive_all, archive_trial, restore, restore_inflight
    from ombrl.experiments.sweep import Trial, finished_result

    TRIAL_FILE = "trial.json"
    from ombrl.runs import claim_run, identity_hash, write_json

    runs1, data1 = _machine(tmp_path, "first", monkeypatch)
    data1.mkdir(parents=True)
    (data1 / "d.hdf5").write_bytes(b"a dataset")
    model_id = {"dataset_sha256": "ab" * 32, "model": {"kind": "ens"}}  # a model run's: no path in it
    model_hash = identity_hash(model_id)
    claim_run(runs1 / "models" / "ens", "model", model_id, info={"dataset": str(data1 / "d.hdf5")})
    m_params = {"dataset": str(data1 / "d.hdf5"), "model": {"kind": "ens"}}
    write_json(runs1 / "models" / "ens" / TRIAL_FILE, {"name": "ens", "kind": "model", "params": m_params,
                                                       "params_hash": identity_hash(m_params), "result": {}})
    for seed in (0, 1):  # seed 0 finished, seed 1 in flight
        run = runs1 / "agents" / f"s{seed}"
        claim_run(run, "mopo", _agent_identity(runs1, data1, seed))
        (run / "portable.msgpack").write_bytes(portable_bytes(10000, None))
    _finish(runs1 / "agents" / "s0", _agent_params(runs1, 0), 9.0)

    def sweep_summary(runs: Path, data: Path) -> None:
        final = {"ens": {"folder": str(runs / "models" / "ens")}}
        write_json(runs / "models" / "models.json", {"dataset": str(data / "d.hdf5"), "final": final})

    sweep_summary(runs1, data1)
    arch = tmp_path / "committed" / "runs"
    # archived by a process whose $OMBRL_DATA is another folder (a snapshot beside the study): the roots
    # recorded are the ones the archived files name
    monkeypatch.setenv("OMBRL_DATA", str(tmp_path / "first" / "elsewhere"))
    archive_all(runs1, arch)
    assert json.loads((arch / ROOTS_FILE).read_text()) == {"runs": [str(runs1)], "data": [str(data1)]}
    committed = {p: p.read_bytes() for p in arch.rglob("*.json") if p.name != ROOTS_FILE}

    # a clone elsewhere, another home: the paths its own trials would record are other ones
    runs2, data2 = _machine(tmp_path, "second", monkeypatch)
    data2.mkdir(parents=True)
    (data2 / "d.hdf5").write_bytes(b"a dataset")  # the same dataset, made again here
    assert sorted(restore(arch, runs2)) == [runs2 / "agents" / "s0", runs2 / "models" / "ens"]
    assert restore_inflight(arch, runs2) == [runs2 / "agents" / "s1"]
    # the finished agent is reused: the parameters this machine's protocol builds are the restored ones
    rec = json.loads((runs2 / "agents" / "s0" / TRIAL_FILE).read_text())
    assert rec["params"] == _agent_params(runs2, 0) and rec["params_hash"] == identity_hash(rec["params"])
    assert finished_result(Trial("s0", "agent", str(runs2 / "agents" / "s0"), _agent_params(runs2, 0))) == {
        "best": 9.0}
    model_trial = json.loads((runs2 / "models" / "ens" / TRIAL_FILE).read_text())
    assert model_trial["params"]["dataset"] == str(data2 / "d.hdf5")
    # the model's identity names no path: unchanged, and still the one its agents name
    model_info = json.loads((runs2 / "models" / "ens" / "run.json").read_text())
    assert model_info["identity_hash"] == model_hash and model_info["dataset"] == str(data2 / "d.hdf5")
    # the agent in flight resumes: its folder holds the run this machine's `ombrl mopo` claims
    assert claim_run(runs2 / "agents" / "s1", "mopo", _agent_identity(runs2, data2, 1))
    assert _agent_identity(runs2, data2, 1)["inputs"]["model_identity"] == model_hash
    assert restore(arch, runs2) == [] and restore_inflight(arch, runs2) == []  # restored already
    # a restore cut short before trial.json is finished by the next one (the folder's run.json is the
    # archived one, relocated), and a folder holding another run is left alone
    mine = runs2 / "agents" / "s0" / "run.json"
    (runs2 / "agents" / "s0" / TRIAL_FILE).unlink()
    restored_bytes = mine.read_bytes()
    mine.write_text(json.dumps({**json.loads(restored_bytes), "identity_hash": "another run"}))
    assert restore(arch, runs2) == [] and not (runs2 / "agents" / "s0" / TRIAL_FILE).exists()
    mine.write_bytes(restored_bytes)
    assert restore(arch, runs2) == [runs2 / "agents" / "s0"]
    assert json.loads((runs2 / "agents" / "s0" / TRIAL_FILE).read_text())["params"] == _agent_params(runs2, 0)
    # archiving here again leaves the archive as committed: the paths of the machine that ran each trial
    sweep_summary(runs2, data2)  # what the protocol writes here again
    archive_all(runs2, arch)
    assert {p: p.read_bytes() for p in arch.rglob("*.json") if p.name != ROOTS_FILE} == committed
    assert json.loads((arch / ROOTS_FILE).read_text()) == {"runs": [str(runs1), str(runs2)],
                                                           "data": [str(data1), str(data2)]}
    # the agent finishes here, archived with this machine's paths; the first machine, fresh, reuses both
    _finish(runs2 / "agents" / "s1", _agent_params(runs2, 1), 7.0)
    archive_trial(runs2 / "agents" / "s1", runs2, arch)
    assert json.loads((arch / "agents" / "s1" / TRIAL_FILE).read_text())["params"] == _agent_params(runs2, 1)
    shutil.rmtree(runs1)
    runs1, data1 = _machine(tmp_path, "first", monkeypatch)
    assert len(restore(arch, runs1)) == 3
    for seed, best in ((0, 9.0), (1, 7.0)):
        run = runs1 / "agents" / f"s{seed}"
        trial = Trial(run.name, "agent", str(run), _agent_params(runs1, seed))
        assert finished_result(trial) == {"best": best}
        info = json.loads((run / "run.json").read_text())
        assert info["identity"] == _agent_identity(runs1, data1, seed)
        assert info["identity_hash"] == identity_hash(info["identity"])


def test_a_path_is_moved_by_the_longest_root_it_lies_under_and_unreadable_roots_are_never_rewritten(
        tmp_path, monkeypatch):
    from ombrl.experiments.archive import ROOTS_FILE, record_roots, relocated, relocation

    shared, arch = tmp_path / "shared", tmp_path / "arch"
    mine = shared / "u2" / "cache"  # this machine's cache, inside an old machine's
    arch.mkdir()
    (arch / ROOTS_FILE).write_text(json.dumps({"runs": [str(tmp_path / "old" / "runs")],
                                               "data": [str(shared), str(mine)]}))
    monkeypatch.setenv("OMBRL_DATA", str(mine))
    pairs = relocation(arch, tmp_path / "new" / "runs")
    rec = {"dataset": str(mine / "d.hdf5"), "model_run": str(tmp_path / "old" / "runs" / "m"),
           "eval": [str(shared / "d.hdf5"), str(tmp_path / "shared2" / "d.hdf5")]}
    assert json.loads(relocated("run.json", json.dumps(rec).encode(), pairs)) == {
        "dataset": str(mine / "d.hdf5"), "model_run": str(tmp_path / "new" / "runs" / "m"),
        "eval": [str(mine / "d.hdf5"), str(tmp_path / "shared2" / "d.hdf5")]}  # shared2: not under shared
    # a file naming nothing to move comes back as it was, a nan in it too
    same = json.dumps({"dataset": str(mine / "d.hdf5"), "best": float("nan")}).encode()
    assert relocated("run.json", same, pairs) is same
    only_mine = {"runs": [str(tmp_path / "new" / "runs")], "data": [str(mine)]}
    (arch / ROOTS_FILE).write_text(json.dumps(only_mine))
    assert relocation(arch, tmp_path / "new" / "runs") == []  # every root is this machine's: nothing moves
    # a folder that was both a run folder and the dataset cache (--out and $OMBRL_DATA the same): its
    # "dataset" fields move to this machine's cache, every other path to this machine's run folder
    both = tmp_path / "both"
    (arch / ROOTS_FILE).write_text(json.dumps({"runs": [str(both)], "data": [str(both)]}))
    pairs = relocation(arch, tmp_path / "new" / "runs")
    rec = {"dataset": str(both / "d.hdf5"), "model_run": str(both / "hopper" / "m"),
           "params": {"dataset": str(both / "d.hdf5"), "out": [str(both / "hopper" / "a")]}}
    assert json.loads(relocated("run.json", json.dumps(rec).encode(), pairs)) == {
        "dataset": str(mine / "d.hdf5"), "model_run": str(tmp_path / "new" / "runs" / "hopper" / "m"),
        "params": {"dataset": str(mine / "d.hdf5"), "out": [str(tmp_path / "new" / "runs" / "hopper" / "a")]}}
    # a roots file left unreadable (a merge conflict) is refused, and never rewritten unread
    torn = "<<<<<<< HEAD\n" + json.dumps({"runs": [], "data": []})
    (arch / ROOTS_FILE).write_text(torn)
    for call in (lambda: relocation(arch, tmp_path), lambda: record_roots(tmp_path, arch)):
        with pytest.raises(ConfigError, match="cannot be read as the archive's roots") as e:
            call()
        assert "both sides' folders" in e.value.hint
    assert (arch / ROOTS_FILE).read_text() == torn


def test_a_portable_checkpoint_that_cannot_be_committed_is_named_and_the_others_go_on(tmp_path, caplog):
    from ombrl.experiments import archive

    runs, arch = tmp_path / "runs", tmp_path / "arch"
    for name, data in (("big", portable_bytes(10000, None, pad=archive.MAX_BYTES)), ("torn", b"\x93torn"),
                       ("ok", portable_bytes(10000, None))):
        (runs / name).mkdir(parents=True)
        (runs / name / "portable.msgpack").write_bytes(data)
    written = archive.archive_inflight(runs, arch)
    assert [p.parent.name for p in written] == ["ok"]
    assert "big/portable.msgpack is 16.0 MiB" in caplog.text and "torn/portable.msgpack cannot be read" in \
        caplog.text


def test_archive_and_restore_write_trial_json_last(tmp_path, monkeypatch):
    from ombrl.experiments import archive

    runs, arch = tmp_path / "runs", tmp_path / "arch"
    (runs / "a").mkdir(parents=True)
    for name in archive.SUMMARY_FILES:
        (runs / "a" / name).write_text("{}")
    order: list[str] = []
    real = archive.atomic_write_bytes

    def recording(path, data):
        order.append(Path(path).name)
        return real(path, data)

    monkeypatch.setattr(archive, "atomic_write_bytes", recording)
    archive.archive_all(runs, arch)
    assert order.pop(0) == archive.ROOTS_FILE  # before any file naming the folders it records
    archive.restore(arch, tmp_path / "fresh")
    n = len(archive.SUMMARY_FILES)
    assert order[n - 1] == order[-1] == "trial.json" and len(order) == 2 * n  # each copy ends with it


def test_cross_eval_gives_every_agent_trial_the_other_model_runs(tmp_path, monkeypatch):
    from ombrl.agents.sac import SACConfig
    from ombrl.experiments import protocol
    from ombrl.experiments.sweep import TrialOutcome
    from ombrl.mopo.train import MOPOConfig

    runs = []
    for kind in ("darmdn", "dmdn", "ens"):
        (tmp_path / kind).mkdir()
        (tmp_path / kind / "run.json").write_text(json.dumps({"stage": "model", "model": {"kind": kind}}))
        runs.append(tmp_path / kind)
    seen = []

    def fake_run_trials(trials, *args):
        seen.extend(trials)
        return [TrialOutcome(t, {"best": 1.0, "last": 1.0}) for t in trials]

    monkeypatch.setattr(protocol, "run_trials", fake_run_trials)
    for cross in (False, True):
        seen.clear()
        protocol.sweep_agents(runs, tmp_path / f"agents-{cross}", {"horizon": [5], "penalty": [1.0]},
                              MOPOConfig(), SACConfig(), seeds=2, cross_eval=cross)
        assert len(seen) == 3 + 3  # one point per model, then its selected point once more with seed 1
        for t in seen:
            own = Path(t.params["model_run"])
            if cross:  # the two others, never its own
                assert sorted(Path(p).name for p in t.params["eval_models"]) == sorted(
                    r.name for r in runs if r.name != own.name)
            else:  # trials without it keep the parameters (and so the identities) they always had
                assert "eval_models" not in t.params


def test_the_compute_estimate_sums_every_agent_run_at_its_measured_round_rate():
    from ombrl.experiments.reproduce import PRESETS, estimate, estimate_archs, mopo_updates_per_second

    study = PRESETS["study"]
    archs = estimate_archs(study, ["darmdn", "dmdn", "ens"])
    assert archs["ens"]["hidden"] == 500 and archs["darmdn"]["hidden"] == 200  # the paper's Table 4
    seen = []

    def rate(model: dict, mopo: dict) -> float:  # h = 5 rounds at 100 updates/s, h = 50 at 200
        seen.append((model["kind"], mopo["horizon"], mopo["rollout_batch"], mopo.get("heuristic")))
        return 100.0 if mopo["horizon"] == 5 else 200.0

    line = estimate(study, archs, rate)
    # DARMDN and DMDN: 4 points (2000 + 2000 + 1000 + 1000 s) + 2 seed reruns at their mean (1500 s): 9000 s
    # each; ENS: 8 points (x u {ma, esd}) 12000 s + 3000 s; 33000 s in all
    assert "22 MOPO runs x 200,000 SAC updates at 100-200 updates/s" in line and "about 9.2 h" in line
    # one measurement per family and round shape (h 5 with 50K starts, h 50 with 5K): 6 in all
    assert sorted(seen) == sorted((k, h, b, None if k != "ens" else "ma") for k in ("darmdn", "dmdn", "ens")
                                  for h, b in ((5, 50_000), (50, 5_000)))
    quick = estimate_archs(PRESETS["quick"], ["darmdn", "ens"])  # with HPO: the grid's largest point
    assert quick == {"darmdn": {"hidden": 128, "n_layers": 2}, "ens": {"hidden": 256, "n_layers": 2}}
    # the real measurement: a (scaled) MOPO round of the given shape on an untrained model
    r = mopo_updates_per_second({"kind": "dmdn", "hidden": 8, "n_layers": 1},
                                {"horizon": 2, "rollout_batch": 64, "rollout_every": 20}, scale=2)
    assert 0 < r < float("inf")


def test_an_agent_sweep_starts_its_seeds_at_the_given_seed(tmp_path, monkeypatch):
    from ombrl.agents.sac import SACConfig
    from ombrl.experiments import protocol
    from ombrl.experiments.sweep import TrialOutcome
    from ombrl.models import ModelConfig
    from ombrl.mopo.train import MOPOConfig

    model = tmp_path / "model"
    model.mkdir()
    info = {"stage": "model", "model": ModelConfig(kind="dmdn").to_dict()}
    (model / "run.json").write_text(json.dumps(info))
    ran: list[list[int]] = []

    def run_trials(trials, *args, **kwargs):  # the engine stands in: a point's best is its horizon
        ran.append([t.params["mopo"]["seed"] for t in trials])
        return [TrialOutcome(t, {"best": t.params["mopo"]["horizon"], "last": 0.0}) for t in trials]

    monkeypatch.setattr(protocol, "run_trials", run_trials)
    grid = {"horizon": [1, 2], "penalty": [1.0]}
    for first, hpo, rest in ((0, [0, 0], [1, 2]), (5, [5, 5], [6, 7])):
        summary = protocol.sweep_agents([model], tmp_path / f"s{first}", grid, MOPOConfig(seed=first),
                                        SACConfig(), seeds=3, engine="sequential")
        assert ran[-2:] == [hpo, rest]
        sel = summary["models"]["model"]["selected_point"]
        assert sel["point"]["horizon"] == 2 and [Path(f).name for f in sel["seeds"]] == [
            f"horizon2-penalty1-s{s}" for s in [first] + rest]
        assert summary.get("first_seed", 0) == first  # written only when not 0: seed-0 summaries unchanged


def test_a_grid_s_best_point_ranks_a_nan_best_agent_last():
    from ombrl.experiments.protocol import _best_or_nan_last
    from ombrl.experiments.sweep import Trial, TrialOutcome

    def outcome(best: float) -> TrialOutcome:
        return TrialOutcome(Trial("t", "agent", "/t", {}), {"best": best, "last": 0.0})

    pts = [(0, outcome(float("nan"))), (1, outcome(5.0)), (2, outcome(7.0)), (3, outcome(7.0))]
    assert max(pts, key=_best_or_nan_last)[0] == 2  # a diverged first point does not win; ties: the first
    assert max(pts[:1], key=_best_or_nan_last)[0] == 0


def test_a_fresh_machine_resuming_a_study_keeps_the_estimate_its_start_measured(tmp_path):
    from ombrl.experiments.reproduce import recorded_estimate
    from ombrl.runs import write_json

    same = {"preset": "study", "datasets": ["hopper-medium"], "families": ["darmdn"], "seeds": 3}
    out, archive = tmp_path / "runs", tmp_path / "archive"
    assert recorded_estimate(out, archive, same) is None and recorded_estimate(out, None, same) is None
    write_json(archive / "reproduce.json", {**same, "estimate": "compute estimate: 90 updates/s"})
    assert recorded_estimate(out, archive, same) == "compute estimate: 90 updates/s"  # restored from there
    assert recorded_estimate(out, archive, {**same, "seeds": 5}) is None  # another protocol: measure again
    write_json(out / "reproduce.json", {**same, "estimate": "compute estimate: 40 updates/s"})
    assert recorded_estimate(out, archive, same) == "compute estimate: 40 updates/s"  # this machine's own
    write_json(out / "reproduce.json", {**same, "estimate": "compute estimate: not measured (...)"})
    assert recorded_estimate(out, archive, same) == "compute estimate: 90 updates/s"  # the archive's, then
    assert recorded_estimate(out, None, same) is None
    write_json(out / "reproduce.json", {**same, "seeds": 5, "estimate": "compute estimate: 40 updates/s"})
    assert recorded_estimate(out, archive, same) is None  # another protocol's folder: measure again


@pytest.mark.parametrize("kwargs, message", [
    ({"cpus_per_trial": 0}, "cpus per trial must be >= 1"),
    ({"retries": -1}, "retries >= 0"),
    ({"engine": "sequential", "address": "auto"}, "a Ray cluster's address is given"),
    ({"engine": "pool"}, "unknown sweep engine"),
])
def test_run_trials_refuses_engine_settings_no_sweep_can_run_with(kwargs, message, tmp_path):
    from ombrl.experiments.sweep import run_trials

    with pytest.raises(ConfigError, match=re.escape(message)):
        run_trials([], tmp_path, "x", **kwargs)


def test_a_stopped_sweep_says_its_runs_were_stopped_not_that_they_failed(tmp_path, monkeypatch):
    from ombrl.experiments import sweep

    trials = [sweep.Trial(n, "agent", str(tmp_path / n), {}) for n in ("a", "b", "c")]
    outcomes = {"a": sweep.TrialOutcome(trials[0], {"best": 1.0}),
                "b": sweep.TrialOutcome(trials[1], None),  # Ray Tune stopped it: no result, no error
                "c": sweep.TrialOutcome(trials[2], None)}
    def run_trials(ts, *args, **engine):
        return [outcomes[t.name] for t in ts]

    monkeypatch.setattr(sweep, "run_trials", run_trials)
    with pytest.raises(ConfigError) as e:
        sweep.run_all(trials, tmp_path, "s")
    assert e.value.message == "2 run(s) stopped before they finished: b, c"
    assert "resume them, each from its last checkpoint" in e.value.hint
    outcomes["c"] = sweep.TrialOutcome(trials[2], None, error="boom")
    with pytest.raises(ConfigError) as e:
        sweep.run_all(trials, tmp_path, "s")
    assert e.value.message == ("1 run(s) failed: c (their errors are above); "
                               "1 run(s) stopped before they finished: b")
    assert "retry them" in e.value.hint
    outcomes.update(b=sweep.TrialOutcome(trials[1], {"best": 2.0}),
                    c=sweep.TrialOutcome(trials[2], {"best": 3.0}))
    assert [o.result["best"] for o in sweep.run_all(trials, tmp_path, "s")] == [1.0, 2.0, 3.0]
