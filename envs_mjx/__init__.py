"""MJX manipulation suite for bcp-jax: a gantry arm with a parallel gripper, six tasks.

    env = envs_mjx.make("hang_ring", setting="clean")     # or "randomized", plus overrides
    state = jax.jit(env.reset)(key); state = jax.jit(env.step)(state, action)

See docs/ENVS.md for the tasks, the observation layout and the noise model.
"""

from __future__ import annotations

import dataclasses
import functools

import jax

from envs_mjx.env import CLEAN, RANDOMIZED, Env, EnvConfig, State
from envs_mjx.gantry import ACTION_DIM, MAX_OBJECTS, OBJECT_DIM, OBJECT_TYPES, PROPRIO_DIM, GantryEnv
from envs_mjx.tasks import TASKS

SETTINGS = {"clean": CLEAN, "randomized": RANDOMIZED}
MAX_EPISODE_LENGTH = 600


@functools.cache
def obs_spec() -> dict[str, jax.ShapeDtypeStruct]:
    """The observation layout, the same for every task: `jax.eval_shape` of a reset.

    Also `envs_mjx.OBS_SPEC` (computed on first access: it builds one MJX model, about a second).
    """
    env = make(list_tasks()[0])
    order = []  # eval_shape hands dicts back with sorted keys; keep the observation's own order

    def reset_obs(key):
        obs = env.reset(key).obs
        order.extend(obs)
        return obs

    spec = jax.eval_shape(reset_obs, jax.random.PRNGKey(0))
    return {k: spec[k] for k in order}


def __getattr__(name: str):
    if name == "OBS_SPEC":
        return obs_spec()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def list_tasks() -> tuple[str, ...]:
    """Task names; a task's `task_id` is its index here."""
    return tuple(TASKS)


def default_config(name: str, setting: str = "clean") -> EnvConfig:
    """The config `make(name, setting)` uses before overrides."""
    _check(name, setting)
    return dataclasses.replace(SETTINGS[setting], episode_length=TASKS[name].default_episode_length)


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
    "Env",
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
    "obs_spec",
]
