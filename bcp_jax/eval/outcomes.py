"""Per-instance outcomes of one trained head, evaluated as `eval.py compare` runs it: the check
that a shipped head and the run checkpoint it came from behave the same."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from bcp_jax.eval.config import EvalConfig
from bcp_jax.eval.loading import load_base
from bcp_jax.eval.registry import first_chunk, kind_named
from bcp_jax.eval.strategy_rollout import make_strategy_rollout


def reference_outcomes(loaded, instances: int, episode_length: int, seed: int = 0,
                       setting: str = "clean") -> dict[str, list]:
    """Outcomes of head `loaded` (a `bcp_jax.checkpoint.LoadedHead`) on its own task and base, on
    the instances `eval.py compare --episodes instances --seed seed` draws, episodes cut at
    `episode_length` steps; the head samples at its training temperature, no phase shift.

    Returns {"success" (n,), "calls" (n,), "executed_steps" (n,), "steps_chosen" (n, D) horizon
    per decision slot, 0 after the episode}, as lists. Deterministic for the same parameters.
    """
    import envs_mjx

    config = loaded.config
    policy = load_base(config.base_policy)
    env = envs_mjx.make(config.task, setting, episode_length=episode_length)
    # built by the strategy registry, as `eval.py compare` builds it (sampling, not greedy)
    strategy = kind_named("bcp").build(policy.spec.horizon, EvalConfig(greedy=False), config.base_policy, loaded)
    phase = first_chunk(strategy)  # no phase shift: the first chunk is the head's own choice
    run = make_strategy_rollout(env, policy.apply, policy.params, strategy, config.horizons.candidates,
                                phase_values=[phase])
    keys = jax.random.key_data(jax.random.split(jax.random.key(seed), instances))  # eval.py's instances
    out = jax.device_get(run(keys, jnp.full((instances,), phase, jnp.int32)))
    return {name: np.asarray(out[name]).astype(int).tolist()
            for name in ("success", "calls", "executed_steps", "steps_chosen")}
