"""MJX manipulation suite for bcp-jax: a gantry arm with a parallel gripper, six tasks.

    env = envs_mjx.make("hang_ring", setting="clean")     # or "randomized", plus overrides
    state = jax.jit(env.reset)(key); state = jax.jit(env.step)(state, action)

See docs/ENVS.md for the tasks, the observation layout and the noise model.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from envs_mjx.core import (
    ACTION_DIM,
    CLEAN,
    MAX_OBJECTS,
    OBJECT_DIM,
    OBJECT_TYPES,
    PROPRIO_DIM,
    RANDOMIZED,
    EnvConfig,
    GantryEnv,
    State,
)
from envs_mjx.tasks import EPISODE_LENGTH, TASKS

SETTINGS = {"clean": CLEAN, "randomized": RANDOMIZED}
MAX_EPISODE_LENGTH = 600

OBS_SPEC = {
    "proprio": jax.ShapeDtypeStruct((PROPRIO_DIM,), jnp.float32),
    "objects": jax.ShapeDtypeStruct((MAX_OBJECTS, OBJECT_DIM), jnp.float32),
    "object_type": jax.ShapeDtypeStruct((MAX_OBJECTS,), jnp.int32),
    "object_mask": jax.ShapeDtypeStruct((MAX_OBJECTS,), jnp.bool_),
    "task_id": jax.ShapeDtypeStruct((), jnp.int32),
}


def list_tasks() -> tuple[str, ...]:
    """Task names; a task's `task_id` is its index here."""
    return tuple(TASKS)


def default_config(name: str, setting: str = "clean") -> EnvConfig:
    """The config `make(name, setting)` uses before overrides."""
    _check(name, setting)
    return dataclasses.replace(SETTINGS[setting], episode_length=EPISODE_LENGTH[name])


def _check(name: str, setting: str) -> None:
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; allowed: {', '.join(TASKS)}")
    if setting not in SETTINGS:
        raise ValueError(f"unknown setting {setting!r}; allowed: {', '.join(SETTINGS)}")


def make(name: str, setting: str = "clean", **overrides) -> GantryEnv:
    """Builds task `name` in `setting` ("clean" = training distribution, or "randomized").

    `overrides` replace `EnvConfig` fields by name (e.g. `occlusion_pos_sigma=0.0`).
    """
    cfg = default_config(name, setting)
    fields = {f.name for f in dataclasses.fields(EnvConfig)}
    bad = sorted(set(overrides) - fields)
    if bad:
        raise ValueError(f"unknown override(s) {bad} for task {name!r}; allowed: {', '.join(sorted(fields))}")
    cfg = dataclasses.replace(cfg, **overrides)
    if not 1 <= cfg.episode_length <= MAX_EPISODE_LENGTH:
        raise ValueError(f"episode_length={cfg.episode_length} out of range; allowed: 1..{MAX_EPISODE_LENGTH}")
    if cfg.n_substeps < 1 or cfg.ctrl_dt <= 0:
        raise ValueError(f"need n_substeps >= 1 and ctrl_dt > 0, got {cfg.n_substeps}, {cfg.ctrl_dt}")
    return TASKS[name](cfg, task_id=list_tasks().index(name))


__all__ = [
    "ACTION_DIM",
    "EnvConfig",
    "GantryEnv",
    "MAX_EPISODE_LENGTH",
    "OBJECT_TYPES",
    "OBS_SPEC",
    "SETTINGS",
    "State",
    "default_config",
    "list_tasks",
    "make",
]
