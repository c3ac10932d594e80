"""Evaluating horizon strategies on a frozen base policy: success, calls, executed steps, runtime.

`make_strategy_rollout` builds one jitted function per (task, strategy) that runs a batch of
episodes with `bcp_jax.rollout.chunked_rollout`; every strategy sees the same base-policy call per
decision, and those that need more samples (uncertainty, AAC) draw them with other noise — extra
inference time, not extra calls (DESIGN.md section 5). Pure JAX; the CLI is `eval.py`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from bcp_jax import strategies
from bcp_jax.policy import make_horizon_policy
from bcp_jax.rollout import block_size_for, chunked_rollout, num_decisions_needed

# Paper Table 6: the measured LingBot-VLA inference time, for rows comparable with the paper's.
PAPER_INFERENCE_SECONDS = 0.93810
CONTROL_HZ = 50.0

STRATEGY_NAMES = ("fixed", "random", "action_trigger", "uncertainty", "aac", "bcp")


@dataclasses.dataclass(frozen=True)
class Strategy:
    """A horizon strategy and its parameters.

    kind: one of STRATEGY_NAMES. horizon: E for "fixed". samples: chunks drawn per decision for
    "uncertainty" / "aac" (the executed chunk is sample 0). threshold: action delta (m) for
    "action_trigger", per-step std (m) for "uncertainty"; alpha: AAC's movement floor.
    head/params/temperature/greedy: the trained BCP head for "bcp"; trained_step: the training step
    of its checkpoint (written into the evaluation's row).
    """

    kind: str
    horizon: int = 50
    samples: int = 1
    threshold: float = 0.0
    alpha: float = 3.0
    action_scale: tuple[float, ...] | None = None  # AAC: per-dimension std of the base's demo actions
    head: Any = None
    head_kind: str = "bernoulli"
    params: Any = None
    temperature: float = 1.0
    greedy: bool = False
    trained_step: int | None = None

    @property
    def name(self) -> str:
        if self.kind == "bcp" and self.trained_step is not None:  # the row's label: "bcp (step 300)"
            return f"bcp{'-greedy' if self.greedy else ''} (step {self.trained_step})"
        return f"fixed-{self.horizon}" if self.kind == "fixed" else self.kind


def _strategy_steps(strategy: Strategy, features: dict, candidates: Sequence[int], key: jax.Array) -> jax.Array:
    actions = features["actions"]
    batch = actions.shape[0]
    if strategy.kind == "fixed":
        return strategies.fixed_horizon(batch, strategy.horizon)
    if strategy.kind == "random":
        return strategies.random_horizon(key, batch, candidates)
    if strategy.kind == "action_trigger":
        return strategies.action_trigger_horizon(actions, strategy.threshold, candidates)
    if strategy.kind == "uncertainty":
        return strategies.uncertainty_horizon(features["samples"], strategy.threshold, candidates)
    if strategy.kind == "aac":
        return strategies.aac_horizon(features["samples"], strategy.alpha, action_scale=jnp.asarray(strategy.action_scale))
    if strategy.kind == "bcp":
        decide = make_horizon_policy(strategy.head, strategy.head_kind, candidates, strategy.temperature,
                                     strategy.greedy)
        return decide(strategy.params, features, key).steps
    raise ValueError(f"unknown strategy kind {strategy.kind!r}; allowed: {', '.join(STRATEGY_NAMES)}")


def make_strategy_rollout(
    env,
    policy_fn: Callable,
    policy_params: Any,
    strategy: Strategy,
    candidates: Sequence[int],
    phase_values: Sequence[int] | None = None,
    trace_fn: Callable | None = None,
) -> Callable:
    """jit of `(instance_keys (B,), phases (B,) int32) -> metrics dict of (B,) arrays`.

    `phases` shortens the first chunk (phase shift, DESIGN.md section 2); pass the strategy's own
    horizon (or 50) for none. The decision slots cover the episode at the shortest horizon.
    `phase_values` lists the phases the caller will pass (static): the executor checks for replans
    every `gcd(horizons, phases)` control steps, so without phase shifts it never idles.
    """
    if strategy.kind not in STRATEGY_NAMES:
        raise ValueError(f"unknown strategy kind {strategy.kind!r}; allowed: {', '.join(STRATEGY_NAMES)}")
    if strategy.kind == "aac" and strategy.action_scale is None:
        raise ValueError("AAC needs action_scale (the base's per-dimension demo action std: bcp_jax.base.action_scale)")
    shortest = strategy.horizon if strategy.kind == "fixed" else (2 if strategy.kind == "aac" else min(candidates))
    num_decisions = num_decisions_needed(env.episode_length, shortest, 1)
    if strategy.kind == "fixed":
        horizons = [strategy.horizon]
    elif strategy.kind == "aac":
        horizons = [1]  # any horizon in 2..H
    else:
        horizons = list(candidates)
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
            steps = _strategy_steps(strategy, features, candidates, key)
            # the first chunk of a phase-shifted run executes `phases` actions (at most the choice)
            first = phases if strategy.kind == "fixed" else jnp.minimum(phases, steps)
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


def measure_inference_seconds(policy_fn: Callable, params: Any, obs: dict, repeats: int = 20) -> float:
    """Median wall time of one jitted base-policy call on `obs` (batch as given)."""
    fn = jax.jit(policy_fn)
    key = jax.random.key(0)
    jax.block_until_ready(fn(params, obs, key))
    times = []
    for i in range(repeats):
        tic = time.perf_counter()
        jax.block_until_ready(fn(params, obs, jax.random.fold_in(key, i)))
        times.append(time.perf_counter() - tic)
    return float(np.median(times))


def estimated_runtime(calls: np.ndarray, executed_steps: np.ndarray, inference_seconds: float,
                      control_hz: float = CONTROL_HZ) -> np.ndarray:
    """Paper Table 6: calls * t_infer + executed_steps / control_hz, per episode (seconds)."""
    return np.asarray(calls) * inference_seconds + np.asarray(executed_steps) / control_hz
