"""Shared, session-scoped fixtures. Env fixtures are named `env_*` (compiled once per session)."""

import jax
import pytest


@pytest.fixture(scope="session")
def env_place_pad():
    import envs_mjx

    return envs_mjx.make("place_pad")


@pytest.fixture(scope="session")
def env_place_pad_fns(env_place_pad):
    """jit(vmap) reset / step / expert action of the clean place_pad env (batch of any size)."""
    env = env_place_pad
    return {
        "reset": jax.jit(jax.vmap(env.reset)),
        "step": jax.jit(jax.vmap(env.step)),
        "expert": jax.jit(jax.vmap(env.expert_action)),
    }
