"""What the Bellman-inconsistency penalty costs: a MOPO round's SAC updates with the paper's penalty (in the
rollouts) against the bellman heuristic at several draws per member, for each family's architecture (the
study's finals: DARMDN 1 x 200, DMDN 3 x 500 D = 1... read from their model.json), in one run, as a ratio.

    nice python bench/bellman_cost.py            # 3 families x draws {10, 5, 3}, 50 updates a call
    python bench/bellman_cost.py --smoke         # its code paths at a tiny size, DARMDN only (CI; the
                                                 # other families' draws are tests/test_stabilizers.py's)
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from functools import partial
from pathlib import Path

import jax

from agents import _timed, round_inputs
from machine import print_machine
from ombrl.models import ModelConfig
from ombrl.mopo.rollout import ModelBuffer, rollout
from ombrl.mopo.train import MOPOConfig, RoundShape, round_updates
from ombrl.runs import MODEL, read_record

ROOT = Path(__file__).resolve().parent.parent
FINALS = ROOT / "results" / "study" / "runs" / "hopper-medium" / "models" / "final"


def updates_per_s(model_cfg: ModelConfig, heuristic: str, draws: int, n_updates: int, n_buf: int,
                  reps: int) -> float:
    """SAC updates per second of `round_updates` (jitted alone) on a filled buffer."""
    from ombrl.envs import get_env_spec

    spec = get_env_spec("hopper")
    model, sac, state, data = round_inputs(model_cfg, n_buf)
    cfg = MOPOConfig(horizon=5, penalty=1.0, heuristic=heuristic, rollout_batch=n_buf // 5,
                     rollout_every=n_updates, bellman_samples=draws).resolved()
    shape = RoundShape.of(cfg)
    if heuristic != "bellman":
        shape = replace(shape, heuristic="ma")
    t, valid, _ = jax.jit(lambda k: rollout(sac, state.actor, model, spec.termination_fn, k,
                                            data.obs[: shape.rollout_batch], shape.horizon, 1.0, "ma")
                          )(jax.random.PRNGKey(0))
    buf = ModelBuffer.empty(n_buf, 11, 3).insert(t, valid)
    upd = jax.jit(partial(round_updates, sac, shape))
    sec = _timed(upd, state, buf, data, jax.random.PRNGKey(3), model, jax.numpy.float32(1.0), reps=reps)
    return n_updates / sec


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true")
    args = p.parse_args()
    rate = print_machine(256 if args.smoke else 2048)
    draws = (2,) if args.smoke else (10, 5, 3)
    n_updates, n_buf, reps = (4, 200, 1) if args.smoke else (50, 20_000, 3)
    print(f"SAC updates/s of a MOPO round's updates, one process (matmul {rate:.0f} GFLOP/s)")
    print("| family | paper's penalty | " + " | ".join(f"bellman, {d} draws" for d in draws) + " |")
    print("|---|---|" + "---|" * len(draws))
    for fam in ("darmdn",) if args.smoke else ("darmdn", "dmdn", "ens"):  # smoke: the autoregressive draws
        rec = read_record(FINALS / fam, MODEL)
        cfg = ModelConfig.from_dict(rec["config"]) if rec is not None else ModelConfig(kind=fam)
        if args.smoke:
            cfg = replace(cfg, hidden=8)
        base = updates_per_s(cfg, "std", 2, n_updates, n_buf, reps)
        bell = [updates_per_s(cfg, "bellman", d, n_updates, n_buf, reps) for d in draws]
        cells = " | ".join(f"{b:.0f} ({base / b:.1f}x slower)" for b in bell)
        print(f"| {fam} | {base:.0f} | {cells} |", flush=True)


if __name__ == "__main__":
    main()
