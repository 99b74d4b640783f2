"""What a sweep on a Ray cluster needs of its nodes' disks, checked on every node before the first trial.

A trial reads its inputs (the dataset, and for an agent its model run) from the paths the driver gave it and
writes its run folder where the driver will read it back (trial.json, the summaries the report and the
archive use); Ray Tune (2.7 on) keeps its own records under its storage path and needs that path shared by
every node as well. ombrl does not copy files between machines, so a cluster must mount these paths at the
same place on every node (NFS, or the same cloud-backed mount). `check_nodes_see` proves it for the nodes
alive at the start: each node reads a token the driver wrote, writes one back that the driver must then read,
and checks that every input exists; a node that fails any of it stops the sweep with what to mount.
"""

from __future__ import annotations

import os
import socket
import uuid
from dataclasses import dataclass
from pathlib import Path

from ombrl.errors import ConfigError

PROBE_DIR = ".ombrl-node-check"
# A path prefix that a node started with this variable in its environment treats as not mounted there: the
# tests' stand-in for a second machine's disk, since every node of a one-machine test cluster shares one disk.
UNMOUNTED_ENV = "OMBRL_TEST_UNMOUNTED"


def _mounted(path: str) -> bool:
    hidden = os.environ.get(UNMOUNTED_ENV)
    return not (hidden and (path == hidden or path.startswith(hidden.rstrip("/") + "/")))


def _probe(folders: list[str], token: str, inputs: list[str], answer_name: str) -> dict:
    """Runs on one node: the shared folders in which it cannot read the driver's token or cannot write its
    answer, and the inputs it cannot see."""
    unseen, unwritable = [], []
    for folder in folders:
        probe_dir = Path(folder, PROBE_DIR)
        try:
            ok = _mounted(folder) and (probe_dir / f"{token}.token").read_text() == token
        except OSError:
            ok = False
        if not ok:
            unseen.append(folder)
            continue
        try:
            (probe_dir / answer_name).write_text(socket.gethostname())
        except OSError:
            unwritable.append(folder)
    missing = [p for p in inputs if not (_mounted(p) and os.path.exists(p))]
    return {"host": socket.gethostname(), "unseen": unseen, "unwritable": unwritable, "missing": missing}


@dataclass(frozen=True)
class NodeProblem:
    """A node that cannot see what the sweep's trials need."""

    node: str
    """The node's address (and host name)."""
    paths: list[str]
    """The folders and inputs it lacks, each with what it is."""


def check_nodes_see(shared: list[Path], inputs: list[Path]) -> None:
    """Raise ConfigError unless every alive node of the connected Ray cluster reads and writes each folder of
    `shared` (as the driver sees them) and sees each path of `inputs`."""
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    folders = sorted({str(p.resolve()) for p in shared})
    inputs = sorted({str(p.resolve()) for p in inputs})
    token = uuid.uuid4().hex[:12]
    for folder in folders:
        Path(folder, PROBE_DIR).mkdir(parents=True, exist_ok=True)
        Path(folder, PROBE_DIR, f"{token}.token").write_text(token)
    probe = ray.remote(num_cpus=0, max_retries=0)(_probe)  # no CPU: runs even while a node is busy
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    problems = []
    try:
        for n in nodes:
            answer = f"{token}.{n['NodeID'][:12]}.answer"
            strategy = NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)
            rep = ray.get(probe.options(scheduling_strategy=strategy).remote(folders, token, inputs, answer),
                          timeout=120)
            lacks = [f"{f} (the sweep's folder: the node cannot read what this machine wrote there)"
                     for f in rep["unseen"]]
            lacks += [f"{f} (the sweep's folder: the node cannot write there)" for f in rep["unwritable"]]
            lacks += [f"{f} (the sweep's folder: what the node wrote there does not reach this machine)"
                      for f in folders if f not in rep["unseen"] + rep["unwritable"]
                      and not Path(f, PROBE_DIR, answer).is_file()]
            lacks += [f"{p} (an input of the trials)" for p in rep["missing"]]
            if lacks:
                problems.append(NodeProblem(f"{n['NodeManagerAddress']} ({rep['host']})", lacks))
    finally:
        for folder in folders:
            for f in Path(folder, PROBE_DIR).glob(f"{token}.*"):
                f.unlink(missing_ok=True)
            try:
                Path(folder, PROBE_DIR).rmdir()
            except OSError:  # another sweep's check is under way there
                pass
    if problems:
        lines = "; ".join(f"node {p.node} lacks " + ", ".join(p.paths) for p in problems)
        raise ConfigError(
            f"{len(problems)} of the cluster's {len(nodes)} nodes cannot see the sweep's files: {lines}",
            "every node reads the trials' inputs and writes their run folders at the paths this machine "
            "uses, and ombrl copies no files between machines: mount the output folder and the inputs at "
            "the same path on every node (an NFS export, or one cloud bucket mounted alike), and give those "
            "paths (--out, --dataset) here; or run on this machine alone, without --address")
