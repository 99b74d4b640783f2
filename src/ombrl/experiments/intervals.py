"""Interval estimates of agent scores over seeds with rliable (Agarwal et al., 2021): the mean and the
interquartile mean (IQM) with stratified-bootstrap confidence intervals, and the probability of improvement
of one configuration over another. The paper's own form, a 90% Gaussian interval of the mean, stays beside
them in the report (rliable has no Gaussian interval).

Each dataset is one task: scores are arranged [seeds, 1], as rliable's (runs x tasks) matrices."""

from __future__ import annotations

import contextlib
import warnings
from dataclasses import dataclass
from typing import Iterator, Sequence

import numpy as np

REPS = 2000
"""Bootstrap replications (the intervals' endpoints move by well under a point between seeds of the
bootstrap at this size on the study's 3-seed groups)."""
CONFIDENCE = 0.95
"""Coverage of the bootstrap intervals (rliable's default)."""


@dataclass(frozen=True)
class Estimate:
    """A point estimate and its stratified-bootstrap confidence interval."""

    value: float
    low: float
    high: float

    def to_json(self) -> dict:
        return {"value": self.value, "ci95": [self.low, self.high]}

    def text(self, digits: int = 1) -> str:
        return f"{self.value:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"


def _rliable():
    with warnings.catch_warnings():  # arch, rliable's bootstrap, warns about its own optional parts on import
        warnings.simplefilter("ignore")
        from rliable import library, metrics
    return library, metrics


@contextlib.contextmanager
def _seeded(seed: int) -> Iterator[np.random.RandomState]:
    """A RandomState for rliable, with numpy's global generator seeded the same way for the call and restored
    after: rliable 1.2.0's bootstrap draws its resampling indices from the global `np.random.choice`,
    ignoring the `random_state` it is given, so without this an interval depends on whatever drew from the
    global generator before it (seen: a test's IQM interval that failed in one CI run in thirty). The global
    generator is the process's: not thread-safe, and nothing in ombrl bootstraps from threads."""
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        yield np.random.RandomState(seed)
    finally:
        np.random.set_state(saved)


def _matrix(scores: Sequence[float]) -> np.ndarray:
    return np.asarray(scores, dtype=float).reshape(-1, 1)


def mean_and_iqm(scores: Sequence[float], reps: int | None = None, seed: int = 0
                 ) -> tuple[Estimate, Estimate]:
    """(mean, IQM) of per-seed scores with 95% stratified-bootstrap intervals (`reps` None: REPS)."""
    library, metrics = _rliable()
    reps = reps or REPS

    def both(s: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_mean(s), metrics.aggregate_iqm(s)])

    with warnings.catch_warnings(), _seeded(seed) as rs:
        warnings.simplefilter("ignore")
        point, ci = library.get_interval_estimates({"x": _matrix(scores)}, both, reps=reps,
                                                   confidence_interval_size=CONFIDENCE, random_state=rs)
    p, c = point["x"], ci["x"]
    return Estimate(float(p[0]), float(c[0, 0]), float(c[1, 0])), Estimate(float(p[1]), float(c[0, 1]),
                                                                            float(c[1, 1]))


def probability_of_improvement(x: Sequence[float], y: Sequence[float], reps: int | None = None,
                               seed: int = 0) -> Estimate:
    """P(X > Y): the chance that a seed of X scores above a seed of Y (ties count half), with its 95%
    stratified-bootstrap interval (`reps` None: REPS)."""
    library, metrics = _rliable()
    reps = reps or REPS
    with warnings.catch_warnings(), _seeded(seed) as rs:
        warnings.simplefilter("ignore")
        point, ci = library.get_interval_estimates({"xy": [_matrix(x), _matrix(y)]},
                                                   metrics.probability_of_improvement, reps=reps,
                                                   confidence_interval_size=CONFIDENCE, random_state=rs)
    return Estimate(float(np.squeeze(point["xy"])), float(np.squeeze(ci["xy"][0])),
                    float(np.squeeze(ci["xy"][1])))
