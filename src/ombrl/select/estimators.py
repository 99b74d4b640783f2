"""The offline estimators of `ombrl select`: a checkpoint's value without the real environment.

The candidates are a dataset's (agent run, evaluation) pairs: every line of every MOPO run's curve.jsonl.
Each offline estimator scores a candidate from what its evaluation logged in the models alone (never its
real return):

- `own-model`: the policy's return in the model it was trained on (the obvious estimator, and the one the
  agent exploits);
- `own-model-penalized`: the same return, uncertainty-penalized (r - lambda u, the agent's own objective);
- `critic`: the agent's critic, min-Q(s, pi(s)) on dataset states;
- `cross-model`: the mean of its returns in the models it was not trained on (`--eval-model`, or the
  study's other families: curve.jsonl's `cross_model_returns`);
- `pessimistic`: over all the models it was evaluated in (its own and the others), the mean return minus
  their standard deviation: a policy the models disagree on is scored down;
- `worst-model`: the lowest of those returns.
- `fqe`: fitted Q evaluation on the dataset alone (no model): the policy's value Q(s0, pi(s0)) over the
  dataset's episode starts, from `ombrl select --fqe` on kept actors (fqe.jsonl).

Each estimator is a function of one curve.jsonl line and an entry of `REGISTRY`; `finite` says whether an
estimate is there."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


def _own(p: dict) -> float | None:
    return p.get("model_return")


def _own_penalized(p: dict) -> float | None:
    return p.get("model_penalized_return")


def _critic(p: dict) -> float | None:
    return p.get("q_data")


def _all_models(p: dict) -> list[float] | None:
    """The policy's returns in every model it was evaluated in (its own first); None without other models."""
    cross = p.get("cross_model_returns")
    if not cross or p.get("model_return") is None:
        return None
    return [p["model_return"], *cross.values()]


def _cross(p: dict) -> float | None:
    cross = p.get("cross_model_returns")
    return float(np.mean(list(cross.values()))) if cross else None


def _pessimistic(p: dict) -> float | None:
    r = _all_models(p)
    return float(np.mean(r) - np.std(r)) if r else None


def _worst(p: dict) -> float | None:
    r = _all_models(p)
    return float(min(r)) if r else None


def _fqe(p: dict) -> float | None:
    return p.get("fqe")


_MODEL_EVAL = ("it is logged by runs trained with model evaluation on (--model-eval-starts > 0, the "
               "default); pick another with --estimator")
_OTHER_MODELS = ("it needs agents trained with --eval-model (or --cross-eval), or kept actors scored in "
                 "other models by `select --eval-model`")


@dataclass(frozen=True)
class Estimator:
    """An offline estimator of a checkpoint's value."""

    estimate: Callable[[dict], float | None]
    """Its value from one curve.jsonl line (None: the run did not log what it needs)."""
    needs: str
    """What a run must log for it, for the message of a run that lacks it."""


REGISTRY: dict[str, Estimator] = {
    "own-model": Estimator(_own, _MODEL_EVAL), "own-model-penalized": Estimator(_own_penalized, _MODEL_EVAL),
    "critic": Estimator(_critic, _MODEL_EVAL), "cross-model": Estimator(_cross, _OTHER_MODELS),
    "pessimistic": Estimator(_pessimistic, _OTHER_MODELS), "worst-model": Estimator(_worst, _OTHER_MODELS),
    "fqe": Estimator(_fqe, "it needs kept actors (--keep-actors) fitted by `select --fqe`")}
"""Every offline estimator by name, in the order the tables list them: a new one is its function and an
entry here."""
ESTIMATORS: dict[str, Callable[[dict], float | None]] = {n: e.estimate for n, e in REGISTRY.items()}
"""Offline estimators of a checkpoint's value, each from one curve.jsonl line (None: not logged)."""
NEEDS = {n: e.needs for n, e in REGISTRY.items()}
"""What each estimator needs, for the message of a run that lacks it."""
DEFAULT_ESTIMATOR = "pessimistic"
"""The estimator `ombrl select` ranks by unless told otherwise."""
FALLBACK = "own-model-penalized"
"""The estimator `select` ranks by where a run lacks what the one asked for needs (every run with model
evaluation on logs it)."""


BASELINES = ("last", "random")
"""Picks that use no estimate: the last checkpoint of each run, and a uniformly random candidate."""


def finite(v: float | None) -> bool:
    """Whether an estimate is there (logged, and neither nan nor infinite)."""
    return v is not None and math.isfinite(v)
