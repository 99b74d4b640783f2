"""Sweeps: the paper's model and agent grids as trials, each an ombrl run folder, run by Ray Tune or here.

A trial is a name, a folder and JSON parameters. `execute_trial` runs one (model: train + static metrics;
agent: MOPO) and writes `trial.json` with its parameters, result and timing when it ends; a trial whose
folder holds a `trial.json` of the same parameters (up to RESULT_NEUTRAL ones, `ombrl.runs`) is returned
without running, and an interrupted one resumes from its run folder's checkpoint. So rerunning a killed sweep
redoes nothing that finished.

Engines: Ray Tune (`engine="ray"`: a local Ray by default, an existing cluster with `address`), each trial an
actor process holding `cpus_per_trial` CPUs and pinned to that many cores of its machine, so JAX does not
oversubscribe them; or `engine="sequential"`, the same trials in this process one after another (debugging).
A trial that raises is retried `retries` times and then reported with its error, never dropped.
"""

from __future__ import annotations

import fcntl
import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from rich.console import Console

from ombrl.errors import ConfigError
from ombrl.metrics.catalog import ROLLOUT
from ombrl.runs.files import (
    RUN,
    TRIAL,
    attempts_log,
    is_finished_trial,
    read_record,
    read_trial,
    write_record,
)
from ombrl.runs.folder import identity_hash, result_params
from ombrl.runs.records import TrialTiming

console = Console(stderr=True)


@dataclass(frozen=True)
class Trial:
    """One run of a sweep."""

    name: str
    """Unique within the sweep; also the folder's name."""
    kind: str
    """"model" (train, then static metrics) or "agent" (MOPO)."""
    folder: str
    """Run folder (absolute path)."""
    params: dict
    """Everything the run needs, JSON-able."""


@dataclass
class TrialOutcome:
    """What came of a trial: its result, or the error of its last attempt."""

    trial: Trial
    result: dict | None
    error: str | None = None
    attempts: int = 0
    reused: bool = False
    """True when the trial had finished before and was not run again."""


def trial_dataset(params: dict) -> Path | None:
    """The dataset file a trial trains on: its own, or its model run's."""
    if params.get("dataset"):
        return Path(params["dataset"])
    model = read_record(params["model_run"], RUN) if params.get("model_run") else None
    return Path(model["dataset"]) if isinstance(model, dict) and model.get("dataset") else None


def dataset_change(trial: Trial) -> str | None:
    """Why the run in a trial's folder is not of the dataset the trial would train on now (regenerated on a
    machine that gives other data, say); None when it is, or when its run recorded no checksum."""
    from ombrl.digest import dataset_checksum, dataset_matches
    from ombrl.experiments.stages import recorded_dataset

    info = read_record(trial.folder, RUN)
    recorded = recorded_dataset(info) if isinstance(info, dict) else None
    if recorded is None:
        return None
    path = trial_dataset(trial.params)
    if path is None or not path.exists():
        return f"its dataset {path} is not there to check against the recorded sha256 {recorded[:16]}..."
    if dataset_matches(recorded, path):
        return None
    return (f"it was trained on dataset sha256 {recorded[:16]}..., and {path} now holds "
            f"{dataset_checksum(path)[:16]}...")


def finished_result(trial: Trial) -> dict | None:
    """The recorded result of a finished trial with these parameters (up to RESULT_NEUTRAL ones, `ombrl.runs`)
    and its dataset's content, else None."""
    rec = read_trial(trial.folder)
    if rec is None:
        return None
    same = identity_hash(result_params(rec.get("params", {}))) == identity_hash(result_params(trial.params))
    return rec["result"] if same and dataset_change(trial) is None else None


def set_aside(trial: Trial) -> Path | None:
    """Move a trial's run of another dataset (`dataset_change`) out of its folder, to
    <folder>.other-dataset-<n>, so that the trial runs again on the file there now and nothing is lost;
    returns where it went (None when the folder holds a run of this dataset)."""
    why = dataset_change(trial)
    folder = Path(trial.folder)
    if why is None or not folder.exists():
        return None
    n = 0
    while (aside := folder.with_name(f"{folder.name}.other-dataset-{n}")).exists():
        n += 1
    folder.rename(aside)
    console.print(f"[yellow]{trial.name} runs again: {why}; the old run is kept in {aside}[/]")
    return aside


def _run_model_trial(p: dict, folder: Path, command: str | None) -> dict:
    from ombrl.experiments.evaluate import evaluate_run
    from ombrl.experiments.stages import DataSplit, run_model
    from ombrl.models import ModelConfig, TrainConfig

    split = DataSplit(p["val_fraction"], p["split_seed"], p["stop_fraction"], p["train_subset"])
    run = run_model(dataset=Path(p["dataset"]), arch=ModelConfig.from_dict(p["model"]),
                    train=TrainConfig(**p["train"]), out=folder, split=split, env=p.get("env"),
                    progress=False, command=command)
    ev = p["evaluate"]
    res = evaluate_run(folder, ev["max_horizon"], ev["n_samples"], ev["n_starts"], ev["seed"],
                       figures=ev.get("figures", False), show=False)
    out = dict(res["aggregate"])
    out.update({m.name: v for m in ROLLOUT if (v := m.value(res)) is not None})
    out["stop_nll"] = run.stop_nll
    out["epochs"] = run.epochs
    return out


@dataclass(frozen=True)
class AgentTrialResult:
    """What an agent trial records as its result in trial.json (what the agent sweep ranks points by)."""

    best_agent_score: float
    """Normalized score of the run's best agent (the paper's measure; "best" in trial.json)."""
    last_agent_score: float
    """Normalized score of its last agent ("last")."""
    best_updates: int
    """SAC updates at which the best agent was evaluated."""
    updates: int
    """SAC updates trained."""

    def to_json(self) -> dict:
        """trial.json's result: {"best", "last", "best_updates", "updates"}."""
        return {"best": self.best_agent_score, "last": self.last_agent_score,
                "best_updates": self.best_updates, "updates": self.updates}

    @staticmethod
    def from_json(d: dict) -> "AgentTrialResult":
        """The result of an agent trial's trial.json."""
        return AgentTrialResult(d["best"], d["last"], d["best_updates"], d["updates"])


def _run_agent_trial(p: dict, folder: Path, command: str | None) -> dict:
    from ombrl.agents.sac import SACConfig
    from ombrl.experiments.stages import run_agent
    from ombrl.mopo.train import MOPOConfig

    res = run_agent(model_run=Path(p["model_run"]), mopo=MOPOConfig(**p["mopo"]), sac=SACConfig(**p["sac"]),
                    out=folder, dataset=Path(p["dataset"]) if p.get("dataset") else None, progress=False,
                    figures=False, eval_models=tuple(Path(m) for m in p.get("eval_models", ())),
                    keep_actors=p.get("keep_actors", False), command=command).result
    return AgentTrialResult(res.best.normalized, res.last.normalized, res.best.updates, res.updates).to_json()


RUNNERS: dict[str, Callable[[dict, Path, str | None], dict]] = {"model": _run_model_trial,
                                                                 "agent": _run_agent_trial}
"""How each kind of trial runs: (its parameters, its folder, the command line to record) -> its result."""


def execute_trial(trial: Trial, command: str | None = None) -> dict:
    """Run `trial` (or return its recorded result) and record the result in its folder's trial.json; a new
    run records `command`, the command line of the sweep that started it."""
    done = finished_result(trial)
    if done is not None:
        return done
    set_aside(trial)
    folder = Path(trial.folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    started = time.time()
    log = attempts_log(trial.folder)
    with open(log, "ab") as f:  # one line per start, beside the run folder
        f.write(f"{_stamp(started)} pid {os.getpid()}\n".encode())
        f.flush()  # the O_APPEND write lands at the log's end now, and the offset after it ends this line
        mine = f.tell()  # (on one machine's disk: appends over NFS from several machines are not atomic)
    result = RUNNERS[trial.kind](trial.params, folder, command)
    ended = time.time()
    logged = log.read_bytes()
    if len(logged) > mine:
        # a later attempt started while this one ran: this one's node was lost to the cluster but its process
        # lived on (Ray does not kill a lost node's workers). The later attempt records the trial; were this
        # one to write too, the record would be whichever wrote last, its timing counting too few starts
        return result
    starts = logged.count(b"\n")
    write_record(folder, TRIAL, {"name": trial.name, "kind": trial.kind, "params": trial.params,
                                 "params_hash": identity_hash(trial.params), "result": result,
                                 "timing": TrialTiming(starts, _stamp(started), _stamp(ended),
                                                       round(ended - started, 1)).to_json()})
    return result


def _stamp(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))


def _run_sequential(trials: list[Trial], retries: int, on_done: Callable[[TrialOutcome], None] | None,
                    command: str | None) -> list[TrialOutcome]:
    out = []
    for t in trials:
        outcome = TrialOutcome(t, None)
        for attempt in range(retries + 1):
            outcome.attempts = attempt + 1
            try:
                outcome.result, outcome.error = execute_trial(t, command), None
                break
            except Exception:  # a trial's failure is recorded and reported, never fatal to the sweep
                outcome.error = traceback.format_exc(limit=4)
        out.append(outcome)
        if on_done is not None:
            on_done(outcome)
    return out


def claim_cores(n: int, lock_dir: Path = Path("/tmp/ombrl-cores")) -> tuple[list[int], list]:
    """Pin this process to `n` cores no other pinned trial on this machine holds (file locks), or to any
    `n` when all are taken; returns the cores and the open lock files (held until the process ends)."""
    lock_dir.mkdir(parents=True, exist_ok=True)
    cores = sorted(os.sched_getaffinity(0))
    got, handles = [], []
    for c in cores:
        if len(got) == n:
            break
        fh = open(lock_dir / f"core-{c}.lock", "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        got.append(c)
        handles.append(fh)
    got += [c for c in cores if c not in got][: n - len(got)]
    os.sched_setaffinity(0, got)
    return got, handles


def _ray_trainable(config: dict) -> None:
    """A Ray Tune function trainable: pin to the trial's cores before JAX starts, run it, report it."""
    from ray import tune

    trial = Trial(**config["trial"])
    cores, _locks = claim_cores(int(config["cpus"]))
    os.environ["OMBRL_TRIAL_CORES"] = ",".join(map(str, cores))
    result = execute_trial(trial, config.get("command"))  # the driver's command line
    tune.report({**{k: v for k, v in result.items() if isinstance(v, (int, float))}, "trial_name": trial.name,
                 "cores": len(cores)})


def trial_inputs(trials: list[Trial]) -> list[Path]:
    """The files and folders the trials read: datasets, model runs, the models agents are evaluated in."""
    out = set()
    for t in trials:
        p = t.params
        out.update(Path(p[k]) for k in ("dataset", "model_run") if p.get(k))
        out.update(Path(m) for m in p.get("eval_models", ()))
    return sorted(out)


def _trial_dirname(t) -> str:
    """Ray's folder for a trial: the trial's own name (its run folder's), not Ray's long config string."""
    return t.config["trial"]["name"]


def _result_trial_name(res) -> str:
    """The trial a Ray Tune result belongs to."""
    # a trial that failed or was killed before its one report has no metrics, so Ray gives its result no
    # config; its folder is still named after the trial (_trial_dirname)
    return res.config["trial"]["name"] if res.config is not None else Path(res.path).name


def _run_ray(trials: list[Trial], storage: Path, name: str, address: str | None, cpus_per_trial: int,
             retries: int, on_done: Callable[[TrialOutcome], None] | None = None,
             command: str | None = None) -> list[TrialOutcome]:
    try:
        import ray
        from ray import tune
    except ImportError:
        raise ConfigError("Ray Tune is not installed", "pip install 'ombrl[sweep]' (ray[tune]), or pass "
                          "--no-ray to run the trials in this process") from None
    import warnings

    # Ray starts its processes by fork + exec, which is safe; JAX's generic fork warning would only alarm
    warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False, logging_level="ERROR",
                 **({} if address else {"num_cpus": len(os.sched_getaffinity(0))}))
    if address:
        from ombrl.experiments.cluster import check_nodes_see

        check_nodes_see([storage, *{Path(t.folder).parent for t in trials}], trial_inputs(trials))
    by_name = {t.name: t for t in trials}

    class _Progress(tune.Callback):
        """Passes each trial's outcome on as it completes (the sweep prints it)."""

        def __init__(self, report: Callable[[TrialOutcome], None] | None) -> None:
            self.report = report

        def __getstate__(self) -> dict:
            # Tune pickles its callbacks for restoring; the printer (a console, its locks) stays here
            return {"report": None}

        def on_trial_complete(self, iteration, trials, trial, **info):
            t = by_name[trial.config["trial"]["name"]]
            if self.report is not None:
                self.report(TrialOutcome(t, finished_result(t), attempts=1))

    tuner = tune.Tuner(
        tune.with_resources(_ray_trainable, {"cpu": cpus_per_trial}),
        param_space={"trial": tune.grid_search([t.__dict__ for t in trials]), "cpus": cpus_per_trial,
                     "command": command},
        tune_config=tune.TuneConfig(trial_dirname_creator=_trial_dirname, trial_name_creator=_trial_dirname),
        run_config=tune.RunConfig(name=name, storage_path=str(storage.resolve()), verbose=0,
                                  failure_config=tune.FailureConfig(max_failures=retries),
                                  callbacks=[_Progress(on_done)]))
    grid = tuner.fit()
    out = {}
    for res in grid:
        t = by_name[_result_trial_name(res)]
        if res.error is None:
            out[t.name] = TrialOutcome(t, finished_result(t), attempts=1)
        else:
            out[t.name] = TrialOutcome(t, None, error=str(res.error)[-2000:], attempts=retries + 1)
            if on_done is not None:
                on_done(out[t.name])
    return [out.get(t.name, TrialOutcome(t, None, error="Ray Tune returned no result for this trial"))
            for t in trials]


def check_engine(engine: str, address: str | None, cpus_per_trial: int, retries: int) -> None:
    """Refuse settings no sweep can run with (`run_trials` checks them; a command checks them before its
    slow first stage)."""
    if engine not in ("ray", "sequential"):
        raise ConfigError(f"unknown sweep engine {engine!r}", "use ray or sequential")
    if cpus_per_trial < 1 or retries < 0:
        raise ConfigError(f"cpus per trial must be >= 1 and retries >= 0 (got {cpus_per_trial}, {retries})",
                          "give --cpus-per-trial 1 or more and --retries 0 or more")
    if address and engine != "ray":
        raise ConfigError("a Ray cluster's address is given, but the trials run in this process (--no-ray)",
                          "drop --no-ray to run on the cluster, or drop --address")


def run_trials(trials: list[Trial], storage: Path, name: str, engine: str = "ray", address: str | None = None,
               cpus_per_trial: int = 1, retries: int = 1,
               on_done: Callable[[TrialOutcome], None] | None = None,
               command: str | None = None) -> list[TrialOutcome]:
    """Run every trial that has not finished before; returns an outcome per trial, in order.

    `storage` keeps Ray Tune's own records (results, TensorBoard event files) under `storage/name`; the runs
    the trials start record `command`, the command line that started the sweep."""
    if len({t.name for t in trials}) != len(trials):
        raise ConfigError("two trials of the sweep share a name", "give every grid point its own name")
    check_engine(engine, address, cpus_per_trial, retries)
    done = {t.name: finished_result(t) for t in trials}
    pending = [t for t in trials if done[t.name] is None]
    for t in pending:  # said before anything runs: which finished runs are of another dataset, and why
        if is_finished_trial(t.folder) and (why := dataset_change(t)):
            console.print(f"[yellow]{t.name} is not reused: {why}[/]")
    outcomes = {t.name: TrialOutcome(t, done[t.name], reused=True) for t in trials
                if done[t.name] is not None}
    for o in outcomes.values():
        if on_done is not None:
            on_done(o)
    if pending:
        if engine == "sequential":
            new = _run_sequential(pending, retries, on_done, command)
        else:
            new = _run_ray(pending, storage, name, address, cpus_per_trial, retries, on_done, command)
        outcomes.update({o.trial.name: o for o in new})
    return [outcomes[t.name] for t in trials]


def run_all(trials: list[Trial], storage: Path, name: str, **engine_args) -> list[TrialOutcome]:
    """`run_trials`, for a driver whose later stages need every trial: a `ConfigError` naming the failed ones
    (each trial's error is reported as it fails)."""
    outcomes = run_trials(trials, storage, name, **engine_args)
    failed = [o.trial.name for o in outcomes if o.result is None and o.error is not None]
    # no result and no error: Ray Tune stopped the trial (the sweep was interrupted), or never started it
    stopped = [o.trial.name for o in outcomes if o.result is None and o.error is None]
    said = []
    if failed:
        said.append(f"{len(failed)} run(s) failed: {', '.join(failed)} (their errors are above)")
    if stopped:
        said.append(f"{len(stopped)} run(s) stopped before they finished: {', '.join(stopped)}")
    if said:
        raise ConfigError("; ".join(said), "rerun the same command to " +
                          ("retry them" if failed else "resume them, each from its last checkpoint") +
                          " (finished runs are reused)")
    return outcomes
