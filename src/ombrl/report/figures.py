"""Figures of the static evaluation: per-dim metrics, PIT histograms, long-horizon curves (matplotlib,
Agg)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

if TYPE_CHECKING:
    from ombrl.runs.records import AgentResult


def plot_per_dim(result: dict, path: Path) -> None:
    """One panel per metric (R2, KS, LR, OR), one bar per output dim (like the paper's appendix)."""
    names = result["dims"]
    fig, axes = plt.subplots(4, 1, figsize=(max(6, 0.6 * len(names)), 10), sharex=True)
    for ax, key in zip(axes, ("R2", "KS", "LR", "OR")):
        ax.bar(range(len(names)), result["per_dim"][key], color="tab:blue")
        ax.set_ylabel(key)
        if key == "LR":
            ax.set_yscale("log")
    axes[-1].set_xticks(range(len(names)), names, rotation=60, ha="right")
    fig.suptitle(f"{result['model']} per-dimension static metrics ({result['n_val']} validation points)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_pit_histograms(pit: np.ndarray, names: list[str], ks: list[float], path: Path,
                        bins: int = 20) -> None:
    """Histogram of F_j(y_ij) per dim; a calibrated model is uniform (the dotted line)."""
    cols = 4
    rows = int(np.ceil(len(names) / cols))
    height = 2.4 * rows
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, height), squeeze=False)
    for j, ax in enumerate(axes.flat):
        if j >= len(names):
            ax.axis("off")
            continue
        # one filled step artist per panel, not a patch per bin; the same densities as ax.hist
        density, edges = np.histogram(pit[:, j], bins=bins, range=(0, 1), density=True)
        ax.stairs(density, edges, fill=True, color="tab:blue", label=f"KS={ks[j] * 1e3:.0f}e-3")
        ax.axhline(1.0, color="red", linestyle=":")
        ax.set_title(names[j], fontsize=9)
        ax.legend(fontsize=7, loc="upper center")
    # fixed margins (in inches, whatever the rows) instead of tight_layout, which draws the whole figure once
    # more to measure it: half of this figure's time (bench: 3.4 -> 1.7 CPU s for 12 dims)
    fig.subplots_adjust(left=0.04, right=0.99, bottom=0.36 / height, top=1 - 0.36 / height, wspace=0.25,
                        hspace=0.45)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_long_horizon(curves: dict[str, dict], path: Path) -> None:
    """R2(L) and KS(L) against L for one or more runs."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.5))
    for label, lh in curves.items():
        a.plot(lh["L"], lh["R2"], marker="o", label=label)
        b.plot(lh["L"], lh["KS"], marker="o", label=label)
    a.set(xlabel="L", ylabel="R2(L)")
    b.set(xlabel="L", ylabel="KS(L)")
    a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_learning_curve(curve: list[dict], path: Path) -> None:
    """Real-env normalized score against SAC updates (MOPO's dynamic evaluation)."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    x = [c["updates"] for c in curve]
    ax.plot(x, [c["normalized"] for c in curve], marker="o", label="current agent (last)")
    ax.plot(x, [c.get("best_normalized", c["normalized"]) for c in curve], linestyle="--",
            label="best so far")
    ax.set(xlabel="SAC updates", ylabel="D4RL normalized score")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_mopo_diagnostics(curve: list[dict], rounds: list[dict], path: Path, title: str = "") -> None:
    """What shows model exploitation and critic overestimation in a MOPO run, against SAC updates:
    (1) the real-env score; (2) the critic's mean and max Q beside the bound r_max / (1 - gamma);
    (3) Q(s, pi(s)) on dataset states beside the policy's discounted penalized return in the model from them;
    (4) the policy's return in the model beside its real return (model exploitation when the first is
    higher)."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    x = [c["updates"] for c in curve]
    ax = axes[0, 0]
    ax.plot(x, [c["normalized"] for c in curve], marker="o", label="current agent")
    ax.plot(x, [c.get("best_normalized", c["normalized"]) for c in curve], linestyle="--",
            label="best so far")
    ax.set(ylabel="D4RL normalized score", title="real env")
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    xr = [r["updates"] for r in rounds]
    ax.plot(xr, [r["q_mean"] for r in rounds], label="mean Q (SAC batches)")
    ax.plot(xr, [r["q_max"] for r in rounds], label="max Q", alpha=0.6)
    ax.plot(xr, [r["q_bound"] for r in rounds], linestyle="--", color="k", label="r_max / (1 - gamma)")
    ax.set(ylabel="Q", title="critic")
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    have = [c for c in curve if "q_data" in c]
    ax.plot([c["updates"] for c in have], [c["q_data"] for c in have], marker="o", label="critic Q(s, pi(s))")
    ax.plot([c["updates"] for c in have], [c["model_value_data"] for c in have], marker="s",
            label="policy's discounted penalized return in the model")
    ax.set(xlabel="SAC updates", ylabel="value from dataset states", title="overestimation")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    have = [c for c in curve if "model_return" in c]
    ax.plot([c["updates"] for c in have], [c["model_return"] for c in have], marker="s",
            label="return in the model")
    ax.plot([c["updates"] for c in have], [c["return_mean"] for c in have], marker="o",
            label="return in the real env")
    ax.set(xlabel="SAC updates", ylabel="undiscounted return from start states", title="model exploitation")
    ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_agent_figures(run: Path, result: AgentResult, title: str = "") -> None:
    """curve.png and diagnostics.png of a MOPO run from what `train_mopo` returned."""
    curve = [c.to_json() for c in result.curve]
    plot_learning_curve(curve, Path(run) / "curve.png")
    plot_mopo_diagnostics(curve, list(result.rounds), Path(run) / "diagnostics.png", title)


def plot_correlations(points: list[tuple[str, dict, float]], signs: dict[str, float], path: Path) -> None:
    """One panel per static metric: the metric (negated where lower is better) against the dynamic score,
    one point per model run, coloured by dataset, with Spearman rho and Pearson r of all points."""
    from scipy import stats

    names = list(signs)
    cols = 4
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.8 * rows), squeeze=False)
    datasets = sorted({p[0] for p in points})
    for ax, name in zip(axes.flat, names):
        xs, ys = [], []
        for i, ds in enumerate(datasets):
            pts = [(signs[name] * st[name], s) for d, st, s in points if d == ds and st.get(name) is not None]
            if pts:
                ax.scatter(*zip(*pts), color=f"C{i}", label=ds, s=25)
                xs += [p[0] for p in pts]
                ys += [p[1] for p in pts]
        title = ("-" if signs[name] < 0 else "") + name
        if len(xs) >= 3 and np.ptp(xs) > 0 and np.ptp(ys) > 0:
            title += (f"  rho {stats.spearmanr(xs, ys).statistic:.2f}, "
                      f"r {stats.pearsonr(xs, ys).statistic:.2f}")
        ax.set_title(title, fontsize=9)
        ax.set_ylabel("normalized score", fontsize=8)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_seed_curves(curves: list[list[dict]], title: str, path: Path) -> None:
    """Normalized score against SAC updates over seeds: the mean over the seeds' common evaluation points
    with the min-max band, and each seed faintly."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for c in curves:
        ax.plot([p["updates"] for p in c], [p["normalized"] for p in c], color="C0", alpha=0.25, lw=1)
    common = sorted(set.intersection(*(set(p["updates"] for p in c) for c in curves))) if curves else []
    if common:
        grid = np.array([[{p["updates"]: p["normalized"] for p in c}[u] for u in common] for c in curves])
        ax.plot(common, grid.mean(0), color="C0", lw=2, label=f"mean of {len(curves)} seed(s)")
        ax.fill_between(common, grid.min(0), grid.max(0), color="C0", alpha=0.2, label="min-max")
    ax.set(xlabel="SAC updates", ylabel="D4RL normalized score", title=title)
    ax.title.set_fontsize(9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
