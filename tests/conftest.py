"""Shared fixtures: tiny datasets written in the real D4RL v0/v2 and Minari layouts."""

from __future__ import annotations

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
if "PYTEST_XDIST_WORKER" not in os.environ and "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    # one XLA compilation cache for the whole test run, inherited by the xdist workers and every
    # subprocess (CLI runs, bench smokes, Ray workers): a program compiled by one is not compiled again by
    # another; a fresh folder per run, so no run depends on an earlier one
    import tempfile

    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="ombrl-test-xla-")
    os.environ["OMBRL_TEST_XLA_CACHE_OWNER"] = str(os.getpid())  # removes it at the end (below)
    # every program compiled in over 0.05 s: at -O0 (below) most take 0.05-0.3 s, and the kill tests compile
    # each again in every process they start (tests/test_faults.py -k "reproduce or mopo": 171 -> 155 CPU s)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.05")
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    # the tests' programs are tiny: compiling them costs far more CPU than running them, and LLVM at -O0
    # compiles them about a quarter cheaper (tests/test_mopo.py + test_models.py: 216 -> 164 CPU s). XLA's
    # own graph passes are unchanged: the same fusions, the same arithmetic, only less optimized machine code
    flags = os.environ.get("XLA_FLAGS", "")
    os.environ["XLA_FLAGS"] = f"{flags} --xla_backend_optimization_level=0".strip()

import resource
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest


def pytest_unconfigure(config) -> None:
    # the process that made the run's compilation cache (above) removes it; not an xdist worker, not a pytest
    # this run starts (both inherit the variables), not a cache a user gave
    if os.environ.get("OMBRL_TEST_XLA_CACHE_OWNER") == str(os.getpid()):
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)


def _cpu_s() -> float:
    """CPU seconds of this process and of its children it has waited for (subprocess CLIs, kill chains)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def pytest_collection_modifyitems(items) -> None:
    # `make test` hands each worker one test module at a time (--dist loadscope): a module's tests share its
    # worker's traced programs and module fixtures, which tests spread over the workers would each build
    # again. The modules with the most slow tests go first and, in each, its slow tests first, so the suite
    # ends on short tests, not on a slow one that started late while the other workers idle
    def slow(item) -> bool:
        return item.get_closest_marker("slow") is not None

    def module(item) -> str:
        return item.nodeid.split("::", 1)[0]

    n_slow: dict[str, int] = {}
    first: dict[str, int] = {}
    for i, item in enumerate(items):
        n_slow[module(item)] = n_slow.get(module(item), 0) + slow(item)
        first.setdefault(module(item), i)
    items.sort(key=lambda item: (-n_slow[module(item)], first[module(item)], not slow(item)))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_setup(item):
    before = _cpu_s()
    yield
    item.user_properties.append(("cpu_s", _cpu_s() - before))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    before = _cpu_s()
    yield
    item.user_properties.append(("cpu_s", _cpu_s() - before))


def pytest_terminal_summary(terminalreporter) -> None:
    # --durations gives wall time, which `make test`'s 3 workers on 2 cores inflate by what runs beside each
    # test; CPU time is what a test costs the suite (Ray's daemons and unwaited processes are not in it)
    cpu: dict[str, float] = {}
    for reports in terminalreporter.stats.values():
        for r in reports:
            if getattr(r, "when", None) == "call":
                cpu[r.nodeid] = sum(v for k, v in getattr(r, "user_properties", ()) if k == "cpu_s")
    if not cpu:
        return
    terminalreporter.write_sep("=", f"most CPU time (setup + call; {sum(cpu.values()):.0f} CPU s in all)")
    for nodeid, s in sorted(cpu.items(), key=lambda kv: -kv[1])[:25]:
        terminalreporter.write_line(f"{s:8.2f}s cpu  {nodeid}")


@pytest.fixture(autouse=True)
def few_bootstrap_reps(monkeypatch):
    """Reports in tests bootstrap their intervals 200 times, not 2000: what the tests check does not
    depend on the bootstrap's size, their time does."""
    from ombrl.report import intervals

    monkeypatch.setattr(intervals, "REPS", 200)


def make_episodes(lengths, terminal_last, obs_dim=11, act_dim=3, seed=0):
    """Per-episode arrays with T+1 observations; obs[t] encodes (episode, t) so pairings can be checked."""
    rng = np.random.default_rng(seed)
    eps = []
    for e, (T, term) in enumerate(zip(lengths, terminal_last)):
        obs = rng.normal(size=(T + 1, obs_dim)).astype(np.float32)
        obs[:, 0] = 1000 * e + np.arange(T + 1)  # identity of the state
        eps.append(dict(obs=obs, actions=rng.uniform(-1, 1, (T, act_dim)).astype(np.float32),
                        rewards=rng.normal(size=T).astype(np.float32),
                        terminals=np.eye(T, dtype=bool)[-1] & term,
                        truncations=np.eye(T, dtype=bool)[-1] & (not term)))
    return eps


def write_d4rl_v2(path: Path, eps) -> Path:
    with h5py.File(path, "w") as f:
        f["observations"] = np.concatenate([e["obs"][:-1] for e in eps])
        f["next_observations"] = np.concatenate([e["obs"][1:] for e in eps])
        f["actions"] = np.concatenate([e["actions"] for e in eps])
        f["rewards"] = np.concatenate([e["rewards"] for e in eps])
        f["terminals"] = np.concatenate([e["terminals"] for e in eps])
        f["timeouts"] = np.concatenate([e["truncations"] for e in eps])
    return path


def write_d4rl_v0(path: Path, eps, with_timeouts=True) -> Path:
    """v0: no next_observations; each row is (s_t, a_t, r_t, done_t) and s_{t+1} is the next row."""
    with h5py.File(path, "w") as f:
        f["observations"] = np.concatenate([e["obs"][:-1] for e in eps])
        f["actions"] = np.concatenate([e["actions"] for e in eps])
        f["rewards"] = np.concatenate([e["rewards"] for e in eps])
        f["terminals"] = np.concatenate([e["terminals"] for e in eps])
        if with_timeouts:
            f["timeouts"] = np.concatenate([e["truncations"] for e in eps])
    return path


def write_minari(root: Path, eps) -> Path:
    data = root / "data"
    data.mkdir(parents=True)
    with h5py.File(data / "main_data.hdf5", "w") as f:
        for i, e in enumerate(eps):
            g = f.create_group(f"episode_{i}")
            g.attrs["id"] = i
            g["observations"] = e["obs"]
            g["actions"] = e["actions"]
            g["rewards"] = e["rewards"]
            g["terminations"] = e["terminals"]
            g["truncations"] = e["truncations"]
    (data / "metadata.json").write_text('{"dataset_id": "test/hopper-v0", "env_spec": null}')
    return root


@pytest.fixture
def episodes():
    return make_episodes([5, 7, 3, 9], [True, False, True, False])


def random_walk_model(sigma_target: float, obs_dim: int, action_dim: int, kind: str = "dmdn",
                      n_members: int = 0):
    """A model whose kernels are all zero: every target dim is N(0, sigma) whatever (s, a) (a random walk).

    Returns the FittedModel and the exact sigma (the log-std passes through the model's soft clamp).
    """
    import jax
    import jax.numpy as jnp

    from ombrl.data import Normalizer
    from ombrl.models import FittedModel, ModelConfig
    from ombrl.models.nets import soft_clamp
    from ombrl.models.registry import build_net

    d = obs_dim + 1
    net = build_net(ModelConfig(kind=kind, hidden=8, n_layers=1, n_members=n_members), obs_dim + action_dim,
                    d)
    v = jax.tree_util.tree_map(jnp.zeros_like, net.init(jax.random.PRNGKey(0)))
    # the log-std head is the last output layer; its bias sets the soft-clamped log-std to log(sigma)
    logstd_head = sorted(k for k in v["params"] if k.startswith("StackedDense"))[-1]
    v["params"][logstd_head]["bias"] = jnp.full_like(v["params"][logstd_head]["bias"], np.log(sigma_target))
    sigma = float(jnp.exp(soft_clamp(jnp.log(sigma_target), net.cfg.min_logstd, net.cfg.max_logstd)))
    x_norm = Normalizer(np.zeros(obs_dim + action_dim, np.float32), np.ones(obs_dim + action_dim, np.float32))
    y_norm = Normalizer(np.zeros(d, np.float32), np.ones(d, np.float32))
    return FittedModel(net, v, x_norm, y_norm, obs_dim=obs_dim), sigma


def tiny_data(n: int = 600):
    """Random Hopper-shaped transitions (obs near the healthy start, 12 episodes of 50): MOPO's real data and
    start states in tests."""
    from ombrl.data import Transitions

    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n, 11)).astype(np.float32)
    obs[:, 0] = 1.25
    obs[:, 1:] *= 0.05
    ids = np.arange(n) // 50
    return Transitions.from_arrays(obs, rng.uniform(-1, 1, (n, 3)), rng.normal(size=n), obs + 0.01,
                                   np.zeros(n), np.r_[ids[1:] != ids[:-1], True], ids)
