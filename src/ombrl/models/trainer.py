"""Minibatch Adam in `lax.scan` epochs, early stopping on validation NLL, best-epoch restore, resumable.

The recipe (`TrainConfig.lr_schedule`, `TrainConfig.ema`) decides how the learning rate evolves and which
weights are scored and saved. On deterministic dynamics the NLL drives sigma down to the scale of the mean's
error, so weights that still wander at a constant learning rate's noise scale leave systematic mean errors of
the same size as sigma, and the PIT skews; a decaying rate or an average of the weights removes that noise.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from functools import partial
from typing import Callable, Literal

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ombrl.checkpoint import Checkpointer
from ombrl.data.normalize import Normalizer, model_inputs, model_targets
from ombrl.data.transitions import Transitions
from ombrl.data.validate import nonfinite_rows
from ombrl.errors import ConfigError, DatasetError
from ombrl.models.config import ModelConfig
from ombrl.models.fitted import FittedModel
from ombrl.models.registry import DynamicsNet, build_net
from ombrl.progress import progress_bar
from ombrl.runs.files import HISTORY, TRAIN_CONFIG, TRAIN_STATE, write_record
from ombrl.runs.log import RunLog, Stream


@dataclass(frozen=True)
class TrainConfig:
    """How a dynamics model is fit."""

    batch_size: int = 256
    """Minibatch size (per ensemble member)."""
    max_epochs: int = 50
    """Passes over the training data at most; under the cosine schedule also the schedule's length, so set it
    to the budget (e.g. 40 on 800K transitions)."""
    patience: int = 10
    """Stop after this many epochs without a better early-stopping NLL (on the inner --stop-fraction of the
    training episodes, never the held-out split)."""
    seed: int = 0
    """Seed of initialization, shuffling and dropout."""
    val_batch: int = 8192
    """Rows per chunk when scoring the early-stopping split (memory bound, not a hyperparameter)."""
    checkpoint_every: int = 1
    """Save a resumable training state every this many epochs (0 = never)."""
    lr_schedule: Literal["constant", "cosine", "plateau"] = "cosine"
    """Learning-rate schedule: cosine (decay to lr_floor x lr over max_epochs; the default: it calibrates,
    see the docs' model calibration page), constant (the paper's) or plateau (x plateau_factor after
    plateau_patience epochs without a better early-stopping NLL)."""
    lr_floor: float = 0.01
    """cosine: the final learning rate as a fraction of the initial one."""
    plateau_factor: float = 0.5
    """plateau: factor applied to the learning rate on each plateau."""
    plateau_patience: int = 2
    """plateau: epochs without a better early-stopping NLL before the learning rate is cut."""
    ema: float = 0.999
    """Decay per update of an exponential moving average of the weights, which is then early-stopped,
    scored and saved instead of the raw weights; 0 = off (the old recipe: --lr-schedule constant --ema 0)."""

    def __post_init__(self) -> None:
        # checked here, not by the CLI, so that every caller of the stage API is refused the settings that
        # would crash mid-run or save an untrained model (a zero batch, no epochs)
        for name, hint in (("max_epochs", "passes over the training data at most, e.g. 50"),
                           ("batch_size", "the minibatch size, e.g. 256"),
                           ("val_batch", "rows scored at a time on the early-stopping split, e.g. 8192")):
            if getattr(self, name) < 1:
                raise ConfigError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}",
                                  f"TrainConfig.{name}: {hint}")
        if self.patience < 0:
            raise ConfigError(f"--patience must be >= 0, got {self.patience}",
                              "TrainConfig.patience: epochs without a better early-stopping NLL before "
                              "training stops, e.g. 10")
        if self.checkpoint_every < 0:
            raise ConfigError(f"--checkpoint-every must be >= 0 (0 = never), got {self.checkpoint_every}",
                              "TrainConfig.checkpoint_every: epochs between resumable states, e.g. 1")
        if self.lr_schedule not in RECIPE_SCHEDULES:
            raise ConfigError(f"unknown lr_schedule {self.lr_schedule!r}",
                              f"use one of {', '.join(RECIPE_SCHEDULES)}")
        if not 0.0 <= self.ema < 1.0:
            raise ConfigError(f"ema must be in [0, 1), got {self.ema}", "use e.g. --ema 0.999, or 0 for off")
        ok = 0.0 <= self.lr_floor <= 1.0 and 0.0 < self.plateau_factor < 1.0 and self.plateau_patience >= 1
        if not ok:
            raise ConfigError("lr_floor must be in [0, 1], plateau_factor in (0, 1), plateau_patience >= 1; "
                              f"got {self.lr_floor}, {self.plateau_factor} and {self.plateau_patience}")

    def identity(self) -> dict:
        """The fields that change the trained model. A larger max_epochs extends the same run unless the
        schedule depends on it (cosine); recipe fields at their constant-lr, no-EMA values are left out so
        runs trained before the recipe options keep their identity."""
        d = {"batch_size": self.batch_size, "patience": self.patience, "seed": self.seed}
        if self.lr_schedule == "cosine":
            d.update(lr_schedule="cosine", lr_floor=self.lr_floor, max_epochs=self.max_epochs)
        elif self.lr_schedule == "plateau":
            d.update(lr_schedule="plateau", plateau_factor=self.plateau_factor,
                     plateau_patience=self.plateau_patience)
        if self.ema:
            d["ema"] = self.ema
        return d


RECIPE_SCHEDULES = ("constant", "cosine", "plateau")
PLATEAU_ATOL = 1e-4
"""plateau: an early-stopping NLL counts as better only when it is this much below the best so far."""


def _optimizer(cfg: ModelConfig, tcfg: TrainConfig | None = None, steps_per_epoch: int = 1):
    """Adam (AdamW with weight decay) at the config's lr, or along the cosine schedule of `tcfg`.

    The plateau schedule is not in here: its factor is decided once per epoch from the early-stopping NLL
    and applied to the updates by the epoch function."""
    lr = _learning_rate(cfg, tcfg, steps_per_epoch)
    return optax.adamw(lr, weight_decay=cfg.weight_decay) if cfg.weight_decay > 0 else optax.adam(lr)


def _learning_rate(cfg: ModelConfig, tcfg: TrainConfig | None, steps_per_epoch: int):
    """The lr as optax takes it: a float, or a schedule over update counts (cosine)."""
    if tcfg is not None and tcfg.lr_schedule == "cosine":
        return optax.cosine_decay_schedule(cfg.lr, max(tcfg.max_epochs * steps_per_epoch, 1),
                                           alpha=tcfg.lr_floor)
    return cfg.lr


def _plateau(tcfg: TrainConfig):
    """Reduce-on-plateau over epochs: one `update` per epoch with the early-stopping NLL as the value."""
    return optax.contrib.reduce_on_plateau(factor=tcfg.plateau_factor, patience=tcfg.plateau_patience,
                                           rtol=0.0, atol=PLATEAU_ATOL, cooldown=0,
                                           accumulation_size=1)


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


@partial(jax.jit, static_argnums=(0, 1, 2), static_argnames=("ema",))
def _train_epoch(net: DynamicsNet, opt, batch: int, variables, opt_state, key, x, y, lr_scale=None,
                 ema: float = 0.0, ema_state=None):
    """One pass over (x [N,in], y [N,d]) standardized; returns (variables, opt_state, mean training NLL,
    ema_state).

    `lr_scale` (a scalar, or None for 1) multiplies every update, which for (W)Adam is the same as scaling its
    learning rate. With `ema` > 0, `ema_state` (from `optax.ema(ema).init(params)`) follows the weights after
    every update."""
    k_perm, k_steps = jax.random.split(key)
    idx = _epoch_batches(k_perm, x.shape[0], net.n_streams, batch, net.cfg.bootstrap)
    averager = optax.ema(ema, debias=True) if ema else None

    def step(carry, inputs):
        variables, opt_state, ema_state = carry
        rows, k = inputs
        params = variables["params"]

        def loss_fn(p):
            return net.loss({**variables, "params": p}, k, x[rows], y[rows])

        (loss, updates), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        upd, opt_state = opt.update(grads, opt_state, params)
        if lr_scale is not None:
            upd = jax.tree_util.tree_map(lambda u: u * lr_scale, upd)
        new_params = optax.apply_updates(params, upd)
        if averager is not None:
            _, ema_state = averager.update(new_params, ema_state)
        variables = {**variables, **updates, "params": new_params}
        return (variables, opt_state, ema_state), loss

    keys = jax.random.split(k_steps, idx.shape[0])
    (variables, opt_state, ema_state), losses = jax.lax.scan(step, (variables, opt_state, ema_state),
                                                             (idx, keys))
    return variables, opt_state, jnp.mean(losses), ema_state


optimizer = _optimizer
"""Public name of the trainer's optimizer builder (benchmarks time epochs apart from `fit`)."""
train_epoch = _train_epoch
"""Public name of one jitted, scanned training epoch (see `_train_epoch`)."""


def averaged_variables(variables: dict, ema_state, ema: float) -> dict:
    """The variables with their params replaced by the debiased moving average (as `optax.ema` debiases)."""
    if not ema:
        return variables
    count = ema_state.count.astype(jnp.float32)
    debias = 1.0 - jnp.asarray(ema, jnp.float32) ** count
    return {**variables, "params": jax.tree_util.tree_map(lambda m: m / debias, ema_state.ema)}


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


def _epoch_lr(cfg: ModelConfig, tcfg: TrainConfig, steps_per_epoch: int, epoch: int, scale) -> float:
    """The learning rate of epoch `epoch`'s last update (logged so the schedule can be seen and tested)."""
    lr = _learning_rate(cfg, tcfg, steps_per_epoch)
    if callable(lr):
        return float(lr((epoch + 1) * steps_per_epoch - 1))
    return lr * (float(scale) if scale is not None else 1.0)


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
    ema_state: object = None
    """optax.ema state of the params (None without EMA; then the checkpoint has the pre-recipe layout)."""
    plateau_state: object = None
    """optax reduce_on_plateau state (None unless the plateau schedule)."""

    def _trees(self) -> dict:
        d = {"variables": self.variables, "opt_state": self.opt_state, "best_variables": self.best_variables,
             "key": self.key}
        if self.ema_state is not None:
            d["ema_state"] = self.ema_state
        if self.plateau_state is not None:
            d["plateau_state"] = self.plateau_state
        return d

    def save(self, ckpt: Checkpointer) -> None:
        """Write this state as `ckpt`."""
        ckpt.save(self._trees(), {"epoch": self.epoch, "best_val": self.best_val,
                                  "best_epoch": self.best_epoch, "history": self.history})

    def restored(self, ckpt: Checkpointer) -> "_State":
        """The state `ckpt` holds, shaped like this one (this one when there is no checkpoint)."""
        r = ckpt.load(self._trees(),
                      parse=lambda m: (m["epoch"], m["best_val"], m["best_epoch"], m["history"]))
        if r is None:
            return self
        t = jax.tree_util.tree_map(jnp.asarray, r.tree)
        return _State(t["variables"], t["opt_state"], t["best_variables"], t["key"], *r.meta,
                      t.get("ema_state"), t.get("plateau_state"))


def checkpointer(run_dir: str | os.PathLike) -> Checkpointer:
    """The resumable training state of the model run in `run_dir` (train_state.msgpack, metadata "meta")."""
    return Checkpointer.file(TRAIN_STATE.path(run_dir), meta_key="meta")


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
    steps_per_epoch = max(len(x_tr) // tcfg.batch_size, 1)
    opt = _optimizer(net.cfg, tcfg, steps_per_epoch)
    plateau = _plateau(tcfg) if tcfg.lr_schedule == "plateau" else None
    k_init, k_train = jax.random.split(jax.random.PRNGKey(tcfg.seed))
    variables = net.init(k_init)
    state = _State(variables, opt.init(variables["params"]), variables, k_train, history=[],
                   ema_state=optax.ema(tcfg.ema).init(variables["params"]) if tcfg.ema else None,
                   plateau_state=plateau.init(variables["params"]) if plateau is not None else None)
    ckpt = checkpointer(run_dir) if run_dir is not None else None
    if ckpt is not None:
        state = state.restored(ckpt)
    # metrics.jsonl is rewritten with every checkpoint, so it always holds exactly the epochs a resume keeps
    log = RunLog(run_dir, {"epochs": Stream(file=HISTORY)}) if run_dir is not None else None
    with progress_bar(tcfg.max_epochs, f"train {cfg.kind}", progress) as advance:
        advance(state.epoch)
        while state.epoch < tcfg.max_epochs and state.epoch - state.best_epoch <= tcfg.patience:
            state.key, k = jax.random.split(state.key)
            scale = state.plateau_state.scale if plateau is not None else None
            state.variables, state.opt_state, train_nll, state.ema_state = _train_epoch(
                net, opt, tcfg.batch_size, state.variables, state.opt_state, k, xs, ys, scale, ema=tcfg.ema,
                ema_state=state.ema_state)
            scored = averaged_variables(state.variables, state.ema_state, tcfg.ema)
            val_nll = validation_nll(net, scored, xv, yv, tcfg.val_batch)
            if not np.isfinite(val_nll) or not np.isfinite(float(train_nll)):
                raise DatasetError(f"training diverged at epoch {state.epoch} (NLL is not finite)",
                                   "lower the learning rate or check the data for extreme values")
            if val_nll < state.best_val:
                state.best_val, state.best_epoch, state.best_variables = val_nll, state.epoch, scored
            entry = {"epoch": state.epoch, "train_nll": float(train_nll), "val_nll": val_nll,
                     "lr": _epoch_lr(net.cfg, tcfg, steps_per_epoch, state.epoch, scale)}
            if plateau is not None:
                _, state.plateau_state = plateau.update(jnp.zeros(()), state.plateau_state,
                                                        value=jnp.asarray(val_nll, jnp.float32))
            state.history.append(entry)
            if on_epoch is not None:
                on_epoch(dict(state.history[-1]))
            state.epoch += 1
            advance(1, train=float(train_nll), val=val_nll)
            if ckpt is not None and tcfg.checkpoint_every and state.epoch % tcfg.checkpoint_every == 0:
                state.save(ckpt)
                _write_history(log, state.history)
    fitted = FittedModel(net, state.best_variables, x_norm, y_norm, train.obs_dim)
    if run_dir is not None:
        fitted.save(run_dir)
        state.save(ckpt)
        write_record(run_dir, TRAIN_CONFIG, asdict(tcfg))
        _write_history(log, state.history)
    return fitted, state.history


def _write_history(log: RunLog, history: list[dict]) -> None:
    log.restore(epochs=history)
    log.write()
