"""End-to-end runs of every CLI command, including its error paths (no tracebacks)."""

from __future__ import annotations

import json

import pytest

from ombrl.cli import main


def test_top_level_help(capsys):
    main(["--help"])
    out = capsys.readouterr().out
    assert "data" in out and "demo" in out


def test_data_make_then_info(tmp_path, capsys):
    out = tmp_path / "hr.hdf5"
    main(["data", "make", "hopper-random", "--steps", "300", "--n-envs", "2", "--out", str(out), "--no-progress"])
    assert out.exists()
    capsys.readouterr()
    main(["data", "info", str(out), "--json"])
    info = json.loads(capsys.readouterr().out)
    assert info["transitions"] == 300 and info["env"] == "Hopper-v5"
    assert info["normalized_score_mean"] < 10


def test_data_make_uses_data_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("OMBRL_DATA", str(tmp_path / "cache"))
    main(["data", "make", "hopper-random", "--steps", "50", "--no-progress"])
    assert (tmp_path / "cache" / "hopper-random.hdf5").exists()


@pytest.mark.parametrize("argv, message", [
    (["data", "info", "/nonexistent/x.hdf5"], "dataset file not found"),
    (["data", "make", "hopper-expert"], "only '<env>-random'"),
    (["data", "make", "ant-random"], "unknown environment"),
    (["frobnicate"], "unknown command"),
])
def test_errors_are_clean(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert message in err.replace("\n", " ") and "Traceback" not in err


def test_demo(tmp_path):
    main(["demo", "--out", str(tmp_path), "--steps", "400"])
    report = (tmp_path / "report.md").read_text()
    assert "Round trip write/read identical: True" in report
