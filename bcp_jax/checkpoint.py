"""BCP run directories: orbax checkpoints of the head's TrainState plus a JSON manifest.

    <out_dir>/bcp_manifest.json   config, candidates, task, base policy, versions (atomic write)
    <out_dir>/checkpoints/<step>/ orbax (each step written to a temporary name, then renamed)
    <out_dir>/metrics.jsonl       one line of metrics per training step

A run killed at any moment leaves the last finished checkpoint loadable, and `train.py bcp`
resumes from it. `load_head` refuses a run whose manifest does not match what the caller expects.
"""

from __future__ import annotations

import json
import os
from typing import Any

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp

from bcp_jax.base.demos import atomic_write_json
from bcp_jax.base.trainer import checkpoint_manager
from bcp_jax.config import BCPConfig, from_dict, to_dict
from bcp_jax.trainer import TrainState

MANIFEST = "bcp_manifest.json"
FORMAT_VERSION = 1


def write_manifest(out_dir: str, config: BCPConfig, base_manifest: dict | None = None, **extra: Any) -> dict:
    """Writes the run manifest (atomically) and returns it."""
    manifest = {
        "format_version": FORMAT_VERSION,
        "config": to_dict(config),
        "task": config.task,
        "candidates": list(config.horizons.candidates),
        "prediction_horizon": config.horizons.prediction_horizon,
        "head_kind": config.head.kind,
        "base_policy": config.base_policy,
        "base_spec": (base_manifest or {}).get("spec"),
        "versions": {"jax": jax.__version__},
        **extra,
    }
    atomic_write_json(os.path.join(out_dir, MANIFEST), manifest)
    return manifest


def read_manifest(out_dir: str) -> dict:
    path = os.path.join(out_dir, MANIFEST)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{out_dir} is not a BCP run: {MANIFEST} is missing")
    with open(path) as f:
        return json.load(f)


def manager(out_dir: str, max_to_keep: int = 3) -> ocp.CheckpointManager:
    return checkpoint_manager(os.path.join(out_dir, "checkpoints"), max_to_keep)


def _to_tree(state: TrainState) -> dict:
    return {
        "params": state.params,
        "opt_state": state.opt_state,
        "step": state.step,
        "key_data": jax.random.key_data(state.key),
    }


def save_state(checkpoints: ocp.CheckpointManager, state: TrainState) -> None:
    """Saves `state` under its step (asynchronously; call `checkpoints.wait_until_finished()`)."""
    checkpoints.save(int(state.step), args=ocp.args.StandardSave(_to_tree(state)))


def restore_latest(checkpoints: ocp.CheckpointManager, like: TrainState) -> TrainState | None:
    """The latest checkpoint restored into the structure of `like`, or None if there is none."""
    step = checkpoints.latest_step()
    if step is None:
        return None
    abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, _to_tree(like))
    tree = checkpoints.restore(step, args=ocp.args.StandardRestore(abstract))
    return TrainState(
        params=tree["params"],
        opt_state=tree["opt_state"],
        step=jnp.asarray(tree["step"], jnp.int32),
        key=jax.random.wrap_key_data(jnp.asarray(tree["key_data"], jnp.uint32)),
    )


def check_manifest_matches(manifest: dict, config: BCPConfig, out_dir: str) -> None:
    """Refuses to resume a run whose shapes or method differ from `config` (names both)."""
    for name, found, wanted in (
        ("task", manifest.get("task"), config.task),
        ("candidates", manifest.get("candidates"), list(config.horizons.candidates)),
        ("prediction_horizon", manifest.get("prediction_horizon"), config.horizons.prediction_horizon),
        ("head_kind", manifest.get("head_kind"), config.head.kind),
        ("head", manifest.get("config", {}).get("head"), to_dict(config.head)),
    ):
        if found != wanted:
            raise ValueError(
                f"{out_dir} holds a BCP run with {name}={found!r}, but this config has {name}={wanted!r}; "
                "use another out_dir or the run's own config"
            )


def load_run_config(out_dir: str) -> BCPConfig:
    """The config a run was trained with."""
    return from_dict(BCPConfig, read_manifest(out_dir)["config"])
