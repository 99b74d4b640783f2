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
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from ombrl.errors import ConfigError

PROBE_DIR = ".ombrl-node-check"
PROBE_TIMEOUT_S = 120
"""How long a node may take to run the check (it may have to start a worker process first)."""
ANSWER_WAIT_S = 30
"""How long a file written on one machine may take to appear on another's view of a shared folder."""


def node_sees(path: str) -> bool:
    """Whether this node has `path` at all (a folder not mounted here, an input not copied here)."""
    return os.path.exists(path)


def _appeared(expected: dict[Path, str | None]) -> set[Path]:
    """Which of the files exist (holding their text, where given) within ANSWER_WAIT_S: a network file system
    may show a file new on one machine to another only once its attribute cache expires."""
    seen: set[Path] = set()
    deadline = time.monotonic() + ANSWER_WAIT_S
    while True:
        for path, text in expected.items():
            try:
                if path not in seen and path.is_file() and (text is None or path.read_text() == text):
                    seen.add(path)
            except OSError:
                pass
        if len(seen) == len(expected) or time.monotonic() > deadline:
            return seen
        time.sleep(0.5)


def _probe(folders: list[str], token: str, inputs: list[str], answer_name: str) -> dict:
    """Runs on one node: the shared folders in which it cannot read the driver's token or cannot write its
    answer, and the inputs it cannot see."""
    tokens = {f: Path(f, PROBE_DIR, f"{token}.token") for f in folders if node_sees(f)}
    seen = _appeared({p: token for p in tokens.values()})
    unseen = [f for f in folders if tokens.get(f) not in seen]
    unwritable = []
    for folder in folders:
        if folder not in unseen:
            try:
                Path(folder, PROBE_DIR, answer_name).write_text(socket.gethostname())
            except OSError:
                unwritable.append(folder)
    missing = [p for p in inputs if not node_sees(p)]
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
    answers = {n["NodeID"]: f"{token}.{n['NodeID'][:12]}.answer" for n in nodes}
    problems = []
    try:
        futures = {n["NodeID"]: probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(
            n["NodeID"], soft=False)).remote(folders, token, inputs, answers[n["NodeID"]]) for n in nodes}
        for n in nodes:
            name = n["NodeManagerAddress"]
            try:
                rep = ray.get(futures[n["NodeID"]], timeout=PROBE_TIMEOUT_S)
            except (ray.exceptions.GetTimeoutError, ray.exceptions.RayError) as e:
                problems.append(NodeProblem(name, [f"an answer to the check within {PROBE_TIMEOUT_S} s "
                                                   f"({type(e).__name__})"]))
                continue
            lacks = [f"{f} (the sweep's folder: the node cannot read what this machine wrote there)"
                     for f in rep["unseen"]]
            lacks += [f"{f} (the sweep's folder: the node cannot write there)" for f in rep["unwritable"]]
            written = {Path(f, PROBE_DIR, answers[n["NodeID"]]): None for f in folders
                       if f not in rep["unseen"] + rep["unwritable"]}
            arrived = _appeared(written)
            lacks += [f"{p.parent.parent} (the sweep's folder: what the node wrote there does not reach this "
                      "machine)" for p in written if p not in arrived]
            lacks += [f"{p} (an input of the trials)" for p in rep["missing"]]
            if lacks:
                problems.append(NodeProblem(f"{name} ({rep['host']})", lacks))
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
