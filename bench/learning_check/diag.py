"""Diagnostic MOPO runs: prints Q statistics vs the bound and model vs real returns."""

import time
from dataclasses import dataclass, field
from pathlib import Path

import tyro

from ombrl.agents.sac import SACConfig
from ombrl.data import load_dataset
from ombrl.models import FittedModel
from ombrl.mopo.train import MOPOConfig, train_mopo
from ombrl.runs import read_run


@dataclass
class Args:
    model: Path
    out: Path
    mopo: MOPOConfig = field(default_factory=MOPOConfig)
    sac: SACConfig = field(default_factory=SACConfig)
    every: int = 5


a = tyro.cli(Args)
info = read_run(a.model)
model = FittedModel.load(a.model)
data, spec = load_dataset(Path(info["dataset"]), info["env"], False)
t0 = time.time()


def on_round(r):
    if (r["updates"] // a.mopo.rollout_every) % a.every == 0:
        print(
            f"[{time.time() - t0:6.0f}s] {r['updates']:7d} q {r['q_mean']:7.1f} qmax {r['q_max']:7.1f} "
            f"bound {r['q_bound']:6.1f}/{r['q_bound_soft']:6.1f} crit {r['critic_loss']:7.2f} a {r['alpha']:.3f} "  # noqa: E501
            f"ent {r['entropy']:5.2f} r {r['rollout_reward']:5.2f} rmax {r['rollout_reward_max']:5.2f} "
            f"u {r['rollout_u']:.3f}/{r['rollout_u_max']:.2f} done {r['rollout_done']:.4f} "
            f"ood {r['rollout_outside_data']:.3f}",
            flush=True,
        )


def on_eval(c):
    print(
        f"EVAL {c['updates']:7d} real {c['return_mean']:7.1f} (norm {c['normalized']:5.1f}) model "
        f"{c.get('model_return', float('nan')):7.1f} pen {c.get('model_penalized_return', float('nan')):7.1f} "  # noqa: E501
        f"len {c.get('model_length', float('nan')):6.1f} real len {c['length']:.0f} | Q(s,pi) {c.get('q_data', float('nan')):.1f} vs model value {c.get('model_value_data', float('nan')):.1f}",  # noqa: E501
        flush=True,
    )


train_mopo(model, data, spec, a.out, a.mopo, a.sac, progress=False, on_round=on_round, on_eval=on_eval)
