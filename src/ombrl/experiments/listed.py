"""An experiment of listed runs (`ombrl run FILE.toml`, kind "runs"): named model runs (`ombrl train-model`
+ `ombrl evaluate`) and MOPO runs (`ombrl mopo`) on one named dataset, as sweep trials, so a rerun resumes
the unfinished ones and skips the finished ones, and each is archived as it lands.

    kind = "runs"
    [runs]
    dataset = "hopper-medium"       # a named dataset at its default size (steps = N for another), seed 0
    seeds = [1, 2]                  # optional: every run once per seed, named NAME-sSEED (a run's own
                                    # seeds = [...] overrides it)

    [runs.models.darmdn]            # a model run: ModelConfig and TrainConfig fields, the split, the scoring
    model = {kind = "darmdn", hidden = 200, n_layers = 1, lr = 0.001}
    train = {max_epochs = 40}
    train_subset = 300000           # optional: 0 = all the training split
    evaluate = {max_horizon = 10}   # optional: `ombrl evaluate`'s settings

    [runs.agents.mopo-h20]          # a MOPO run on a model of this file (of its seed) or a model run folder
    model = "darmdn"
    mopo = {horizon = 20, rollout_batch = 12500, penalty = 1.0, n_updates = 300000}
    sac = {}                        # optional: SACConfig fields
    eval_models = []                # optional: model run folders its agents' returns are logged in

The models run first, then the agents.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from ombrl.agents.sac import SACConfig
from ombrl.errors import ConfigError
from ombrl.experiments.archive import archiving
from ombrl.experiments.config import check_int as _int
from ombrl.experiments.config import check_table, settings_text
from ombrl.experiments.config import fail as _fail
from ombrl.experiments.protocol import EVALUATE, _model_trial
from ombrl.experiments.sweep import Trial, run_all
from ombrl.models import ModelConfig, TrainConfig
from ombrl.models.registry import resolve_config
from ombrl.mopo.train import MOPOConfig

SPLIT = {"val_fraction": 0.1, "split_seed": 0, "train_subset": 0}
"""A model run's split where its table gives none (`ombrl train-model`'s defaults)."""


@dataclass(frozen=True)
class ModelRunSpec:
    """One model run of the file."""

    model: dict
    """ModelConfig fields (kind at least)."""
    train: dict
    """TrainConfig fields over the defaults."""
    val_fraction: float
    """Held-out fraction scored by the static metrics."""
    split_seed: int
    """Seed of the split."""
    train_subset: int
    """Transitions of the training split used (0: all)."""
    evaluate: dict
    """`ombrl evaluate`'s settings: max_horizon, n_samples, n_starts, seed."""
    seeds: tuple[int, ...] | None = None
    """Its own seeds instead of the file's (None: the file's)."""


@dataclass(frozen=True)
class AgentRunSpec:
    """One MOPO run of the file."""

    model: str
    """A model run of this file, or the folder of a model run."""
    mopo: dict
    """MOPOConfig fields (unset ones take MOPO's defaults)."""
    sac: dict
    """SACConfig fields over the defaults."""
    eval_models: tuple[str, ...]
    """Model run folders its agents' returns are logged in (for `ombrl select`)."""
    keep_actors: bool
    """Keep every evaluated actor (actors/), as `ombrl mopo --keep-actors`."""
    seeds: tuple[int, ...] | None = None
    """Its own seeds instead of the file's (None: the file's)."""


@dataclass(frozen=True)
class RunsSpec:
    """An experiment of kind "runs"."""

    source: Path
    """The file it was read from (its errors name it)."""
    dataset: str
    """The named dataset (generated, or taken from the cache, seed 0)."""
    steps: int | None
    """Its transitions; None: its default size."""
    seeds: tuple[int, ...]
    """Every run once per seed (NAME-sSEED, the model's training seed, the agent's seed); empty: once, as
    named, with the seeds of its tables."""
    models: dict[str, ModelRunSpec] = field(default_factory=dict)
    """The model runs by name."""
    agents: dict[str, AgentRunSpec] = field(default_factory=dict)
    """The MOPO runs by name."""

    def __post_init__(self) -> None:
        if not self.models and not self.agents:
            raise _fail(self.source, "runs", "no runs",
                        "add a [runs.models.NAME] or [runs.agents.NAME] table")
        both = sorted(set(self.models) & set(self.agents))
        if both:
            raise _fail(self.source, "runs", f"{both} name both a model and an agent",
                        "give each run its own name")
        for name, a in self.agents.items():
            if a.model not in self.models and not (Path(a.model).is_dir() or "/" in a.model):
                raise _fail(self.source, f"runs.agents.{name}.model", f"{a.model!r} is no model of this file",
                            f"name one of {sorted(self.models)}, or give a model run's folder")
        model_trials(self, Path("dataset.hdf5"), Path("runs"))  # a bad option fails before anything trains
        agent_trials(self, Path("runs"))


def _named(name: str, seed: int | None) -> str:
    return name if seed is None else f"{name}-s{seed}"


def _seeds(spec: RunsSpec, run: ModelRunSpec | AgentRunSpec) -> tuple[int | None, ...]:
    seeds = spec.seeds if run.seeds is None else run.seeds
    return seeds or (None,)


def model_trials(spec: RunsSpec, dataset: Path, runs: Path) -> list[Trial]:
    """Every model run (on every seed) as a sweep trial on `dataset`, its folder under `runs`."""
    out = []
    for name, m in spec.models.items():
        for seed in _seeds(spec, m):
            key = f"runs.models.{name}"
            train = {**m.train, **({} if seed is None else {"seed": seed})}
            try:
                # every field spelled out, so a later change of a default cannot pass a trial as finished
                model = resolve_config(ModelConfig.from_dict(m.model)).to_dict()
                train = asdict(TrainConfig(**train))
            except ConfigError as e:
                raise _fail(spec.source, key, e.message, e.hint) from None
            except (TypeError, ValueError) as e:
                raise _fail(spec.source, key, str(e),
                            "fix the option (ModelConfig / TrainConfig fields)") from None
            out.append(_model_trial(_named(name, seed), runs / _named(name, seed), dataset, model, train,
                                    m.val_fraction, m.train_subset, m.split_seed, m.evaluate))
    return out


def agent_trials(spec: RunsSpec, runs: Path) -> list[Trial]:
    """Every MOPO run (on every seed) as a sweep trial, its folder under `runs`; an agent on a model of this
    file uses that model's run of its own seed."""
    out = []
    for name, a in spec.agents.items():
        for seed in _seeds(spec, a):
            key = f"runs.agents.{name}"
            if a.model in spec.models and seed not in _seeds(spec, spec.models[a.model]):
                raise _fail(spec.source, key, f"seed {seed} has no run of model {a.model}",
                            "give the agent the seeds of its model, or the model the agent's")
            model_run = runs / _named(a.model, seed) if a.model in spec.models else Path(a.model)
            try:
                mopo = MOPOConfig(**{**a.mopo, **({} if seed is None else {"seed": seed})}).resolved()
                sac = replace(SACConfig(), **a.sac)
            except ConfigError as e:
                raise _fail(spec.source, key, e.message, e.hint) from None
            except (TypeError, ValueError) as e:
                raise _fail(spec.source, key, str(e),
                            "fix the option (MOPOConfig / SACConfig fields)") from None
            params = {"model_run": str(model_run.resolve()), "mopo": mopo.params(), "sac": sac.identity(),
                      "keep_actors": a.keep_actors}
            if a.eval_models:
                params["eval_models"] = [str(Path(p).resolve()) for p in a.eval_models]
            out.append(Trial(_named(name, seed), "agent", str((runs / _named(name, seed)).resolve()), params))
    return out


def run_listed(spec: RunsSpec, dataset: Path, runs: Path, archive: Path, engine_args: dict) -> dict:
    """Run the models, then the agents (finished trials reused, unfinished ones resumed), archiving each
    finished trial into `archive` as it lands; returns {"models": outcomes, "agents": outcomes}."""
    engine = archiving(engine_args, runs, archive)  # a fresh machine goes on
    out = {}
    stages = (("models", model_trials(spec, dataset, runs)), ("agents", agent_trials(spec, runs)))
    for stage, trials in stages:
        if trials:
            out[stage] = run_all(trials, runs / "ray", stage, **engine)
    return out


def plan_lines(spec: RunsSpec) -> list[str]:
    """What a run of the experiment does, from its file."""
    size = f"{spec.steps:,} transitions" if spec.steps else "its default size"
    seeds = f", each on seeds {list(spec.seeds)}" if spec.seeds else ""
    lines = [f"  dataset: {spec.dataset} ({size}, seed 0)", f"  {len(spec.models)} model run(s), then "
             f"{len(spec.agents)} MOPO run(s){seeds}"]
    for name, m in spec.models.items():
        lines.append(f"    model {name}: {_text(m.model)}; {_text(m.train)}"
                     + (f"; {m.train_subset:,} training transitions" if m.train_subset else ""))
    for name, a in spec.agents.items():
        lines.append(f"    agent {name} on {a.model}: {_text(a.mopo)}"
                     + (f"; {_text(a.sac)}" if a.sac else ""))
    return lines


def _text(d: dict) -> str:
    return settings_text(d, "defaults")


def _table(source: Path, key: str, raw: object, known: tuple[str, ...], required: tuple[str, ...]) -> dict:
    check_table(source, key, raw, known, required)
    for k, v in raw.items():
        if k in ("model", "train", "evaluate", "mopo", "sac") and not isinstance(v, dict | str):
            raise _fail(source, f"{key}.{k}", f"{v!r} is not a table", f"write {k} = {{...}}")
    return raw


def _seed_list(source: Path, key: str, seeds: object) -> tuple[int, ...]:
    if not isinstance(seeds, list) or len(set(map(str, seeds))) != len(seeds):
        raise _fail(source, key, f"{seeds!r} is not a list of distinct seeds", f"e.g. {key} = [1, 2]")
    return tuple(_int(source, key, s) for s in seeds)


def read_runs(source: Path, raw: object) -> RunsSpec:
    """The [runs] table `raw` of experiment file `source`, validated."""
    t = _table(source, "runs", raw, ("dataset", "steps", "seeds", "models", "agents"), ("dataset",))
    if not isinstance(t["dataset"], str) or not t["dataset"]:
        raise _fail(source, "runs.dataset", f"{t['dataset']!r} is not a dataset name", 'e.g. "hopper-medium"')
    seeds = _seed_list(source, "runs.seeds", t.get("seeds", []))
    models, agents = {}, {}
    for name, m in t.get("models", {}).items():
        key = f"runs.models.{name}"
        m = _table(source, key, m, ("model", "train", "val_fraction", "split_seed", "train_subset",
                                    "evaluate", "seeds"), ("model",))
        ev = dict(m.get("evaluate", {}))
        bad = sorted(set(ev) - set(EVALUATE))
        if bad:
            raise _fail(source, f"{key}.evaluate", f"unknown key(s) {', '.join(bad)}",
                        f"use some of: {', '.join(EVALUATE)}")
        split = {k: m.get(k, v) for k, v in SPLIT.items()}
        _int(source, f"{key}.split_seed", split["split_seed"])
        _int(source, f"{key}.train_subset", split["train_subset"])
        if not isinstance(split["val_fraction"], float) or not 0 < split["val_fraction"] < 1:
            raise _fail(source, f"{key}.val_fraction", f"{split['val_fraction']!r} is not in (0, 1)",
                        "give a fraction, e.g. 0.1")
        own = _seed_list(source, f"{key}.seeds", m["seeds"]) if "seeds" in m else None
        models[name] = ModelRunSpec(dict(m["model"]), dict(m.get("train", {})), evaluate=EVALUATE | ev,
                                    seeds=own, **split)
    for name, a in t.get("agents", {}).items():
        key = f"runs.agents.{name}"
        a = _table(source, key, a, ("model", "mopo", "sac", "eval_models", "keep_actors", "seeds"),
                   ("model", "mopo"))
        if not isinstance(a["model"], str):
            raise _fail(source, f"{key}.model", f"{a['model']!r} is not a name or a folder", "name a model")
        evm = a.get("eval_models", [])
        if not isinstance(evm, list) or not all(isinstance(p, str) for p in evm):
            raise _fail(source, f"{key}.eval_models", f"{evm!r} is not a list of folders",
                        'e.g. eval_models = ["results/study/runs/hopper-medium/models/final/dmdn"]')
        keep = a.get("keep_actors", False)
        if not isinstance(keep, bool):
            raise _fail(source, f"{key}.keep_actors", f"{keep!r} is not true or false", "write true or false")
        known = {f.name for f in fields(MOPOConfig)}
        bad = sorted(set(a["mopo"]) - known)
        if bad:
            raise _fail(source, f"{key}.mopo", f"unknown option(s) {', '.join(bad)}",
                        f"use MOPOConfig fields: {', '.join(sorted(known))}")
        agents[name] = AgentRunSpec(a["model"], dict(a["mopo"]), dict(a.get("sac", {})), tuple(evm), keep,
                                    _seed_list(source, f"{key}.seeds", a["seeds"]) if "seeds" in a else None)
    steps = _int(source, "runs.steps", t["steps"], 1) if "steps" in t else None
    return RunsSpec(source, t["dataset"], steps, seeds, models, agents)
