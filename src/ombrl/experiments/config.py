"""Experiment files: a named experiment as a TOML file (`experiments/NAME.toml`), read by `ombrl run`.

    name = "study"                 # optional: the file's name without .toml
    kind = "reproduce"
    out = "runs/study"             # optional: runs/NAME
    archive = "results/study/runs" # optional: results/NAME/runs
    report = "results/study"       # optional: results/NAME

    [reproduce]
    preset = "study"
    datasets = ["hopper-medium"]   # optional overrides of the preset: datasets, models, seeds, seed,
    stop_after = "agents"          # stop_after

or kind = "stable" with a [stable] table: the stable-agents experiment (`ombrl.experiments.stable`, whose
`read_stable` documents and checks its keys; experiments/stable.toml is one); or kind = "runs" with a [runs]
table: named model and MOPO runs (`ombrl.experiments.listed`; experiments/learning-check.toml is one).

Paths are relative to the folder `ombrl run` runs in (the repository root), as the CLI's are: the report
records the archive's path as given, so the committed reports name `results/NAME/runs`.
"""

from __future__ import annotations

import copy
import json
import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING

from ombrl.errors import ConfigError

if TYPE_CHECKING:
    from ombrl.experiments.listed import RunsSpec
    from ombrl.experiments.stable import StableSpec

KINDS = ("reproduce", "stable", "runs")
"""The kinds of experiment: each has a table of that name holding its settings."""

NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
"""An experiment's name: one folder name (it names its run, archive and report folders)."""


def _where(source: Path, key: str) -> str:
    return f"{source}: {key}"


def _check_type(source: Path, key: str, value: object, kind: type, what: str) -> None:
    """Refuse `value` unless it is a `kind` (a bool is no int here: TOML's true is not a seed)."""
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ConfigError(f"{_where(source, key)} = {value!r} is not {what}", f"write {key} as {what}")


def _check_strings(source: Path, key: str, value: object) -> None:
    if not isinstance(value, tuple) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{_where(source, key)} = {value!r} is not a list of strings",
                          f'write {key} as a list of strings, e.g. {key} = ["a", "b"]')


def fail(source: Path, key: str, what: str, fix: str) -> ConfigError:
    """The error of key `key` of file `source`: what is wrong with it and how to fix it."""
    return ConfigError(f"{source}: {key}: {what}", fix)


def check_table(source: Path, key: str, raw: object, known: tuple[str, ...],
                required: tuple[str, ...]) -> dict:
    """`raw`, the table at `key`, refused unless it is a table of known keys holding the required ones."""
    if not isinstance(raw, dict):
        raise fail(source, key, f"{raw!r} is not a table", f"write it as a [{key}] table")
    unknown = sorted(set(raw) - set(known))
    if unknown:
        raise fail(source, key, f"unknown key(s) {', '.join(unknown)}", f"use some of: {', '.join(known)}")
    missing = [k for k in required if k not in raw]
    if missing:
        raise fail(source, key, f"missing {', '.join(missing)}", f"add {', '.join(missing)} to [{key}]")
    return raw


def check_int(source: Path, key: str, v: object, least: int = 0) -> int:
    """`v`, refused unless it is an integer (a TOML true is none) of at least `least`."""
    if not isinstance(v, int) or isinstance(v, bool) or v < least:
        raise fail(source, key, f"{v!r} is not an integer >= {least}", f"write {key} as such an integer")
    return v


def settings_text(settings: dict, empty: str) -> str:
    """A plan's line of settings: "horizon 50, penalty 1.0" (`empty` for none)."""
    return ", ".join(f"{k} {v}" for k, v in settings.items()) or empty


def _refuse_unknown(source: Path, table: str, given: dict, known: list[str]) -> None:
    unknown = sorted(set(given) - set(known))
    if unknown:
        where = f"[{table}]" if table else "the top level"
        raise ConfigError(f"{source}: unknown key(s) {', '.join(unknown)} at {where}",
                          f"use some of: {', '.join(known)} (a misspelt key would be ignored otherwise)")


@dataclass(frozen=True)
class ReproduceSpec:
    """An experiment of kind "reproduce": an `ombrl reproduce` preset and the options that change it."""

    source: Path
    """The file it was read from (its errors name it)."""
    preset: str
    """The `ombrl reproduce` preset: quick, study, paper or smoke."""
    datasets: tuple[str, ...] = ()
    """Named datasets to run instead of the preset's (`--datasets`); empty = the preset's."""
    models: tuple[str, ...] = ()
    """Model families to run (`--models`); empty = the preset's."""
    seeds: int = 0
    """Seeds of each selected agent configuration (`--seeds`); 0 = the preset's."""
    seed: int = 0
    """Seed of the datasets and of the model training (`--seed`)."""
    stop_after: str = "agents"
    """models: stop once the final models are trained and scored; agents: run every stage (`--stop-after`)."""

    def __post_init__(self) -> None:
        from ombrl.experiments.reproduce import PRESETS, STAGES
        from ombrl.models.registry import FAMILIES

        src = self.source
        _check_type(src, "reproduce.preset", self.preset, str, "a string")
        if self.preset not in PRESETS:
            raise ConfigError(f"{_where(src, 'reproduce.preset')}: unknown preset {self.preset!r}",
                              f"use one of: {', '.join(PRESETS)}")
        _check_strings(src, "reproduce.datasets", self.datasets)
        _check_strings(src, "reproduce.models", self.models)
        unknown = sorted(set(self.models) - set(FAMILIES))
        if unknown:
            raise ConfigError(f"{_where(src, 'reproduce.models')}: unknown model families {unknown}",
                              f"use some of: {', '.join(FAMILIES)}")
        for key in ("seeds", "seed"):
            value = getattr(self, key)
            _check_type(src, f"reproduce.{key}", value, int, "an integer")
            if value < 0:
                zero = " (0 = the preset's)" if key == "seeds" else ""
                raise ConfigError(f"{_where(src, f'reproduce.{key}')} = {value} is negative",
                                  f"give reproduce.{key} >= 0{zero}")
        _check_type(src, "reproduce.stop_after", self.stop_after, str, "a string")
        if self.stop_after not in STAGES:
            raise ConfigError(f"{_where(src, 'reproduce.stop_after')}: unknown stage {self.stop_after!r}",
                              f"use one of: {', '.join(STAGES)}")


@dataclass(frozen=True)
class Experiment:
    """A named experiment: what it runs, where its runs go, where its results are archived and reported."""

    source: Path
    """The file it was read from (its errors name it, and a run copies it into the report folder)."""
    name: str
    """Its name: the default run, archive and report folders are named by it."""
    kind: str
    """What it runs: "reproduce" (`ombrl reproduce` with a preset), "stable" (the stable-agents
    experiment) or "runs" (named model and MOPO runs)."""
    out: Path
    """Folder of every run, checkpoints included (not committed); default runs/NAME."""
    archive: Path
    """Folder every finished trial's summary is copied to as it lands (committed; a fresh machine restores
    the trials from it), and ARCHIVE-inflight the unfinished ones' with --snapshot; default
    results/NAME/runs."""
    report: Path
    """Folder the report is built into from the archive once a run ends, with a copy of the experiment file
    (NAME.toml); default results/NAME."""
    reproduce: ReproduceSpec | None = None
    """The settings of a "reproduce" experiment."""
    stable: StableSpec | None = None
    """The settings of a "stable" experiment."""
    runs: RunsSpec | None = None
    """The settings of a "runs" experiment."""
    defaults: tuple[str, ...] = field(default=(), compare=False)
    """The folders the file left to their defaults (of out, archive and report), as the plan says."""

    def __post_init__(self) -> None:
        src = self.source
        _check_type(src, "name", self.name, str, "a string")
        if not NAME.fullmatch(self.name):
            raise ConfigError(f"{_where(src, 'name')} = {self.name!r} is not one folder name",
                              "use letters, digits, '.', '_' and '-' (e.g. name = \"study\")")
        _check_type(src, "kind", self.kind, str, "a string")
        if self.kind not in KINDS:
            raise ConfigError(f"{_where(src, 'kind')}: unknown kind {self.kind!r}",
                              f"use one of: {', '.join(KINDS)}")
        for key in ("out", "archive", "report"):
            _check_type(src, key, getattr(self, key), Path, "a path (a string)")
        if getattr(self, self.kind) is None:
            raise ConfigError(f"{src}: kind {self.kind!r} without its settings", f"add a [{self.kind}] table")

    def reproduce_args(self) -> list[str]:
        """The `ombrl reproduce` options this experiment runs with (what `--dry-run` says it equals)."""
        r = self.reproduce
        assert r is not None, "only a reproduce experiment has reproduce options"
        args = ["--preset", r.preset, "--out", str(self.out), "--archive", str(self.archive)]
        if r.datasets:
            args += ["--datasets", *r.datasets]
        if r.models:
            args += ["--models", *r.models]
        for key, value, default in (("seeds", r.seeds, 0), ("seed", r.seed, 0),
                                    ("stop-after", r.stop_after, "agents")):
            if value != default:
                args += [f"--{key}", str(value)]
        return args

    def plan(self) -> list[str]:
        """What a run of this experiment does, from its file (without the compute estimate, which
        `reproduce` measures)."""
        import shlex

        from ombrl.experiments.reproduce import PRESETS, run_families

        default = {k: " (default)" if k in self.defaults else "" for k in ("out", "archive", "report")}
        if self.stable is not None or self.runs is not None:
            from ombrl.experiments import listed, stable

            lines = (stable.plan_lines(self.stable) if self.stable is not None
                     else listed.plan_lines(self.runs))
            report = "report.md" if self.stable is None else \
                "screening.md" + (", block.md" if "block" in self.stable.stages else "")
            return [f"experiment {self.name} ({self.source}): {self.kind}", *lines,
                    f"  runs: {self.out}{default['out']}",
                    f"  archive: {self.archive}{default['archive']} (unfinished trials: "
                    f"{self.archive}-inflight)",
                    f"  report: {self.report}{default['report']} ({report}, built from the archive "
                    f"when a run ends, with {self.name}.toml)"]
        r = self.reproduce
        assert r is not None
        preset = PRESETS[r.preset]
        datasets = r.datasets or preset.datasets
        cut = preset.cut.replace("{datasets}", ", ".join(datasets))
        return [
            f"experiment {self.name} ({self.source}): {self.kind}, preset {r.preset}",
            f"  datasets: {', '.join(datasets)}",
            f"  model families: {', '.join(sorted(run_families(preset, r.models)))}",
            f"  seeds per selected agent configuration: {r.seeds or preset.seeds}",
            f"  stops after: {r.stop_after}",
            f"  cut from the paper's protocol: {cut}",
            f"  runs: {self.out}{default['out']}",
            f"  archive: {self.archive}{default['archive']} (unfinished trials with --snapshot: "
            f"{self.archive}-inflight)",
            f"  report: {self.report}{default['report']} (built from the archive when a run ends, with "
            f"{self.name}.toml)",
            f"  same as: {shlex.join(['ombrl', 'reproduce', *self.reproduce_args()])}",
        ]


_TOP = ["name", "kind", "out", "archive", "report", *KINDS]
"""The keys an experiment file may have at its top level."""


def load_experiment(path: Path, text: str | None = None) -> Experiment:
    """Read and validate the experiment file `path` (TOML; `text`: its content as given instead of the
    file's); a `ConfigError` names the file, the key and the fix of anything wrong."""
    path = Path(path)
    if text is None and not path.is_file():
        raise ConfigError(f"experiment file {path} not found",
                          "give the path of an experiment's .toml file, e.g. experiments/study.toml")
    try:
        raw = tomllib.loads(path.read_text() if text is None else text)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path} is not valid TOML: {e}",
                          "fix the file's syntax (https://toml.io)") from None
    _refuse_unknown(path, "", raw, _TOP)
    if "kind" not in raw:
        raise ConfigError(f"{path}: no kind", f'add kind = "{KINDS[0]}" (one of: {", ".join(KINDS)})')
    kind = raw["kind"]
    _check_type(path, "kind", kind, str, "a string")
    if kind not in KINDS:
        raise ConfigError(f"{_where(path, 'kind')}: unknown kind {kind!r}", f"use one of: {', '.join(KINDS)}")
    other = [k for k in KINDS if k in raw and k != kind]
    if other:
        raise ConfigError(f"{path}: a [{other[0]}] table in an experiment of kind {kind!r}",
                          f"drop the table, or set kind = {other[0]!r}")
    if kind not in raw:
        raise ConfigError(f"{path}: kind {kind!r} without its [{kind}] table",
                          f"add a [{kind}] table with its settings (e.g. experiments/"
                          f"{'stable' if kind == 'stable' else 'study'}.toml)")
    table = raw[kind]
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: {kind} = {table!r} is not a table", f"write it as a [{kind}] table")
    if kind == "stable":
        from ombrl.experiments.stable import read_stable

        specs = {"stable": read_stable(path, table)}
    elif kind == "runs":
        from ombrl.experiments.listed import read_runs

        specs = {"runs": read_runs(path, table)}
    else:
        known = [f.name for f in fields(ReproduceSpec) if f.name != "source"]
        _refuse_unknown(path, kind, table, known)
        if "preset" not in table:
            raise ConfigError(f"{path}: [{kind}] has no preset",
                              'add preset = "study" (or quick, paper, smoke)')
        # lists become tuples (the spec is frozen); anything else is passed as read, for the checks to refuse
        specs = {"reproduce": ReproduceSpec(source=path, **{k: tuple(v) if isinstance(v, list) else v
                                                            for k, v in table.items()})}
    name = raw.get("name", path.stem)
    folders = {"out": f"runs/{name}", "archive": f"results/{name}/runs", "report": f"results/{name}"}
    given = {}
    for key, default in folders.items():
        value = raw.get(key, default)
        _check_type(path, key, value, str, "a path (a string)")
        if not value:
            raise ConfigError(f"{_where(path, key)} is empty",
                              f"give a folder, or drop the key for {default}")
        given[key] = Path(value)
    return Experiment(source=path, name=name, kind=kind, **specs, **given,
                      defaults=tuple(k for k in folders if k not in raw))


RETARGETED_STAGES = ("models", "block")
"""What a stable experiment runs on another dataset: its finals and the block (the screening chose the
block's levers on the file's own dataset)."""


def _renamed(folder: Path, own: str, dataset: str) -> Path | None:
    """`folder` with its one part named `own` renamed `dataset` (None: no such part, or several)."""
    parts = folder.parts
    at = [i for i, p in enumerate(parts) if p == own]
    if len(at) != 1:
        return None
    return Path(*parts[:at[0]], dataset, *parts[at[0] + 1:])


def on_dataset(path: Path, dataset: str) -> tuple[Experiment, str]:
    """The stable experiment of file `path` run on the named dataset `dataset` instead of its own: the part
    of its out, archive and report folders named after its dataset is renamed `dataset`, and its stages
    become `RETARGETED_STAGES`. Returns it and the text of its experiment file (the file's, with those keys
    rewritten), which the report folder keeps, so `ombrl run` of that copy runs the same experiment."""
    from ombrl.behavior.named import parse_name

    path = Path(path)
    exp = load_experiment(path)
    if exp.stable is None:
        raise ConfigError(f"--dataset retargets a stable experiment, and {path} is of kind {exp.kind!r}",
                          "drop --dataset, or set the file's dataset")
    parse_name(dataset)  # an unknown name fails here, before any folder is named after it
    own = exp.stable.dataset
    text = path.read_text()
    raw = tomllib.loads(text)
    want = copy.deepcopy(raw)
    for key in ("out", "archive", "report"):
        folder = getattr(exp, key)
        renamed = _renamed(folder, own, dataset) if key in raw else None
        if renamed is None:
            raise ConfigError(f"{path}: its {key} folder {folder} does not have one part named after its "
                              f"dataset {own!r}, so --dataset cannot tell where {dataset}'s would go",
                              "copy the file, set its dataset and folders, and run the copy")
        want[key] = str(renamed)
    want["stable"].update(dataset=dataset, stages=list(RETARGETED_STAGES))
    table, lines = "", []
    for line in text.splitlines():
        head = re.match(r"\s*\[([^\]]+)\]", line)
        table = head.group(1).strip() if head else table
        m = re.match(r"(\s*)(dataset|out|archive|report|stages)(\s*=\s*)", line)
        scope = want if table == "" else want["stable"] if table == "stable" else None
        if m and scope is not None and m.group(2) in scope and (table == "") == (m.group(2) in (
                "out", "archive", "report")):
            line = f"{m.group(1)}{m.group(2)}{m.group(3)}{json.dumps(scope[m.group(2)])}"
        lines.append(line)
    note = f"# {path} on {dataset}: `ombrl run {path} --dataset {dataset}` wrote this copy of it"
    new = "\n".join([note, *lines]) + "\n"
    try:
        same = tomllib.loads(new) == want
    except tomllib.TOMLDecodeError:  # e.g. a value over several lines, of which only the first was rewritten
        same = False
    if not same:  # a layout the line rewrite does not cover: never run a half-changed file
        raise ConfigError(f"{path}: could not set its dataset and folders to {dataset}'s",
                          "copy the file, set its dataset and folders, and run the copy")
    return load_experiment(path, new), new
