"""Sweep engine overhead: the same model trials back to back in one process against Ray Tune running them
2 at a time (1 CPU each, pinned), in the same run, with each core's busy share during the Ray sweep.

    python bench/sweep.py            # 4 DMDN trials on a 20K-transition hopper-random
    python bench/sweep.py --quick    # 2 smaller trials
    python bench/sweep.py --smoke    # 2 tiny trials, in seconds (CI); without Ray, the sequential engine only
    python bench/sweep.py --rows 80000 --epochs 30   # longer trials, where per-process costs amortize

Cost = the core-seconds the machine was busy (from /proc/stat) during each: within 10% means the engine (Ray's
processes, one import and compilation per trial process) adds little beyond what the trials compute."""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from extras import fast_compile, have, require, skipped
from machine import print_machine
from ombrl.behavior.named import make_named
from ombrl.data.cache import write_with_checksum
from ombrl.experiments.protocol import sweep_models


def cpu_times() -> list[tuple[float, float]]:
    """(busy, total) jiffies of every core from /proc/stat."""
    out = []
    for line in Path("/proc/stat").read_text().splitlines():
        if line.startswith("cpu") and line[3].isdigit():
            v = [float(x) for x in line.split()[1:]]
            idle = v[3] + v[4]
            out.append((sum(v) - idle, sum(v)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="2 smaller trials")
    size.add_argument("--smoke", action="store_true", help="2 tiny trials: every code path in seconds (CI)")
    ap.add_argument("--rows", type=int, default=40_000, help="training rows of each trial")
    ap.add_argument("--epochs", type=int, default=12, help="epochs of each trial")
    args = ap.parse_args()
    ray = have("ray") and not args.smoke  # a smoke run only checks the script: Ray's start is its whole cost
    if args.smoke:
        fast_compile()
    else:
        require("bench/sweep.py", ("ray",), "sweep")
    print_machine(256 if args.smoke else 2048)
    hidden = [8, 16] if args.smoke else [32, 64] if args.quick else [64, 96, 128, 160]
    steps, subset, epochs = ((600, 300, 1) if args.smoke else (8000, 4000, 3) if args.quick
                             else (int(args.rows * 1.5), args.rows, args.epochs))
    evaluate = ({"max_horizon": 2, "n_samples": 5, "n_starts": 5, "seed": 0} if args.smoke
                else {"max_horizon": 5, "n_samples": 20, "n_starts": 40, "seed": 0})
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = write_with_checksum(tmp / "hopper-random.hdf5",
                                   make_named("hopper-random", steps, 0, 4, False))
        grid = {"dmdn": {"hidden": hidden, "n_layers": [2]}}
        common = dict(train_subset=subset, max_epochs=epochs, final=False,
                      evaluate=evaluate)
        s0, t = cpu_times(), time.perf_counter()
        sweep_models(data, tmp / "seq", grid, engine="sequential", **common)
        seq, s1 = time.perf_counter() - t, cpu_times()
        if ray:
            t = time.perf_counter()
            sweep_models(data, tmp / "ray", grid, engine="ray", cpus_per_trial=1, **common)
            ray_wall, s2 = time.perf_counter() - t, cpu_times()
    hz = os.sysconf("SC_CLK_TCK")

    def busy_s(a, b) -> float:
        return sum(y[0] - x[0] for x, y in zip(a, b)) / hz

    print(f"{len(hidden)} DMDN trials ({subset} rows, {epochs} epochs each)")
    print("| engine | wall s | busy core-s | cost vs back to back |\n|---|---|---|---|")
    print(f"| back to back, one process | {seq:.1f} | {busy_s(s0, s1):.1f} | 1.00x |")
    if args.smoke:
        print("Ray Tune: not run by --smoke (tests/test_sweep.py runs it)")
        return
    if not ray:
        print(skipped("Ray Tune", ("ray",), "sweep"))
        return
    share = [(b[0] - a[0]) / max(b[1] - a[1], 1) for a, b in zip(s1, s2)]
    print(f"| Ray Tune, 1 CPU per trial | {ray_wall:.1f} | {busy_s(s1, s2):.1f} | "
          f"{busy_s(s1, s2) / busy_s(s0, s1):.2f}x |")
    print(f"speed-up {seq / ray_wall:.2f}x; busy share of each core during the Ray sweep: "
          + ", ".join(f"{b:.0%}" for b in share))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
