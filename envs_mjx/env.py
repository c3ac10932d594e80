"""The env API at a glance: `State`, `EnvConfig` with its two settings, and the abstract `Env`.

Follows MuJoCo Playground (`mujoco_playground/_src/mjx_env.py`): a flax-struct `State` (data, obs,
reward, done, metrics, info) and pure `reset(key)` / `step(state, action)`, unbatched (callers
`jax.vmap`). The gantry arm that implements it is `envs_mjx/gantry.py`, the tasks
`envs_mjx/tasks.py`, the scripted expert `envs_mjx/expert.py`.
"""

from __future__ import annotations

import abc
import dataclasses

import jax
from flax import struct
from mujoco import mjx


@struct.dataclass
class State:
    """Playground-style env state. `info` holds the rng, the step counter and per-env fields."""

    data: mjx.Data
    obs: dict
    reward: jax.Array
    done: jax.Array
    metrics: dict
    info: dict


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Every knob of a task. `make(name, setting, **overrides)` replaces fields by name.

    Noise model (per object token, per observation; d = |tcp - object centre| in metres):
      sigma_pos = obs_pos_sigma0 + obs_pos_slope * d  (+ occlusion_pos_sigma if d < r_occ)
      sigma_yaw = obs_yaw_sigma0 + obs_yaw_slope * d  (+ occlusion_yaw_sigma if d < r_occ)
    with r_occ = occlusion_radius + the object's `ObjectSpec.occlusion_extra` (hang_ring only).
    applied to x, y (z gets `obs_z_scale` times sigma_pos) and to the yaw before sin/cos.
    """

    episode_length: int = 250  # `make` sets the task's `default_episode_length`
    ctrl_dt: float = 0.02
    n_substeps: int = 4
    # observation noise
    obs_pos_sigma0: float = 0.002
    obs_pos_slope: float = 0.08
    obs_z_scale: float = 0.5
    obs_yaw_sigma0: float = 0.02
    obs_yaw_slope: float = 0.5
    occlusion_radius: float = 0.04
    occlusion_pos_sigma: float = 0.03
    occlusion_yaw_sigma: float = 0.3
    # actuation noise: per step N(0, action_noise) on x, y, z targets plus a per-episode bias
    action_noise: float = 0.001
    action_bias: float = 0.0
    # instance sampling: pick object x in [x_near, x_far] (mirrored at random), |y| <= y_range
    x_near: float = 0.06
    x_far: float = 0.16
    y_range: float = 0.10
    yaw_range: float = 0.4
    home_jitter: float = 0.0
    # physical randomisation
    mass_scale: tuple = (1.0, 1.0)
    friction_scale: tuple = (1.0, 1.0)
    distractors: bool = False
    # mid-episode disturbance: with probability disturb_prob per episode the main object is knocked
    # at a step in [disturb_start, disturb_end): moved by a distance in disturb_shift (m) in a random
    # horizontal direction and left at rest. (A velocity kick would tip the 8 cm peg over and set
    # the ball rolling 7-49 cm: those tasks would become impossible, not harder.)
    disturb_prob: float = 0.0
    disturb_shift: tuple = (0.005, 0.025)
    disturb_start: int = 10
    disturb_end: int = 40


CLEAN = EnvConfig()  # the training distribution
RANDOMIZED = dataclasses.replace(
    CLEAN,
    obs_pos_sigma0=0.003,
    obs_pos_slope=0.12,
    occlusion_pos_sigma=0.04,
    action_noise=0.002,
    action_bias=0.003,
    x_near=0.04,
    x_far=0.22,
    y_range=0.16,
    yaw_range=0.78,
    home_jitter=0.02,
    mass_scale=(0.6, 1.6),
    friction_scale=(0.7, 1.3),
    distractors=True,
    disturb_prob=0.5,
)


class Env(abc.ABC):
    """What every task implements (Playground's `MjxEnv`): pure, jit- and vmap-able, unbatched."""

    config: EnvConfig

    @abc.abstractmethod
    def reset(self, key: jax.Array) -> State:
        """A new episode from `key`."""

    @abc.abstractmethod
    def step(self, state: State, action: jax.Array) -> State:
        """One control step (`ctrl_dt`); after `done` the state is returned unchanged."""

    @property
    @abc.abstractmethod
    def action_size(self) -> int:
        """Length of the action vector."""

    @property
    def observation_size(self) -> dict[str, tuple[int, ...]]:
        """Shape of every observation entry, from `jax.eval_shape` of `reset` (nothing runs)."""
        obs = jax.eval_shape(self.reset, jax.random.PRNGKey(0)).obs
        return {k: v.shape for k, v in obs.items()}

    @property
    def episode_length(self) -> int:
        """Control steps before `done` (unless the task succeeds first)."""
        return self.config.episode_length
