"""A pure-JAX task whose best execution horizon is known in closed form (no MJX: fast on a CPU).

A point follows its chunk's targets (position = last action). Its goal is 0 until step `t_jump`
(drawn per episode from [JUMP_LOW, JUMP_HIGH]) and 1 from then on; the observation shows the
current goal and the time to the jump, `delta = t_jump - t`. The episode ends at step
`t_jump + SLACK`: success iff the point is at the new goal then, i.e. iff some chunk was planned
at a step in [t_jump, t_jump + SLACK - 1] (a chunk planned before the jump aims at the old goal).

Closed form, for candidates that are multiples of 5 and SLACK = 6: at a decision with
`delta > 0` the fewest-calls successful choice is the largest candidate e <= delta + SLACK - 1
(any window of SLACK consecutive steps contains a multiple of 5, so the rest stays solvable);
at or after the jump (`delta <= 0`) any horizon succeeds, so the longest is best. `optimal_horizon`
computes it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

HORIZON = 20
CANDIDATES = (5, 10, 15, 20)
SLACK = 6
JUMP_LOW, JUMP_HIGH = 8, 40
EPISODE_LENGTH = 64  # > JUMP_HIGH + SLACK: every episode ends by its own rule


@struct.dataclass
class State:
    obs: dict
    done: jax.Array
    reward: jax.Array
    metrics: dict
    info: dict


class JumpingGoalEnv:
    """Playground-style API: `reset(key)`, `step(state, action (1,))`, `episode_length`."""

    episode_length = EPISODE_LENGTH
    action_size = 1

    def _obs(self, step, t_jump):
        delta = (t_jump - step).astype(jnp.float32)
        goal = (step >= t_jump).astype(jnp.float32)
        return {"features": jnp.stack([delta / HORIZON, (delta > 0).astype(jnp.float32), goal, jnp.ones(())]),
                "goal": goal}

    def reset(self, key):
        t_jump = jax.random.randint(key, (), JUMP_LOW, JUMP_HIGH + 1)
        step = jnp.zeros((), jnp.int32)
        info = {"step": step, "t_jump": t_jump, "position": jnp.zeros(())}
        return State(self._obs(step, t_jump), jnp.zeros(()), jnp.zeros(()), {"success": jnp.zeros(())}, info)

    def step(self, state, action):
        info = state.info
        step = info["step"] + 1
        position = action[0]
        end = step >= info["t_jump"] + SLACK
        success = (end & (jnp.abs(position - 1.0) < 0.5)).astype(jnp.float32)
        new = State(self._obs(step, info["t_jump"]), end.astype(jnp.float32), success, {"success": success},
                    {**info, "step": step, "position": position})
        return jax.tree.map(lambda old, nw: jnp.where(state.done > 0, old, nw), state, new)


def base_policy(params, obs, key):
    """The frozen 'base policy': a chunk aiming at the goal it sees, with the obs as one token."""
    del params, key
    batch = obs["goal"].shape[0]
    actions = jnp.broadcast_to(obs["goal"][:, None, None], (batch, HORIZON, 1))
    return {"actions": actions, "velocity": jnp.zeros_like(actions), "tokens": obs["features"][:, None, :]}


def optimal_horizon(delta):
    """The fewest-calls successful horizon at a decision `delta` steps before the jump (any
    shape). At `delta <= 0` the plan already sees the new goal: the longest horizon is best."""
    delta = jnp.asarray(delta)
    limit = jnp.where(delta > 0, delta + SLACK - 1, HORIZON)[..., None]
    candidates = jnp.asarray(CANDIDATES)
    return jnp.max(jnp.where(candidates <= limit, candidates, candidates[0]), axis=-1)


class Policy:
    """`load_policy`-like wrapper the run loop takes (`.apply`, `.params`)."""

    apply = staticmethod(base_policy)
    params = None


class NanPolicy:
    """A base whose tokens are all nan: every training step on it is non-finite."""

    params = None

    @staticmethod
    def apply(params, obs, key):
        out = base_policy(params, obs, key)
        return dict(out, tokens=out["tokens"] * jnp.nan)
