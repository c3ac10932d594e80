"""Behaviour cloning of the base policies: model factory, dataset statistics, jitted train steps.

``make_base_model(cfg.model, spec_info)`` builds a :class:`BaseModel` (init, pure policy fn, loss);
``make_train_chunk`` returns a jitted ``(TrainState, data) -> (TrainState, metrics)`` that runs
``steps`` optimiser steps in one ``lax.scan``, sampling minibatches on device (PureJaxRL style).
The library never logs: callers read the returned metrics.
"""
from __future__ import annotations

from typing import Any, Callable, Mapping, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from bcp_jax.base.act_policy import ACTPolicyNet, chunk_l1_loss, make_act_policy
from bcp_jax.base.config import ModelConfig, OptimConfig
from bcp_jax.base.flow_policy import FlowPolicyNet, flow_matching_loss, make_flow_policy
from bcp_jax.base.protocol import PolicySpec

MIN_STD = 1e-3


def dataset_stats(obs: Mapping[str, np.ndarray], actions: np.ndarray) -> dict[str, np.ndarray]:
    """Mean/std used for normalisation (float32; std floored at ``MIN_STD``).

    ``obs["proprio"] (M, P)``, ``obs["objects"] (M, K, D_o)`` (only real objects count, per
    feature over all slots), ``actions (M, H, d_a)`` (per action dim over all steps).
    """
    def ms(x, axis, w=None):
        x = np.asarray(x, np.float64)
        if w is None:
            m, s = x.mean(axis), x.std(axis)
        else:
            w = np.asarray(w, np.float64)
            n = max(w.sum(), 1.0)
            m = (x * w[..., None]).sum(axis) / n
            s = np.sqrt((np.square(x - m) * w[..., None]).sum(axis) / n)
        return m.astype(np.float32), np.maximum(s, MIN_STD).astype(np.float32)

    pm, ps = ms(obs["proprio"], 0)
    om, os_ = ms(obs["objects"], (0, 1), obs["object_mask"])
    am, as_ = ms(actions, (0, 1))
    return {"proprio_mean": pm, "proprio_std": ps, "objects_mean": om, "objects_std": os_,
            "action_mean": am, "action_std": as_}


class BaseModel(NamedTuple):
    """A base-policy family bound to shapes.

    init(key) -> net params; policy_fn(params, obs, key) -> protocol dict, with
    ``params = {"net": net_params, "stats": dataset_stats}``;
    loss_fn(net_params, stats, batch, key) -> (loss, metrics).
    """

    net: Any
    init: Callable
    policy_fn: Callable
    loss_fn: Callable
    spec: PolicySpec


def make_base_model(cfg: ModelConfig, obs_shapes: Mapping[str, tuple[tuple[int, ...], str]],
                    tasks: tuple[str, ...] = (), action_dim: int = 5, settings: tuple[str, ...] = ()) -> BaseModel:
    """Build the flow or ACT base model for observations of ``obs_shapes`` (unbatched)."""
    num_objects = obs_shapes["objects"][0][0]
    kw = dict(horizon=cfg.horizon, action_dim=action_dim, width=cfg.width, heads=cfg.heads,
              encoder_layers=cfg.encoder_layers, decoder_layers=cfg.decoder_layers,
              num_object_types=cfg.num_object_types, num_tasks=cfg.num_tasks)
    spec = PolicySpec(horizon=cfg.horizon, action_dim=action_dim, velocity_dim=action_dim,
                      num_tokens=num_objects + 2, token_dim=cfg.width, obs_shapes=dict(obs_shapes),
                      tasks=tuple(tasks), kind=cfg.kind, settings=tuple(settings))
    dummy = {k: jnp.zeros((1,) + tuple(s), jnp.dtype(d)) for k, (s, d) in obs_shapes.items()}
    if cfg.kind == "flow":
        net = FlowPolicyNet(**kw)

        def init(key):
            x = jnp.zeros((1, cfg.horizon, action_dim), jnp.float32)
            return net.init(key, dummy, x, jnp.zeros((1,), jnp.float32))["params"]

        def loss_fn(net_params, stats, batch, key):
            return flow_matching_loss(net, net_params, stats, batch, key, cfg.time_schedule)

        return BaseModel(net, init, make_flow_policy(net, cfg.num_denoise_steps), loss_fn, spec)
    if cfg.kind == "act":
        net = ACTPolicyNet(**kw)

        def init(key):
            return net.init(key, dummy)["params"]

        def loss_fn(net_params, stats, batch, key):
            return chunk_l1_loss(net, net_params, stats, batch, key)

        return BaseModel(net, init, make_act_policy(net), loss_fn, spec)
    raise ValueError(f"model.kind = {cfg.kind!r} is not allowed; expected 'flow' or 'act'")


def make_optimizer(cfg: OptimConfig) -> optax.GradientTransformation:
    if cfg.lr_schedule == "cosine":
        lr = optax.warmup_cosine_decay_schedule(0.0, cfg.lr, max(cfg.warmup_steps, 1), cfg.steps, cfg.lr * 0.05)
    else:
        lr = optax.join_schedules([optax.linear_schedule(0.0, cfg.lr, max(cfg.warmup_steps, 1)),
                                   optax.constant_schedule(cfg.lr)], [max(cfg.warmup_steps, 1)])
    return optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adamw(lr, weight_decay=cfg.weight_decay))


@flax.struct.dataclass
class TrainState:
    """Everything the BC loop carries: net params, optimiser state, step count, PRNG key."""

    net_params: Any
    opt_state: Any
    step: jax.Array
    key: jax.Array


def init_train_state(model: BaseModel, optimizer: optax.GradientTransformation, key: jax.Array) -> TrainState:
    k_init, k_loop = jax.random.split(key)
    params = model.init(k_init)
    return TrainState(params, optimizer.init(params), jnp.zeros((), jnp.int32), k_loop)


def sample_batch_indices(key: jax.Array, num: int, batch_size: int,
                         strata: tuple[tuple[int, int, int], ...] | None = None) -> jax.Array:
    """``(batch_size,)`` int32 indices into ``num`` pairs, drawn with replacement.

    Without ``strata`` uniformly over all pairs; with ``strata = ((start, count, per_batch), ...)``
    the first ``per_batch`` indices uniformly from ``[start, start + count)`` of the first stratum,
    and so on (the ``per_batch`` sum to ``batch_size``).
    """
    if strata is None:
        return jax.random.randint(key, (batch_size,), 0, num)
    keys = jax.random.split(key, len(strata))
    return jnp.concatenate([start + jax.random.randint(k, (n,), 0, count) for k, (start, count, n) in zip(keys, strata)])


def make_train_chunk(model: BaseModel, optimizer: optax.GradientTransformation, batch_size: int, steps: int,
                     strata: tuple[tuple[int, int, int], ...] | None = None):
    """Jitted ``train_chunk(state, data, stats) -> (state, metrics)``: ``steps`` optimiser steps.

    ``data = {"obs": {...(M, ...)}, "actions": (M, H, d_a)}`` device arrays (the whole demo set);
    minibatches of ``batch_size`` are drawn with replacement on device: uniformly over all pairs, or
    with ``strata = ((start, count, per_batch), ...)`` (static; one per demo setting, the
    ``per_batch`` summing to ``batch_size``) ``per_batch`` pairs uniformly from
    ``data[start:start + count]`` of each stratum, so every batch mixes the settings in a fixed
    proportion. ``metrics`` are means over the chunk: ``loss``, ``grad_norm`` and the loss's own terms.
    """
    if strata is not None and sum(n for _, _, n in strata) != batch_size:
        raise ValueError(f"strata {strata} draw {sum(n for _, _, n in strata)} pairs per batch, not batch_size={batch_size}")

    def train_step(state: TrainState, _, data, stats):
        key, k_idx, k_loss = jax.random.split(state.key, 3)
        idx = sample_batch_indices(k_idx, data["actions"].shape[0], batch_size, strata)
        batch = jax.tree.map(lambda x: x[idx], data)
        (loss, aux), grads = jax.value_and_grad(model.loss_fn, has_aux=True)(state.net_params, stats, batch, k_loss)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.net_params)
        params = optax.apply_updates(state.net_params, updates)
        metrics = {"loss": loss, "grad_norm": optax.tree.norm(grads), **aux}
        return TrainState(params, opt_state, state.step + 1, key), metrics

    @jax.jit
    def train_chunk(state: TrainState, data, stats):
        state, metrics = jax.lax.scan(lambda s, x: train_step(s, x, data, stats), state, None, length=steps)
        return state, jax.tree.map(jnp.mean, metrics)

    return train_chunk


def make_eval_loss(model: BaseModel, batch_size: int = 256):
    """Jitted ``eval_loss(net_params, stats, data, key) -> loss`` on the first ``batch_size`` pairs."""

    @jax.jit
    def eval_loss(net_params, stats, data, key):
        batch = jax.tree.map(lambda x: x[:batch_size], data)
        return model.loss_fn(net_params, stats, batch, key)[0]

    return eval_loss


def policy_params(state_or_net_params, stats) -> dict:
    """``{"net": ..., "stats": ...}``: what ``policy_fn`` takes."""
    net = state_or_net_params.net_params if isinstance(state_or_net_params, TrainState) else state_or_net_params
    return {"net": net, "stats": {k: jnp.asarray(v) for k, v in stats.items()}}
