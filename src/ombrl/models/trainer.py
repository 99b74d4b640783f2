"""Minibatch Adam in `lax.scan` epochs, early stopping on validation NLL, best-epoch restore, resumable."""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Callable

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ombrl.atomic import atomic_write_bytes
from ombrl.data.normalize import Normalizer, model_inputs, model_targets
from ombrl.data.transitions import Transitions
from ombrl.data.validate import nonfinite_rows
from ombrl.errors import DatasetError
from ombrl.models.config import ModelConfig
from ombrl.models.fitted import FittedModel
from ombrl.models.nets import build_net
from ombrl.models.registry import DynamicsNet
from ombrl.progress import progress_bar

CHECKPOINT = "train_state.msgpack"


@dataclass(frozen=True)
class TrainConfig:
    """How a dynamics model is fit."""

    batch_size: int = 256
    """Minibatch size (per ensemble member)."""
    max_epochs: int = 200
    """Upper bound on passes over the training data."""
    patience: int = 10
    """Stop after this many epochs without a better validation NLL."""
    seed: int = 0
    """Seed of initialization, shuffling and dropout."""
    val_batch: int = 8192
    """Rows per chunk when scoring the validation set (memory bound, not a hyperparameter)."""
    checkpoint_every: int = 1
    """Save a resumable training state every this many epochs (0 = never)."""


def _optimizer(cfg: ModelConfig):
    return optax.adamw(cfg.lr, weight_decay=cfg.weight_decay) if cfg.weight_decay > 0 else optax.adam(cfg.lr)


def _epoch_batches(key, n: int, streams: int, batch: int, bootstrap: bool):
    """[n_batches, streams, batch] row indices: an independent shuffle (or bootstrap resample) per stream."""
    keys = jax.random.split(key, streams)
    if bootstrap:
        idx = jax.vmap(lambda k: jax.random.randint(k, (n,), 0, n))(keys)
    else:
        idx = jax.vmap(lambda k: jax.random.permutation(k, n))(keys)
    n_batches = max(n // batch, 1)
    idx = idx[:, : n_batches * batch].reshape(streams, n_batches, -1)
    return jnp.swapaxes(idx, 0, 1)


@partial(jax.jit, static_argnums=(0, 1, 2))
def _train_epoch(net: DynamicsNet, opt, batch: int, variables, opt_state, key, x, y):
    """One pass over (x [N,in], y [N,d]) standardized; returns new state and the mean training NLL."""
    k_perm, k_steps = jax.random.split(key)
    idx = _epoch_batches(k_perm, x.shape[0], net.n_streams, batch, net.cfg.bootstrap)

    def step(carry, inputs):
        variables, opt_state = carry
        rows, k = inputs
        params = variables["params"]

        def loss_fn(p):
            return net.loss({**variables, "params": p}, k, x[rows], y[rows])

        (loss, updates), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        upd, opt_state = opt.update(grads, opt_state, params)
        variables = {**variables, **updates, "params": optax.apply_updates(params, upd)}
        return (variables, opt_state), loss

    keys = jax.random.split(k_steps, idx.shape[0])
    (variables, opt_state), losses = jax.lax.scan(step, (variables, opt_state), (idx, keys))
    return variables, opt_state, jnp.mean(losses)


@partial(jax.jit, static_argnums=0)
def _eval_nll(net: DynamicsNet, variables, x, y):
    """Validation NLL of a chunk: the training objective without dropout or batch-stat updates."""
    xs = jnp.broadcast_to(x, (net.n_streams,) + x.shape)
    ys = jnp.broadcast_to(y, (net.n_streams,) + y.shape)
    return net.loss(variables, jax.random.PRNGKey(0), xs, ys, train=False)[0]


def validation_nll(net: DynamicsNet, variables, x, y, chunk: int) -> float:
    """Mean per-sample NLL (standardized units) over all rows, in chunks."""
    total = 0.0
    for i in range(0, len(x), chunk):
        total += float(_eval_nll(net, variables, x[i:i + chunk], y[i:i + chunk])) * len(x[i:i + chunk])
    return total / len(x)


def _check_finite(name: str, t: Transitions) -> None:
    rows = np.flatnonzero(nonfinite_rows(t))
    if len(rows):
        raise DatasetError(f"{name} data contain NaN or inf in {len(rows)} rows (first: {rows[:5].tolist()})",
                           "validate the dataset (ombrl data info) and drop or fix those rows")


@dataclass
class _State:
    """Everything needed to continue training exactly where it stopped."""

    variables: dict
    opt_state: object
    best_variables: dict
    key: jnp.ndarray
    epoch: int = 0
    best_val: float = float("inf")
    best_epoch: int = -1
    history: list = None

    def to_bytes(self) -> bytes:
        d = {"variables": self.variables, "opt_state": self.opt_state, "best_variables": self.best_variables,
             "key": self.key}
        d = jax.tree_util.tree_map(np.asarray, flax.serialization.to_state_dict(d))
        d["meta"] = json.dumps({"epoch": self.epoch, "best_val": self.best_val, "best_epoch": self.best_epoch,
                                "history": self.history})
        return flax.serialization.msgpack_serialize(d)

    def restore(self, data: bytes) -> "_State":
        raw = flax.serialization.msgpack_restore(data)
        meta = json.loads(raw.pop("meta"))
        template = {"variables": self.variables, "opt_state": self.opt_state,
                    "best_variables": self.best_variables, "key": self.key}
        t = flax.serialization.from_state_dict(template, raw)
        t = jax.tree_util.tree_map(jnp.asarray, t)
        return _State(t["variables"], t["opt_state"], t["best_variables"], t["key"], meta["epoch"],
                      meta["best_val"], meta["best_epoch"], meta["history"])


def fit(cfg: ModelConfig, train: Transitions, val: Transitions, tcfg: TrainConfig = TrainConfig(),
        run_dir: str | os.PathLike | None = None, progress: bool = True,
        on_epoch: Callable[[dict], None] | None = None) -> tuple[FittedModel, list[dict]]:
    """Train a model of `cfg` on `train`, early-stopping on `val`; returns the best epoch's model and the
    history.

    With `run_dir`, a resumable state is saved every `checkpoint_every` epochs; calling `fit` again with the
    same arguments continues from it and ends exactly as an uninterrupted run would. `on_epoch` gets each
    epoch's {epoch, train_nll, val_nll} as it is logged (e.g. to report to a sweep and stop early).
    """
    _check_finite("training", train)
    _check_finite("validation", val)
    x_tr, y_tr = model_inputs(train), model_targets(train, cfg.delta)
    x_va, y_va = model_inputs(val), model_targets(val, cfg.delta)
    if len(x_tr) < tcfg.batch_size:
        raise DatasetError(f"{len(x_tr)} training transitions is fewer than one batch of {tcfg.batch_size}",
                           "use more data or a smaller --batch-size")
    x_norm, y_norm = Normalizer.fit(x_tr), Normalizer.fit(y_tr)
    xs, ys = jnp.asarray(x_norm.apply(x_tr)), jnp.asarray(y_norm.apply(y_tr))
    xv, yv = jnp.asarray(x_norm.apply(x_va)), jnp.asarray(y_norm.apply(y_va))
    net = build_net(cfg, x_tr.shape[1], y_tr.shape[1])
    opt = _optimizer(net.cfg)
    k_init, k_train = jax.random.split(jax.random.PRNGKey(tcfg.seed))
    variables = net.init(k_init)
    state = _State(variables, opt.init(variables["params"]), variables, k_train, history=[])
    ckpt = Path(run_dir) / CHECKPOINT if run_dir is not None else None
    if ckpt is not None and ckpt.is_file():
        state = state.restore(ckpt.read_bytes())
    with progress_bar(tcfg.max_epochs, f"train {cfg.kind}", progress) as advance:
        advance(state.epoch)
        while state.epoch < tcfg.max_epochs and state.epoch - state.best_epoch <= tcfg.patience:
            state.key, k = jax.random.split(state.key)
            state.variables, state.opt_state, train_nll = _train_epoch(
                net, opt, tcfg.batch_size, state.variables, state.opt_state, k, xs, ys)
            val_nll = validation_nll(net, state.variables, xv, yv, tcfg.val_batch)
            if not np.isfinite(val_nll) or not np.isfinite(float(train_nll)):
                raise DatasetError(f"training diverged at epoch {state.epoch} (NLL is not finite)",
                                   "lower the learning rate or check the data for extreme values")
            if val_nll < state.best_val:
                state.best_val, state.best_epoch, state.best_variables = val_nll, state.epoch, state.variables
            state.history.append({"epoch": state.epoch, "train_nll": float(train_nll), "val_nll": val_nll})
            if on_epoch is not None:
                on_epoch(dict(state.history[-1]))
            state.epoch += 1
            advance(1, train=float(train_nll), val=val_nll)
            if ckpt is not None and tcfg.checkpoint_every and state.epoch % tcfg.checkpoint_every == 0:
                atomic_write_bytes(ckpt, state.to_bytes())
    fitted = FittedModel(net, state.best_variables, x_norm, y_norm, train.obs_dim)
    if run_dir is not None:
        fitted.save(run_dir)
        atomic_write_bytes(Path(run_dir) / CHECKPOINT, state.to_bytes())
        atomic_write_bytes(Path(run_dir) / "train_config.json", json.dumps(asdict(tcfg), indent=2).encode())
        atomic_write_bytes(Path(run_dir) / "metrics.jsonl",
                           "".join(json.dumps(h) + "\n" for h in state.history).encode())
    return fitted, state.history
