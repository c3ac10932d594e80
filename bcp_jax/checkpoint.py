"""BCP run directories: orbax checkpoints of the head's TrainState, a JSON manifest, one-file archives.

    <out_dir>/bcp_manifest.json   config, candidates, task, base policy, versions (atomic write)
    <out_dir>/checkpoints/<step>/ orbax (each step written to a temporary name, then renamed)
    <out_dir>/metrics.jsonl       one line of metrics per training step
    <out_dir>/training.png        curves
    PATH.tar.gz                   `write_archive`: all of the above with the latest checkpoint only

A run killed at any moment leaves the last finished checkpoint loadable; `restore_latest` falls
back to the newest *readable* one when the latest is damaged and says which it skipped and why.
`load_head(run_dir)` restores a trained head for evaluation (no optimizer needed).
"""

from __future__ import annotations

import json
import os
import shutil
import tarfile
import tempfile
import time
import zlib
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp

from bcp_jax.io import atomic_write_json
from bcp_jax.base.trainer import checkpoint_manager
from bcp_jax.config import BCPConfig, from_dict, to_dict

MANIFEST = "bcp_manifest.json"
METRICS = "metrics.jsonl"
FORMAT_VERSION = 2  # 2: TrainState.nonfinite_streak, inject_hyperparams optimizer state


class RunError(RuntimeError):
    """A run directory, checkpoint or archive that cannot be used; the message names the file."""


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


def _to_tree(state) -> dict:
    return {
        "params": state.params,
        "opt_state": state.opt_state,
        "step": state.step,
        "key_data": jax.random.key_data(state.key),
        "nonfinite_streak": state.nonfinite_streak,
    }


def save_state(checkpoints: ocp.CheckpointManager, state) -> None:
    """Saves `state` under its step (asynchronously; call `checkpoints.wait_until_finished()`)."""
    checkpoints.save(int(state.step), args=ocp.args.StandardSave(_to_tree(state)))


def _restore_step(checkpoints: ocp.CheckpointManager, step: int, like):
    abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, _to_tree(like))
    tree = checkpoints.restore(step, args=ocp.args.StandardRestore(abstract))
    state = like.replace(
        params=tree["params"],
        opt_state=tree["opt_state"],
        step=jnp.asarray(tree["step"], jnp.int32),
        key=jax.random.wrap_key_data(jnp.asarray(tree["key_data"], jnp.uint32)),
        nonfinite_streak=jnp.asarray(tree["nonfinite_streak"], jnp.int32),
    )
    bad = [x for x in jax.tree_util.tree_leaves(state.params) if not bool(jnp.all(jnp.isfinite(x)))]
    if bad or int(state.step) != step:
        raise RunError(f"checkpoint {step} holds non-finite parameters or step {int(state.step)}")
    return state


def _first_line(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0] if text else ''}"[:300]


def restore_latest(checkpoints: ocp.CheckpointManager, like, log=print, step: int | None = None):
    """The newest readable checkpoint restored into the structure of `like`, or None if there is
    none. A damaged one is skipped with a one-line note (`log`) naming its step and the error.
    With `step`, only checkpoints at or before it are tried."""
    steps = sorted(checkpoints.all_steps(), reverse=True)
    if step is not None:
        steps = [s for s in steps if s <= step]
    for candidate in steps:
        try:
            return _restore_step(checkpoints, candidate, like)
        except Exception as error:  # orbax/tensorstore raise many types; the note says which
            moved = _set_aside(checkpoints, candidate)
            log(f"skipping damaged checkpoint {checkpoints.directory}/{candidate}: {_first_line(error)} "
                f"(moved to {moved})")
    if steps:
        raise RunError(f"no readable checkpoint in {checkpoints.directory} (tried steps {steps})")
    return None


def _set_aside(checkpoints: ocp.CheckpointManager, step: int) -> str:
    """Moves a damaged checkpoint out of the manager's directory (so the step can be written again)
    into `<out_dir>/damaged_checkpoints/`, kept for inspection."""
    source = os.path.join(str(checkpoints.directory), str(step))
    target_dir = os.path.join(os.path.dirname(str(checkpoints.directory)), "damaged_checkpoints")
    os.makedirs(target_dir, exist_ok=True)
    target = os.path.join(target_dir, f"{step}-{int(time.time())}")
    shutil.move(source, target)
    checkpoints.reload()
    return target


def check_manifest_matches(manifest: dict, config: BCPConfig, out_dir: str) -> None:
    """Refuses to resume a run whose shapes or method differ from `config` (names both)."""
    for name, found, wanted in (
        ("format_version", manifest.get("format_version"), FORMAT_VERSION),
        ("task", manifest.get("task"), config.task),
        ("candidates", manifest.get("candidates"), list(config.horizons.candidates)),
        ("prediction_horizon", manifest.get("prediction_horizon"), config.horizons.prediction_horizon),
        ("head_kind", manifest.get("head_kind"), config.head.kind),
        ("head", manifest.get("config", {}).get("head"), to_dict(config.head)),
    ):
        if found != wanted:
            raise RunError(
                f"{out_dir} holds a BCP run with {name}={found!r}, but this config has {name}={wanted!r}; "
                "use another out_dir or the run's own config"
            )


def load_run_config(out_dir: str) -> BCPConfig:
    """The config a run was trained with."""
    return from_dict(BCPConfig, read_manifest(out_dir)["config"])


# ----------------------------------------------------------------------------- the trained head


class LoadedHead(NamedTuple):
    """A trained head for evaluation: `head.apply(params, tokens, actions, velocity)`."""

    head: Any
    params: Any
    config: BCPConfig
    base_spec: dict | None
    step: int
    manifest: dict


def _restore_here() -> ocp.args.StandardRestore:
    """Restore arguments that put every array on this process's first device. Without a target
    tree orbax restores onto the shardings saved in the checkpoint, and a run trained on a GPU
    then fails on a CPU ("Topology mismatch"): evaluating a GPU run on a laptop is a normal use."""
    here = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    try:
        return ocp.args.StandardRestore(fallback_sharding=here)
    except TypeError:  # an orbax without `fallback_sharding`: the saved shardings it is
        return ocp.args.StandardRestore()


def load_head(run_dir: str, log=print) -> LoadedHead:
    """Restores the head parameters of a `train.py` run (its newest readable checkpoint) with the
    run's config and base-policy spec; no optimizer state is built."""
    from bcp_jax.trainer import make_head

    manifest = read_manifest(run_dir)
    config = from_dict(BCPConfig, manifest["config"])
    checkpoints = manager(run_dir)
    steps = sorted(checkpoints.all_steps(), reverse=True)
    if not steps:
        raise RunError(f"{run_dir}/checkpoints holds no checkpoint")
    for step in steps:
        try:
            tree = checkpoints.restore(step, args=_restore_here())  # the saved structure
            params = tree["params"]
            break
        except Exception as error:
            log(f"skipping damaged checkpoint {run_dir}/checkpoints/{step}: {_first_line(error)}")
    else:
        raise RunError(f"no readable checkpoint in {run_dir}/checkpoints (tried steps {steps})")
    head = make_head(config.head, len(config.horizons.candidates))
    return LoadedHead(head, jax.tree_util.tree_map(jnp.asarray, params), config, manifest.get("base_spec"),
                      step, manifest)


# ----------------------------------------------------------------------------- one-file archives


def write_archive(out_dir: str, path: str, step: int) -> None:
    """Writes the run (manifest, metrics, plots and checkpoint `step`) as one tar.gz, atomically."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-" + os.path.basename(path))
    os.close(fd)
    try:
        with tarfile.open(tmp, "w:gz") as tar:
            for name in sorted(os.listdir(out_dir)):
                full = os.path.join(out_dir, name)
                if os.path.isfile(full) and not name.startswith(".tmp"):
                    tar.add(full, arcname=name)
            tar.add(os.path.join(out_dir, "checkpoints", str(step)), arcname=f"checkpoints/{step}")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def extract_archive(path: str, out_dir: str) -> None:
    """Unpacks a `write_archive` file into `out_dir` (which must hold no run yet)."""
    if not os.path.isfile(path):
        raise RunError(f"{path}: run archive not found")
    if os.path.exists(os.path.join(out_dir, MANIFEST)):
        raise RunError(f"{out_dir} already holds a run: resume it there, or --resume-from into a new out_dir")
    # stage beside out_dir (same filesystem, so the moves below are renames); on a fresh machine
    # its parent (e.g. runs/) may not exist yet
    parent = os.path.dirname(os.path.abspath(out_dir))
    os.makedirs(parent, exist_ok=True)
    staging = tempfile.mkdtemp(dir=parent, prefix=".extract-")
    try:
        with tarfile.open(path, "r:gz") as tar:
            tar.extractall(staging, filter="data")
        if not os.path.isfile(os.path.join(staging, MANIFEST)):
            raise RunError(f"{path}: not a BCP run archive ({MANIFEST} missing)")
        os.makedirs(out_dir, exist_ok=True)
        for name in os.listdir(staging):
            shutil.move(os.path.join(staging, name), os.path.join(out_dir, name))
    except (tarfile.TarError, EOFError, zlib.error, OSError) as error:
        raise RunError(f"{path}: damaged run archive ({_first_line(error)})") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
