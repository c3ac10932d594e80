"""Chunked rollouts: scan over decisions, each executing a variable-length prefix of its chunk.

One *decision* = one base-policy call on the current observation (a chunk of H actions and its
features) plus a chosen horizon n; the env then executes actions 1..n of the chunk. Per env the
horizons differ, so the inner scan runs all H steps and masks the ones past n, and those after the
episode ended (DESIGN.md section 2: an episode that ends mid-prefix executes and counts nothing
more). Everything is batched over envs and jit-able; the caller vmaps or batches `step_fn`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

# plan_fn(states (B, ...), key) -> (chunk (B, H, d_a), features pytree with leading B). A base policy
# reads only `states.obs`; a scripted expert chunker may read more (e.g. the instance's mode).
PlanFn = Callable[[Any, jax.Array], tuple[jax.Array, Any]]
# horizon_fn(decision_index () int32, features, key) -> (steps (B,) int32, record pytree, leading B)
HorizonFn = Callable[[jax.Array, Any, jax.Array], tuple[jax.Array, Any]]


@struct.dataclass
class RolloutResult:
    """What a batch of chunked episodes did.

    Attributes:
      final_state: the env states after the last decision, `(B, ...)`.
      success: `(B,)` float32 — the task's success predicate held at some step.
      calls: `(B,)` int32 — base-policy calls (decisions made while the episode was running).
      executed_steps: `(B,)` int32 — control steps actually applied.
      decision_mask: `(B, D)` bool — decision d was made (the episode was running at its start).
      steps_chosen: `(B, D)` int32 — the prefix length chosen at each decision.
      records: the horizon_fn records stacked as `(B, D, ...)`.
    """

    final_state: Any
    success: jax.Array
    calls: jax.Array
    executed_steps: jax.Array
    decision_mask: jax.Array
    steps_chosen: jax.Array
    records: Any


def num_decisions_needed(episode_length: int, shortest_horizon: int, first_horizon: int | None = None) -> int:
    """Decisions that cover a whole episode when every prefix is >= `shortest_horizon` steps
    (the first one `first_horizon` steps, e.g. a phase shift)."""
    first = shortest_horizon if first_horizon is None else first_horizon
    if first < 1 or shortest_horizon < 1:
        raise ValueError(f"horizons must be >= 1, got first={first}, shortest={shortest_horizon}")
    if first >= episode_length:
        return 1
    return 1 + math.ceil((episode_length - first) / shortest_horizon)


def _select(mask: jax.Array, new, old):
    """Per-env `where` over a pytree of `(B, ...)` leaves."""

    def pick(a, b):
        return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - mask.ndim)), a, b)

    return jax.tree_util.tree_map(pick, new, old)


def chunked_rollout(
    step_fn: Callable[[Any, jax.Array], Any],
    plan_fn: PlanFn,
    horizon_fn: HorizonFn,
    state: Any,
    key: jax.Array,
    num_decisions: int,
) -> RolloutResult:
    """Runs `num_decisions` chunk decisions on a batch of env states.

    Args:
      step_fn: batched env step, `(states (B, ...), actions (B, d_a)) -> states`; its states carry
        `obs`, `done` `(B,)` and `metrics["success"]` `(B,)` (MuJoCo Playground layout).
      plan_fn: one base-policy call on the batch: `(states, key) -> (chunk (B, H, d_a), features)`;
        a base policy reads `states.obs` only.
      horizon_fn: `(decision_index, features, key) -> (steps (B,) int32, record)`; steps are clipped
        to [1, H].
      state: batched initial states (from a vmapped `reset`).
      key: PRNG key.
      num_decisions: D, the number of decisions scanned (see `num_decisions_needed`).
    Returns:
      RolloutResult.
    """
    batch = state.done.shape[0]

    def decide(carry, decision_index):
        state, calls, executed = carry
        # Keys by decision index, so a flat per-step executor with the same planner can agree
        # with this one exactly (envs_mjx.chunking.execute_schedule).
        plan_key, horizon_key = jax.random.split(jax.random.fold_in(key, decision_index))
        running = state.done <= 0
        chunk, features = plan_fn(state, plan_key)
        horizon = chunk.shape[1]
        steps, record = horizon_fn(decision_index, features, horizon_key)
        steps = jnp.clip(jnp.asarray(steps, jnp.int32), 1, horizon)

        def act(inner, step_index):
            state, executed = inner
            execute = (step_index < steps) & (state.done <= 0)
            next_state = step_fn(state, chunk[:, step_index])
            state = _select(execute, next_state, state)
            return (state, executed + execute.astype(jnp.int32)), None

        (state, executed), _ = jax.lax.scan(act, (state, executed), jnp.arange(horizon))
        calls = calls + running.astype(jnp.int32)
        return (state, calls, executed), (running, steps, record)

    zeros = jnp.zeros((batch,), jnp.int32)
    (final_state, calls, executed), (running, steps, records) = jax.lax.scan(
        decide, (state, zeros, zeros), jnp.arange(num_decisions)
    )
    to_batch_major = lambda x: jnp.swapaxes(x, 0, 1)
    return RolloutResult(
        final_state=final_state,
        success=jnp.asarray(final_state.metrics["success"], jnp.float32),
        calls=calls,
        executed_steps=executed,
        decision_mask=to_batch_major(running),
        steps_chosen=to_batch_major(steps),
        records=jax.tree_util.tree_map(to_batch_major, records),
    )


def phase_shift_horizon_fn(phase: jax.Array, horizon: int) -> HorizonFn:
    """Fixed horizon E with phase phi (DESIGN.md section 2): the first chunk executes phi actions,
    every later chunk E. `phase` is `()` or `(B,)` int32 in 1..E."""

    def horizon_fn(decision_index, features, key):
        del key
        batch = jax.tree_util.tree_leaves(features)[0].shape[0]
        steps = jnp.where(decision_index == 0, phase, horizon)
        return jnp.broadcast_to(steps, (batch,)).astype(jnp.int32), ()

    return horizon_fn
