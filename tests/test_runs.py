"""The run store: every run-folder file is declared once, read and written through `ombrl.runs`, and what an
archive keeps is what the store declares."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

from ombrl import runs
from ombrl.errors import DatasetError
from ombrl.runs import files as rf

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "ombrl"
STORE = SRC / "runs"
NAMES = {f.name for f in rf.FILES + rf.SWEEP_SUMMARIES if "." in f.name}
JSON_CALLS = {"loads", "load", "dumps", "dump"}


def _docstrings(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        for stmt in body if isinstance(body, list) else []:
            if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant):
                ids.add(id(stmt.value))
    return ids


def store_bypasses(path: Path) -> list[str]:
    """`file:line` of every place in `path` that spells a run-folder file's name (outside docstrings), or that
    parses or writes JSON of a path it builds itself: both are the store's job."""
    tree = ast.parse(path.read_text())
    skip = _docstrings(tree)
    out = []
    for n in ast.walk(tree):
        if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in skip:
            if n.value in NAMES or any(n.value.endswith("/" + name) for name in NAMES):
                out.append(f"{path.relative_to(ROOT)}:{n.lineno}: names {n.value!r}")
        if (isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute) and n.func.attr in JSON_CALLS
                and isinstance(n.func.value, ast.Name) and n.func.value.id == "json" and n.args
                and any(isinstance(a, ast.Attribute) and a.attr in ("read_text", "read_bytes")
                        for a in ast.walk(n.args[0]))):
            out.append(f"{path.relative_to(ROOT)}:{n.lineno}: parses a file's JSON itself")
    return out


# The format owners of files that are not run-folder records: a checkpoint's metadata (ombrl.checkpoint),
# an actor file's description (agents/io.py), a Minari dataset's metadata, a grid file, the shipped
# checksum table and policy descriptions.
NOT_RUN_FILES = {"checkpoint.py", "agents/io.py", "data/minari_io.py", "experiments/grids.py",
                 "behavior/canonical.py", "behavior/select.py"}


def test_no_module_outside_the_store_reads_a_run_folder_file_itself():
    found = []
    for p in sorted(SRC.rglob("*.py")):
        rel = str(p.relative_to(SRC))
        if p.is_relative_to(STORE):
            continue
        found += [u for u in store_bypasses(p) if rel not in NOT_RUN_FILES or "names" in u]
    for p in sorted((ROOT / "bench").rglob("*.py")):
        found += [u for u in store_bypasses(p) if "names" in u]
    assert not found, "read and write run-folder files through ombrl.runs:\n" + "\n".join(found)


def test_the_rule_catches_a_bypass(tmp_path):
    f = ROOT / "bench" / "_probe_store.py"
    try:
        f.write_text('"""curve.jsonl in a docstring is fine."""\nimport json\n\n\ndef f(run):\n'
                     '    a = run / "curve.jsonl"\n    return json.loads((run / "x").read_text()), a\n')
        assert store_bypasses(f) == ["bench/_probe_store.py:6: names 'curve.jsonl'",
                                     "bench/_probe_store.py:7: parses a file's JSON itself"]
    finally:
        f.unlink()
    assert not list((ROOT / "results").rglob("*.py")), "code lives in src/, bench/ and tests/, not results/"


def test_every_declared_file_is_distinct_and_documented():
    names = [f.name for f in rf.FILES + rf.SWEEP_SUMMARIES]
    assert len(names) == len(set(names))
    assert all(f.doc for f in rf.FILES + rf.SWEEP_SUMMARIES)
    # the archive's lists are the store's: a file is archived by being declared so
    from ombrl.experiments import archive

    assert set(archive.SUMMARY_FILES) == {f.name for f in rf.FILES if f.archived and f is not rf.FIGURES}
    assert set(archive.INFLIGHT_FILES) | {rf.ACTORS.name, rf.PORTABLE.name} == {
        f.name for f in rf.FILES if f.inflight}


def test_a_declared_summary_file_is_archived_and_restored(tmp_path, monkeypatch):
    from ombrl.experiments.archive import archive_trial, restore

    new = rf.RunFile("extra.json", "a file a new estimator writes", archived=True)
    monkeypatch.setattr(rf, "SUMMARY", (*rf.SUMMARY, new))
    run = tmp_path / "runs" / "t"
    runs.claim_run(run, "mopo", {"x": 1})
    rf.write_record(run, new, {"value": 3})
    rf.write_record(run, rf.TRIAL, {"name": "t", "kind": "agent", "params": {}, "result": {}})
    archive_trial(run, tmp_path / "runs", tmp_path / "archive")
    assert rf.read_record(tmp_path / "archive" / "t", new) == {"value": 3}
    fresh = tmp_path / "fresh"
    restore(tmp_path / "archive", fresh)
    assert rf.read_record(fresh / "t", new) == {"value": 3}


def test_lines_keep_every_record_and_leave_out_only_a_torn_line(tmp_path):
    rows = [{"updates": 10, "normalized": 1.5}, {"updates": 20, "normalized": 2.5}]
    rf.write_lines(tmp_path, rf.CURVE, rows)
    assert rf.read_curve(tmp_path) == rows
    with open(rf.CURVE.path(tmp_path), "a") as f:
        f.write('{"updates": 3')  # a kill mid-append: its resume rewrites the file
    assert rf.read_curve(tmp_path) == rows
    rf.CURVE.path(tmp_path).write_text('{"updates": 1}\nnot json\n{"updates": 2}\n')
    with pytest.raises(DatasetError, match="line 2 of 3 is not JSON"):
        rf.read_curve(tmp_path)  # damage inside a rewritten file is named, never skipped
    rf.append_lines(tmp_path, rf.FQE, [{"updates": 1}])
    with open(rf.FQE.path(tmp_path), "a") as f:
        f.write('{"upd')  # torn, then ended by the next append: skipped wherever it is
    rf.append_lines(tmp_path, rf.FQE, [{"updates": 2}])
    assert rf.read_lines(tmp_path, rf.FQE) == [{"updates": 1}, {"updates": 2}]
    assert rf.read_lines(tmp_path / "none", rf.FQE) == []


def test_records_are_atomic_json_and_a_damaged_one_reads_as_none(tmp_path):
    rf.write_record(tmp_path, rf.RESULTS, {"best": {"updates": 1}})
    assert json.loads(rf.RESULTS.path(tmp_path).read_text()) == {"best": {"updates": 1}}
    rf.RESULTS.path(tmp_path).write_text("{")
    assert rf.read_results(tmp_path) is None
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file left behind


def test_provenance_is_an_argument(tmp_path):
    runs.claim_run(tmp_path / "a", "model", {"k": 1}, command="ombrl train-model --dataset d.hdf5")
    assert runs.read_run(tmp_path / "a")["command"] == "ombrl train-model --dataset d.hdf5"
    runs.claim_run(tmp_path / "b", "model", {"k": 1})
    assert "command" not in runs.read_run(tmp_path / "b")
    assert not hasattr(runs, "COMMAND") and not hasattr(runs.folder, "COMMAND")


def test_a_portable_checkpoint_is_read_without_a_template(tmp_path):
    from ombrl.checkpoint import Checkpointer

    Checkpointer.file(rf.PORTABLE.path(tmp_path), meta_key="log").save({"w": [1.0, 2.0]}, {"updates": 7})
    assert rf.portable_progress(tmp_path) == {"updates": 7}
    assert rf.portable_progress(tmp_path / "none") is None


def _compute_lines(folder: Path, lines: list[str]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    rf.COMPUTE.path(folder).write_text("".join(line + "\n" for line in lines))


def test_a_runs_compute_sums_every_recorded_stretch_over_its_starts(tmp_path):
    from ombrl.runs.records import TrainingCompute

    assert TrainingCompute.read(tmp_path) is None  # a run from before the record
    a, b = '"start": "2026-01-01T00:00:00.000+00:00"', '"start": "2026-01-02T00:00:00.000+00:00"'
    _compute_lines(tmp_path / "r", [f'{{{a}, "from": 0, "updates": 10, "seconds": 40.0}}',
                                    f'{{{a}, "from": 10, "updates": 20, "seconds": 20.0}}',
                                    '{"start": "torn", "from": 2',  # a kill mid-append
                                    # the next start resumed from 10: updates 10-20 are run twice
                                    f'{{{b}, "from": 10, "updates": 30, "seconds": 60.0}}'])
    c = TrainingCompute.read(tmp_path / "r")
    assert (c.seconds, c.updates, c.first, c.starts) == (120.0, 40, 0, 2)
    assert c.rate == pytest.approx(40 / 120)
    # a run that began recording after its first start covers only its later part
    _compute_lines(tmp_path / "late", [f'{{{b}, "from": 100000, "updates": 110000, "seconds": 300}}'])
    assert TrainingCompute.read(tmp_path / "late").first == 100000
