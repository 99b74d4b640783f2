"""Replay a MOPO run's portable checkpoint and say whether its model buffer comes back bit for bit: the check
that a run carried to another machine in it (`ombrl reproduce --snapshot`, ombrl.mopo.portable) resumes
exactly. Reads the run folder; writes nothing there.

    python bench/portable_replay.py RUN_FOLDER [--json FILE]
    python bench/portable_replay.py --smoke    # a tiny run trained, then replayed (CI)

Run it under the trial's own conditions (the study's trials: one core, e.g. `taskset -c 1`) to check the
study's resumes on this machine.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from ombrl.agents.sac import SACConfig
from ombrl.data import Normalizer, Transitions, load_dataset
from ombrl.envs import get_env_spec
from ombrl.models import FittedModel, ModelConfig
from ombrl.models.registry import build_net
from ombrl.mopo.train import MOPOConfig, replay_portable, train_mopo
from ombrl.runs import CHECKPOINT, CONFIG, PORTABLE, RUN, read_config, read_run


def smoke_run(folder: Path) -> tuple[FittedModel, Transitions, MOPOConfig]:
    """A tiny MOPO run on a random model into `folder`, with a portable checkpoint and no full one."""
    net = build_net(ModelConfig(kind="ens", hidden=8, n_layers=1, n_members=2), 14, 12)
    ones = Normalizer(np.zeros(14, np.float32), np.ones(14, np.float32))
    model = FittedModel(net, net.init(jax.random.PRNGKey(0)), ones,
                        Normalizer(np.zeros(12, np.float32), np.ones(12, np.float32)), obs_dim=11)
    rng = np.random.default_rng(0)
    obs = (rng.normal(size=(400, 11)) * 0.05).astype(np.float32)
    obs[:, 0] = 1.25
    ids = np.arange(400) // 50
    data = Transitions.from_arrays(obs, rng.uniform(-1, 1, (400, 3)), rng.normal(size=400), obs,
                                   np.zeros(400), np.r_[ids[1:] != ids[:-1], True], ids)
    cfg = MOPOConfig(horizon=3, rollout_batch=32, rollout_every=20, n_updates=40, eval_every=40,
                     eval_episodes=1, model_eval_starts=2, checkpoint_every=20, max_buffer=100,
                     heuristic="ma")
    train_mopo(model, data, get_env_spec("hopper"), folder, cfg, SACConfig(hidden=16, batch_size=32),
               progress=False)
    CHECKPOINT.path(folder).unlink()
    return model, data, cfg


def replay(run: Path) -> dict:
    """The replay's record for the MOPO run in `run`, reading its model and dataset from where it names."""
    config = read_config(run)
    inputs = read_run(run)["identity"]["inputs"]
    model_info = read_run(inputs["model_run"])
    data, spec = load_dataset(inputs["dataset"], config["env"], model_info.get("drop_nonfinite", False))
    model = FittedModel.load(Path(inputs["model_run"]))
    return _replayed(model, data, spec, run, MOPOConfig(**config["mopo"]), SACConfig(**config["sac"]))


def _replayed(model, data, spec, run: Path, cfg: MOPOConfig, sac: SACConfig) -> dict:
    t0 = time.time()
    back = replay_portable(model, data, spec, run, cfg, sac)
    return {"run": str(run), "updates": back.progress.updates, **back.replay,
            "replay_s": round(time.time() - t0, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, nargs="?", help="a MOPO run folder holding portable.msgpack")
    ap.add_argument("--json", type=Path, help="also write the replay's record here")
    ap.add_argument("--smoke", action="store_true", help="train a tiny run and replay it (CI)")
    args = ap.parse_args()
    if args.smoke:
        with tempfile.TemporaryDirectory() as tmp:
            model, data, cfg = smoke_run(Path(tmp))
            record = _replayed(model, data, get_env_spec("hopper"), Path(tmp), cfg,
                               SACConfig(hidden=16, batch_size=32))
        if not record["exact"]:
            raise SystemExit(f"error: the smoke run's buffer did not come back bit for bit: {record}")
    elif args.run is None or not PORTABLE.path(args.run).is_file():
        raise SystemExit(f"error: {args.run} holds no {PORTABLE.name}; pass a MOPO run folder")
    elif not all(f.path(args.run).is_file() for f in (CONFIG, RUN)):
        raise SystemExit(f"error: {args.run} lacks config.json or run.json (a MOPO run writes both when it "
                         "starts; in-flight copies carry them)")
    else:
        record = replay(args.run)
    print(json.dumps(record, indent=2))
    if args.json:
        args.json.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
