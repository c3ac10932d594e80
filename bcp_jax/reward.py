"""Trajectory rewards: the Replanning-Efficiency Reward (paper Sec. 3.3) and the success-only ablation."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def replanning_efficiency_reward(
    success: jax.Array,
    calls: jax.Array,
    ref_calls: jax.Array,
    delta_plus: float = 0.7,
    delta_minus: float = 0.3,
) -> jax.Array:
    """R = S * (1 + delta_plus * max(eta, 0) + delta_minus * min(eta, 0)), eta = tanh(log(C_ref / C)).

    Args:
      success: `(...)` 0/1 (bool or float) success of each adaptive rollout.
      calls: `(...)` base-policy calls of each adaptive rollout (>= 1).
      ref_calls: `(...)` calls of the group's fixed-horizon reference rollout, broadcastable to `calls`.
      delta_plus, delta_minus: bonus for fewer calls, penalty for more (paper: 0.7, 0.3).
    Returns:
      `(...)` float32 reward: 0 on failure; in [1 - delta_minus, 1 + delta_plus] on success.
    """
    success = jnp.asarray(success, jnp.float32)
    # Every episode makes at least one call; the floor only keeps a malformed 0 from making NaN.
    calls = jnp.maximum(jnp.asarray(calls, jnp.float32), 1.0)
    ref_calls = jnp.maximum(jnp.asarray(ref_calls, jnp.float32), 1.0)
    eta = jnp.tanh(jnp.log(ref_calls) - jnp.log(calls))
    return success * (1.0 + delta_plus * jnp.maximum(eta, 0.0) + delta_minus * jnp.minimum(eta, 0.0))


def success_reward(success: jax.Array) -> jax.Array:
    """Success-only ablation: R = S, `(...)` float32."""
    return jnp.asarray(success, jnp.float32)
