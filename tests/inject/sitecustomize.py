"""Test injections for the processes a test starts (its CLI subprocesses and Ray's workers), which a
monkeypatch in the test's own process cannot reach. A test puts this folder first on PYTHONPATH and names
what to inject in the environment; the package itself reads no test setting.

- OMBRL_INJECT_HOLD=FILE: every sweep trial, once its start is logged, waits until FILE exists (so a test can
  lose a node while its trial is surely unfinished, however loaded the machine).
- OMBRL_INJECT_UNSEEN=PREFIX: the node this process runs on does not see the paths under PREFIX (the
  stand-in for a second machine without the mount: every node of a one-machine test cluster shares a disk).
"""

import os
import time
from pathlib import Path


def _held(run, release: Path, timeout_s: float = 900.0):
    def held(params: dict, folder: Path, command: str | None) -> dict:
        deadline = time.time() + timeout_s
        while not release.exists():
            if time.time() > deadline:
                raise RuntimeError(f"OMBRL_INJECT_HOLD: {release} did not appear within {timeout_s:.0f} s")
            time.sleep(0.1)
        return run(params, folder, command)

    return held


def _install() -> None:
    hold, unseen = os.environ.get("OMBRL_INJECT_HOLD"), os.environ.get("OMBRL_INJECT_UNSEEN")
    if hold:
        from ombrl.experiments import sweep

        for kind, run in list(sweep.RUNNERS.items()):
            sweep.RUNNERS[kind] = _held(run, Path(hold))
    if unseen:
        from ombrl.experiments import cluster

        sees = cluster.node_sees

        def node_sees(path: str) -> bool:
            return not (path == unseen or path.startswith(unseen.rstrip("/") + "/")) and sees(path)

        cluster.node_sees = node_sees


_install()
