"""The previous chunk executor, kept only as the reference the tests compare against.

A scan over decisions with an inner scan over all H steps of every chunk, masking the steps past
the chosen prefix and those after the episode ended. It simulates `D * H` control steps per env;
`bcp_jax.rollout.chunked_rollout` replaced it (it simulates what it executes). Same semantics (docs/INTERFACES.md,
section 2): with a deterministic planner both give the same success, calls and executed
steps per episode.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _select(mask, new, old):
    def pick(a, b):
        return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - mask.ndim)), a, b)

    return jax.tree_util.tree_map(pick, new, old)


def lockstep_rollout(step_fn, plan_fn, horizon_fn, state, key, num_decisions):
    """Returns (success (B,), calls (B,), executed_steps (B,), steps_chosen (B, D), decision_mask (B, D)).

    horizon_fn takes the decision index broadcast to `(B,)`, as the new executor passes it.
    """
    batch = state.done.shape[0]

    def decide(carry, decision_index):
        state, calls, executed = carry
        plan_key, horizon_key = jax.random.split(jax.random.fold_in(key, decision_index))
        running = state.done <= 0
        chunk, features = plan_fn(state, plan_key)
        horizon = chunk.shape[1]
        steps, _ = horizon_fn(jnp.full((batch,), decision_index, jnp.int32), features, horizon_key)
        steps = jnp.clip(jnp.asarray(steps, jnp.int32), 1, horizon)

        def act(inner, step_index):
            state, executed = inner
            execute = (step_index < steps) & (state.done <= 0)
            state = _select(execute, step_fn(state, chunk[:, step_index]), state)
            return (state, executed + execute.astype(jnp.int32)), None

        (state, executed), _ = jax.lax.scan(act, (state, executed), jnp.arange(horizon))
        calls = calls + running.astype(jnp.int32)
        return (state, calls, executed), (running, steps)

    zeros = jnp.zeros((batch,), jnp.int32)
    (final, calls, executed), (running, steps) = jax.lax.scan(decide, (state, zeros, zeros), jnp.arange(num_decisions))
    swap = lambda x: jnp.swapaxes(x, 0, 1)
    return (jnp.asarray(final.metrics["success"], jnp.float32), calls, executed,
            swap(jnp.where(running, steps, 0)), swap(running))
