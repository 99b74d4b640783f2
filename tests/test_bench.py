"""Every benchmark script runs: `--smoke` takes each one's code paths at a tiny size, without the baselines'
packages (the bench extra), so a refactor that breaks a benchmark fails here rather than months later."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = ["agents.py", "models.py", "sac_vs_sb3.py", "sb3_online.py", "sweep.py", "dataset_cards.py",
           "intervals.py", "portable_replay.py", "calibration_full.py", "diagnose_peaks.py",
           "canonical_datasets.py", "bellman_cost.py"]
"""The Python benchmarks (bench/machine.py and bench/extras.py are their helpers)."""
SLOW = {"agents.py", "models.py", "sweep.py", "bellman_cost.py", "portable_replay.py"}
"""Scripts whose smoke run takes over 15 s of CPU (sweep.py's --smoke leaves Ray out, the sweep tests run
it): marked slow, so the suite starts them first."""


def test_every_python_benchmark_is_listed():
    helpers = {"machine.py", "extras.py"}
    assert sorted(p.name for p in (ROOT / "bench").glob("*.py") if p.name not in helpers) == sorted(SCRIPTS)


@pytest.mark.parametrize("script", [pytest.param(s, marks=pytest.mark.slow) if s in SLOW else s
                                    for s in SCRIPTS])
def test_benchmark_smoke_run(script):
    proc = subprocess.run([sys.executable, f"bench/{script}", "--smoke"], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, f"bench/{script} --smoke exited {proc.returncode}:\n{proc.stderr[-5000:]}"
