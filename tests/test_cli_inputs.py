"""Any options a user types: every command either starts its work or exits 2 with a message; no input gives
a traceback.

Each command's flags come from its dataclass (nested configs flattened, as the CLI spells them), with values
drawn from what users get wrong: negative and zero counts, non-numbers, NaN, unknown names, and paths that
do not exist, are empty, are not HDF5 or are folders that are not runs. The work itself (training, rollouts,
dataset generation, env episodes, trials) is replaced by a sentinel: reaching it means the command accepted
its input and would run.
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ombrl import cli


class _WouldRun(Exception):
    """The command got past its checks into real work."""


def _sentinel(*args, **kwargs):
    raise _WouldRun


WORK = ("ombrl.experiments.train_model.fit", "ombrl.experiments.stages.train_mopo",
        "ombrl.behavior.named.generate", "ombrl.experiments.demo.make_named",
        "ombrl.experiments.play.evaluate_policy", "ombrl.experiments.evaluate.static_metrics",
        "ombrl.behavior.online.train_online", "ombrl.experiments.protocol.run_trials",
        "ombrl.experiments.reproduce.estimate")
"""Where each command's work starts."""


def _commands() -> list[tuple[str, ...]]:
    out = []
    for name, entry in cli.COMMANDS.items():
        out += [(name, sub) for sub in entry] if isinstance(entry, dict) else [(name,)]
    return out


def _command_class(words: tuple[str, ...]) -> type:
    entry = cli.COMMANDS[words[0]]
    return entry[words[1]] if len(words) > 1 else entry


def _flags(cls: type) -> list[tuple[str, object, bool, bool]]:
    """(flag, type, positional, required) of every option of a command dataclass, nested configs
    flattened (they omit their prefix)."""
    hints = typing.get_type_hints(cls, include_extras=True)
    out = []
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        meta = getattr(hint, "__metadata__", ())
        base = typing.get_args(hint)[0] if meta else hint
        if dataclasses.is_dataclass(base):
            out += _flags(base)
            continue
        positional = any("Positional" in repr(m) for m in meta)
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        out.append(("--" + f.name.replace("_", "-"), base, positional, required))
    return out


def _values(tp, bad: dict[str, str]) -> list[str]:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Literal:
        return [str(a) for a in args] + ["bogus"]
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return [v for a in args if a is not type(None) for v in _values(a, bad)]
    if origin is tuple:
        return _values(args[0], bad)
    if tp is bool:
        return []
    if tp is int:
        return ["-1", "0", "2", "x", "1.5"]
    if tp is float:
        return ["-1", "0", "0.5", "nan", "x"]
    if tp is Path:
        return list(bad.values())
    return ["", "bogus", "LR", "hopper-random", "darmdn"]


@pytest.fixture
def bad_inputs(tmp_path, monkeypatch) -> dict[str, str]:
    monkeypatch.chdir(tmp_path)  # default output folders land here
    monkeypatch.setenv("OMBRL_DATA", str(tmp_path / "cache"))
    for target in WORK:
        monkeypatch.setattr(target, _sentinel)
    (tmp_path / "empty.hdf5").write_bytes(b"")
    (tmp_path / "text.hdf5").write_text("not hdf5")
    (tmp_path / "folder").mkdir()
    (tmp_path / "folder" / "run.json").write_text("{ torn")
    return {"missing": str(tmp_path / "missing"), "empty": str(tmp_path / "empty.hdf5"),
            "text": str(tmp_path / "text.hdf5"), "notrun": str(tmp_path), "torn": str(tmp_path / "folder")}


@pytest.mark.parametrize("words", _commands(), ids=" ".join)
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_every_command_runs_or_exits_2_with_a_message(words, bad_inputs, data, capsys):
    argv = list(words)
    for flag, tp, positional, required in _flags(_command_class(words)):
        if not required and not data.draw(st.booleans(), label=flag):
            continue
        values = _values(tp, bad_inputs)
        if tp is bool:
            argv.append(data.draw(st.sampled_from([flag, "--no-" + flag[2:]]), label=flag))
            continue
        value = data.draw(st.sampled_from(values), label=flag)
        argv += [value] if positional else [flag, value]
    try:
        cli.main(argv)
    except _WouldRun:
        return
    except SystemExit as e:
        err = capsys.readouterr().err
        assert e.code in (0, 2), (argv, e.code, err)
        if e.code == 2:  # ombrl's "error: ... hint: ...", or tyro's usage error
            assert err.strip(), argv
        assert "Traceback" not in err, (argv, err)


@pytest.mark.parametrize("argv, flag", [
    (["data", "make", "hopper-random", "--seed", "-1"], "--seed"),
    (["train-model", "--dataset", "d.hdf5", "--model", "dmdn", "--split-seed", "-3"], "--split-seed"),
    (["select", "runs", "--fqe-config.seed", "-2"], "--fqe-config.seed"),  # a nested config's, by its flag
])
def test_a_negative_seed_exits_2_naming_its_flag_before_any_work(argv, flag, bad_inputs, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and f"{flag} must be >= 0" in err and "hint:" in err and "Traceback" not in err
