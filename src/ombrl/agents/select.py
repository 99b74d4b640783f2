"""Pick the shipped behavior policies from an online SAC run: expert = best evaluation, medium = the
checkpoint whose return is closest to 40% of the expert's, within D4RL's 'a third to a half' band."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from ombrl.agents.io import load_actor, save_actor
from ombrl.errors import DatasetError


def select_policies(curve: list[dict], lo: float = 1 / 3, hi: float = 1 / 2, target: float = 0.4) -> dict:
    """{'expert': point, 'medium': point} from evaluation points {'step', 'return_mean', ...}."""
    if not curve:
        raise DatasetError("the run has no evaluations yet", "let `ombrl data train-behavior` run longer")
    expert = max(curve, key=lambda c: (c["return_mean"], -c["step"]))
    band = [c for c in curve if lo * expert["return_mean"] <= c["return_mean"] <= hi * expert["return_mean"]]
    if not band:
        raise DatasetError(f"no evaluated policy has a return between {lo:.2f} and {hi:.2f} of the expert's "
                           f"{expert['return_mean']:.0f}", "evaluate more often (--eval-every) or pick by hand")
    medium = min(band, key=lambda c: (abs(c["return_mean"] - target * expert["return_mean"]), c["step"]))
    return {"expert": expert, "medium": medium}


def ship_policies(run: Path, dest: Path) -> dict:
    """Copy the selected actors of `run` (with their evaluation) and its learning curve into `dest`."""
    curve_file = run / "curve.json"
    if not curve_file.is_file():
        raise DatasetError(f"{run} has no curve.json", "pass a folder written by `ombrl data train-behavior`")
    curve = json.loads(curve_file.read_text())["curve"]
    chosen = select_policies(curve)
    dest.mkdir(parents=True, exist_ok=True)
    for level, point in chosen.items():
        sac, actor, meta = load_actor(run / "policies" / f"actor-{point['step']}.msgpack")
        save_actor(dest / f"{level}.msgpack", sac, actor, {**point, "level": level, "source_run": str(run)})
    shutil.copyfile(curve_file, dest / "curve.json")
    return chosen
