"""The scripted expert: min-jerk plans through per-task keyframes at fixed times.

A task lists 9 keyframes (x, y, z, yaw, finger) at its constant `kf_times` (`_keyframes` in
`envs_mjx/tasks.py`, positions read from the observed object poses); `plan_keyframes` turns them
into a chunk of absolute targets. The env's `expert_chunk`, `expert_chunk_from_state` and
`expert_action` methods call the functions here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

if TYPE_CHECKING:
    from envs_mjx.env import State
    from envs_mjx.gantry import GantryEnv

HOLD_STEPS = 10  # after the last keyframe the command settles on it over this many steps
LAST_ACTION = slice(6, 11)  # the last applied command inside `obs["proprio"]`


def min_jerk(s: jax.Array) -> jax.Array:
    """Min-jerk profile 10 s^3 - 15 s^4 + 6 s^5 on s in [0, 1]."""
    s = jnp.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def plan_keyframes(
    step: jax.Array, times: np.ndarray, keyframes: jax.Array, last_action: jax.Array, horizon: int
) -> jax.Array:
    """Time-parametrised min-jerk plan through keyframes, continued from the last command.

    Segment k runs from `times[k]` to `times[k+1]` and ends at `keyframes[k+1]`. The segment
    that contains `step` is finished from the last command `L` with the rest of the min-jerk
    profile, `L + (kf - L) * (m(s) - m(s0)) / (1 - m(s0))`, so replanning every step with the same
    keyframes reproduces the min-jerk path exactly, and a replan with new keyframes bends the path
    from where the command is (no jump). Later segments interpolate keyframe to keyframe. After
    the last keyframe the command settles on it over `HOLD_STEPS`.

    Args:
      step: () int, the episode step of the first planned action.
      times: (n,) static increasing ints, keyframe times in control steps (the same for every
        instance of a task, so critical moments fall at the same step).
      keyframes: (n, 5) targets (x, y, z, yaw, finger) reached at those times.
      last_action: (5,) the command applied at `step - 1`.
      horizon: static number of actions.
    Returns:
      (horizon, 5) absolute targets for steps step .. step + horizon - 1.
    """
    n = len(times)
    times_ext = jnp.asarray(list(times) + [10**6], jnp.int32)
    kfs = jnp.concatenate([keyframes, keyframes[-1:]], 0)  # a hold segment after the last keyframe
    k_now = jnp.clip(jnp.searchsorted(times_ext, step, side="right") - 1, 0, n - 1)
    # in the hold segment the "segment" is [step, step + HOLD_STEPS)
    t0_now = jnp.where(k_now >= n - 1, step, times_ext[k_now])
    t1_now = jnp.where(k_now >= n - 1, step + HOLD_STEPS, times_ext[k_now + 1])
    end_now = kfs[k_now + 1]
    m0 = min_jerk((step - t0_now) / jnp.maximum(t1_now - t0_now, 1))

    def target(tau):
        k = jnp.clip(jnp.searchsorted(times_ext, tau, side="right") - 1, 0, n - 1)
        current = k == k_now
        t0 = jnp.where(current, t0_now, times_ext[k])
        t1 = jnp.where(current, t1_now, times_ext[k + 1])
        m = min_jerk((tau + 1 - t0) / jnp.maximum(t1 - t0, 1))
        frac = (m - m0) / jnp.maximum(1.0 - m0, 1e-6)
        in_current = last_action + (end_now - last_action) * frac
        a, b = kfs[k], kfs[k + 1]
        later = a + (b - a) * m
        hold = kfs[n - 1]
        out = jnp.where(current, in_current, jnp.where(k >= n - 1, hold, later))
        return out

    return jax.vmap(target)(step + jnp.arange(horizon))


# ------------------------------------------------------------------ the expert of a task
def expert_chunk(env: GantryEnv, obs: dict, step: jax.Array, key: jax.Array, horizon: int, mode=None) -> jax.Array:
    """Plans `horizon` absolute targets from an observation (noisy or true) and the step.

    Without `mode` the expert picks one at random from `key` (a multi-modal policy: two
    calls may choose different approach modes).
    """
    if mode is None:
        mode = jax.random.bernoulli(key).astype(jnp.int32)
    proprio, objects = obs["proprio"], obs["objects"]
    keyframes = env._keyframes(step, proprio, objects, mode)
    chunk = plan_keyframes(step, env._kf_times, keyframes, proprio[LAST_ACTION], horizon)
    return jnp.clip(chunk, env._act_low, env._act_high)


def expert_chunk_from_state(env: GantryEnv, state: State, key: jax.Array, horizon: int, noisy: bool = True) -> jax.Array:
    """Expert chunk from the state's (noisy) observation and the instance's mode."""
    obs = state.obs if noisy else env.true_obs(state)
    return expert_chunk(env, obs, state.info["step"], key, horizon, mode=state.info["mode"])


def expert_action(env: GantryEnv, state: State) -> jax.Array:
    """Closed-loop expert: one action from the true state (used by scripts/expert_success.py)."""
    return expert_chunk_from_state(env, state, jax.random.PRNGKey(0), 1, noisy=False)[0]


# ------------------------------------------------------------------ keyframe helpers for tasks
def wrap_angle(a: jax.Array) -> jax.Array:
    return jnp.mod(a + jnp.pi, 2.0 * jnp.pi) - jnp.pi


def obj_xy(objects, i):
    return objects[i, 0:2]


def obj_yaw(objects, i):
    return jnp.arctan2(objects[i, 3], objects[i, 4])


def square_yaw(yaw):
    """A square object's yaw folded into [-pi/4, pi/4)."""
    return jnp.mod(yaw + jnp.pi / 4, jnp.pi / 2) - jnp.pi / 4


def nearest_equivalent(yaw, ref, period):
    """yaw + k * period closest to ref."""
    return yaw + period * jnp.round((ref - yaw) / period)


def kf(xy, z, yaw, finger):
    """One keyframe (5,): x, y from `xy`, then z, yaw, finger."""
    return jnp.concatenate([xy, jnp.stack([jnp.asarray(z, jnp.float32), yaw, jnp.asarray(finger, jnp.float32)])])


def rot2(yaw, v):
    """The 2-vector `v` rotated by `yaw`."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1]])
