"""The report's rliable intervals with rliable's own per-replication metrics (the baseline: scipy's
`trim_mean` and `mannwhitneyu`, called once per bootstrap replication) against ombrl's numpy ones, timed in
the same run on the groups one study report bootstraps, with the numbers checked equal.

    python bench/intervals.py            # a study report's: 3 families x best/last, 3 pairs of them
    python bench/intervals.py --smoke    # 50 replications, two groups: the code path in seconds (CI)
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from machine import print_machine
from ombrl.report import intervals


def rliable_mean_and_iqm(scores: list[float], reps: int) -> list[float]:
    """The baseline: rliable's aggregate_mean and aggregate_iqm inside its bootstrap (seed 0, as ombrl's)."""
    from rliable import library, metrics

    def both(s: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_mean(s), metrics.aggregate_iqm(s)])

    with intervals._seeded(0) as rs:
        point, ci = library.get_interval_estimates({"x": np.c_[scores]}, both, reps=reps, random_state=rs)
    return [*point["x"], *ci["x"].ravel()]


def rliable_improvement(x: list[float], y: list[float], reps: int) -> list[float]:
    """The baseline: rliable's probability_of_improvement inside its bootstrap."""
    from rliable import library, metrics

    with intervals._seeded(0) as rs:
        point, ci = library.get_interval_estimates({"xy": [np.c_[x], np.c_[y]]},
                                                   metrics.probability_of_improvement, reps=reps,
                                                   random_state=rs)
    return [float(np.squeeze(v)) for v in (point["xy"], *ci["xy"])]


def ours_mean_and_iqm(scores: list[float], reps: int) -> list[float]:
    mean, iqm = intervals.mean_and_iqm(scores, reps=reps)
    return [mean.value, iqm.value, mean.low, iqm.low, mean.high, iqm.high]


def ours_improvement(x: list[float], y: list[float], reps: int) -> list[float]:
    p = intervals.probability_of_improvement(x, y, reps=reps)
    return [p.value, p.low, p.high]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=intervals.REPS, help="bootstrap replications (the report's)")
    ap.add_argument("--smoke", action="store_true", help="50 replications, two groups (CI)")
    args = ap.parse_args()
    reps = 50 if args.smoke else args.reps
    print_machine(256 if args.smoke else 2048)
    rng = np.random.default_rng(0)
    # a study report: per family (3) its best and last agents' scores over 3 seeds (groups 2f and 2f + 1);
    # P(improvement) for each pair of families, best and last -- the numbers themselves do not matter
    groups = [list(rng.uniform(0, 100, 3)) for _ in range(2 if args.smoke else 6)]
    pairs = [(groups[0], groups[1])] if args.smoke else [
        (groups[2 * a + k], groups[2 * b + k]) for a in range(3) for b in range(a + 1, 3) for k in (0, 1)]
    warnings.simplefilter("ignore")
    intervals._rliable()  # its import (arch, scipy) outside the timings
    rows = []
    for name, base, ours, inputs in (("mean and IQM", rliable_mean_and_iqm, ours_mean_and_iqm,
                                      [(g,) for g in groups]),
                                     ("P(improvement)", rliable_improvement, ours_improvement, pairs)):
        t0 = time.perf_counter()
        want = [base(*i, reps) for i in inputs]
        t1 = time.perf_counter()
        got = [ours(*i, reps) for i in inputs]
        t2 = time.perf_counter()
        same = want == got  # the same arithmetic on the same bootstrap draws: the same numbers
        rows.append(f"| {name} | {len(inputs)} | {t1 - t0:.2f} s | {t2 - t1:.2f} s | "
                    f"{(t1 - t0) / (t2 - t1):.0f}x | {same} |")
        if not same:
            raise SystemExit(f"{name}: ombrl's intervals differ from rliable's: {want} vs {got}")
    print(f"\n{reps} bootstrap replications per interval\n")
    print("| intervals | groups | rliable's metrics | ombrl's | speed-up | same numbers |")
    print("|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
