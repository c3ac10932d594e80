"""The scripted expert as a chunked planner, run by the one chunk executor
(`bcp_jax.rollout.chunked_rollout`): scripts/expert_success.py and scripts/phase_sweep_expert.py.

One compiled function per task runs episodes that differ only in data: the instance key, the
first-chunk length (phase), the later-chunk length (horizon) and whether the expert reads the
noisy observation (expert chunker) or the true state (closed-loop expert, phase = horizon = 1).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from bcp_jax.rollout import chunked_rollout, num_decisions_needed

CHUNK_SIZE = 50  # H of the expert chunker (paper: 50 actions = 1 s at 50 Hz)


def make_expert_rollout(env, chunk_size: int = CHUNK_SIZE, block_size: int = 1):
    """jit of `(keys (B,), phase (B,), horizon (B,), noisy (B,)) -> (success, calls, executed_steps)`.

    `block_size`: the gcd of every phase and horizon the caller will pass (1 is always exact).
    The expert plans with the instance's own approach mode, so planning keys do not matter.
    """
    num_decisions = num_decisions_needed(env.episode_length, 1, 1)
    step_fn = jax.vmap(env.step)

    def run(keys, phase, horizon, noisy):
        reset_keys = jax.vmap(lambda k: jax.random.split(k)[0])(keys)
        states = jax.vmap(env.reset)(reset_keys)

        def plan_fn(states, key):
            def one(state, is_noisy):
                obs = jax.tree.map(lambda a, b: jnp.where(is_noisy, a, b), state.obs, env.true_obs(state))
                return env.expert_chunk(obs, state.info["step"], key, chunk_size, mode=state.info["mode"])

            return jax.vmap(one)(states, noisy), ()

        def horizon_fn(decision_index, features, key):
            del features, key
            return jnp.where(decision_index == 0, phase, horizon), ()

        result = chunked_rollout(step_fn, plan_fn, horizon_fn, states, keys[0], num_decisions,
                                 block_size=block_size, max_steps=env.episode_length)
        return result.success, result.calls, result.executed_steps

    return jax.jit(run)
