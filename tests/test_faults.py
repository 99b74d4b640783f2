"""kill -9 at random points: each long command (train-model, mopo, data train-behavior, reproduce), killed
several times and rerun, ends as an uninterrupted run, and no kill leaves a torn JSON file or a half-claimed
run folder."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from ombrl.cli import main
from ombrl.runs import COMPUTE, TrainingCompute, read_lines

KILLS = 2  # kill points per command: each costs a start-up and the work it undoes


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "ombrl.cli", *args]


def _env() -> dict:
    return {**os.environ, "JAX_PLATFORMS": "cpu"}


def _fingerprint(folder: Path) -> dict[str, str]:
    """sha256 of every file a run keeps, except those that hold wall-clock times (TensorBoard event files,
    compute.jsonl); of run.json, all but the command line (it names the run's folder)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file() and "tfevents" not in p.name and p.name != COMPUTE.name:
            data = p.read_bytes()
            if p.name == "run.json":
                data = json.dumps({k: v for k, v in json.loads(data).items() if k != "command"}).encode()
            out[str(p.relative_to(folder))] = hashlib.sha256(data).hexdigest()
    return out


def _run_folders(out: Path, sweep: bool) -> list[Path]:
    """The run folders under `out`: `out` itself for one command; for a sweep, every trial's that has
    started (a trial's attempts log is written beside its folder before the folder is claimed)."""
    if not sweep:
        return [out]
    return [p.with_name(p.name.removesuffix(".attempts.log")) for p in out.rglob("*.attempts.log")]


def check_intact(out: Path, sweep: bool = False) -> None:
    """What a kill may leave: every JSON (and JSON Lines) file whole, and every run folder absent, empty or
    claimed by a whole run.json; the atomic writes' temporary files are the only partial files."""
    for p in out.rglob("*.json"):
        json.loads(p.read_text())
    for p in out.rglob("*.jsonl"):
        for line in p.read_text().splitlines():
            json.loads(line)
    for folder in _run_folders(out, sweep):
        if folder.is_dir() and any(folder.iterdir()):
            assert "identity_hash" in json.loads((folder / "run.json").read_text()), f"{folder} half-claimed"


def _progress(out: Path) -> int:
    """Bytes the run has written so far (checkpoints, temporary files included; not event files). The run
    is live: a file or folder (an old checkpoint it rotates out) may vanish while this walks."""
    total = 0
    for root, _, files in os.walk(out):  # a folder removed mid-walk is skipped (onerror: none)
        for name in files:
            if "tfevents" not in name:
                with contextlib.suppress(FileNotFoundError):
                    total += os.stat(os.path.join(root, name)).st_size
    return total


def kill_chain(cmd: list[str], out: Path, seed: int, final_size: int | None = None, span: float = 0.0,
               kills: int = KILLS, sweep: bool = False, after_kill: Callable[[], None] | None = None,
               finish_here: bool = False) -> int:
    """Start `cmd` and SIGKILL it at a random point, check what it left (and call `after_kill`), and again,
    `kills` times; then run it to the end. The point: once the run has written a random number of bytes
    between what it holds and `final_size` (the uninterrupted run's total) and a random fraction of a second
    more; without `final_size`, a random time within the first `span` seconds. `sweep`: `out` holds trials'
    run folders, not one run. `finish_here`: the last run is in this process (no start-up; `cmd` must be
    `_cli`'s). Returns how many kills hit a running process."""
    rng = np.random.default_rng(seed)
    hits = 0
    for _ in range(kills):
        held = _progress(out)
        target = rng.uniform(held, max(held, final_size or 0))  # a run mid-way may hold more than at its end
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=_env())
        if final_size is None:
            try:
                proc.wait(timeout=rng.uniform(0.1, 1.0) * span)
            except subprocess.TimeoutExpired:
                pass
        else:
            while proc.poll() is None and _progress(out) < target:
                time.sleep(0.02)
            time.sleep(rng.uniform(0, 0.5))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            hits += 1
        _, err = proc.communicate()
        assert proc.returncode in (0, -signal.SIGKILL), err[-3000:]
        check_intact(out, sweep)
        if after_kill is not None:
            after_kill()
    if finish_here:
        main(cmd[3:])
        return hits
    res = subprocess.run(cmd, capture_output=True, text=True, env=_env())
    assert res.returncode == 0, res.stderr[-3000:]
    return hits


@pytest.fixture(scope="module")
def hopper(tmp_path_factory):
    data = tmp_path_factory.mktemp("d") / "hopper-random.hdf5"
    main(["data", "make", "hopper-random", "--steps", "2000", "--out", str(data), "--no-progress"])
    return data


@pytest.fixture(scope="module")
def model_run(hopper, tmp_path_factory):
    run = tmp_path_factory.mktemp("m") / "model"
    main(["train-model", "--dataset", str(hopper), "--model", "ens", "--n-members", "2", "--hidden", "16",
          "--n-layers", "1", "--max-epochs", "1", "--out", str(run), "--no-progress"])
    return run


def _commands(name: str, hopper: Path, model_run: Path, out: Path) -> list[str]:
    if name == "train-model":
        return _cli("train-model", "--dataset", str(hopper), "--model", "darmdn", "--hidden", "16",
                    "--n-layers", "1", "--max-epochs", "6", "--out", str(out), "--no-progress")
    if name == "mopo":
        return _cli("mopo", "--model", str(model_run), "--horizon", "2", "--penalty", "1", "--rollout-batch",
                    "100", "--rollout-every", "50", "--n-updates", "400", "--eval-every", "200",
                    "--eval-episodes", "2", "--checkpoint-every", "100", "--hidden", "16",
                    "--batch-size", "32", "--out", str(out), "--no-progress")
    return _cli("data", "train-behavior", "--env", "hopper", "--total-steps", "2000", "--learning-starts",
                "500", "--eval-every", "1000", "--eval-episodes", "1", "--checkpoint-every", "500",
                "--hidden", "16", "--batch-size", "32", "--out", str(out), "--no-progress")


@pytest.mark.slow  # each command runs KILLS + 2 times
@pytest.mark.filterwarnings("ignore:os.fork")  # the subprocesses exec at once
@pytest.mark.parametrize("name", ["train-model", "mopo", "data train-behavior"])
def test_a_command_killed_at_random_points_ends_as_an_uninterrupted_run(name, hopper, model_run, tmp_path):
    ref = tmp_path / "ref"
    main(_commands(name, hopper, model_run, ref)[3:])  # uninterrupted, in this process: no start-up
    if name == "mopo":  # what `ombrl mopo` leaves
        res = json.loads((ref / "results.json").read_text())
        assert res["updates"] == 400 and len((ref / "curve.jsonl").read_text().splitlines()) == 2
        assert (ref / "curve.png").stat().st_size > 1000 and (ref / "diagnostics.png").stat().st_size > 1000
        assert np.isfinite(res["best"]["normalized"])
    out = tmp_path / "killed"
    hits = kill_chain(_commands(name, hopper, model_run, out), out, seed=len(name),
                      final_size=_progress(ref))
    assert hits >= 1  # at least one kill landed mid-run (the seeds are fixed: this is not luck)
    assert _fingerprint(out) == _fingerprint(ref)
    assert not list(out.rglob(".*.tmp*"))  # a rerun removes the temporary files a kill left
    if name == "mopo":  # its cost: every start's stretches, from 0, the updates a kill lost counted again
        cost, lines = TrainingCompute.read(out), read_lines(out, COMPUTE)
        assert cost.first == 0 and lines[-1]["updates"] == 400 and cost.updates >= 400
        assert 1 <= cost.starts <= hits + 1 and TrainingCompute.read(ref).starts == 1


@pytest.mark.slow  # every stage of the protocol: killed twice, then to the end, then once more
def test_reproduce_killed_at_random_points_ends_as_uninterrupted_and_reruns_nothing(tmp_path, monkeypatch,
                                                                                   capsys):
    from ombrl.experiments.sweep import Trial, execute_trial

    monkeypatch.setenv("OMBRL_DATA", str(tmp_path / "cache"))  # the subprocesses inherit it
    out = tmp_path / "rep"
    # one seed: the seeds stage's trials are the grid's agent trials again (test_sweep.py reruns a point with
    # seeds), and each costs the test about 6 CPU s
    args = ["reproduce", "--preset", "smoke", "--seeds", "1", "--out", str(out), "--no-ray"]
    def starts() -> dict[str, int]:
        """Starts of each trial so far, by its folder (a line of its attempts log each)."""
        return {str(p.relative_to(out)).removesuffix(".attempts.log"): len(p.read_text().splitlines())
                for p in out.rglob("*.attempts.log")}

    finished_at_kill: list[dict[str, int]] = []

    def finished() -> None:
        n = starts()
        finished_at_kill.append({f: n[f] for f in n if (out / f / "trial.json").is_file()})

    hits = kill_chain(_cli(*args), out, seed=1, span=30.0, kills=2, sweep=True, finish_here=True,
                      after_kill=finished)
    assert hits == 2
    report = json.loads((out / "report" / "report.json").read_text())
    assert sorted(r["model"] for r in report["table2"]) == ["darmdn", "dmdn", "ens"]
    assert all(len(r["best"]) == 1 for r in report["table2"])  # --seeds 1
    agents = sorted(out.glob("*/agents/*/*/config.json"))
    assert agents and all(json.loads(p.read_text())["sac"]["hidden"] == 32 for p in agents)  # preset's SAC
    for f in ("report.md", "index.html", "tables.tex"):
        assert (out / "report" / f).stat().st_size > 0
    logs = starts()
    assert logs and max(logs.values()) <= 1 + hits  # a trial starts at most once per run of the command
    for done in finished_at_kill:  # a trial finished before a kill never starts again
        assert {f: logs[f] for f in done} == done
    # each trial a kill interrupted ends as it ends uninterrupted: run it again, alone, in a fresh folder
    for f in [f for f, n in logs.items() if n > 1]:  # one per kill at most: --no-ray runs one at a time
        rec = json.loads((out / f / "trial.json").read_text())
        assert rec["timing"]["starts"] == logs[f]  # its record counts the interruption it resumed from
        alone = Trial(rec["name"], rec["kind"], str(tmp_path / "alone" / f), rec["params"])
        assert execute_trial(alone) == rec["result"]
    first = json.loads((out / "reproduce.json").read_text())["estimate"]
    assert "updates/s" in first  # measured on MOPO rounds of each family and grid point
    capsys.readouterr()
    main(args)
    assert starts() == logs  # nothing ran again
    assert json.loads((out / "reproduce.json").read_text())["estimate"] == first  # nor was it measured again
    assert "reused" in capsys.readouterr().out
