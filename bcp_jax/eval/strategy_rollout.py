"""A batch of episodes under one strategy: `make_strategy_rollout`.

One jitted function per (task, strategy) runs a batch of episodes with the one chunk executor
(`bcp_jax.rollout.chunked_rollout`). Every strategy sees the same base-policy call per decision;
those that read more samples (uncertainty, AAC) draw them with other noise: extra inference
time, not extra calls. The strategy's rule and horizons come from its `bcp_jax.eval.registry`
entry. Pure JAX.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp

from bcp_jax.eval.registry import Strategy
from bcp_jax.rollout import block_size_for, chunked_rollout, num_decisions_needed


def make_strategy_rollout(
    env,
    policy_fn: Callable,
    policy_params: Any,
    strategy: Strategy,
    candidates: Sequence[int],
    phase_values: Sequence[int] | None = None,
    trace_fn: Callable | None = None,
) -> Callable:
    """jit of `(instance_keys (B,), phases (B,) int32) -> metrics dict of (B,) arrays`
    (`success`, `calls`, `executed_steps`, `mean_horizon`; `steps_chosen (B, D)`; `trace` with a
    `trace_fn`).

    `phases` shortens the first chunk (phase shift); pass `registry.first_chunk(strategy)` for
    none. The decision slots cover the episode at the strategy's shortest horizon.
    `phase_values` lists the phases the caller will pass (static): the executor checks for replans
    every `gcd(horizons, phases)` control steps, so without phase shifts it never idles.
    """
    entry = strategy.entry  # ValueError for an unknown kind
    horizons = entry.horizons(strategy, candidates)
    num_decisions = num_decisions_needed(env.episode_length, min(horizons), 1)
    block_size = block_size_for([*horizons, *(phase_values or horizons)])
    step_fn = jax.vmap(env.step)

    def plan_fn(states, key):
        out = policy_fn(policy_params, states.obs, key)
        features = dict(out)
        if strategy.samples > 1:
            extra = [policy_fn(policy_params, states.obs, jax.random.fold_in(key, i))["actions"]
                     for i in range(1, strategy.samples)]
            features["samples"] = jnp.stack([out["actions"], *extra], axis=1)  # (B, K, H, d_a)
        return out["actions"], features

    @jax.jit
    def run(instance_keys, phases):
        states = jax.vmap(env.reset)(instance_keys)
        # policy noise and strategy samples: a key of the batch's own (episodes stay reproducible)
        key = jax.random.fold_in(instance_keys[0], 1)

        def horizon_fn(decision_index, features, key):
            steps = entry.steps(strategy, features, candidates, key)
            # the first chunk of a phase-shifted run executes `phases` actions (at most the choice)
            first = phases if entry.exact_phase else jnp.minimum(phases, steps)
            return jnp.where(decision_index == 0, first, steps), ()

        result = chunked_rollout(step_fn, plan_fn, horizon_fn, states, key, num_decisions,
                                 block_size=block_size, max_steps=env.episode_length, trace_fn=trace_fn)
        mask = result.decision_mask
        chosen = jnp.sum(result.steps_chosen * mask, 1) / jnp.maximum(jnp.sum(mask, 1), 1)
        out = {
            "success": result.success,
            "calls": result.calls,
            "executed_steps": result.executed_steps,
            "mean_horizon": chosen,
            "steps_chosen": result.steps_chosen,
        }
        if trace_fn is not None:
            out["trace"] = result.trace
        return out

    return run
