"""The all-data check of model calibration (docs/experiments/calibration.md), summarized from the committed
files alone: per DARMDN seed (seed 0 is the study's final; seeds 1 and 2 are
`experiments/calibration.toml`'s, archived in results/calibration/full/runs/), the held-out LR, KS, KS(10)
and the worst dims with where their truths fall in the predicted distribution; and per seed its MOPO agent
(h = 50, lambda 1, 150K updates): best and last score, and its return in the model against the real one at
every evaluation (model exploitation where the first is over EXPLOIT_RATIO times the second). The first
constant-lr all-data run is the reference row. Writes results/calibration/full/summary.md, summary.json and
agents.png.

    python bench/calibration_full.py
    python bench/calibration_full.py --smoke   # the same, into a temporary folder
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ombrl.mopo.train import EXPLOIT_RATIO, exploits_model  # noqa: E402
from ombrl.runs import CURVE, portable_progress, read_curve, read_static  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FULL = ROOT / "results/calibration/full"
STUDY = ROOT / "results/study/runs/hopper-medium"
MODELS = {0: STUDY / "models/final/darmdn", 1: FULL / "runs/darmdn-full-s1", 2: FULL / "runs/darmdn-full-s2"}
"""Model seed -> its archived run folder (seed 0: the study's DARMDN final, trained by the same recipe)."""
AGENTS = {0: STUDY / "agents/darmdn/horizon50-penalty1-rollout_batch5000-s0",
          1: FULL / "runs/mopo-h50-lam1-s1", 2: FULL / "runs/mopo-h50-lam1-s2"}
"""Model seed -> its agent's archived folder (seed 0: the study's 200K trial, read to 150K updates)."""
INFLIGHT = {1: ROOT / "results/calibration/full/runs-inflight/mopo-h50-lam1-s1",
            2: ROOT / "results/calibration/full/runs-inflight/mopo-h50-lam1-s2"}
"""Where an unfinished agent's committed snapshot is (its curve is read from the portable checkpoint)."""
REFERENCE = ROOT / "results/learning-check/runs/darmdn-full"
"""The first all-data DARMDN (constant lr, seed 0, 40 epochs): KS 131, the reference row."""
N_UPDATES = 150_000
GOAL_KS = 0.080


def pit_shape(counts: list[int]) -> str:
    """Where the held-out truths fall in one dim's predicted distributions (a 20-bin PIT histogram): the
    share in the lowest and highest tenth and in the middle half (10%, 10% and 50% when calibrated)."""
    c = np.asarray(counts, float) / max(sum(counts), 1)
    n = len(c)
    lo, hi, mid = c[: n // 10].sum(), c[n - n // 10:].sum(), c[n // 4: n - n // 4].sum()
    tol = 0.03  # a share this far from calibrated is named (the KS of these models is 0.02-0.03)
    shape = []
    if abs(mid - 0.5) >= tol:  # the truths piled in the middle, or pushed to both ends
        shape.append("over-dispersed" if mid > 0.5 else "under-dispersed")
    if abs(lo - hi) >= tol:  # more at one end than at the other
        shape.append(f"biased to {'0' if lo > hi else '1'}")
    where = " and ".join(shape) or "flat"
    return f"{where}, {100 * lo:.0f} / {100 * mid:.0f} / {100 * hi:.0f}%"


def model_row(seed: int, run: Path) -> dict | None:
    """The held-out metrics of the model run in `run`, None when it is not archived yet."""
    st = read_static(run)
    if st is None:
        return None
    ks = st["per_dim"]["KS"]
    worst = np.argsort(ks)[::-1][:3]
    lh = st.get("long_horizon") or {}
    return {"seed": seed, "run": str(run.relative_to(ROOT)), "LR": st["aggregate"]["LR"],
            "KS": st["aggregate"]["KS"], "KS10": lh["KS"][-1] if lh.get("KS") else None,
            "R2_10": lh["R2"][-1] if lh.get("R2") else None,
            # (the reference run predates the recorded PIT histogram: its shape is in its figure)
            "worst": [{"dim": st["dims"][i], "KS": ks[i],
                       "pit": pit_shape(st["pit_histogram"]["counts"][i]) if "pit_histogram" in st else None}
                      for i in worst]}


def _inflight_curve(folder: Path) -> list[dict]:
    """The evaluation points of an unfinished agent's committed portable checkpoint."""
    log = portable_progress(folder)
    return list(log["curve"]) if log is not None else []


def agent_row(seed: int) -> dict | None:
    """An agent's scores up to N_UPDATES, None when it has no evaluation yet."""
    run = AGENTS[seed]
    if CURVE.path(run).is_file():
        curve, done = read_curve(run), True
    else:
        curve, done = _inflight_curve(INFLIGHT.get(seed, run)), False
    curve = [c for c in curve if c["updates"] <= N_UPDATES]
    if not curve:
        return None
    best = max(curve, key=lambda c: c["return_mean"])
    exploited = [c["updates"] for c in curve if exploits_model(c)]
    return {"seed": seed, "done": done and curve[-1]["updates"] == N_UPDATES, "updates": curve[-1]["updates"],
            "best": best["normalized"], "best_at": best["updates"], "last": curve[-1]["normalized"],
            "n_evals": len(curve), "exploited_at": exploited,
            "max_model_over_real": max((c["model_return"] / max(c["return_mean"], 1.0) for c in curve
                                        if c.get("model_return") is not None), default=None),
            "curve": [{k: c.get(k) for k in ("updates", "normalized", "return_mean", "model_return",
                                              "length", "model_length")} for c in curve]}


def plot(agents: list[dict], path: Path) -> None:
    """Per model seed: the agent's real and in-model undiscounted returns against SAC updates."""
    fig, axes = plt.subplots(1, len(agents), figsize=(4.2 * len(agents), 3.3), squeeze=False, sharey=True)
    for ax, a in zip(axes[0], agents):
        x = [c["updates"] for c in a["curve"]]
        ax.plot(x, [c["return_mean"] for c in a["curve"]], marker="o", label="real env")
        ax.plot(x, [c["model_return"] for c in a["curve"]], marker="s", label="in the model")
        ax.set(xlabel="SAC updates", title=f"model seed {a['seed']}: best {a['best']:.1f}"
               + ("" if a["done"] else f" (at {a['updates'] // 1000}K)"))
        ax.title.set_fontsize(9)
    axes[0, 0].set_ylabel("undiscounted return")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def table(models: list[dict], agents: list[dict], reference: dict | None) -> str:
    """summary.md's text."""
    out = ["# All-data check: DARMDN 1 x 200, default recipe (cosine + EMA), 40 epochs, hopper-medium", "",
           f"Goal: KS <= {1e3 * GOAL_KS:.0f} (x 1e-3) on every seed and LR at least the constant lr's. "
           "PIT shape: share of the held-out truths in the lowest tenth / middle half / highest tenth of the "
           "predicted distribution (10 / 50 / 10 when calibrated).", "",
           "| seed | LR | KS/1e-3 | KS(10)/1e-3 | R2(10) | goal | worst dims (KS/1e-3, PIT shape) |",
           "|---|---|---|---|---|---|---|"]
    for m in ([reference] if reference else []) + models:
        name = "constant lr, seed 0 (reference)" if m is reference else str(m["seed"])
        goal = "" if m is reference else ("met" if m["KS"] <= GOAL_KS else "not met")
        ks10 = "-" if m["KS10"] is None else f"{1e3 * m['KS10']:.0f}"
        r2 = "-" if m["R2_10"] is None else f"{m['R2_10']:.3f}"
        worst = "; ".join(f"{w['dim']} {1e3 * w['KS']:.0f}" + (f" ({w['pit']})" if w["pit"] else "")
                          for w in m["worst"])
        out.append(f"| {name} | {m['LR']:.0f} | {1e3 * m['KS']:.1f} | {ks10} | {r2} | {goal} | {worst} |")
    out += ["", f"MOPO, h = 50, 5K starts a round, lambda 1, {N_UPDATES // 1000}K updates, on the model's "
            f"seed (seed 0: the study's trial, its first {N_UPDATES // 1000}K). Exploited: evaluations whose "
            f"return in the model is over {EXPLOIT_RATIO}x the real one.", "",
            "| model seed | updates | best (at) | last | exploited evaluations | max model / real |",
            "|---|---|---|---|---|---|"]
    for a in agents:
        upd = f"{a['updates'] // 1000}K" + ("" if a["done"] else " (running)")
        ratio = "-" if a["max_model_over_real"] is None else f"{a['max_model_over_real']:.2f}"
        out.append(f"| {a['seed']} | {upd} | {a['best']:.1f} ({a['best_at'] // 1000}K) | {a['last']:.1f} | "
                   f"{len(a['exploited_at'])} of {a['n_evals']} | {ratio} |")
    return "\n".join(out) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=FULL, help="where summary.md, summary.json, agents.png go")
    ap.add_argument("--smoke", action="store_true", help="the same summary, written into a temporary folder")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        write(Path(tmp) if a.smoke else a.out)


def write(out: Path) -> None:
    """summary.md, summary.json and agents.png of the committed all-data runs, into `out`."""
    models = [r for s, run in MODELS.items() if (r := model_row(s, run)) is not None]
    agents = [r for s in AGENTS if (r := agent_row(s)) is not None]
    reference = model_row(0, REFERENCE)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.md").write_text(table(models, agents, reference))
    (out / "summary.json").write_text(json.dumps({"models": models, "agents": agents,
                                                   "reference": reference}, indent=2) + "\n")
    if agents:
        plot(agents, out / "agents.png")
    print((out / "summary.md").read_text())


if __name__ == "__main__":
    main()
