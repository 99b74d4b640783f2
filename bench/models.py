"""Training and sampling throughput of ombrl's models at the paper's sizes, against baselines in the same run.

Baselines: (a) the same nets run as a Python loop over ensemble members / DARMDN dims (each still jitted
and scanned, so only the vectorization differs); (b) PyTorch with einsum/bmm-batched ensemble layers, the
way popular MOPO codebases write them (needs the bench extra: torch==2.13.0); (c) this machine's dense
float32 matmul rate, so model FLOP/s read as a fraction of the hardware limit.

    python bench/models.py            # full sizes (a few minutes on 2 cores)
    python bench/models.py --quick    # fewer rows and epochs
    python bench/models.py --smoke    # tiny nets, every code path in seconds (CI); numbers meaningless
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from extras import fast_compile, have, skipped
from machine import print_machine
from ombrl.data.normalize import Normalizer
from ombrl.models import FittedModel, ModelConfig
from ombrl.models.registry import build_net, resolve_config
from ombrl.models.trainer import optimizer, train_epoch

IN, OUT, BATCH = 14, 12, 256  # Hopper: (s, a) in, (delta s, r) out
SIZES = {"DMDN 3x500": ModelConfig(kind="dmdn", hidden=500, n_layers=3),
         "DARMDN 12 x 2x200": ModelConfig(kind="darmdn", hidden=200, n_layers=2),
         "ENS 7 x 3x500": ModelConfig(kind="ens", hidden=500, n_layers=3, n_members=7)}
SMOKE_IN, SMOKE_OUT = 5, 3
"""--smoke's toy problem, (s, a) = 2 + 3 in: the loop baseline compiles one DARMDN net per target dim."""
SMOKE_SIZES = {f"DARMDN {SMOKE_OUT} x 1x16": ModelConfig(kind="darmdn", hidden=16, n_layers=1),
               "ENS 2 x 1x16": ModelConfig(kind="ens", hidden=16, n_layers=1, n_members=2)}
"""--smoke: both code paths (one net per dim; members, of which DMDN is the one-member case) at a size that
compiles and runs in seconds."""


def autoregressive(cfg: ModelConfig) -> bool:
    """Whether the family's net conditions each dim on the previous ones (one net per dim, like DARMDN)."""
    return build_net(cfg, IN, OUT).conditions_on_targets


def mlp_flops(in_dim: int, cfg: ModelConfig, heads: tuple[int, ...]) -> int:
    """Forward multiply-adds x 2 of one net on one sample (common layers + tanh heads)."""
    h, f = cfg.hidden, 0
    dims = [in_dim] + [h] * cfg.n_layers
    f += sum(a * b for a, b in zip(dims[:-1], dims[1:]))
    for i, size in enumerate(heads):
        f += (h * h + h * size) if (i > 0 and cfg.tanh_heads) else h * size
    return 2 * f


def train_flops_per_row(cfg: ModelConfig) -> float:
    """Forward + backward (about 3x forward) FLOPs for one training row through every stacked net."""
    cfg = resolve_config(cfg)
    D = cfg.n_components
    if autoregressive(cfg):
        return 3 * OUT * mlp_flops(IN + OUT, cfg, (D, D, D))
    return 3 * cfg.n_members * mlp_flops(IN, cfg, (D, D * OUT, D * OUT))


def time_epochs(net, x, y, epochs: int) -> float:
    """Seconds per epoch of the jitted, scanned trainer (after compilation)."""
    opt = optimizer(net.cfg)
    v = net.init(jax.random.PRNGKey(0))
    s = opt.init(v["params"])
    v, s, loss, _ = train_epoch(net, opt, BATCH, v, s, jax.random.PRNGKey(1), x, y)
    loss.block_until_ready()
    t = time.perf_counter()
    for e in range(epochs):
        v, s, loss, _ = train_epoch(net, opt, BATCH, v, s, jax.random.PRNGKey(e), x, y)
    loss.block_until_ready()
    return (time.perf_counter() - t) / epochs


def loop_nets(cfg: ModelConfig):
    """The baseline's separate nets: K single DMDNs, or one univariate net per DARMDN dim."""
    cfg = resolve_config(cfg)
    if autoregressive(cfg):
        single = ModelConfig(kind="dmdn", hidden=cfg.hidden, n_layers=cfg.n_layers, lr=cfg.lr)
        return [(build_net(single, IN + j, 1), j) for j in range(OUT)]
    single = ModelConfig(kind="dmdn", hidden=cfg.hidden, n_layers=cfg.n_layers, lr=cfg.lr)
    return [(build_net(single, IN, OUT), None)] * cfg.n_members


def _torch_nets(cfg: ModelConfig):
    """PyTorch version of the same stacked nets: common layers and tanh (mean, log-std) heads as bmm
    layers."""
    import torch

    cfg = resolve_config(cfg)
    ar = autoregressive(cfg)
    S = OUT if ar else cfg.n_members
    in_dim = IN + OUT if ar else IN
    out = 1 if ar else OUT
    h = cfg.hidden

    def layer(i, o):
        return torch.nn.Parameter(torch.randn(S, i, o) / i**0.5), torch.nn.Parameter(torch.zeros(S, 1, o))

    common = [layer(a, b) for a, b in zip([in_dim] + [h] * (cfg.n_layers - 1), [h] * cfg.n_layers)]
    heads = [(layer(h, h), layer(h, out)) for _ in range(2)]
    params = [p for wb in common for p in wb] + [p for hd in heads for wb in hd for p in wb]

    def forward(x, nets=slice(None)):  # [S', B, in] -> mean, log-std [S', B, out] for the nets selected
        z = x
        for w, b in common:
            z = torch.relu(torch.baddbmm(b[nets], z, w[nets]))
        return [torch.baddbmm(b2[nets], torch.tanh(torch.baddbmm(b1[nets], z, w1[nets])), w2[nets])
                for (w1, b1), (w2, b2) in heads]

    return forward, params, S, in_dim, out


def torch_rows_per_s(cfg: ModelConfig, n_rows: int) -> float | None:
    """Training rows/s of an einsum-batched PyTorch version of the same nets (None without torch)."""
    if not have("torch"):
        return None
    import torch

    torch.set_num_threads(2)
    forward, params, S, in_dim, out = _torch_nets(cfg)
    opt = torch.optim.Adam(params, lr=resolve_config(cfg).lr)
    x, y = torch.randn(S, BATCH, in_dim), torch.randn(S, BATCH, out)

    def step():
        mu, ls = forward(x)
        loss = (0.5 * ((y - mu) / ls.exp()) ** 2 + ls).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    for _ in range(5):
        step()
    steps = max(n_rows // BATCH, 20)
    t = time.perf_counter()
    for _ in range(steps):
        step()
    return steps * BATCH / (time.perf_counter() - t)


def torch_samples_per_s(cfg: ModelConfig, n: int) -> float | None:
    """Transitions/s of PyTorch sampling with the same nets: all members then one pick (MBPO), or dim by
    dim."""
    if not have("torch"):
        return None
    import torch

    torch.set_num_threads(2)
    forward, _, S, in_dim, _ = _torch_nets(cfg)
    x = torch.randn(n, IN)

    @torch.no_grad()
    def sample():
        if autoregressive(cfg):
            y = torch.zeros(n, OUT)
            for j in range(OUT):  # only net j runs at step j
                mu, ls = forward(torch.cat([x, y], 1)[None], slice(j, j + 1))
                y[:, j] = mu[0, :, 0] + ls[0, :, 0].exp() * torch.randn(n)
            return y
        mu, ls = forward(x.expand(S, n, in_dim))
        pick = torch.randint(0, S, (n,))
        return mu[pick, torch.arange(n)] + ls[pick, torch.arange(n)].exp() * torch.randn(n, OUT)

    sample()
    t = time.perf_counter()
    for _ in range(3):
        sample()
    return 3 * n / (time.perf_counter() - t)


def time_call(f, *args, reps: int = 3) -> float:
    jax.block_until_ready(f(*args))
    t = time.perf_counter()
    for _ in range(reps):
        jax.block_until_ready(f(*args))
    return (time.perf_counter() - t) / reps


@jax.jit
def model_sample(model: FittedModel, key: jax.Array, obs: jax.Array, actions: jax.Array):
    """What a MOPO rollout step asks of the model: (s', r) and u(s, a) (std over every dim), jitted."""
    return model.sample(key, obs, actions, "std", disagreement_on_reward=True)


def sampling_rates(cfg: ModelConfig, n: int) -> tuple[float, float]:
    """Transitions/s of ours (one jitted call) and of a Python loop over the same nets (members or dims)."""
    net = build_net(cfg, IN, OUT)

    def ident(d: int) -> Normalizer:
        return Normalizer(np.zeros(d, np.float32), np.ones(d, np.float32))

    model = FittedModel(net, net.init(jax.random.PRNGKey(0)), ident(IN), ident(OUT), OUT - 1)
    x = jnp.asarray(np.random.default_rng(0).normal(size=(n, IN)), jnp.float32)
    obs, actions = x[:, :OUT - 1], x[:, OUT - 1:]
    ours = n / time_call(model_sample, model, jax.random.PRNGKey(1), obs, actions)
    subs = [(sub, sub.init(jax.random.PRNGKey(i))) for i, (sub, _) in enumerate(loop_nets(cfg))]
    samplers = [jax.jit(sub.sample) for sub, _ in subs]

    def loop(key):
        if net.conditions_on_targets:  # each dim's net sees x and the dims sampled so far
            ys = []
            for j, ((sub, v), f) in enumerate(zip(subs, samplers)):
                ys.append(f(v, jax.random.fold_in(key, j), jnp.concatenate([x] + ys, 1))[0])
            return jnp.concatenate(ys, 1)
        outs = [f(v, jax.random.fold_in(key, j), x)[0] for j, ((sub, v), f) in enumerate(zip(subs, samplers))]
        return outs[int(jax.random.randint(key, (), 0, len(outs)))]  # all members run, as MBPO's loop does

    return ours, n / time_call(loop, jax.random.PRNGKey(1))


def main() -> None:
    global IN, OUT
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="fewer rows and epochs")
    size.add_argument("--smoke", action="store_true", help="tiny nets: every code path in seconds (CI)")
    args = ap.parse_args()
    if args.smoke:
        fast_compile()
        IN, OUT = SMOKE_IN, SMOKE_OUT
    sizes = SMOKE_SIZES if args.smoke else SIZES
    n_rows, epochs = (BATCH * 2, 1) if args.smoke else (BATCH * 20, 1) if args.quick else (BATCH * 200, 3)
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=(n_rows, IN)), jnp.float32)
    y = jnp.asarray(rng.normal(size=(n_rows, OUT)), jnp.float32)
    peak = print_machine(256 if args.smoke else 2048)
    if not have("torch"):
        print(skipped("torch columns", ("torch",)))
    print(f"{'model':<20}{'ours rows/s':>13}{'GFLOP/s':>9}{'% matmul':>9}{'loop rows/s':>13}{'vs loop':>9}"
          f"{'torch rows/s':>14}{'vs torch':>9}")
    for name, cfg in sizes.items():
        net = build_net(cfg, IN, OUT)
        sec = time_epochs(net, x, y, epochs)
        ours = n_rows / sec  # rows of the dataset per second (every member / dim net sees each row)
        gflops = ours * train_flops_per_row(cfg) / 1e9
        loop_sec = 0.0
        for sub, j in loop_nets(cfg):
            xi = x if j is None else jnp.concatenate([x, y[:, :j]], 1)
            yi = y if j is None else y[:, j:j + 1]
            loop_sec += time_epochs(sub, xi, yi, epochs)
        loop = n_rows / loop_sec
        th = torch_rows_per_s(cfg, n_rows)
        th_s = f"{th:14.0f}{ours / th:8.2f}x" if th else f"{'n/a':>14}{'':>9}"
        print(f"{name:<20}{ours:13.0f}{gflops:9.1f}{100 * gflops / peak:8.0f}%{loop:13.0f}"
              f"{ours / loop:8.2f}x{th_s}")
    n_sample = 256 if args.smoke else 5_000 if args.quick else 50_000
    print(f"\nsampling {n_sample} transitions (next state, reward, uncertainty)")
    print(f"{'model':<20}{'ours trans/s':>14}{'loop trans/s':>14}{'vs loop':>9}{'torch trans/s':>15}"
          f"{'vs torch':>9}")
    for name, cfg in sizes.items():
        ours, loop = sampling_rates(cfg, n_sample)
        th = torch_samples_per_s(cfg, n_sample)
        th_s = f"{th:15.0f}{ours / th:8.2f}x" if th else f"{'n/a':>15}"
        print(f"{name:<20}{ours:14.0f}{loop:14.0f}{ours / loop:8.2f}x{th_s}")


if __name__ == "__main__":
    main()
