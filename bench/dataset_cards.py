"""The dataset cards (docs/datasets.md): make each named D4RL-protocol dataset (cached) and summarize it as
`ombrl data info` does, printed as one Markdown table.

    python bench/dataset_cards.py --env hopper            # D4RL sizes (1M steps; 2M medium-expert)
    python bench/dataset_cards.py --env hopper --steps 100000
    python bench/dataset_cards.py --smoke    # 200 steps a dataset into a temporary cache, in seconds (CI)
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from ombrl.behavior.named import LEVELS, cached_dataset
from ombrl.data import load_dataset
from ombrl.data.cache import cache_dir
from ombrl.data.summary import summarize


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="hopper", help="hopper, walker2d or halfcheetah")
    ap.add_argument("--steps", type=int, default=None, help="transitions per dataset (default: D4RL's sizes)")
    ap.add_argument("--seed", type=int, default=0, help="generation seed")
    ap.add_argument("--levels", nargs="*", default=list(LEVELS), help="which levels")
    ap.add_argument("--smoke", action="store_true",
                    help="200 transitions a dataset (medium-replay: the shipped buffer) in a temporary cache")
    args = ap.parse_args()
    if args.smoke:
        args.steps = 200
        # a throwaway cache: a smoke run leaves nothing in the real one
        with tempfile.TemporaryDirectory() as tmp:
            cards(args, Path(tmp))
    else:
        cards(args, cache_dir())


def cards(args: argparse.Namespace, cache: Path) -> None:
    """Print the table of the datasets the arguments name, made into (or read from) `cache`."""
    print("| dataset | transitions | episodes | mean length | return mean (min-max) "
          "| normalized mean (min-max) |")
    print("|---|---|---|---|---|---|")
    for level in args.levels:
        name = f"{args.env}-{level}"
        steps = None if level == "medium-replay" else (args.steps * (2 if level == "medium-expert" else 1)
                                                        if args.steps else None)
        t, spec = load_dataset(cached_dataset(name, steps, args.seed, cache, progress=False))
        s = summarize(t, spec)
        print(f"| {name} | {s['transitions']} | {s['episodes']} | {s['mean_episode_length']:.0f} | "
              f"{s['return_mean']:.0f} ({s['return_min']:.0f}-{s['return_max']:.0f}) | "
              f"{s['normalized_score_mean']:.1f} "
              f"({s['normalized_score_min']:.1f}-{s['normalized_score_max']:.1f}) |",
              flush=True)


if __name__ == "__main__":
    main()
