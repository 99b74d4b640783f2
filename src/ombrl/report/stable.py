"""The stable-agents experiment's report: the levers' screening, scored by each run's final agent, built from
the experiment's archive alone (`ombrl run experiments/stable.toml` writes it when a run ends).

A run's final agent is the mean of its last `FINAL_EVALS` evaluations; best, last and median are beside it,
so a run whose best is one spike shows it.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ombrl.atomic import atomic_write_bytes
from ombrl.report.data import relpath
from ombrl.report.render import Link, Table, markdown
from ombrl.runs import find_runs, read_curve, read_trial, result_params
from ombrl.runs.folder import flatten
from ombrl.runs.records import TrainingCompute, TrialTiming

FINAL_EVALS = 5
"""An agent's final score: the mean of its last this many evaluations."""

BASELINE = "baseline"
"""The screening run the others' levers are stated against."""


def final_score(curve: list[dict], n: int = FINAL_EVALS) -> float | None:
    """The mean normalized score of a MOPO curve's last `n` evaluations (None before it has `n`)."""
    return float(np.mean([p["normalized"] for p in curve[-n:]])) if len(curve) >= n else None


@dataclass(frozen=True)
class ScreenedRun:
    """One finished screening run: its lever, seed, scores and cost."""

    lever: str
    """The run's name without its seed (e.g. cosine)."""
    seed: int
    """The agent seed."""
    path: Path
    """Its archived run folder."""
    params: dict
    """Its trial's MOPO and SAC settings, flattened ({"mopo.horizon": 50, "sac.actor_lr": 0.0001, ...})."""
    scores: tuple[float, ...]
    """Its evaluations' normalized scores, in order."""
    best_updates: int
    """Updates at its best evaluation."""
    updates: int
    """Its SAC updates."""
    timing: TrialTiming | None
    """When it ran, as its trial.json says."""
    compute: TrainingCompute | None = None
    """What its training cost over all its starts (None: a run from before it was recorded)."""
    model_ratio: float | None = None
    """Its mean return in its own model over its mean real return, over its last `FINAL_EVALS` evaluations
    (well above 1: the policy exploits the model; None where the runs did not log it)."""

    @property
    def final(self) -> float:
        """Its final agent: the mean of its last `FINAL_EVALS` evaluations."""
        return float(np.mean(self.scores[-FINAL_EVALS:]))


def screened_runs(archive: Path) -> list[ScreenedRun]:
    """Every finished run under `archive`/screening, by lever then seed."""
    out = []
    for folder, _ in find_runs(Path(archive) / "screening"):
        rec, curve = read_trial(folder), read_curve(folder)
        if rec is None or rec.get("kind") != "agent" or len(curve) < FINAL_EVALS:
            continue
        lever, _, seed = rec["name"].rpartition("-s")
        p = result_params(rec["params"])  # how often a run checkpoints is no lever: it changes no result
        scores = tuple(float(c["normalized"]) for c in curve)
        best = int(curve[int(np.argmax(scores))]["updates"])
        out.append(ScreenedRun(lever, int(seed), folder, flatten({"mopo": p["mopo"], "sac": p["sac"]}),
                               scores, best, int(curve[-1]["updates"]), TrialTiming.of(rec),
                               TrainingCompute.read(folder), model_ratio(curve)))
    return sorted(out, key=lambda r: (r.lever != BASELINE, r.lever, r.seed))


def model_ratio(curve: list[dict], n: int = FINAL_EVALS) -> float | None:
    """Over the last `n` evaluations, the mean return in the agent's own model over the mean real return
    (a ratio of means: one evaluation whose hopper falls at once does not dominate it); None where one
    lacks either, or the real mean is not positive."""
    last = curve[-n:]
    if not last or any(p.get("model_return") is None or p.get("return_mean") is None for p in last):
        return None
    real = float(np.mean([p["return_mean"] for p in last]))
    return float(np.mean([p["model_return"] for p in last])) / real if real > 0 else None


def lever_text(run: ScreenedRun, runs: list[ScreenedRun]) -> str:
    """The settings in which `run` differs from the baseline of its seed (or of any seed), but its seed."""
    base = next((r for r in runs if r.lever == BASELINE and r.seed == run.seed), None) or \
        next((r for r in runs if r.lever == BASELINE), None)
    if base is None:
        return "-"
    keys = sorted(set(run.params) | set(base.params))
    diff = [f"{k.split('.', 1)[1]} {run.params.get(k, '-')}" for k in keys
            if k != "mopo.seed" and run.params.get(k) != base.params.get(k)]
    return ", ".join(diff) or "(the baseline)"


@dataclass(frozen=True)
class RunCost:
    """What a run's training cost, from the best record it has."""

    seconds: float
    """Wall seconds the record covers."""
    whole: bool
    """Whether they cover the whole run (else only its later part)."""
    updates: int | None
    """The SAC updates they ran (None: unknown, for the last start of a run without a compute record)."""
    note: str
    """What part of the run they cover, where not all of it ("" when they do)."""

    @property
    def rate(self) -> float | None:
        """SAC updates a second over the covered part."""
        return self.updates / self.seconds if self.updates is not None and self.seconds > 0 else None


def run_cost(updates: int, timing: TrialTiming | None, compute: TrainingCompute | None) -> RunCost | None:
    """A run's cost: its compute record's stretches over all its starts where it has one, else its trial's
    last start (the whole run when it started once); None with neither."""
    starts = timing.starts if timing is not None else None
    if compute is not None:
        whole = compute.first == 0
        note = "" if whole else f"from {compute.first // 1000}K on"
        if starts is not None and starts > 1:
            note = ", ".join(x for x in (note, f"{starts} starts") if x)
        return RunCost(compute.seconds, whole, compute.updates, note)
    if timing is None:
        return None
    whole = timing.starts == 1
    return RunCost(timing.last_attempt_s, whole, updates if whole else None,
                   "" if whole else f"last of {timing.starts} starts")


def _cost(r: ScreenedRun) -> str:
    c = run_cost(r.updates, r.timing, r.compute)
    return "-" if c is None else f"{c.seconds / 3600:.2f} h" + (f" ({c.note})" if c.note else "")


def runs_table(runs: list[ScreenedRun], out: Path) -> Table:
    """Every screening run: its final agent, with best, last and median evaluations beside it."""
    return Table.of(["Run", "seed", "levers (vs the baseline)", "final agent", "best (at updates)", "last",
                     "median", "model ÷ real return, last 5", "updates", "trial time"],
                    ([Link(r.lever, relpath(r.path, out)), str(r.seed), lever_text(r, runs), f"{r.final:.1f}",
                      f"{max(r.scores):.1f} ({r.best_updates // 1000}K)", f"{r.scores[-1]:.1f}",
                      f"{statistics.median(r.scores):.1f}",
                      "-" if r.model_ratio is None else f"{r.model_ratio:.2f}", f"{r.updates:,}",
                      _cost(r)] for r in runs))


def levers_table(runs: list[ScreenedRun]) -> Table:
    """Each lever over its finished seeds: the mean final agent, and the seeds' finals."""
    by: dict[str, list[ScreenedRun]] = {}
    for r in runs:
        by.setdefault(r.lever, []).append(r)
    rows = []
    for lever, rs in sorted(by.items(), key=lambda kv: -float(np.mean([r.final for r in kv[1]]))):
        finals = [r.final for r in rs]
        rows.append([lever, ", ".join(str(r.seed) for r in rs), f"{np.mean(finals):.1f}",
                     ", ".join(f"{x:.1f}" for x in finals), f"{np.mean([max(r.scores) for r in rs]):.1f}",
                     f"{np.mean([statistics.median(r.scores) for r in rs]):.1f}"])
    return Table.of(["Lever", "seeds", "final agent, mean", "final agent per seed", "best, mean",
                     "median, mean"], rows)


def screening_markdown(archive: Path, out: Path, plan: str = "") -> str:
    """screening.md: the levers ranked by their mean final agent, then every run."""
    runs = screened_runs(archive)
    where = "this folder" if Path(archive).resolve() == Path(out).resolve() else f"`{relpath(archive, out)}`"
    head = ["# Stable agents: the levers' screening", "",
            f"Each run is scored by its final agent, the mean normalized score of its last {FINAL_EVALS} "
            f"evaluations; best, last and median evaluations are beside it, and how far its own model "
            f"overrates it (its return there over the real one: well above 1, the policy exploits the "
            f"model). Built from the run summaries in {where} alone.", ""]
    if plan:
        head += [plan, ""]
    if not runs:
        return "\n".join(head + ["No screening run has finished yet.", ""])
    return "\n".join(head + ["## Levers", "", markdown(levers_table(runs)), "", "## Runs", "",
                             markdown(runs_table(runs, out)), ""])


def write_stable_report(archive: Path, out: Path, plan: str = "") -> Path:
    """Write `out`/screening.md from `archive`; returns its path."""
    path = Path(out) / "screening.md"
    atomic_write_bytes(path, screening_markdown(Path(archive), Path(out), plan).encode())
    return path
