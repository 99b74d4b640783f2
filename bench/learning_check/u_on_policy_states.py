"""The model on the MOPO policy's own real states (100k-update checkpoint of mopo-h20) vs on dataset (s, a):
penalty u and the share of one-step truths in the model's 1% tails."""

from pathlib import Path

import flax.serialization as s
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from ombrl.agents.sac import SAC, SACConfig
from ombrl.data import load_dataset
from ombrl.models import FittedModel
from ombrl.runs import CHECKPOINT, read_run

run = Path("runs/learning-check/darmdn")
info = read_run(run)
model = FittedModel.load(run)
data, spec = load_dataset(Path(info["dataset"]), info["env"], False)
raw = s.msgpack_restore(CHECKPOINT.path(Path("runs/learning-check/mopo-h20")).read_bytes())
sac = SAC(11, 3, SACConfig())
tmpl = sac.init(jax.random.PRNGKey(0))
actor = s.from_state_dict(tmpl.actor, raw["state"]["actor"])
# real rollouts of the deterministic policy: record states, then model u on them and the model's 1-step error
env = gym.make("Hopper-v5")
obs, _ = env.reset(seed=1)
S, A, S2, R = [], [], [], []
for ep in range(5):
    obs, _ = env.reset(seed=ep)
    done = False
    while not done:
        a = np.asarray(sac.act(actor, jnp.asarray(obs[None], jnp.float32)))[0]
        nobs, r, term, trunc, _ = env.step(a)
        S.append(obs)
        A.append(a)
        S2.append(nobs)
        R.append(r)
        obs = nobs
        done = term or trunc
S, A, S2, R = map(lambda x: np.asarray(x, np.float32), (S, A, S2, R))
_, _, u = model.sample(jax.random.PRNGKey(0), S, A)
u = np.asarray(u)
mix = model.predict(S, A, S2, R, target="next")
from ombrl.models.mixture import mixture_cdf  # noqa: E402

pit = np.asarray(mixture_cdf(mix, jnp.asarray(np.c_[S2, R])))
print(
    "policy's own real states:",
    len(S),
    "u mean %.3f median %.3f p90 %.3f" % (u.mean(), np.median(u), np.quantile(u, 0.9)),
)
print(
    "  share of PIT values outside [0.01, 0.99] (the truth in the model's 1% tails):",
    np.mean((pit < 0.01) | (pit > 0.99)).round(3),
)
idx = np.random.default_rng(0).choice(len(data), 20000, replace=False)
_, _, ud = model.sample(jax.random.PRNGKey(0), data.obs[idx], data.actions[idx])
ud = np.asarray(ud)
mixd = model.predict(data.obs[idx], data.actions[idx], data.next_obs[idx], data.rewards[idx], target="next")
pitd = np.asarray(mixture_cdf(mixd, jnp.asarray(np.c_[data.next_obs[idx], data.rewards[idx]])))
print(
    "dataset (s, a):", "u mean %.3f median %.3f p90 %.3f" % (ud.mean(), np.median(ud), np.quantile(ud, 0.9))
)
print("  share of PIT values outside [0.01, 0.99]:", np.mean((pitd < 0.01) | (pitd > 0.99)).round(3))
