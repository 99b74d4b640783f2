"""The index of run folders the report and `ombrl select` share: every model and MOPO run under a folder
(`collect`), the agents grouped by model run and configuration (`agent_groups`), and the configuration
each model run is scored by (`best_groups`). Agents join their model by the model's identity hash, so
moved folders still join. It reads through the run store and draws nothing."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ombrl.errors import DatasetError
from ombrl.runs.files import find_runs, read_curve, read_results, read_static
from ombrl.runs.folder import run_key


@dataclass
class ModelRun:
    """A model run folder and what the report reads from it."""

    path: Path
    identity: str
    """The run's identity hash (agents name it)."""
    dataset: str
    """Label of the dataset: its file name without the extension."""
    kind: str
    config: dict
    command: str | None
    static: dict | None = None
    """static_metrics.json, None when the run was never evaluated."""
    env: str = "hopper"
    """Environment of the dataset (run.json's identity)."""


@dataclass
class AgentRun:
    """A finished (or unfinished) MOPO run folder."""

    path: Path
    model_identity: str | None
    mopo: dict
    sac: dict
    command: str | None
    results: dict | None = None
    """results.json: best and last evaluation; None while the run is unfinished."""
    curve: list[dict] = field(default_factory=list)

    @property
    def seed(self) -> int:
        return int(self.mopo.get("seed", 0))

    def group_key(self) -> str:
        """The agent configuration without its seed."""
        return json.dumps({"mopo": {k: v for k, v in self.mopo.items() if k != "seed"}, "sac": self.sac},
                          sort_keys=True)


@dataclass
class AgentGroup:
    """The seeds of one agent configuration on one model run."""

    model: ModelRun
    runs: list[AgentRun]

    @property
    def best(self) -> np.ndarray:
        return np.array([r.results["best"]["normalized"] for r in self.runs])

    @property
    def last(self) -> np.ndarray:
        return np.array([r.results["last"]["normalized"] for r in self.runs])

    @property
    def mopo(self) -> dict:
        return self.runs[0].mopo


def dataset_label(path: str | Path) -> str:
    """The label a dataset's runs are grouped under: its file name without .hdf5 / .h5."""
    name = Path(path).name
    for suffix in (".hdf5", ".h5"):
        name = name.removesuffix(suffix)
    return name


def collect(root: Path) -> tuple[list[ModelRun], list[AgentRun]]:
    """Every model and MOPO run folder under `root` (other stages are skipped). Folders of the same run (its
    identity: a copy, e.g. an archive beside the original, or an earlier state of it) count once, as in
    `ombrl select`: a model run by the copy with static metrics, an agent run by the finished copy, then the
    one with the longest curve; otherwise the first in path order."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root} is not a folder", "pass the folder holding your run folders (e.g. runs)")
    models: dict[str, ModelRun] = {}
    agents: dict[str, AgentRun] = {}
    for run, info in find_runs(root):
        if "identity" not in info:
            continue
        key = run_key(info) if "identity_hash" in info else str(run)
        if info.get("stage") == "model":
            cfg = info["identity"]["model"]
            m = ModelRun(run, info["identity_hash"], dataset_label(info["dataset"]), cfg["kind"], cfg,
                         info.get("command"), read_static(run),
                         info["identity"].get("env", "hopper"))
            if key not in models or (m.static is not None and models[key].static is None):
                models[key] = m
        elif info.get("stage") == "mopo":
            ident = info["identity"]
            a = AgentRun(run, ident["inputs"].get("model_identity"), ident["mopo"], ident["sac"],
                         info.get("command"), read_results(run), read_curve(run))
            if key not in agents or _more_complete(a) > _more_complete(agents[key]):
                agents[key] = a
    return list(models.values()), list(agents.values())


def _more_complete(a: AgentRun) -> tuple[bool, int]:
    return a.results is not None, len(a.curve)


def agent_groups(models: list[ModelRun], agents: list[AgentRun]) -> tuple[list[AgentGroup], list[AgentRun]]:
    """Finished agents grouped by (model run, configuration); also the agents that cannot be reported
    (unfinished, or whose model run is not under the folder)."""
    by_id = {m.identity: m for m in models}
    groups: dict[tuple[str, str], list[AgentRun]] = {}
    left = []
    for a in agents:
        if a.results is None or a.model_identity not in by_id:
            left.append(a)
            continue
        groups.setdefault((a.model_identity, a.group_key()), []).append(a)
    out = [AgentGroup(by_id[mid], sorted(runs, key=lambda r: r.seed)) for (mid, _), runs in groups.items()]
    return sorted(out, key=lambda g: (g.model.dataset, g.model.kind, -float(np.mean(g.best)))), left


def seeds_then_first_seed(g: AgentGroup) -> tuple[int, float]:
    """Most seeds first (a sweep's selected configuration, rerun with its seeds); among equals, the best agent
    of the first seed, as a sweep selects on its grid's one seed: the pick never uses the other seeds, which
    the table then reports (choosing by their mean would bias it upward)."""
    return len(g.runs), float(g.best[0])  # runs are sorted by seed


def best_groups(groups: list[AgentGroup]) -> dict[str, AgentGroup]:
    """Per model run (identity): the agent configuration run with the most seeds (a sweep's selected one),
    and among those the one whose first seed scored the highest best agent."""
    out: dict[str, AgentGroup] = {}
    for g in groups:
        cur = out.get(g.model.identity)
        if cur is None or seeds_then_first_seed(g) > seeds_then_first_seed(cur):
            out[g.model.identity] = g
    return out
