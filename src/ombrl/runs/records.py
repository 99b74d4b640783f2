"""The typed records of a MOPO run: its evaluation points (curve.jsonl's lines, the actors' descriptions) and
its result (results.json, beside its curve and rounds); and of a sweep trial, its timing (trial.json's).

The JSON is exactly what the report and older runs read: the same keys in the same order, optional entries
left out when there is no value.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, fields

from ombrl.errors import DatasetError
from ombrl.runs.files import COMPUTE, CURVE, RESULTS, ROUNDS, read_lines, read_record, write_record


@dataclass(frozen=True)
class EvalPoint:
    """One real-env evaluation of the deterministic policy (a line of curve.jsonl)."""

    updates: int
    """SAC updates trained when it was evaluated."""
    return_mean: float
    """Mean undiscounted return over the evaluation episodes."""
    return_std: float
    """Their standard deviation."""
    normalized: float
    """D4RL normalized score of the mean return."""
    length: float | None = None
    """Mean episode length (None in runs from before it was logged)."""
    model_return: float | None = None
    """Mean return of the policy in the model from dataset episode starts (None: model evaluation off)."""
    model_penalized_return: float | None = None
    """The same, uncertainty-penalized (r - lambda u)."""
    model_length: float | None = None
    """Mean length of those model episodes."""
    q_data: float | None = None
    """The critic's mean min-Q(s, pi(s)) on dataset states."""
    model_value_data: float | None = None
    """The policy's discounted penalized return in the model from those states (what q_data estimates)."""
    cross_model_returns: dict[str, float] | None = None
    """Mean return of the policy from the same starts in each other model it was evaluated in (model run
    name -> return; None: none given): offline estimates from models the agent was not trained on."""
    best_normalized: float | None = None
    """Normalized score of the best agent kept so far, this one included (None on the best point itself,
    which is recorded before it is compared)."""

    def to_json(self) -> dict:
        """The point as curve.jsonl holds it: fields in order, the ones without a value left out."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    @staticmethod
    def from_json(d: dict) -> "EvalPoint":
        """The point of a curve.jsonl line (or a results.json entry); unknown entries are refused."""
        unknown = set(d) - {f.name for f in fields(EvalPoint)}
        if unknown:
            raise ValueError(f"unknown evaluation entries {sorted(unknown)}")
        return EvalPoint(**d)


@dataclass(frozen=True)
class AgentResult:
    """What `train_mopo` returns: the paper's best agent, the last one, and how they came about."""

    best: EvalPoint
    """The evaluation with the highest mean return (the paper's best agent; best_actor.msgpack)."""
    last: EvalPoint
    """The last evaluation (last_actor.msgpack)."""
    updates: int
    """SAC updates trained."""
    curve: tuple[EvalPoint, ...] = ()
    """Every evaluation, in order (curve.jsonl)."""
    rounds: tuple[dict, ...] = ()
    """Every round's diagnostics {updates, SAC losses, Q statistics, rollout statistics} (rounds.jsonl)."""

    def to_json(self) -> dict:
        """results.json: {"best": point, "last": point, "updates": n}."""
        return {"best": self.best.to_json(), "last": self.last.to_json(), "updates": self.updates}

    @staticmethod
    def read(run: str | os.PathLike) -> "AgentResult":
        """The result of a finished run folder (results.json, curve.jsonl and rounds.jsonl)."""
        res = read_record(run, RESULTS)
        if res is None:
            raise DatasetError(f"{run} holds no finished MOPO run (no readable {RESULTS.name})",
                               "pass a folder written by `ombrl mopo` that ran to its end")
        return AgentResult(EvalPoint.from_json(res["best"]), EvalPoint.from_json(res["last"]), res["updates"],
                           tuple(EvalPoint.from_json(c) for c in read_lines(run, CURVE)),
                           tuple(read_lines(run, ROUNDS)))

    def write(self, run: str | os.PathLike) -> None:
        """Write results.json (the curve and rounds are the run log's, written as they grow)."""
        write_record(run, RESULTS, self.to_json())


@dataclass(frozen=True)
class TrialTiming:
    """When a finished trial ran, as its trial.json records it (with its summary, so a long study's committed
    runs say what they cost and how often they resumed; a trial finished before ombrl recorded this has
    none)."""

    starts: int
    """Times the trial was started (its attempts log's lines): 1 + its restarts, whether after an
    interruption or after a failure the sweep retried."""
    last_start: str
    """UTC time the attempt that finished started (ISO 8601, seconds)."""
    finished: str
    """UTC time it finished."""
    last_attempt_s: float
    """Wall seconds of that attempt: the whole run when starts is 1, the part after the last restart else."""

    def to_json(self) -> dict:
        """The record trial.json keeps under "timing"."""
        return asdict(self)

    @classmethod
    def of(cls, record: dict) -> "TrialTiming | None":
        """The timing in a trial.json record; None when it has none or a damaged one (a report counts such a
        trial as untimed rather than failing)."""
        t = record.get("timing")
        types = {"starts": int, "last_start": str, "finished": str, "last_attempt_s": (int, float)}
        if not isinstance(t, dict) or set(t) != set(types) or isinstance(t["starts"], bool) or \
                not all(isinstance(t[k], ty) for k, ty in types.items()):
            return None
        return cls(t["starts"], t["last_start"], t["finished"], float(t["last_attempt_s"]))


def _stretch(r) -> bool:
    """Whether `r` is a well-formed line of compute.jsonl (a damaged one is left out of the sum)."""
    numbers = ("from", "updates", "seconds")
    return isinstance(r, dict) and isinstance(r.get("start"), str) and all(
        isinstance(r.get(k), (int, float)) and not isinstance(r.get(k), bool) for k in numbers)


@dataclass(frozen=True)
class TrainingCompute:
    """What a MOPO run's training cost over all its starts, on whatever machines, from compute.jsonl: the
    wall time of every stretch that reached a checkpoint (the updates after a start's last checkpoint are
    redone by the next start, and counted there)."""

    seconds: float
    """Wall seconds of the recorded stretches, each start's start-up included."""
    updates: int
    """SAC updates they ran (an update redone after an interruption counts each time)."""
    first: int
    """The updates the earliest recorded stretch started from: 0 when the record covers the whole run, more
    for a run started before ombrl recorded its compute."""
    starts: int
    """The starts recorded (each line names when its start began)."""

    @property
    def rate(self) -> float:
        """SAC updates a second, over the recorded stretches."""
        return self.updates / self.seconds if self.seconds > 0 else 0.0

    @classmethod
    def read(cls, folder: str | os.PathLike) -> "TrainingCompute | None":
        """The run's compute record; None when it has none (a run from before it was recorded)."""
        lines = [r for r in read_lines(folder, COMPUTE) if _stretch(r)]
        if not lines:
            return None
        starts = len({r["start"] for r in lines})
        return cls(float(sum(r["seconds"] for r in lines)), int(sum(r["updates"] - r["from"] for r in lines)),
                   int(min(r["from"] for r in lines)), starts)
