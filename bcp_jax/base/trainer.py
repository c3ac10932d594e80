"""Base-policy BC training run: demos -> stats -> jitted train chunks -> orbax checkpoints -> export.

``train_base(cfg, demos, progress_fn)`` is the whole run; it resumes from the latest orbax
checkpoint in ``<out_dir>/checkpoints`` (orbax writes each step to a temporary directory and
renames it, so a run killed at any moment leaves the last good checkpoint loadable). Progress
leaves only through ``progress_fn(step, metrics)``; the CLI (train.py) draws the tqdm bar and the
loss-curve plot.
"""
from __future__ import annotations

import json
import os
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from bcp_jax.base import bc
from bcp_jax.base.config import BaseTrainConfig, setting_batch_counts
from bcp_jax.base.demos import DemoSet
from bcp_jax.io import atomic_write_json
from bcp_jax.base.export import export_policy
from bcp_jax.base.protocol import PolicySpec


class TrainResult(NamedTuple):
    model: bc.BaseModel
    params: dict          # {"net", "stats"}: what model.policy_fn takes
    history: list[dict]   # one entry per chunk: {"step", "loss", ...}
    spec: PolicySpec


def _to_ckpt(state: bc.TrainState, stats) -> dict:
    return {"net_params": state.net_params, "opt_state": state.opt_state, "step": state.step,
            "key_data": jax.random.key_data(state.key), "stats": {k: jnp.asarray(v) for k, v in stats.items()}}


def _from_ckpt(tree: dict) -> bc.TrainState:
    return bc.TrainState(tree["net_params"], tree["opt_state"], jnp.asarray(tree["step"], jnp.int32),
                         jax.random.wrap_key_data(jnp.asarray(tree["key_data"], jnp.uint32)))


def checkpoint_manager(directory: str, max_to_keep: int) -> ocp.CheckpointManager:
    return ocp.CheckpointManager(os.path.abspath(directory),
                                 options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True))


def demo_arrays(demos: DemoSet) -> dict:
    return {"obs": {k: jnp.asarray(v) for k, v in demos.obs.items()}, "actions": jnp.asarray(demos.actions)}


def check_demo_ids(cfg: BaseTrainConfig, demos: DemoSet) -> None:
    mt, mo = int(demos.obs["task_id"].max()), int(demos.obs["object_type"].max())
    if mt >= cfg.model.num_tasks:
        raise ValueError(f"demos have task_id up to {mt}; model.num_tasks = {cfg.model.num_tasks} must exceed it")
    if mo >= cfg.model.num_object_types:
        raise ValueError(f"demos have object_type up to {mo}; model.num_object_types = "
                         f"{cfg.model.num_object_types} must exceed it")


_COMPILED: dict = {}


def batch_strata(cfg: BaseTrainConfig, demos: DemoSet) -> tuple[tuple[int, int, int], ...] | None:
    """``(start, count, per_batch)`` per demo setting for ``bc.make_train_chunk`` (None: one setting).

    The shares are ``cfg.demos.weights()`` when ``demos`` is a mix of those settings.
    """
    if demos.setting is None:
        return None
    if demos.settings != tuple(cfg.demos.settings):
        raise ValueError(f"demos hold settings {list(demos.settings)}, config demos.settings = {list(cfg.demos.settings)}")
    ranges = demos.setting_ranges()
    for s, (_, count) in zip(demos.settings, ranges):
        if count == 0:
            raise ValueError(f"demos of setting {s!r} are empty (the expert succeeded in no episode?)")
    counts = setting_batch_counts(cfg.optim.batch_size, cfg.demos.weights())
    return tuple((start, count, n) for (start, count), n in zip(ranges, counts))


def _model_and_step(cfg: BaseTrainConfig, obs_shapes, tasks, action_dim, strata=None, settings=()):
    """Model, optimiser and jitted train chunk, shared by runs with the same shapes and configs."""
    cache_key = (cfg.model, cfg.optim, cfg.log_every, tuple(sorted(obs_shapes.items())), tasks, action_dim,
                 strata, settings)
    if cache_key not in _COMPILED:
        model = bc.make_base_model(cfg.model, obs_shapes, tasks, action_dim=action_dim, settings=settings)
        optimizer = bc.make_optimizer(cfg.optim)
        _COMPILED[cache_key] = (model, optimizer,
                                bc.make_train_chunk(model, optimizer, cfg.optim.batch_size, cfg.log_every, strata))
    return _COMPILED[cache_key]


def train_base(cfg: BaseTrainConfig, demos: DemoSet,
               progress_fn: Callable[[int, dict], None] | None = None, deadline: float | None = None) -> TrainResult:
    """Train ``cfg.model.kind`` on ``demos``; checkpoint every ``cfg.checkpoint_every`` steps.

    ``deadline`` (a ``time.time()`` value): stop after the first chunk that ends past it, with a
    checkpoint, so a rerun resumes; the result then has fewer than ``cfg.optim.steps`` steps.
    """
    check_demo_ids(cfg, demos)
    obs_shapes = {k: (tuple(v.shape[1:]), v.dtype.name) for k, v in demos.obs.items()}
    tasks = tuple(demos.manifest["loaded_tasks"])
    model, optimizer, train_chunk = _model_and_step(cfg, obs_shapes, tasks, int(demos.actions.shape[-1]),
                                                    batch_strata(cfg, demos), demos.settings)
    stats = bc.dataset_stats(demos.obs, demos.actions)
    data = demo_arrays(demos)

    out_dir = cfg.resolved_out_dir()
    os.makedirs(out_dir, exist_ok=True)
    history_path = os.path.join(out_dir, "history.json")
    mngr = checkpoint_manager(os.path.join(out_dir, "checkpoints"), cfg.max_to_keep)
    state = bc.init_train_state(model, optimizer, jax.random.key(cfg.seed))
    history: list[dict] = []
    latest = mngr.latest_step()
    if latest is not None:
        tree = mngr.restore(latest, args=ocp.args.StandardRestore(_to_ckpt(state, stats)))
        state = _from_ckpt(tree)
        if os.path.isfile(history_path):
            with open(history_path) as f:
                history = [h for h in json.load(f) if h["step"] <= latest]

    chunk = cfg.log_every
    step = int(state.step)
    while step < cfg.optim.steps:
        state, metrics = train_chunk(state, data, stats)
        step = int(state.step)
        entry = {"step": step, **{k: float(v) for k, v in metrics.items()}}
        if not np.isfinite(entry["loss"]):
            raise FloatingPointError(f"non-finite BC loss at step {step}: {entry}")
        history.append(entry)
        if progress_fn:
            progress_fn(step, entry)
        out_of_time = deadline is not None and time.time() > deadline
        if step % cfg.checkpoint_every < chunk or step >= cfg.optim.steps or out_of_time:
            mngr.save(step, args=ocp.args.StandardSave(_to_ckpt(state, stats)))
            mngr.wait_until_finished()
            atomic_write_json(history_path, history)
        if out_of_time:
            break
    mngr.close()
    return TrainResult(model, bc.policy_params(state, stats), history, model.spec)


def export_trained(cfg: BaseTrainConfig, result: TrainResult, demos: DemoSet, directory: str | None = None) -> dict:
    """Export a trained base with its training summary in the manifest."""
    from bcp_jax.config import to_dict

    directory = directory or cfg.resolved_export_dir()
    def summary(manifest):
        return {t: {k: e[k] for k in ("num_pairs", "num_episodes", "expert_success_rate", "sha256")}
                for t, e in manifest["tasks"].items() if t in demos.manifest["loaded_tasks"]}

    settings = list(demos.settings)
    if "by_setting" in demos.manifest:  # a mix of settings (load_demo_mix)
        demo_summary = {s: summary(m) for s, m in demos.manifest["by_setting"].items()}
        mix = {"settings": settings, "setting_weights": demos.manifest["setting_weights"],
               "pairs_per_batch": dict(zip(settings, setting_batch_counts(cfg.optim.batch_size, cfg.demos.weights()))),
               "pairs": demos.pairs_per_setting()}
    else:
        demo_summary = {settings[0]: summary(demos.manifest)}
        mix = {"settings": settings, "setting_weights": [1.0]}
    extra = {
        "stats": {k: np.asarray(v).tolist() for k, v in result.params["stats"].items()},
        "train": {"config": to_dict(cfg), "final_loss": result.history[-1]["loss"] if result.history else None,
                  "steps": result.history[-1]["step"] if result.history else 0,
                  "demo_mix": mix, "demos": demo_summary},
    }
    return export_policy(result.model.policy_fn, result.params, result.spec, directory, extra=extra)
