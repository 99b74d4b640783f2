"""Why the MOPO agents on hopper-medium do not end where they peak: a diagnosis from the committed runs alone.

Reads every h = 50 agent of the study (results/study/runs/hopper-medium/agents/{darmdn,dmdn,ens}/*/, each
curve.jsonl: one real-env evaluation per 10K updates, rounds.jsonl: one line of SAC and rollout diagnostics
per 1K updates, run.json: the config), the h = 5 agents for the critic's value check only, and the two
DARMDN agents of the calibration check (results/calibration/full/runs/mopo-h50-lam1-s{1,2}, 150K updates, on
other DARMDN model seeds). Each evaluation gets the means of the rounds in the 10K updates before it.

It measures what changes between a peak evaluation and its neighbours, the per-run rank correlations of
the real normalized score with the critic, the model, alpha and entropy, whether the episode length (where
the hopper falls) is what separates good and bad evaluations, whether the curves still rise at the end,
whether alpha or entropy collapse, and whether Q at dataset states outgrows the value bound; then reads
them as an order of the levers. Writes results/stable/diagnosis.md, diagnosis.png and diagnosis.json.

    python bench/diagnose_peaks.py
    python bench/diagnose_peaks.py --smoke   # the same, into a temporary folder
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.stats import spearmanr  # noqa: E402

from ombrl.envs import get_env_spec  # noqa: E402
from ombrl.mopo.train import exploits_model, overestimates  # noqa: E402
from ombrl.runs import CURVE, RUN, read_record  # noqa: E402
from ombrl.runs.records import AgentResult  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
AGENTS = ROOT / "results/study/runs/hopper-medium/agents"
CALIBRATION = ROOT / "results/calibration/full/runs"
OUT = ROOT / "results/stable"
HEADLINE = {"darmdn": "horizon50-penalty1-rollout_batch5000", "dmdn": "horizon50-penalty5-rollout_batch5000",
            "ens": "horizon50-penalty5-heuristicesd-rollout_batch5000"}
"""Family -> the study's headline point (3 seeds, 200K updates)."""
SPIKE = 20.0
"""A peak: an evaluation at least this many normalized points above the mean of its neighbours (the
evaluations 10K updates before and after; one neighbour at the curve's end) and above each of them."""
GOOD = 50.0
"""A good evaluation: normalized score at or above this (the median evaluation of each family is 22-26)."""
WINDOW = 10_000
"""Rounds averaged for an evaluation: those in the WINDOW updates up to it."""
ENTROPY_BAND = 0.1
"""Entropy 'at its target' when within this of it (nats)."""
BURN_IN = 20_000
"""Updates left out of the entropy-at-target share (alpha is still falling from its initial value)."""
ROUND_KEYS = ("alpha", "entropy", "critic_loss", "q_max", "q_bound", "rollout_u", "rollout_outside_data")
DIFF_KEYS = {"entropy"}
"""Features compared by difference (they can be negative); every other one by ratio."""
CHANGE_KEYS = ("normalized", "length", "q_data", "model_return", "exploit", "cross", "model_length", "alpha",
               "entropy", "critic_loss", "q_max", "rollout_u")
CORR_KEYS = ("length", "q_data", "model_return", "exploit", "cross", "alpha", "entropy", "critic_loss",
             "q_max")
LABELS = {"normalized": "score", "length": "length", "q_data": "Q data", "model_return": "model ret",
          "exploit": "model/real", "cross": "cross ret", "model_length": "model len", "alpha": "alpha",
          "entropy": "entropy", "critic_loss": "critic loss", "q_max": "q_max", "rollout_u": "rollout u"}
FAMILY_COLOR = {"darmdn": "tab:blue", "dmdn": "tab:orange", "ens": "tab:green"}


@dataclass(frozen=True)
class Run:
    """One agent's evaluations, each with the means of its window of rounds."""

    family: str
    point: str
    seed: int
    source: str
    """"study" or "calibration"."""
    headline: bool
    updates: int
    init_alpha: float
    gamma: float
    target_entropy: float
    x: dict[str, np.ndarray]
    """Feature -> its value at each evaluation (updates, normalized, ...)."""
    rounds: list[dict]

    @property
    def name(self) -> str:
        tag = "cal " if self.source == "calibration" else ""
        return f"{tag}{self.family} {short_point(self.point)} s{self.seed}"


def short_point(point: str) -> str:
    """'horizon50-penalty5-heuristicesd-rollout_batch5000' -> 'h50 l5 esd'."""
    parts = {p.rstrip("0123456789"): p[len(p.rstrip("0123456789")):] for p in point.split("-")}
    out = f"h{parts.get('horizon', '?')} l{parts.get('penalty', '?')}"
    heur = [p for p in point.split("-") if p.startswith("heuristic")]
    return out + (f" {heur[0][len('heuristic'):]}" if heur else "")


def window_mean(rounds: list[dict], updates: int, key: str) -> float:
    """Mean of `key` over the rounds in the WINDOW updates up to `updates`."""
    vals = [r[key] for r in rounds if updates - WINDOW < r["updates"] <= updates and r.get(key) is not None]
    return float(np.mean(vals)) if vals else float("nan")


def load_run(folder: Path, family: str, point: str, seed: int, source: str) -> Run:
    """A run folder's evaluations and rounds, read through AgentResult."""
    res = AgentResult.read(folder)
    info = read_record(folder, RUN) or {}
    sac = info.get("identity", {}).get("sac", {})
    spec = get_env_spec(info.get("env", "hopper"))
    target = sac.get("target_entropy")
    curve = [c.to_json() for c in res.curve]
    x: dict[str, np.ndarray] = {}
    for key in ("updates", "normalized", "return_mean", "length", "q_data", "model_value_data",
                "model_return", "model_length"):
        x[key] = np.array([float(c[key]) for c in curve])
    x["exploit"] = np.array([c["model_return"] / max(c["return_mean"], 1.0) for c in curve])
    x["cross"] = np.array([float(np.mean(list(c["cross_model_returns"].values())))
                           if c.get("cross_model_returns") else np.nan for c in curve])
    x["per_step"] = x["return_mean"] / np.maximum(x["length"], 1.0)
    x["q_over_value"] = x["q_data"] / np.maximum(x["model_value_data"], 1.0)
    x["exploited"] = np.array([exploits_model(c) for c in curve], dtype=float)
    x["overestimated"] = np.array([overestimates(c) for c in curve], dtype=float)
    rounds = list(res.rounds)
    for key in ROUND_KEYS:
        x[key] = np.array([window_mean(rounds, int(u), key) for u in x["updates"]])
    return Run(family, point, seed, source, source == "study" and HEADLINE.get(family) == point, res.updates,
               float(sac.get("init_alpha", 1.0)), float(sac["gamma"]),
               -float(spec.action_dim) if target is None else float(target),
               x, rounds)


def load_runs(horizon: str) -> list[Run]:
    """Every committed agent at `horizon` ('50' or '5'): the study's, then (h 50) the calibration check's."""
    runs = []
    for fam_dir in sorted(p for p in AGENTS.iterdir() if p.is_dir()):
        for folder in sorted(p for p in fam_dir.iterdir() if CURVE.path(p).is_file()):
            point, seed = folder.name.rsplit("-s", 1)
            if point.startswith(f"horizon{horizon}-"):
                runs.append(load_run(folder, fam_dir.name, point, int(seed), "study"))
    if horizon == "50":
        for folder in sorted(CALIBRATION.glob("mopo-h50-lam1-s*")):
            runs.append(load_run(folder, "darmdn", "horizon50-penalty1-rollout_batch5000",
                                 int(folder.name.rsplit("-s", 1)[1]), "calibration"))
    return runs


def neighbours(n: int, i: int) -> list[int]:
    return [j for j in (i - 1, i + 1) if 0 <= j < n]


def peak_indices(score: np.ndarray) -> list[int]:
    """The evaluations SPIKE points above their neighbours' mean and above each neighbour."""
    out = []
    for i in range(len(score)):
        nb = score[neighbours(len(score), i)]
        if score[i] - nb.mean() >= SPIKE and (score[i] > nb).all():
            out.append(i)
    return out


def change(key: str, at: float, ref: float) -> float:
    """The change from `ref` to `at`: a difference for DIFF_KEYS, else a ratio minus 1."""
    return at - ref if key in DIFF_KEYS else at / ref - 1.0


def peak_changes(run: Run) -> tuple[list[dict], dict[str, float]]:
    """Each peak's change against its neighbours' mean per feature, and the run's ordinary change: the
    median |change| of a non-peak evaluation against its (non-peak) neighbours' mean."""
    n = len(run.x["normalized"])
    peaks = peak_indices(run.x["normalized"])
    rows = []
    for i in peaks:
        nb = neighbours(n, i)
        row = {"run": run.name, "headline": run.headline, "updates": int(run.x["updates"][i])}
        for key in CHANGE_KEYS:
            row[key] = float(run.x[key][i])
            row[f"{key}_neighbours"] = float(np.mean(run.x[key][nb]))
            row[f"{key}_change"] = change(key, row[key], row[f"{key}_neighbours"])
        rows.append(row)
    ordinary = {}
    plain = [i for i in range(1, n - 1) if i not in peaks and not set(neighbours(n, i)) & set(peaks)]
    for key in CHANGE_KEYS:
        vals = [abs(change(key, run.x[key][i], float(np.mean(run.x[key][neighbours(n, i)])))) for i in plain]
        ordinary[key] = float(np.nanmedian(vals)) if vals else float("nan")
    return rows, ordinary


def spearman(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Spearman's rho and its two-sided p (NaN pairs left out)."""
    ok = ~(np.isnan(a) | np.isnan(b))
    if ok.sum() < 4 or np.ptp(a[ok]) == 0 or np.ptp(b[ok]) == 0:
        return float("nan"), float("nan")
    rho, p = spearmanr(a[ok], b[ok])
    return float(rho), float(p)


def correlations(run: Run) -> dict[str, dict[str, float]]:
    """Per feature: rho of the score with it across evaluations (levels) and across their first
    differences (the shared rise over training removed)."""
    out = {}
    for key in CORR_KEYS:
        rho, p = spearman(run.x["normalized"], run.x[key])
        drho, dp = spearman(np.diff(run.x["normalized"]), np.diff(run.x[key]))
        out[key] = {"rho": rho, "p": p, "diff_rho": drho, "diff_p": dp}
    return out


def slope(updates: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares slope of y per 100K updates and its standard error."""
    t = updates / 1e5
    a, b = np.polyfit(t, y, 1)
    resid = y - (a * t + b)
    se = np.sqrt(resid @ resid / (len(t) - 2) / ((t - t.mean()) @ (t - t.mean())))
    return float(a), float(se)


def trend(run: Run) -> dict[str, float]:
    """The score over the last half of the run: slope, its error, and the means of its two quarters."""
    u, s = run.x["updates"], run.x["normalized"]
    half = u > run.updates / 2
    quarter = u > 3 * run.updates / 4
    a, se = slope(u[half], s[half])
    return {"slope": a, "se": se, "third_quarter": float(s[half & ~quarter].mean()),
            "last_quarter": float(s[quarter].mean()), "last5": float(s[-5:].mean()), "best": float(s.max()),
            "median": float(np.median(s))}


def alpha_entropy(run: Run) -> dict[str, float]:
    """Alpha from its initial value to its end (mean of the last 10 rounds), and entropy against target."""
    alpha = np.array([r["alpha"] for r in run.rounds])
    ent = np.array([r["entropy"] for r in run.rounds])
    upd = np.array([r["updates"] for r in run.rounds])
    late = upd > BURN_IN
    return {"init_alpha": run.init_alpha, "alpha_first_round": float(alpha[0]),
            "alpha_min": float(alpha.min()),
            "alpha_end": float(alpha[-10:].mean()), "alpha_end_over_init": float(alpha[-10:].mean()
                                                                                 / run.init_alpha),
            "alpha_late_cv": float(alpha[late].std() / alpha[late].mean()),
            "entropy_end": float(ent[-10:].mean()), "entropy_min": float(ent.min()),
            "target_entropy": run.target_entropy,
            "entropy_at_target": float(np.mean(np.abs(ent[late] - run.target_entropy) < ENTROPY_BAND))}


def q_check(run: Run) -> dict[str, float]:
    """The critic against the value bound r_max / (1 - gamma) and against the policy's model value."""
    qmax_ratio = max(r["q_max"] / r["q_bound"] for r in run.rounds)
    return {"q_max_over_bound": float(qmax_ratio),
            "q_data_over_bound": float(np.max(run.x["q_data"] / run.x["q_bound"])),
            "q_data_end": float(run.x["q_data"][-1]), "q_bound_end": float(run.x["q_bound"][-1]),
            "q_over_value_median": float(np.median(run.x["q_over_value"])),
            "q_over_value_end": float(run.x["q_over_value"][-1]),
            "overestimated_evals": int(run.x["overestimated"].sum()), "n_evals": len(run.x["updates"]),
            "exploited_evals": int(run.x["exploited"].sum()), "exploit_max": float(run.x["exploit"].max()),
            "q_data_growth_last_half": float(run.x["q_data"][-1] / run.x["q_data"][len(run.x["q_data"]) // 2]
                                             - 1.0)}


def good_bad(runs: list[Run]) -> dict[str, float]:
    """Pooled over runs: good (>= GOOD) against the other evaluations, each feature as a ratio to its run's
    median; the length and per-step return of each; R^2 of the real return on the episode length."""
    out: dict[str, float] = {}
    good, bad = [], []
    for r in runs:
        g = r.x["normalized"] >= GOOD
        rel = {k: r.x[k] / np.nanmedian(r.x[k]) for k in ("q_data", "model_return", "cross", "alpha",
                                                           "critic_loss", "q_max", "model_length")}
        for i in range(len(g)):
            row = {k: float(v[i]) for k, v in rel.items()}
            row.update(length=float(r.x["length"][i]), per_step=float(r.x["per_step"][i]),
                       entropy=float(r.x["entropy"][i]), exploit=float(r.x["exploit"][i]))
            (good if g[i] else bad).append(row)
    for name, rows in (("good", good), ("bad", bad)):
        out[f"n_{name}"] = len(rows)
        for k in rows[0]:
            out[f"{name}_{k}"] = float(np.nanmean([row[k] for row in rows]))
        out[f"{name}_length_900"] = float(np.mean([row["length"] >= 900 for row in rows]))
        out[f"{name}_length_median"] = float(np.median([row["length"] for row in rows]))
    ret = np.concatenate([r.x["return_mean"] for r in runs])
    length = np.concatenate([r.x["length"] for r in runs])
    out["r2_return_on_length"] = float(np.corrcoef(ret, length)[0, 1] ** 2)
    return out


def family_trend(runs: list[Run]) -> dict[str, dict[str, float]]:
    """Per headline family: the seeds' mean curve, its last-half slope, and its means at 100K and 200K."""
    out = {}
    for fam in HEADLINE:
        rs = [r for r in runs if r.headline and r.family == fam]
        u = rs[0].x["updates"]
        mean = np.mean([r.x["normalized"] for r in rs], axis=0)
        half = u > u[-1] / 2
        a, se = slope(u[half], mean[half])
        at = {int(k): float(mean[u == k][0]) for k in (u[-1] / 2, u[-1])}
        out[fam] = {"slope": a, "se": se, "mean_at_half": at[int(u[-1] / 2)], "mean_at_end": at[int(u[-1])],
                    "mean_second_quarter": float(mean[(u > u[-1] / 4) & (u <= u[-1] / 2)].mean()),
                    "mean_last5": float(mean[-5:].mean()), "n_seeds": len(rs)}
    return out


def fmt(v: float, nd: int = 2) -> str:
    return "-" if v is None or np.isnan(v) else f"{v:.{nd}f}"


def pct(v: float) -> str:
    return "-" if np.isnan(v) else f"{100 * v:+.0f}%"


def plot(runs: list[Run], peaks: list[dict], path: Path) -> None:
    """Per headline family (column): real score with the peaks marked; real and in-model return; Q at
    dataset states and the policy's model value; alpha and entropy. One line per seed."""
    fams = list(HEADLINE)
    fig, axes = plt.subplots(4, len(fams), figsize=(5.0 * len(fams), 11), sharex=True, squeeze=False)
    styles = ["-", "--", ":"]
    for col, fam in enumerate(fams):
        rs = [r for r in runs if r.headline and r.family == fam]
        ent_ax = axes[3, col].twinx()
        for k, r in enumerate(rs):
            u = r.x["updates"] / 1e3
            ls = styles[k % 3]
            ax = axes[0, col]
            ax.plot(u, r.x["normalized"], ls, marker="o", ms=3, label=f"seed {r.seed}")
            pk = [p["updates"] / 1e3 for p in peaks if p["run"] == r.name]
            ax.plot(pk, [r.x["normalized"][r.x["updates"] / 1e3 == v][0] for v in pk], "r*", ms=10)
            ax = axes[1, col]
            ax.plot(u, r.x["return_mean"], ls, color="k", lw=1, label="real" if k == 0 else None)
            ax.plot(u, r.x["model_return"], ls, color="tab:purple", lw=1,
                    label="in the model" if k == 0 else None)
            ax = axes[2, col]
            ax.plot(u, r.x["q_data"], ls, color="tab:red", lw=1,
                    label="Q(s, pi(s)), data" if k == 0 else None)
            ax.plot(u, r.x["model_value_data"], ls, color="tab:gray", lw=1,
                    label="model value (penalized)" if k == 0 else None)
            ru = np.array([x["updates"] for x in r.rounds]) / 1e3
            ax = axes[3, col]
            ax.plot(ru, [x["alpha"] for x in r.rounds], ls, color="tab:blue", lw=1,
                    label="alpha" if k == 0 else None)
            ent_ax.plot(ru, [x["entropy"] for x in r.rounds], ls, color="tab:olive", lw=1)
        ent_ax.axhline(rs[0].target_entropy, color="tab:olive", lw=0.5)
        ent_ax.set_ylabel("entropy (olive; line: target)", fontsize=8)
        ent_ax.set_ylim(rs[0].target_entropy - 1.0, rs[0].target_entropy + 3.0)
        axes[0, col].set_title(f"{fam} {short_point(HEADLINE[fam])}: score (stars: peaks)", fontsize=9)
        axes[0, col].axhline(GOOD, color="k", lw=0.5)
        axes[1, col].set_title("return: real (black), in the model (purple); line style: seed", fontsize=9)
        axes[2, col].set_title("critic at dataset states against the model value", fontsize=9)
        axes[3, col].set_title("alpha (blue, log) and entropy (olive)", fontsize=9)
        axes[3, col].set_yscale("log")
        axes[3, col].set_xlabel("SAC updates (K)")
        for row in range(3):
            axes[row, col].legend(fontsize=7)
    axes[0, 0].set_ylabel("D4RL normalized")
    axes[1, 0].set_ylabel("return")
    axes[2, 0].set_ylabel("value")
    axes[3, 0].set_ylabel("alpha")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def analyse() -> tuple[dict, list[Run], list[dict]]:
    runs = load_runs("50")
    short = load_runs("5")
    peaks, ordinary = [], {}
    for r in runs:
        rows, ordinary[r.name] = peak_changes(r)
        peaks += rows
    # each peak's |change| in units of its run's ordinary change, per feature
    units = {k: [abs(p[f"{k}_change"]) / ordinary[p["run"]][k] for p in peaks
                 if ordinary[p["run"]][k] > 0 and not np.isnan(p[f"{k}_change"])] for k in CHANGE_KEYS}
    peak_summary = {k: {"median_change": float(np.nanmedian([p[f"{k}_change"] for p in peaks])),
                        "median_in_ordinary_units": float(np.median(units[k])),
                        "same_sign_as_score": int(sum(np.sign(p[f"{k}_change"]) > 0 for p in peaks))}
                    for k in CHANGE_KEYS}
    data = {"constants": {"spike": SPIKE, "good": GOOD, "window": WINDOW, "entropy_band": ENTROPY_BAND,
                          "burn_in": BURN_IN},
            "runs": {r.name: {"family": r.family, "point": r.point, "seed": r.seed, "source": r.source,
                              "headline": r.headline, "updates": r.updates, "trend": trend(r),
                              "alpha_entropy": alpha_entropy(r), "q": q_check(r), "corr": correlations(r),
                              "n_peaks": len(peak_indices(r.x["normalized"]))} for r in runs},
            "short_horizon": {r.name: q_check(r) for r in short},
            "peaks": peaks, "peak_summary": peak_summary, "n_peaks": len(peaks),
            "good_bad": good_bad(runs), "good_bad_headline": good_bad([r for r in runs if r.headline]),
            "family_trend": family_trend(runs)}
    pooled = {}
    for key in CORR_KEYS:
        rhos = [data["runs"][r.name]["corr"][key] for r in runs]
        pooled[key] = {"median_rho": float(np.nanmedian([c["rho"] for c in rhos])),
                       "n_sig_pos": sum(c["p"] < 0.05 and c["rho"] > 0 for c in rhos),
                       "n_sig_neg": sum(c["p"] < 0.05 and c["rho"] < 0 for c in rhos),
                       "median_diff_rho": float(np.nanmedian([c["diff_rho"] for c in rhos])),
                       "n_diff_sig_pos": sum(c["diff_p"] < 0.05 and c["diff_rho"] > 0 for c in rhos),
                       "n_diff_sig_neg": sum(c["diff_p"] < 0.05 and c["diff_rho"] < 0 for c in rhos)}
    data["corr_pooled"] = pooled
    data["n_runs"] = len(runs)
    data["n_study"] = sum(r.source == "study" for r in runs)
    gammas = {r.gamma for r in runs}
    assert len(gammas) == 1, f"runs with different discounts {gammas}"
    data["gamma"] = gammas.pop()
    return data, runs, peaks


def report(d: dict) -> str:
    """diagnosis.md's text: the tables, then the reading and the lever order."""
    runs, ps, gb, gbh = d["runs"], d["peak_summary"], d["good_bad"], d["good_bad_headline"]
    ft = d["family_trend"]
    cp = d["corr_pooled"]
    out = ["# Why the agents do not end where they peak (hopper-medium, the study's committed runs)", "",
           "Made by `bench/diagnose_peaks.py` from the committed curve.jsonl / rounds.jsonl of every h = 50 "
           f"agent ({d['n_runs']} runs: the study's {d['n_study']} h = 50 trials and the calibration check's "
           "two DARMDN agents, `cal`, 150K updates on other model seeds) and, for the critic check, the "
           f"{len(d['short_horizon'])} h = 5 agents. Headline points (3 seeds each, marked *): "
           + ", ".join(f"{f} {short_point(p)}" for f, p in HEADLINE.items()) + ". "
           f"Each evaluation (every 10K updates) carries the means of the rounds in the {WINDOW // 1000}K "
           f"updates before it. A **peak** is an evaluation at least {SPIKE:.0f} normalized points above the "
           f"mean of its neighbours and above each; a **good** evaluation scores >= {GOOD:.0f}. Saturated "
           "actions are not logged in these files, so that candidate is not tested here.", "",
           "![diagnosis](diagnosis.png)", "",
           "## 1. What changes between a peak and its neighbours", "",
           f"{d['n_peaks']} peaks in {d['n_runs']} runs. Change at the peak against the mean of its "
           "neighbours (ratio - 1; entropy: difference in nats).", "",
           "| run | updates | " + " | ".join(LABELS[k] for k in CHANGE_KEYS) + " |",
           "|---|---|" + "---|" * len(CHANGE_KEYS)]
    for p in d["peaks"]:
        cells = [f"{p['entropy_change']:+.2f}" if k == "entropy" else pct(p[f"{k}_change"])
                 for k in CHANGE_KEYS]
        cells[0] = f"{p['normalized']:.0f} vs {p['normalized_neighbours']:.0f}"
        cells[1] = f"{p['length']:.0f} vs {p['length_neighbours']:.0f}"
        out.append(f"| {p['run']}{' *' if p['headline'] else ''} | {p['updates'] // 1000}K | "
                   + " | ".join(cells) + " |")
    out += ["", "Over all peaks: the median change, the median |change| in units of the run's ordinary "
            "change (the median |change| of a non-peak evaluation against its neighbours; 1 = no different "
            "from any other evaluation), and how many peaks move the feature up.", "",
            "| feature | median change at a peak | in ordinary units | peaks where it rises |",
            "|---|---|---|---|"]
    for k in CHANGE_KEYS:
        mc = ps[k]["median_change"]
        out.append(f"| {LABELS[k]} | {f'{mc:+.2f}' if k == 'entropy' else pct(mc)} | "
                   f"{fmt(ps[k]['median_in_ordinary_units'], 1)} | {ps[k]['same_sign_as_score']} of "
                   f"{d['n_peaks']} |")
    out += ["", "## 2. Correlation of the real score with each signal, across one run's evaluations", "",
            "Spearman rho per run, of the levels. Levels share the rise over training; first differences "
            "(change from one evaluation to the next) take it out.", "",
            "| run | " + " | ".join(LABELS[k] for k in CORR_KEYS) + " |", "|---|" + "---|" * len(CORR_KEYS)]
    for n, r in runs.items():
        cells = [f"{fmt(r['corr'][k]['rho'])}{'†' if r['corr'][k]['p'] < 0.05 else ''}" for k in CORR_KEYS]
        out.append(f"| {n}{' *' if r['headline'] else ''} | " + " | ".join(cells) + " |")
    out += ["", "† p < 0.05 (n = 20 evaluations, 15 for `cal`). Pooled over the runs:", "",
            "| signal | median rho (levels) | runs + / - (p < 0.05) | median rho (differences) | runs + / - "
            "|",
            "|---|---|---|---|---|"]
    for k in CORR_KEYS:
        c = cp[k]
        out.append(f"| {LABELS[k]} | {fmt(c['median_rho'])} | {c['n_sig_pos']} / {c['n_sig_neg']} | "
                   f"{fmt(c['median_diff_rho'])} | {c['n_diff_sig_pos']} / {c['n_diff_sig_neg']} |")
    out += ["", "## 3. Is falling what separates good and bad evaluations?", "",
            "Pooled evaluations, good (>= 50) against the rest; Q, model and cross-model return, alpha, "
            "critic loss and q_max as ratios to their run's median.", "",
            "| set | n good / bad | length good / bad (median) | good with length >= 900 | return per step "
            "good / bad | Q data | model ret | cross ret | model len | alpha | critic loss | q_max |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, g in (("all h = 50 runs", gb), ("headline runs", gbh)):
        out.append(f"| {name} | {g['n_good']} / {g['n_bad']} | {g['good_length_median']:.0f} / "
                   f"{g['bad_length_median']:.0f} | {100 * g['good_length_900']:.0f}% | "
                   f"{g['good_per_step']:.2f} / {g['bad_per_step']:.2f} | " + " | ".join(
                       f"{g[f'good_{k}']:.2f} / {g[f'bad_{k}']:.2f}" for k in
                       ("q_data", "model_return", "cross", "model_length", "alpha", "critic_loss", "q_max"))
                   + " |")
    out += ["", "R^2 of the real return on the episode length, all evaluations pooled: "
            f"{gb['r2_return_on_length']:.3f}.",
            "", "## 4. Still rising at the end? Alpha and entropy? Q against the bound?", "",
            "Per run: last-half slope of the score (points per 100K updates, +- its standard error), the "
            "means of the third and last quarter, best / last 5 / median; alpha (initial, end = mean of the "
            "last 10 rounds, end / initial, coefficient of variation after 20K); entropy at the end, its "
            f"target, the share of rounds after 20K within {ENTROPY_BAND} nats of it; max q_max / q_bound "
            "over rounds, max Q(data) / q_bound over evaluations (q_bound = r_max / (1 - gamma) of the "
            "rollout batch), median Q(data) / model value; evaluations exploiting the model (model return > "
            "1.5 x real) and the largest model / real ratio.", "",
            "| run | slope / 100K | Q3 / Q4 mean | best / last5 / median | alpha init / end (end/init) | "
            "alpha CV | entropy end / target (at target) | q_max/bound | Q data/bound | Q/model value | "
            "exploited (max ratio) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for n, r in runs.items():
        t, a, q = r["trend"], r["alpha_entropy"], r["q"]
        out.append(f"| {n}{' *' if r['headline'] else ''} | {t['slope']:+.1f} +- {t['se']:.1f} | "
                   f"{t['third_quarter']:.1f} / {t['last_quarter']:.1f} | {t['best']:.1f} / {t['last5']:.1f} "
                   f"/ {t['median']:.1f} | {a['init_alpha']:.2f} / {a['alpha_end']:.3f} "
                   f"({a['alpha_end_over_init']:.3f}) | {a['alpha_late_cv']:.2f} | {a['entropy_end']:.2f} / "
                   f"{a['target_entropy']:.0f} ({100 * a['entropy_at_target']:.0f}%) | "
                   f"{q['q_max_over_bound']:.2f} | {q['q_data_over_bound']:.2f} | "
                   f"{q['q_over_value_median']:.2f} | {q['exploited_evals']} of {q['n_evals']} "
                   f"({q['exploit_max']:.1f}) |")
    out += ["", "The h = 5 agents, for the critic (their Q against the bound and against the model value):",
            "",
            "| run | q_max/bound | Q data/bound | Q/model value median (end) | overestimating evaluations |",
            "|---|---|---|---|---|"]
    for n, q in d["short_horizon"].items():
        out.append(f"| {n} | {q['q_max_over_bound']:.2f} | {q['q_data_over_bound']:.2f} | "
                   f"{q['q_over_value_median']:.2f} ({q['q_over_value_end']:.2f}) | "
                   f"{q['overestimated_evals']} of {q['n_evals']} |")
    out += ["", "Headline families, the mean curve over 3 seeds:", "",
            "| family | mean 60-100K | mean at 100K | mean at 200K | mean of last 5 | last-half slope / "
            "100K |",
            "|---|---|---|---|---|---|"]
    for f, t in ft.items():
        out.append(f"| {f} | {t['mean_second_quarter']:.1f} | {t['mean_at_half']:.1f} | "
                   f"{t['mean_at_end']:.1f} | {t['mean_last5']:.1f} | {t['slope']:+.1f} +- {t['se']:.1f} |")
    out += ["", "## 5. Reading", ""] + reading(d)
    return "\n".join(out) + "\n"


def reading(d: dict) -> list[str]:
    """The short reading: what the numbers above say, and the lever order they give."""
    runs, ps, gb, ft, cp = d["runs"], d["peak_summary"], d["good_bad"], d["family_trend"], d["corr_pooled"]
    al = [runs[n]["alpha_entropy"] for n in runs]
    qs = [runs[n]["q"] for n in runs]
    sh = list(d["short_horizon"].values())
    rising = [f for f, t in ft.items() if t["slope"] > 2 * t["se"]]
    exploited = [n for n, r in runs.items() if r["q"]["exploited_evals"] >= r["q"]["n_evals"] / 2]
    gamma, reach = d["gamma"], d["gamma"] ** gb["bad_length_median"]
    unit = {k: fmt(ps[k]["median_in_ordinary_units"], 1) for k in CHANGE_KEYS}
    flat = max(ps[k]["median_in_ordinary_units"]
               for k in ("q_data", "alpha", "entropy", "critic_loss", "q_max"))
    lines = [
        "- **A peak is a hopper that does not fall.** At a peak the episode length rises by a median "
        f"{pct(ps['length']['median_change'])} ({unit['length']} ordinary changes) while the return per step "
        f"barely moves: {gb['good_per_step']:.2f} at good evaluations, {gb['bad_per_step']:.2f} at the "
        f"others; the length alone explains R^2 = {gb['r2_return_on_length']:.3f} of the real return. Good "
        f"evaluations have a median length of {gb['good_length_median']:.0f}, the others "
        f"{gb['bad_length_median']:.0f}. The score is bimodal: the agent either falls after a few hundred "
        "steps or survives the episode.",
        "- **The critic and the temperature do not see it.** At a peak Q at dataset states changes by a "
        f"median {pct(ps['q_data']['median_change'])} ({unit['q_data']} ordinary changes), alpha by "
        f"{pct(ps['alpha']['median_change'])} ({unit['alpha']}), entropy by "
        f"{ps['entropy']['median_change']:+.2f} nats ({unit['entropy']}), critic loss by "
        f"{pct(ps['critic_loss']['median_change'])} ({unit['critic_loss']}), q_max by "
        f"{pct(ps['q_max']['median_change'])} ({unit['q_max']}): none moves more than {flat:.1f} times its "
        f"ordinary change, against the score's {unit['normalized']}. With the training trend removed (first "
        f"differences) the median rho of the score is {fmt(cp['q_data']['median_diff_rho'])} with Q "
        f"(significant in {cp['q_data']['n_diff_sig_pos']} of {d['n_runs']} runs), "
        f"{fmt(cp['alpha']['median_diff_rho'])} with alpha and {fmt(cp['entropy']['median_diff_rho'])} with "
        f"entropy (none significant). This is what gamma = {gamma} predicts: a fall at step "
        f"{gb['bad_length_median']:.0f} instead of 1000 touches roughly gamma^{gb['bad_length_median']:.0f} "
        f"= {reach:.2f} of a discounted return from the episode's start, so the critic's target barely "
        "differs between a policy that falls and one that stands.",
        "- **The models see the direction, weakly.** The return in the model rises at "
        f"{ps['model_return']['same_sign_as_score']} of {d['n_peaks']} peaks, by a median "
        f"{pct(ps['model_return']['median_change'])} ({unit['model_return']} ordinary changes), the mean "
        f"return in the other two models at {ps['cross']['same_sign_as_score']}, by "
        f"{pct(ps['cross']['median_change'])} ({unit['cross']}), against the real "
        f"{pct(ps['normalized']['median_change'])}; their first-difference rho with the score is "
        f"{fmt(cp['model_return']['median_diff_rho'])} and {fmt(cp['cross']['median_diff_rho'])}. The models "
        "under-report a peak (the model / real ratio falls at "
        f"{d['n_peaks'] - ps['exploit']['same_sign_as_score']} of {d['n_peaks']}, and its level rho with the "
        f"score is negative in {cp['exploit']['n_sig_neg']} of {d['n_runs']} runs), so the over-1.5 ratio "
        "that flags exploitation is, at most runs, a sign of the bad evaluations between peaks rather than "
        "of a policy chasing the model.",
        "- **Exploitation proper is a second, separate failure.** Runs over the ratio in at least half "
        f"their evaluations: {', '.join(exploited) if exploited else 'none'}; their largest model / real "
        "ratios are "
        + ", ".join(f"{runs[n]['q']['exploit_max']:.1f}" for n in exploited)
        + ". There the model return grows over training while the real one stays low.",
        f"- **Alpha and entropy do not collapse.** Alpha falls from {al[0]['init_alpha']:.1f} to an end "
        f"value of {min(a['alpha_end'] for a in al):.3f}-{max(a['alpha_end'] for a in al):.3f} (never below "
        f"{min(a['alpha_min'] for a in al):.3f}) and then holds (coefficient of variation after 20K "
        f"{min(a['alpha_late_cv'] for a in al):.2f}-{max(a['alpha_late_cv'] for a in al):.2f}); the entropy "
        f"sits within {ENTROPY_BAND} nats of its target {al[0]['target_entropy']:.0f} in "
        f"{100 * min(a['entropy_at_target'] for a in al):.0f}-"
        f"{100 * max(a['entropy_at_target'] for a in al):.0f}% of the rounds after 20K. The tuner does what "
        "it is built for. These data cannot say what a fixed, larger alpha (MOBILE's 0.2) would do: it would "
        "be another regularization level, not the repair of a collapse.",
        "- **Q does not outgrow the bound.** At h = 50 q_max reaches at most "
        f"{max(q['q_max_over_bound'] for q in qs):.2f} of r_max / (1 - gamma), Q at dataset states at most "
        f"{max(q['q_data_over_bound'] for q in qs):.2f}, and Q over the policy's model value has run medians "
        f"{min(q['q_over_value_median'] for q in qs):.2f}-{max(q['q_over_value_median'] for q in qs):.2f}. "
        f"At h = 5 Q is also under the bound (at most {max(q['q_data_over_bound'] for q in sh):.2f}) but "
        f"{min(q['q_over_value_median'] for q in sh):.2f}-{max(q['q_over_value_median'] for q in sh):.2f} "
        "times the model value, overestimating at "
        f"{min(q['overestimated_evals'] for q in sh)}-{max(q['overestimated_evals'] for q in sh)} of 20 "
        "evaluations: the h = 5 critics overestimate, the h = 50 ones do not.",
        "- **Still rising?** Headline families whose mean curve has a last-half slope above twice its "
        f"error: {', '.join(rising) if rising else 'none'} ("
        + "; ".join(f"{f} {t['slope']:+.1f} +- {t['se']:.1f} per 100K, "
                    f"mean {t['mean_second_quarter']:.1f} at 60-100K, {t['mean_last5']:.1f} over the last 5"
                    for f, t in ft.items())
        + "). Slopes from curves this spiky are weak evidence either way.",
        "", "**Lever order.**", "",
        "1. **Actor learning-rate schedule (cosine to 0).** The score swings between checkpoints while Q, "
        "alpha, entropy and the critic loss stay where they were: the actor keeps moving over a value "
        "landscape the critic sees as nearly flat between falling and standing, and the final agent is "
        "wherever it happens to sit. Annealing the actor's step is the one lever aimed at that. It steadies "
        "the final agent; it does not by itself make the frozen policy one that stands.",
        "2. **Bellman-inconsistency penalty.** It aims at the two failures measured beside the swings: the "
        f"exploited runs ({len(exploited)} of {d['n_runs']}, family "
        f"{', '.join(sorted({runs[n]['family'] for n in exploited}))}; a 100K preview with actor and alpha "
        "lr 1e-4 found a lower actor lr alone does not stop seed 2's) and the h = 5 critics' "
        "overestimation against the model value.",
        "3. **Longer budget**, with the schedule only: "
        + (f"{', '.join(rising)}'s mean curve still rises beyond its error at 200K, the others' do not; "
           if rising else "no family's mean curve rises beyond its error; ")
        + "without annealing, a longer run buys more peaks, not a final agent that holds one.",
        "4. **LayerNorm critics.** Not indicated at h = 50: Q stays well under the bound and tracks the "
        "model value. Only the h = 5 overestimation argues for it, which the Bellman penalty also targets.",
        "5. **Fixed alpha.** Not indicated: alpha neither collapses nor moves with the score. Lowest prior; "
        "one screening run as a regularization level.",
        "",
        "Beside the levers: the models rank the checkpoints better than the critic does (cross-model return "
        f"against the score: median level rho {fmt(cp['cross']['median_rho'])}, significant in "
        f"{cp['cross']['n_sig_pos']} of {d['n_runs']} runs; Q: {fmt(cp['q_data']['median_rho'])}, "
        f"{cp['q_data']['n_sig_pos']} of {d['n_runs']}), which is what `ombrl select`'s cross-model "
        "estimator uses.",
        "",
        "What the data do not separate: whether the swings come from the actor's step (lever 1) or from a "
        "value target that is nearly blind to falls (gamma, the penalty: lever 2): both predict a score "
        "that moves while Q does not. Saturated actions are not logged, so they are untested. The screening "
        "has to decide: each lever alone, then together."]
    return lines


def finite(obj: object) -> object:
    """`obj` with every NaN float made None (diagnosis.json stays strict JSON), the others to 4 decimals."""
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [finite(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return None if np.isnan(obj) else round(float(obj), 4)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def write(out: Path) -> dict:
    data, runs, peaks = analyse()
    out.mkdir(parents=True, exist_ok=True)
    plot(runs, peaks, out / "diagnosis.png")
    (out / "diagnosis.md").write_text(report(data))
    (out / "diagnosis.json").write_text(json.dumps(finite(data), indent=1, allow_nan=False) + "\n")
    return data


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--smoke", action="store_true",
                    help="the same diagnosis, written into a temporary folder")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = write(Path(tmp) if a.smoke else a.out)
    print(f"{d['n_runs']} runs, {d['n_peaks']} peaks -> {'(smoke)' if a.smoke else a.out}")


if __name__ == "__main__":
    main()
