"""Pick the shipped behavior artifacts from an online SAC run: expert = best evaluation, medium = the
first checkpoint whose return is within D4RL's band of a third to a half of the expert's (the policy
"trained until" medium level), and medium-replay = the run's replay buffer up to that checkpoint.

`ship_replay` writes only the buffer, from a rerun of the run the shipped policies came from (a buffer too
large to have been kept the first time): the rerun's actor at the medium step must be the shipped one."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from ombrl.agents.io import load_actor, save_actor
from ombrl.checkpoint import tree_bytes
from ombrl.data.packed import write_packed_parts
from ombrl.data.transitions import Transitions, episode_ids_from_ends
from ombrl.errors import DatasetError
from ombrl.runs.files import ONLINE_CURVE, online_actor_file, read_record


def select_policies(curve: list[dict], lo: float = 1 / 3, hi: float = 1 / 2) -> dict:
    """{'expert': point, 'medium': point} from evaluation points {'step', 'return_mean', ...}."""
    if not curve:
        raise DatasetError("the run has no evaluations yet", "let `ombrl data train-behavior` run longer")
    expert = max(curve, key=lambda c: (c["return_mean"], -c["step"]))
    band = [c for c in curve if lo * expert["return_mean"] <= c["return_mean"] <= hi * expert["return_mean"]]
    if not band:
        raise DatasetError(f"no evaluated policy has a return between {lo:.2f} and {hi:.2f} of the expert's "
                           f"{expert['return_mean']:.0f}",
                           "evaluate more often (--eval-every) or pick by hand")
    medium = min(band, key=lambda c: c["step"])
    return {"expert": expert, "medium": medium}


def replay_dataset(run: Path, until_step: int) -> Transitions:
    """The first `until_step` transitions the run collected, from its latest checkpoint's replay buffer."""
    from ombrl.behavior.online import checkpointer

    peeked = checkpointer(run).peek_meta()
    if peeked is None:
        raise DatasetError(f"{run} has no checkpoint", "pass a folder written by `ombrl data train-behavior`")
    ck, meta = peeked.path, peeked.meta
    with np.load(ck / "buffer.npz") as z:
        buf = {k: z[k] for k in z}
    held = len(buf["rewards"])
    if meta["step"] > held:
        raise DatasetError(f"the checkpoint {ck} holds the last {held} of {meta['step']} transitions (its "
                           "buffer wrapped), not the first ones",
                           "ship from a run whose buffer is at least its length")
    if held < until_step:
        raise DatasetError(f"the checkpoint {ck} holds {held} transitions, fewer than {until_step}",
                           "let the run go past the medium policy's step")
    n = until_step
    is_end = np.zeros(n, bool)
    is_end[[e["step"] - 1 for e in meta["episodes"] if e["step"] <= n]] = True
    is_end[-1] = True  # collection stops here
    terminals = buf["dones"][:n] > 0
    if np.any(terminals & ~is_end):
        raise DatasetError(f"{ck}: a termination inside an episode of the log",
                           "the run folder is inconsistent")
    return Transitions.from_arrays(buf["obs"][:n], buf["actions"][:n], buf["rewards"][:n],
                                   buf["next_obs"][:n],
                                   terminals, is_end & ~terminals, episode_ids_from_ends(is_end),
                                   {"policy": "medium-replay", "source_run": str(run), "until_step": n})


def ship_policies(run: Path, dest: Path) -> dict:
    """Copy the selected actors of `run` (with their evaluation), its learning curve (json and figure) and the
    replay buffer up to the medium policy (`medium-replay.h5`, or its parts) into `dest`."""
    doc = read_record(run, ONLINE_CURVE)
    if doc is None or not isinstance(doc.get("curve"), list):
        raise DatasetError(f"{run} has no readable {ONLINE_CURVE.name}",
                           "pass a folder written by `ombrl data train-behavior`")
    curve = doc["curve"]
    chosen = select_policies(curve)
    replay = replay_dataset(run, chosen["medium"]["step"])  # before writing anything: it may refuse
    dest.mkdir(parents=True, exist_ok=True)
    for level, point in chosen.items():
        sac, actor, meta = load_actor(online_actor_file(run, point["step"]))
        save_actor(dest / f"{level}.msgpack", sac, actor, {**point, "level": level, "source_run": str(run)})
    shutil.copyfile(ONLINE_CURVE.path(run), ONLINE_CURVE.path(dest))  # the shipped folder keeps its name
    plot_behavior_curve(curve, chosen, dest / "curve.png")
    write_packed_parts(dest / "medium-replay.h5", replay)  # in parts if one file would be too large
    return chosen


def plot_behavior_curve(curve: list[dict], chosen: dict[str, dict], path: Path) -> None:
    """Evaluation return (mean ± std) of an online SAC run against env steps, with the shipped levels
    marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    x = np.array([c["step"] for c in curve])
    m, s = np.array([c["return_mean"] for c in curve]), np.array([c["return_std"] for c in curve])
    ax.plot(x, m, marker=".", label="deterministic evaluation")
    ax.fill_between(x, m - s, m + s, alpha=0.25)
    for level, p in chosen.items():
        ax.scatter([p["step"]], [p["return_mean"]], s=80, zorder=3, label=f"{level}: step {p['step']}")
    ax.set(xlabel="env steps (one SAC update each)", ylabel="episode return")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def ship_replay(run: Path, dest: Path) -> dict:
    """Write the medium-replay buffer of `run` into `dest` (in parts if one file would be too large), up to
    the step of the medium policy already shipped in `dest`, after checking that the run's actor at that step
    has exactly the shipped policy's parameters; returns {"step", "transitions", "files"}."""
    meta_file = dest / "medium.json"
    if not meta_file.is_file():
        raise DatasetError(f"{dest} has no medium policy (medium.json) to match the buffer to",
                           "ship the policies first: `ombrl data ship-policies RUN` without --replay-only")
    step = json.loads(meta_file.read_text())["step"]
    actor_file = online_actor_file(run, step)
    if not actor_file.is_file():
        raise DatasetError(f"{run} has no actor at step {step}, the shipped medium policy's",
                           f"run `ombrl data train-behavior` into it with --total-steps {step} or more")
    _, ours, _ = load_actor(actor_file)
    _, shipped, _ = load_actor(dest / "medium.msgpack")
    if tree_bytes(ours) != tree_bytes(shipped):  # key-sorted bytes: equal exactly when every parameter is
        raise DatasetError(f"the actor of {run} at step {step} differs from the shipped medium policy, so "
                           "its buffer is not the one that policy was trained on",
                           "rerun the run the policies came from: the same env, seed, options and code")
    replay = replay_dataset(run, step)
    files = write_packed_parts(dest / "medium-replay.h5", replay)
    return {"step": step, "transitions": len(replay), "files": files}
