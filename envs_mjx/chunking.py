"""Chunk execution with per-decision horizons (DESIGN.md section 2 semantics).

`execute_chunks` is generic: a planner `plan_fn(state, key) -> (H, d_a)` (one call = one
base-policy / expert call) and a horizon rule `horizon_fn(decision_index, key) -> int`. It is
`bcp_jax.rollout.chunked_rollout` (outer scan over decisions, inner scan over the H actions
masking those past the horizon and after done) on one unbatched episode: `jax.vmap` it.
`execute_schedule` has the same semantics as a flat scan over control steps.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ChunkRollout:
    """Result of one episode of chunked execution."""

    state: object  # final env State
    success: jax.Array  # () float32
    calls: jax.Array  # () int32, planner calls made while the episode was running
    executed_steps: jax.Array  # () int32, control steps applied
    horizons: jax.Array  # (max_decisions,) int32, horizon of each decision (0 once done)


def execute_chunks(
    step_fn: Callable,
    plan_fn: Callable,
    horizon_fn: Callable,
    state,
    key: jax.Array,
    chunk_size: int,
    max_decisions: int,
) -> ChunkRollout:
    """Runs one episode as a sequence of (chunk, horizon) decisions: `bcp_jax.rollout.chunked_rollout`
    (the one decision scan of the project) on a batch of one.

    Args:
      step_fn: env step `(state, action) -> state`; must freeze the state once `state.done`.
      plan_fn: `(state, key) -> (chunk_size, d_a)` actions.
      horizon_fn: `(decision_index, key) -> int` in 1..chunk_size.
      state: the env state after reset.
      key: PRNG key for planning and horizons (decision d uses `fold_in(key, d)`).
      chunk_size: H, static; must match the planner's chunks.
      max_decisions: static bound on decisions; enough to reach the episode's step limit.
    """
    from bcp_jax.rollout import chunked_rollout

    add = lambda tree: jax.tree.map(lambda x: x[None], tree)
    drop = lambda tree: jax.tree.map(lambda x: x[0], tree)

    def plan_batch(states, k):
        chunk = plan_fn(drop(states), k)
        if chunk.shape[0] != chunk_size:
            raise ValueError(f"plan_fn returned a chunk of {chunk.shape[0]} actions, chunk_size is {chunk_size}")
        return chunk[None], ()

    def horizon_batch(idx, features, k):
        del features
        return jnp.reshape(horizon_fn(idx, k), (1,)), ()

    result = chunked_rollout(jax.vmap(step_fn), plan_batch, horizon_batch, add(state), key, max_decisions)
    horizons = jnp.where(result.decision_mask[0], result.steps_chosen[0], 0).astype(jnp.int32)
    return ChunkRollout(drop(result.final_state), result.success[0], result.calls[0], result.executed_steps[0], horizons)


def phase_horizon_fn(phase, horizon: int) -> Callable:
    """Phase-shift schedule: the first chunk executes `phase` actions, every later one `horizon`."""

    def fn(idx, key):
        del key
        return jnp.where(idx == 0, phase, horizon)

    return fn


def max_decisions_for(episode_length: int, min_horizon: int) -> int:
    """Decisions needed to reach the step limit when every horizon is at least `min_horizon` and
    the first (phase-shifted) chunk may be as short as one action."""
    from bcp_jax.rollout import num_decisions_needed

    return num_decisions_needed(episode_length, min_horizon, first_horizon=1)


def execute_schedule(
    step_fn: Callable,
    plan_fn: Callable,
    horizon_fn: Callable,
    state,
    key: jax.Array,
    chunk_size: int,
    num_steps: int,
) -> ChunkRollout:
    """Same semantics as `execute_chunks`, as one flat scan over control steps.

    The planner is evaluated at every step but its chunk is only taken (and counted as a call)
    when the current prefix is used up, so this suits cheap planners (scripted experts): it
    costs `num_steps` env steps whatever the horizons, where `execute_chunks` costs
    `max_decisions * chunk_size`. Planning keys are `fold_in(key, decision_index)` in both, so
    with the same inputs both return the same rollout.
    """

    def body(carry, _):
        state, chunk, pos, horizon, dec, calls, steps = carry
        running = state.done <= 0
        need = (pos >= horizon) & running
        k_plan, k_h = jax.random.split(jax.random.fold_in(key, dec))
        chunk = jnp.where(need, plan_fn(state, k_plan), chunk)
        horizon = jnp.where(need, jnp.clip(horizon_fn(dec, k_h), 1, chunk_size), horizon)
        pos = jnp.where(need, 0, pos)
        dec = dec + need.astype(jnp.int32)
        calls = calls + need.astype(jnp.int32)
        state = step_fn(state, chunk[jnp.minimum(pos, chunk_size - 1)])
        steps = steps + running.astype(jnp.int32)
        return (state, chunk, pos + 1, horizon, dec, calls, steps), None

    zero = jnp.zeros((), jnp.int32)
    d_a = jax.eval_shape(plan_fn, state, key).shape[-1]
    init = (state, jnp.zeros((chunk_size, d_a)), zero, zero, zero, zero, zero)
    (state, _, _, _, dec, calls, steps), _ = jax.lax.scan(body, init, None, length=num_steps)
    return ChunkRollout(state, state.metrics["success"], calls, steps, jnp.zeros((0,), jnp.int32))
