"""The canonical checksum table: generate every named dataset at its default size, seed 0, and write each
one's content sha256 with this machine's description into the package's table
(src/ombrl/behavior/canonical.json), which `ombrl data make` compares its files with.

Generation also times the fixed-order policy against the XLA-compiled one it replaced (the same policy, the
same env steps) on a short run, so the cost of machine-independent datasets is measured in one run.

Usage: nice python bench/canonical_datasets.py [--names hopper-medium ...] [--smoke]
The datasets go to the cache ($OMBRL_DATA, else ~/.cache/ombrl/datasets); a name already cached and
passing its checksum is not generated again. About 5 min of one core per 1M-step dataset.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from machine import print_machine
from ombrl.agents.io import batch_policy, load_actor
from ombrl.behavior.canonical import TABLE, load_table
from ombrl.behavior.exact import ExactActor
from ombrl.behavior.generate import generate
from ombrl.behavior.named import GENERATOR, LEVELS, POLICY_DIR, cached_dataset, parse_name, resolved_steps
from ombrl.data.cache import cache_dir
from ombrl.digest import dataset_checksum, machine_attrs
from ombrl.envs import get_env_spec

ENVS = ("hopper", "walker2d", "halfcheetah")
EARLIER = {"hopper-medium": [{
    "file_sha256": "15593dbfe5921fda60757473ece1487b826793c8fe055ea1ea38261ed05d351a",
    "generator": "the behavior policy compiled by XLA for the host (before fixed-order arithmetic)",
    "machine": "not recorded; another instruction set than AVX2 (an AVX2 AMD EPYC gave 8419d1789de9...)",
    "used_by": "results/study, results/calibration (their runs record this dataset_sha256)"}]}
"""Files that committed results were trained on before generation was machine-independent."""


def time_policies(steps: int) -> dict:
    """Seconds to generate `steps` hopper-medium transitions with the XLA and the fixed-order policy."""
    spec = get_env_spec("hopper")
    sac, actor, _ = load_actor(POLICY_DIR / "hopper" / "medium.msgpack")
    out = {}
    for name, policy in (("xla", batch_policy(sac, actor, False, 0)), ("fixed_order", ExactActor(actor, 0))):
        policy(np.zeros((8, spec.obs_dim), np.float32))  # compile / warm up
        t = time.perf_counter()
        generate(spec, policy, steps, 8, 0, progress=False)
        out[name] = time.perf_counter() - t
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--names", nargs="*", help="only these datasets (default: all 15)")
    p.add_argument("--smoke", action="store_true", help="a tiny run into a temporary folder, table untouched")
    args = p.parse_args()
    rate = print_machine(256 if args.smoke else 2048)
    timing = time_policies(500 if args.smoke else 50_000)
    print(f"generation of {500 if args.smoke else 50_000} hopper-medium steps: XLA policy "
          f"{timing['xla']:.1f} s, fixed-order {timing['fixed_order']:.1f} s "
          f"({timing['fixed_order'] / timing['xla']:.2f}x)")
    names = args.names or [f"{e}-{lvl}" for e in ENVS for lvl in LEVELS]
    if args.smoke:
        names = ["hopper-random"]
    entries: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) if args.smoke else cache_dir()
        for name in names:
            spec, level = parse_name(name)
            steps = 300 if args.smoke else resolved_steps(spec, level, None)
            t = time.perf_counter()
            path = cached_dataset(name, steps, 0, cache, progress=False)
            checksum = dataset_checksum(path)
            entries = {**load_table().get("datasets", {}), **entries}  # runs over other names write too
            entries[name] = {"steps": steps, "seed": 0, "n_envs": 8, "sha256": checksum}
            print(f"{name}: {steps} steps, content sha256 {checksum} ({time.perf_counter() - t:.0f} s)",
                  flush=True)
            if not args.smoke:  # written after every dataset: an interrupted run keeps what it made
                TABLE.write_text(json.dumps({
                    "rule": GENERATOR, "machine": {**machine_attrs(), "matmul_gflops": round(rate)},
                    "generation_seconds_50k_steps": {k: round(v, 1) for k, v in timing.items()},
                    "datasets": dict(sorted(entries.items())), "earlier": EARLIER}, indent=2) + "\n")
    if args.smoke:
        print("smoke run: the table is left as it is", file=sys.stderr)


if __name__ == "__main__":
    main()
