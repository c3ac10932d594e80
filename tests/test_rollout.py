"""Chunked rollouts and the BCP training step on a real MJX task.

Compiled functions are built once per module (each MJX compile costs tens of seconds on 2 cores).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bcp_jax
import envs_mjx
from bcp_jax.rollout import chunked_rollout, num_decisions_needed, phase_shift_horizon_fn
from bcp_jax.trainer import make_train_step

SHORT_EPISODE = 40


def hold_policy(params, obs, key):
    """A base policy that keeps the gripper where it is (never succeeds); features from the obs."""
    del params
    batch = obs["proprio"].shape[0]
    target = jnp.concatenate([obs["proprio"][:, :3], jnp.zeros((batch, 2))], axis=-1)
    actions = jnp.broadcast_to(target[:, None], (batch, 50, 5)) + 1e-3 * jax.random.normal(key, (batch, 50, 5))
    return {"actions": actions, "velocity": jnp.zeros_like(actions), "tokens": obs["objects"]}


def make_expert_policy(env):
    """The scripted expert as a chunked base policy planning from the noisy observation (one
    approach mode throughout, so replans do not switch modes)."""

    def policy(params, obs, key):
        del params
        batch = obs["proprio"].shape[0]
        step = jnp.round(obs["proprio"][:, -1] * env.episode_length).astype(jnp.int32)
        keys = jax.random.split(key, batch)
        actions = jax.vmap(lambda o, s, k: env.expert_chunk(o, s, k, 50, mode=jnp.int32(0)))(obs, step, keys)
        return {"actions": actions, "velocity": jnp.zeros_like(actions), "tokens": obs["objects"]}

    return policy


@pytest.fixture(scope="module")
def short_env():
    return envs_mjx.make("place_pad", episode_length=SHORT_EPISODE)


@pytest.fixture(scope="module")
def phase_rollout(short_env):
    step_fn = jax.vmap(short_env.step)

    def plan_fn(states, key):
        out = hold_policy(None, states.obs, key)
        return out["actions"], out

    @jax.jit
    def run(key, phases):
        states = jax.vmap(short_env.reset)(jax.random.split(key, phases.shape[0]))
        horizon_fn = phase_shift_horizon_fn(phases, 20)
        return chunked_rollout(step_fn, plan_fn, horizon_fn, states, key, num_decisions_needed(SHORT_EPISODE, 20, 1))

    return run


def test_num_decisions_needed():
    assert num_decisions_needed(40, 20) == 2
    assert num_decisions_needed(40, 20, 1) == 3
    assert num_decisions_needed(300, 15) == 20
    assert num_decisions_needed(10, 50) == 1
    with pytest.raises(ValueError):
        num_decisions_needed(10, 0)


def test_phase_shift_semantics(phase_rollout):
    phases = jnp.array([1, 7, 20, 20], jnp.int32)
    result = phase_rollout(jax.random.key(0), phases)
    # The hold policy never succeeds, so every episode runs to the step limit.
    np.testing.assert_array_equal(np.asarray(result.success), 0.0)
    np.testing.assert_array_equal(np.asarray(result.executed_steps), SHORT_EPISODE)
    np.testing.assert_array_equal(np.asarray(result.final_state.info["step"]), SHORT_EPISODE)
    # phi actions first, then E=20 every chunk: calls = 1 + ceil((T - phi) / E).
    expected_calls = [1 + int(np.ceil((SHORT_EPISODE - p) / 20)) for p in (1, 7, 20, 20)]
    np.testing.assert_array_equal(np.asarray(result.calls), expected_calls)
    np.testing.assert_array_equal(np.asarray(result.decision_mask).sum(1), expected_calls)
    np.testing.assert_array_equal(np.asarray(result.steps_chosen[:, 0]), [1, 7, 20, 20])
    np.testing.assert_array_equal(np.asarray(result.steps_chosen[:, 1]), 20)


def test_rollout_is_deterministic(phase_rollout):
    phases = jnp.array([3, 11, 20, 1], jnp.int32)
    a = phase_rollout(jax.random.key(5), phases)
    b = phase_rollout(jax.random.key(5), phases)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _tiny_config(*extra):
    return bcp_jax.load_config(
        bcp_jax.BCPConfig,
        None,
        ["head.width=16", "head.num_heads=2", "head.num_layers=1", "grpo.group_size=4", "grpo.batch_decisions=32", *extra],
    )


@pytest.fixture(scope="module")
def expert_training():
    env = envs_mjx.make("place_pad")
    init, train_step, _ = make_train_step(_tiny_config(), env, make_expert_policy(env), None, num_instances=4)
    return init, jax.jit(train_step), env


def test_train_step_runs_scores_and_is_deterministic(expert_training):
    init, train_step, env = expert_training
    state = init(jax.random.key(0))
    new_state, metrics = train_step(state)
    values = {name: float(value) for name, value in metrics.items()}
    assert all(np.isfinite(v) for v in values.values()), values
    assert 0.0 <= values["charts/success_rate"] <= 1.0
    # The open-loop expert chunker succeeds in part of the episodes (about 40% at E=50 on place_pad).
    assert values["charts/success_rate"] + values["charts/reference_success_rate"] > 0.0
    assert 15 <= values["charts/mean_horizon"] <= 50
    assert 1 <= values["charts/reference_calls"] <= np.ceil(env.episode_length / 50)
    assert values["charts/valid_groups"] > 0
    assert values["losses/num_decisions"] > 0
    changed = jax.tree_util.tree_map(lambda a, b: bool(jnp.any(a != b)), state.params, new_state.params)
    assert any(jax.tree_util.tree_leaves(changed))
    assert int(new_state.step) == 1
    # Same seed, same numbers on the CPU.
    _, again = train_step(init(jax.random.key(0)))
    for name in metrics:
        np.testing.assert_array_equal(np.asarray(metrics[name]), np.asarray(again[name]), err_msg=name)


def test_all_failed_groups_leave_the_head_unchanged(short_env):
    init, train_step, _ = make_train_step(_tiny_config("grpo.group_size=2"), short_env, hold_policy, None, num_instances=2)
    state = init(jax.random.key(1))
    new_state, metrics = jax.jit(train_step)(state)
    assert float(metrics["charts/valid_groups"]) == 0.0
    assert float(metrics["losses/num_decisions"]) == 0.0
    for before, after in zip(jax.tree_util.tree_leaves(state.params), jax.tree_util.tree_leaves(new_state.params)):
        np.testing.assert_array_equal(np.asarray(before), np.asarray(after))
