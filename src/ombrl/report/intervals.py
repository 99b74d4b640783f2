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
    global generator before it (seen: a test's IQM interval that failed about one run in thirty). The global
    generator is the process's: not thread-safe, and nothing in ombrl bootstraps from threads."""
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        yield np.random.RandomState(seed)
    finally:
        np.random.set_state(saved)


# rliable's two per-replication metrics below, in numpy: rliable calls scipy once per replication and task
# (`trim_mean`; `mannwhitneyu`, the bulk), whose argument checks cost about 1 ms a call, so one report's
# intervals took 56 of the smoke protocol's 230 s (cProfile of `ombrl reproduce --preset smoke --no-ray`);
# the bootstrap itself stays rliable's. tests/test_report.py checks both equal to rliable's on random scores.


def iqm(scores: np.ndarray) -> float:
    """rliable's `metrics.aggregate_iqm` (scipy's 25%-trimmed mean over all runs and tasks), computed as
    scipy computes it (the same partition, the same slice), so its numbers are the same."""
    a = np.asarray(scores, dtype=float).ravel()
    if np.isnan(a).any():  # scipy's mean of what it keeps is nan then; a sort would trim the nan away
        return float("nan")
    cut = int(0.25 * a.size)
    return float(np.mean(np.partition(a, (cut, a.size - cut - 1))[cut:a.size - cut]))


def improvement(x: np.ndarray, y: np.ndarray) -> float:
    """rliable's `metrics.probability_of_improvement`: per task, P(X > Y) with ties counted half (the
    Mann-Whitney U of X over runs_x * runs_y; 0.5 where the two columns are equal), averaged over tasks.
    x: [runs_x, tasks], y: [runs_y, tasks]."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if np.isnan(x).any() or np.isnan(y).any():  # scipy's U is nan then; a comparison would count it False
        return float("nan")
    xs, ys = x[:, None, :], y[None, :, :]  # every pair of runs: [runs_x, runs_y, tasks]
    u = (xs > ys).sum(axis=(0, 1)) + 0.5 * (xs == ys).sum(axis=(0, 1))
    same = np.array([np.array_equal(x[:, t], y[:, t]) for t in range(x.shape[1])])
    return float(np.mean(np.where(same, 0.5, u / (x.shape[0] * y.shape[0]))))


def _matrix(scores: Sequence[float]) -> np.ndarray:
    return np.asarray(scores, dtype=float).reshape(-1, 1)


def mean_and_iqm(scores: Sequence[float], reps: int | None = None, seed: int = 0
                 ) -> tuple[Estimate, Estimate]:
    """(mean, IQM) of per-seed scores with 95% stratified-bootstrap intervals (`reps` None: REPS)."""
    library, metrics = _rliable()
    reps = reps or REPS

    def both(s: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_mean(s), iqm(s)])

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
    library, _ = _rliable()
    reps = reps or REPS
    with warnings.catch_warnings(), _seeded(seed) as rs:
        warnings.simplefilter("ignore")
        point, ci = library.get_interval_estimates({"xy": [_matrix(x), _matrix(y)]},
                                                   improvement, reps=reps,
                                                   confidence_interval_size=CONFIDENCE, random_state=rs)
    return Estimate(float(np.squeeze(point["xy"])), float(np.squeeze(ci["xy"][0])),
                    float(np.squeeze(ci["xy"][1])))
