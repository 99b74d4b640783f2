"""`ombrl run EXPERIMENT.toml`: the committed experiment files, the plan, the run it starts, and bad files."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from ombrl.cli import main
from ombrl.experiments import reproduce as reproduce_module
from ombrl.experiments.config import load_experiment
from ombrl.pinning import ONE_THREAD_XLA

REPO = Path(__file__).resolve().parents[1]
EXPERIMENTS = sorted((REPO / "experiments").glob("*.toml"))
STUDY = REPO / "experiments" / "study.toml"


@pytest.mark.parametrize("path", EXPERIMENTS, ids=lambda p: p.name)
def test_every_committed_experiment_loads(path):
    exp = load_experiment(path)
    # its runs live under runs/, its archive and report under results/ (what the repository commits)
    assert exp.name == path.stem and exp.out.parts[0] == "runs"
    assert exp.archive.parts[0] == "results" and exp.report.parts[0] == "results"


def test_the_study_file_is_the_study(monkeypatch, tmp_path, capsys):
    exp = load_experiment(STUDY)
    assert (exp.out, exp.archive, exp.report) == (Path("runs/study"), Path("results/study/runs"),
                                                   Path("results/study"))
    assert exp.reproduce_args() == ["--preset", "study", "--out", "runs/study", "--archive",
                                    "results/study/runs"]


def test_dry_run_prints_the_plan_without_running_anything(monkeypatch, tmp_path, capsys):
    # the estimate's rate is measured by a MOPO round; a fixed one keeps this test free of JAX work
    monkeypatch.setattr(reproduce_module, "mopo_updates_per_second", lambda model, mopo, sac=None: 100.0)
    monkeypatch.chdir(tmp_path)
    main(["run", str(STUDY), "--dry-run", "--snapshot-every", "10"])
    out = capsys.readouterr().out.replace("\n", " ")
    for line in ("experiment study", "preset study", "datasets: hopper-medium",
                 "model families: darmdn, dmdn, ens", "seeds per selected agent configuration: 3",
                 "stops after: agents", "200K SAC updates per agent", "runs: runs/study",
                 "archive: results/study/runs", "report: results/study",
                 "same as: ombrl reproduce --preset study --out runs/study --archive results/study/runs",
                 "compute estimate: 22 MOPO runs x 200,000 SAC updates at 100-100 updates/s"):
        assert line in out, line
    assert list(tmp_path.iterdir()) == []  # no run folder, archive or report


def _stub_stages(monkeypatch) -> dict:
    """Record what `ombrl run` passes to `reproduce` and `build_report` instead of running them."""
    from ombrl import report

    calls: dict = {}

    def fake_reproduce(*args, **kwargs):
        calls["reproduce"] = (args, kwargs)
        return {"table2": [], "unselected": [], "failures": []}

    monkeypatch.setattr(reproduce_module, "reproduce", fake_reproduce)
    monkeypatch.setattr(report, "build_report", lambda root, out: calls.setdefault("report", (root, out)))
    return calls


def test_run_starts_reproduce_as_the_study_driver_did_and_reports_from_the_archive(monkeypatch, tmp_path):
    calls = _stub_stages(monkeypatch)
    monkeypatch.chdir(tmp_path)
    main(["run", str(STUDY)])
    args, kwargs = calls["reproduce"]
    engine = args[6]
    assert args[:6] == ("study", Path("runs/study"), (), (), 0, 0) and args[7] is False
    assert kwargs == {"stop_after": "agents", "archive": Path("results/study/runs")}
    assert engine["engine"] == "ray" and engine["command"] == f"ombrl run {STUDY}"
    assert calls["report"] == (Path("results/study/runs"), Path("results/study"))
    assert (tmp_path / "results" / "study" / "study.toml").read_bytes() == STUDY.read_bytes()


def test_core_starts_the_process_again_with_one_xla_thread_then_pins_it(monkeypatch, tmp_path):
    calls = _stub_stages(monkeypatch)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    core = min(os.sched_getaffinity(0))

    class Exec(Exception):
        pass

    def fake_execve(path, argv, env):
        calls["exec"] = (argv, env)
        raise Exec

    monkeypatch.setattr(os, "execve", fake_execve)
    bound: list = []
    monkeypatch.setattr(os, "sched_setaffinity", lambda tid, cores: bound.append((tid, cores)))
    with pytest.raises(Exec):
        main(["run", str(STUDY), "--core", str(core), "--nice", "5"])
    argv, env = calls["exec"]
    assert argv[1:] == ["-m", "ombrl.cli", "run", str(STUDY), "--core", str(core), "--nice", "5"]
    assert env["XLA_FLAGS"] == ONE_THREAD_XLA and "reproduce" not in calls
    # bound before it starts again (the new process inherits it), every thread of it
    assert bound and all(c == {core} for _, c in bound) and os.getpid() in {t for t, _ in bound}
    # the process started again: pinned, niced, its trials in-process
    monkeypatch.setenv("XLA_FLAGS", env["XLA_FLAGS"])
    niced: list = []
    monkeypatch.setattr(os, "setpriority", lambda which, tid, value: niced.append((tid, value)))
    bound.clear()
    main(["run", str(STUDY), "--core", str(core), "--nice", "5"])
    assert bound and all(c == {core} for _, c in bound)
    assert (os.getpid(), min(19, os.getpriority(os.PRIO_PROCESS, 0) + 5)) in niced
    assert calls["reproduce"][0][6]["engine"] == "sequential"


def test_snapshot_copies_the_unfinished_trials_into_the_archives_inflight_folder(tmp_path, capsys):
    from test_sweep import portable_bytes

    exp = tmp_path / "exp.toml"
    exp.write_text(f'kind = "reproduce"\nout = "{tmp_path}/runs"\narchive = "{tmp_path}/arch"\n'
                   '[reproduce]\npreset = "study"\n')
    run = tmp_path / "runs" / "hopper-medium" / "agents" / "ens" / "h50"
    run.mkdir(parents=True)
    (run / "run.json").write_text("{}")
    (run / "portable.msgpack").write_bytes(portable_bytes(10000, None))
    main(["run", str(exp), "--snapshot"])
    assert "2 file(s) of unfinished trials written" in capsys.readouterr().out
    copied = tmp_path / "arch-inflight" / "hopper-medium" / "agents" / "ens" / "h50"
    assert (copied / "portable.msgpack").read_bytes() == portable_bytes(10000, None)
    assert not (tmp_path / "results").exists()  # a snapshot builds no report


@pytest.mark.parametrize("text, message", [
    ('kind = "reproduce"\nouts = "runs/x"\n[reproduce]\npreset = "study"\n', "unknown key(s) outs"),
    ('kind = "reproduce"\n[reproduce]\npreset = "study"\nseed = "0"\n', "reproduce.seed = '0' is not an"),
    ('kind = "reproduce"\n[reproduce]\npreset = "study"\nseeds = true\n', "reproduce.seeds = True is not"),
    ('kind = "reproduce"\n[reproduce]\npreset = "study"\ndatasets = "hopper-medium"\n', "not a list"),
    ('kind = "reproduce"\n[reproduce]\npreset = "study"\nstop_afterr = "models"\n',
     "stop_afterr at [reproduce]"),
    ('kind = "reproduce"\n[reproduce]\npreset = "studdy"\n', "unknown preset 'studdy'"),
    ('kind = "reproduce"\n[reproduce]\npreset = "study"\nmodels = ["gp"]\n', "unknown model families"),
    ('kind = "reproduce"\nout = 3\n[reproduce]\npreset = "study"\n', "out = 3 is not a path"),
    ('kind = "sweep"\n', "unknown kind 'sweep'"),
    ('[reproduce]\npreset = "study"\n', "no kind"),
    ('kind = "reproduce"\n', "without its [reproduce] table"),
    ('kind = "reproduce"\n[reproduce]\nseeds = 2\n', "has no preset"),
    ('name = "a/b"\nkind = "reproduce"\n[reproduce]\npreset = "study"\n', "is not one folder name"),
    ('kind = "reproduce\n', "is not valid TOML"),
    (None, "not found"),
])
def test_a_bad_experiment_file_is_a_clean_error(text, message, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    if text is not None:
        path.write_text(text)
    with pytest.raises(SystemExit) as e:
        main(["run", str(path), "--dry-run"])
    assert e.value.code == 2
    err = capsys.readouterr().err.replace("\n", " ")
    assert message in err and "hint:" in err and "Traceback" not in err
    if text is not None:
        assert str(path) in err  # the error names the file


def test_nice_below_zero_is_refused(capsys):
    with pytest.raises(SystemExit) as e:
        main(["run", str(STUDY), "--nice", "-1", "--dry-run"])
    assert e.value.code == 2 and "can only lower its own priority" in capsys.readouterr().err
