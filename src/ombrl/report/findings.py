"""The paper's five findings, each set beside ours and marked confirmed, refuted or not settled.

A pure function of what the report reads: per dataset, one model per family (the one Table 2 reports, else
the family's sweep final, else its only run), their static_metrics.json, the families' agent scores and
probabilities of improvement, and the correlations. Where our runs give no interval (one model per family,
so no spread over model seeds), the finding says so instead of printing one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ombrl.report.intervals import Estimate
from ombrl.report.literature import (
    PAPER_BEST,
    PAPER_CORRELATIONS,
    PAPER_DYNAMIC,
    PAPER_LONG_HORIZON,
    PAPER_ORDER,
    PAPER_PIT_PILED,
    PAPER_STATIC,
)

CONFIRMED, REFUTED, OPEN = "confirmed", "refuted", "not settled"
ORDER = PAPER_ORDER
"""The paper's families, in the order it finds them, best first (`literature` names them, as its claims
do)."""
PIT_CENTRE = (0.25, 0.75)
"""The middle half of the PIT's range: a calibrated model puts half of the truths there."""
NO_SEEDS = "one model per family: no interval over model seeds (the paper gives none either)"


@dataclass(frozen=True)
class Finding:
    """One of the paper's findings on one dataset, beside ours."""

    dataset: str
    claim: str
    """What the paper finds."""
    paper: str
    """The paper's numbers for it ("-" where it has none for this dataset)."""
    ours: str
    """Ours."""
    verdict: str
    """confirmed, refuted or not settled (the stable block's: also pending, while it lacks seeds)."""
    why: str
    """The interval or the reason behind the verdict."""


def pit_centre_mass(static: dict) -> tuple[float, np.ndarray, np.ndarray] | None:
    """The fraction of held-out truths whose PIT lies in PIT_CENTRE, over all dims, [dims] the same per dim,
    and [dims] the PIT values each counts; None when static_metrics.json has no PIT histogram (evaluated
    before they were kept), or one without bin edges at PIT_CENTRE's (its window would not be the middle
    half)."""
    hist = static.get("pit_histogram")
    if not hist:
        return None
    counts = np.asarray(hist["counts"], np.float64)  # [dims, bins] over [0, 1]
    edges = np.linspace(0.0, 1.0, counts.shape[1] + 1)
    if not all(np.isclose(edges, e).any() for e in PIT_CENTRE):
        return None
    inside = (edges[:-1] >= PIT_CENTRE[0] - 1e-9) & (edges[1:] <= PIT_CENTRE[1] + 1e-9)
    per_dim = counts.sum(1)
    return float(counts[:, inside].sum() / counts.sum()), counts[:, inside].sum(1) / per_dim, per_dim


def _order_text(values: dict[str, float], higher_better: bool, fmt: str) -> str:
    fams = sorted(values, key=lambda k: -values[k] if higher_better else values[k])
    return (" > " if higher_better else " < ").join(f"{k.upper()} {values[k]:{fmt}}" for k in fams)


def _paper_order(level: str | None, col: int, higher_better: bool) -> str:
    row = PAPER_STATIC.get(level or "", {})
    return _order_text({k: float(v[col]) for k, v in row.items()}, higher_better, ".0f") if row else "-"


def _in_order(values: dict[str, float], higher_better: bool) -> bool:
    """Whether every pair of the families present is in ORDER's order."""
    fams = [k for k in ORDER if k in values]
    seq = [values[k] if higher_better else -values[k] for k in fams]
    return all(a > b for i, a in enumerate(seq) for b in seq[i + 1:])


def one_step_order(ds: str, level: str | None, static: dict[str, dict]) -> Finding:
    """The paper's DARMDN > DMDN > ENS on the one-step LR (higher) and KS (lower), both."""
    claim = f"one-step LR and KS order {' > '.join(k.upper() for k in ORDER)}"
    lr = {k: s["aggregate"]["LR"] for k, s in static.items()}
    ks = {k: 1e3 * s["aggregate"]["KS"] for k, s in static.items()}
    paper = f"LR {_paper_order(level, 0, True)}; KS {_paper_order(level, 1, False)}"
    ours = f"LR {_order_text(lr, True, '.0f')}; KS {_order_text(ks, False, '.1f')}"
    if len(static) < 2:
        return Finding(ds, claim, paper, ours, OPEN, "fewer than two families evaluated")
    ok = {"LR": _in_order(lr, True), "KS": _in_order(ks, False)}
    held = ", ".join(f"the {m} order {'holds' if v else 'does not hold'}" for m, v in ok.items())
    if not all(ok.values()):  # a pair out of order refutes it, whichever families are there
        return Finding(ds, claim, paper, ours, REFUTED, f"{held}; {NO_SEEDS}")
    if set(ORDER) - set(static):  # a three-family order needs the three
        return Finding(ds, claim, paper, ours, OPEN, f"{held} for the families evaluated; "
                       f"{', '.join(k.upper() for k in ORDER if k not in static)} not evaluated")
    return Finding(ds, claim, paper, ours, CONFIRMED, f"{held}; {NO_SEEDS}")


def ens_pit(ds: str, static: dict[str, dict]) -> Finding:
    """ENS's PIT piled at 0.5: more than half of the truths in the middle half of its predictions, and more
    than in the single models'."""
    piled, name = PAPER_PIT_PILED, PAPER_PIT_PILED.upper()
    claim = f"{name}'s PIT piled at 0.5 (it overestimates its error)"
    paper = "truths concentrated around 0.5 (its Figure 2; no number)"
    masses = {k: m for k, s in static.items() if (m := pit_centre_mass(s)) is not None}
    lo, hi = PIT_CENTRE
    if piled not in masses:
        why = (f"no {name} model evaluated" if piled not in static else
               "its static_metrics.json has no PIT histogram: rerun `ombrl evaluate` on it")
        return Finding(ds, claim, paper, "-", OPEN, why)
    ours = "; ".join(f"{k.upper()} {100 * m:.1f}%" for k, (m, _, _) in masses.items())
    ours = f"PIT in [{lo}, {hi}]: {ours} (calibrated: 50%)"
    # dim by dim, not one binomial interval over every PIT value (the dims of one point are not independent):
    # a model piled at 0.5 is so on every dim, each beyond its own 95% binomial interval of 50%
    _, ens, n = masses[piled]
    half = 1.96 * np.sqrt(0.25 / n)
    others = {k: d for k, (_, d, _) in masses.items() if k != piled}
    ranges = "; ".join(f"{k.upper()} {100 * d.min():.1f}-{100 * d.max():.1f}%"
                       for k, d in [(piled, ens), *others.items()])
    why = (f"per-dim ranges: {ranges} ({len(ens)} dims; a dim's 95% binomial interval of 50% is +-"
           f"{100 * half.max():.1f} points or less)")
    if (ens - half > 0.5).all() and all(ens.min() > d.max() for d in others.values()):
        return Finding(ds, claim, paper, ours, CONFIRMED, f"{why}: every {name} dim is above 50% beyond "
                       "its interval, and above every dim of the others")
    if (ens + half < 0.5).all():
        return Finding(ds, claim, paper, ours, REFUTED, f"{why}: every {name} dim is below 50% beyond its "
                       "interval")
    return Finding(ds, claim, paper, ours, OPEN, f"{why}: some dim is within its interval, or overlaps the "
                   "others'")


def long_horizon(ds: str, level: str | None, static: dict[str, dict]) -> Finding:
    """DARMDN below DMDN at R2(10) and above it at KS(10)."""
    worse_fam, better_fam = PAPER_LONG_HORIZON
    claim = f"{worse_fam.upper()} worse than {better_fam.upper()} at R2(10) and KS(10)"
    row = PAPER_STATIC.get(level or "", {})
    paper = ("; ".join(f"{k.upper()} R2(10) {v[2]}, KS(10) {v[3]}" for k, v in row.items()) if row else "-")
    lh = {k: s["long_horizon"] for k, s in static.items()
          if len(s.get("long_horizon", {}).get("R2", [])) >= 10}
    ours = "; ".join(f"{k.upper()} R2(10) {1e4 * v['R2'][9]:.0f}, KS(10) {1e3 * v['KS'][9]:.0f}"
                     for k, v in lh.items()) or "-"
    if not {worse_fam, better_fam} <= set(lh):
        return Finding(ds, claim, paper, ours, OPEN, f"{worse_fam.upper()} and {better_fam.upper()} need "
                       "long-horizon metrics to L = 10")
    worse = {"R2(10)": lh[worse_fam]["R2"][9] < lh[better_fam]["R2"][9],
             "KS(10)": lh[worse_fam]["KS"][9] > lh[better_fam]["KS"][9]}
    verdict = CONFIRMED if all(worse.values()) else REFUTED
    held = ", ".join(f"{m} {'worse' if v else 'not worse'}" for m, v in worse.items())
    return Finding(ds, claim, paper, ours, verdict, f"{held}; {NO_SEEDS}")


def dynamic(ds: str, level: str | None, best: dict[str, tuple[float, ...]],
            improvements: dict[tuple[str, str], Estimate], measure: str = "best agents") -> Finding:
    """`best`: per family, its reported configuration's best-agent scores over seeds; `improvements`: P(X >
    Y) over best agents per (X, Y). `measure` names the scores, where they are another agent's (e.g. the
    final agents of a block of stable agents)."""
    rivals = [k for k in ORDER if k != PAPER_BEST]
    claim = (f"MOPO on {PAPER_BEST.upper()} beats MOPO on {' and on '.join(k.upper() for k in rivals)} "
             f"({measure})")
    improvement = {y: e for (x, y), e in improvements.items() if x == PAPER_BEST}
    paper = "; ".join(f"{k.upper()} {v}" for k, v in PAPER_DYNAMIC.get(level or "", {}).items()) or "-"
    ours = "; ".join(f"{k.upper()} {np.mean(v):.1f} ({len(v)} seed{'s' * (len(v) > 1)})"
                     for k, v in best.items()) or "-"
    if PAPER_BEST not in best or not improvement:
        return Finding(ds, claim, paper, ours, OPEN, f"{PAPER_BEST.upper()} and another family need "
                       "finished agents")
    why = "; ".join(f"P({PAPER_BEST.upper()} > {k.upper()}) {e.text(2)}" for k, e in improvement.items())
    rule = ("95% stratified-bootstrap intervals, rliable; confirmed when both intervals lie above 0.5, "
            "refuted when one lies below")
    # a family of one seed has no interval; one against a family that has lies below 0.5 or does not
    thin = sorted(k for k, v in best.items() if len(v) < 2)
    usable = {} if PAPER_BEST in thin else {y: e for y, e in improvement.items() if y not in thin}
    if any(e.high < 0.5 for e in usable.values()):
        return Finding(ds, claim, paper, ours, REFUTED, f"{why} ({rule})")
    if thin:
        return Finding(ds, claim, paper, ours, OPEN,
                       f"{why}; one seed of {', '.join(k.upper() for k in thin)}: no interval")
    missing = [k.upper() for k in rivals if k not in improvement]
    verdict = CONFIRMED if all(e.low > 0.5 for e in improvement.values()) and not missing else OPEN
    more = f"; no agents on {', '.join(missing)} yet" if missing and verdict == OPEN else ""
    return Finding(ds, claim, paper, ours, verdict, f"{why} ({rule}){more}")


def predictive(ds: str, corr: dict | None) -> Finding:
    """LR and KS(1) ranking the models as their agents' scores do (`corr`: the report's correlations)."""
    claim = "LR and KS(1) rank the models as their agents rank (Spearman rho = 1)"
    paper = PAPER_CORRELATIONS
    if not corr:
        return Finding(ds, claim, paper, "-", OPEN, "no model has finished agents")
    c = {m: corr[m] for m in ("LR", "KS(1)")}

    def num(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f}"

    # the verdict stays on the metric named KS(1), the rollouts' first step. Table 1's one-step KS is
    # another number (it scores the predicted distribution itself, the rollouts a sample of it, DARMDN's
    # on sampled previous dims), so it is shown beside it rather than left to be mistaken for it
    shown = {"LR": c["LR"], "KS(1) at rollout step 1": c["KS(1)"],
             **({"one-step KS": corr["KS"]} if "KS" in corr else {})}
    ours = "; ".join(f"{m} rho {num(v['rho'])} (r {num(v['r'])}, n {v['n']})" for m, v in shown.items())
    if any(v["rho"] is None for v in c.values()):
        return Finding(ds, claim, paper, ours, OPEN, "fewer than 3 models with finished agents (or a tie)")
    n = min(v["n"] for v in c.values())
    # rho = 1 arises by chance with probability 1 / n! (every ranking of the agents equally likely): it
    # confirms only where that is under 5%, from n = 4 on; a rho <= 0 refutes "rank as the agents" outright
    p = 1.0 / math.factorial(n)
    if any(v["rho"] <= 0 for v in c.values()):
        verdict = REFUTED
    elif all(v["rho"] == 1.0 for v in c.values()):
        verdict = CONFIRMED if p < 0.05 else OPEN
    else:
        verdict = OPEN
    return Finding(ds, claim, paper, ours, verdict, f"over {n} models: rho = 1 by chance with p = 1 / {n}! = "
                   f"{p:.3g} (confirmed where p < 0.05, from 4 models on)")


def paper_findings(ds: str, level: str | None, static: dict[str, dict], best: dict[str, tuple[float, ...]],
                   improvements: dict[tuple[str, str], Estimate], corr: dict | None) -> tuple[Finding, ...]:
    """The five findings on dataset `ds` (D4RL `level`, None for one the paper did not use). `static`: per
    family, the static_metrics.json of its model; `best`: per family, Table 2's best-agent scores;
    `improvements`: P(X > Y) per pair of families; `corr`: the report's correlations for `ds`."""
    return (one_step_order(ds, level, static), ens_pit(ds, static), long_horizon(ds, level, static),
            dynamic(ds, level, best, improvements), predictive(ds, corr))
