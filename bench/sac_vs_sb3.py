"""Does ombrl's SAC update compute what Stable-Baselines3's `SAC.train()` computes?

Both start from the same weights (SB3's PyTorch initialization copied into our pytree), see the same
minibatches and the same Gaussian noise (ours drawn from the update's key, fed to SB3 by patching
`Normal.rsample`), and run N updates; the script prints the largest parameter and loss differences.
Float32 round-off grows through Adam (an element whose gradient is ~0 moves by about +-lr whichever sign
the round-off gives it), so agreement is ~1e-5 after one update and ~1e-3 after tens.

    python bench/sac_vs_sb3.py            # needs the bench extra (torch==2.13.0, stable-baselines3)
    python bench/sac_vs_sb3.py --smoke    # 2 updates; without the bench extra only ombrl's side runs
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from extras import fast_compile, have, require, skipped
from ombrl.agents.sac import SAC, Batch, update

DS, DA, B = 11, 3, 256


def _t2j(linear) -> dict:
    return {"kernel": jnp.asarray(linear.weight.detach().numpy().T),
            "bias": jnp.asarray(linear.bias.detach().numpy())}


def _stack(qs: list) -> dict:
    # SB3 critic qf_i = Sequential(Linear, ReLU, Linear, ReLU, Linear) -> StackedDense_k with a leading axis
    # of 2
    out = {}
    for k, idx in enumerate((0, 2, 4)):
        layers = [_t2j(q[idx]) for q in qs]
        out[f"StackedDense_{k}"] = {"kernel": jnp.stack([x["kernel"] for x in layers]),
                                    "bias": jnp.stack([x["bias"] for x in layers])[:, None, :]}
    return {"params": out}


def _actor_params(actor) -> dict:
    lat = actor.latent_pi
    return {"params": {"Dense_0": _t2j(lat[0]), "Dense_1": _t2j(lat[2]), "Dense_2": _t2j(actor.mu),
                       "Dense_3": _t2j(actor.log_std)}}


def _max_rel(a, b) -> float:
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return max(float(np.max(np.abs(np.asarray(x) - np.asarray(y))) / (np.max(np.abs(np.asarray(y))) + 1e-12))
               for x, y in zip(la, lb))


def random_batch(rng: np.random.Generator) -> Batch:
    """A minibatch of B random transitions whose next states lie near their states."""
    obs = rng.normal(size=(B, DS)).astype(np.float32)
    return Batch(obs, rng.uniform(-1, 1, (B, DA)).astype(np.float32), rng.normal(size=B).astype(np.float32),
                 (obs + 0.1 * rng.normal(size=(B, DS))).astype(np.float32),
                 (rng.random(B) < 0.05).astype(np.float32))


def ours_only(updates: int) -> None:
    """ombrl's side of the comparison alone (a smoke run without the bench extra)."""
    sac = SAC(DS, DA)
    state = sac.init(jax.random.PRNGKey(0))
    rng, key = np.random.default_rng(0), jax.random.PRNGKey(1)
    for i in range(updates):
        key, k = jax.random.split(key)
        state, info = update(sac, state, random_batch(rng), k)
        print(f"update {i + 1:3d}: critic loss ours {float(info['critic_loss']):.5f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=50, help="updates to compare")
    ap.add_argument("--smoke", action="store_true", help="2 updates; runs without the bench extra (CI)")
    args = ap.parse_args()
    if args.smoke:
        fast_compile()
        args.updates = 2
        if not have("torch", "stable_baselines3"):
            ours_only(args.updates)
            print(skipped("comparison with SB3"))
            return
    require("bench/sac_vs_sb3.py")
    import gymnasium as gym
    import torch
    from stable_baselines3 import SAC as SB3SAC
    from stable_baselines3.common.type_aliases import ReplayBufferSamples

    torch.manual_seed(0)
    torch.set_num_threads(1)
    env = gym.make("Hopper-v5")
    model = SB3SAC("MlpPolicy", env, seed=0, device="cpu", learning_starts=0, batch_size=B)
    model._setup_learn(1, None)  # builds the logger train() writes to
    sac = SAC(DS, DA)
    state = sac.init(jax.random.PRNGKey(0))
    state = state._replace(actor=_actor_params(model.actor),
                           critic=_stack([model.critic.qf0, model.critic.qf1]),
                           target_critic=_stack([model.critic_target.qf0, model.critic_target.qf1]))
    state = state._replace(actor_opt=sac.opt.init(state.actor), critic_opt=sac.opt.init(state.critic))

    rng = np.random.default_rng(0)
    noise: list[np.ndarray] = []
    current: dict = {}

    def patched_rsample(self, sample_shape=torch.Size()):
        eps = torch.as_tensor(noise.pop(0))
        return self.loc + self.scale * eps

    torch.distributions.Normal.rsample = patched_rsample
    model.replay_buffer.sample = lambda *a, **k: current["batch"]
    key = jax.random.PRNGKey(1)
    worst = 0.0
    for i in range(args.updates):
        batch = random_batch(rng)
        key, k = jax.random.split(key)
        k_pi, k_next = jax.random.split(k)  # the split sac.update does
        noise[:] = [np.asarray(jax.random.normal(k_pi, (B, DA))),
                    np.asarray(jax.random.normal(k_next, (B, DA)))]
        def t(x):
            return torch.as_tensor(x)
        current["batch"] = ReplayBufferSamples(t(batch.obs), t(batch.actions), t(batch.next_obs),
                                               t(batch.dones[:, None]), t(batch.rewards[:, None]), None)
        state, info = update(sac, state, batch, k)
        model.train(gradient_steps=1, batch_size=B)
        d_actor = _max_rel(state.actor, _actor_params(model.actor))
        d_critic = _max_rel(state.critic, _stack([model.critic.qf0, model.critic.qf1]))
        d_target = _max_rel(state.target_critic, _stack([model.critic_target.qf0, model.critic_target.qf1]))
        d_alpha = abs(float(state.log_alpha) - float(model.log_ent_coef.item()))
        worst = max(worst, d_actor, d_critic, d_target, d_alpha)
        if i < 3 or i == args.updates - 1:
            sb3_critic = model.logger.name_to_value.get("train/critic_loss")
            print(f"update {i + 1:3d}: max rel diff actor {d_actor:.1e} critic {d_critic:.1e} "
                  f"target {d_target:.1e} | log_alpha diff {d_alpha:.1e} | critic loss ours "
                  f"{float(info['critic_loss']):.5f} sb3 {sb3_critic}")
    print(f"largest relative difference over {args.updates} updates: {worst:.2e}")


if __name__ == "__main__":
    main()
