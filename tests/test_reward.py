"""Replanning-Efficiency Reward at hand-computed points."""

import jax
import jax.numpy as jnp
import numpy as np

from bcp_jax import replanning_efficiency_reward, success_reward


def test_equal_calls_give_one():
    assert float(replanning_efficiency_reward(1.0, 10, 10)) == 1.0


def test_fewer_calls_bonus_up_to_1_7():
    # eta = tanh(log 2) = 0.6 exactly -> 1 + 0.7 * 0.6 = 1.42
    np.testing.assert_allclose(float(replanning_efficiency_reward(1.0, 5, 10)), 1.42, rtol=1e-6)
    np.testing.assert_allclose(float(replanning_efficiency_reward(1.0, 1, 1e8)), 1.7, rtol=1e-6)


def test_more_calls_penalty_down_to_0_7():
    # eta = tanh(log 0.5) = -0.6 -> 1 - 0.3 * 0.6 = 0.82
    np.testing.assert_allclose(float(replanning_efficiency_reward(1.0, 20, 10)), 0.82, rtol=1e-6)
    np.testing.assert_allclose(float(replanning_efficiency_reward(1.0, 1e8, 1)), 0.7, rtol=1e-6)


def test_failure_is_zero_regardless_of_calls():
    rewards = replanning_efficiency_reward(jnp.zeros(3), jnp.array([1, 10, 100]), 10)
    np.testing.assert_array_equal(np.asarray(rewards), 0.0)


def test_custom_deltas_and_broadcast():
    success = jnp.array([[1, 1, 0], [1, 1, 1]])
    calls = jnp.array([[5, 20, 5], [10, 10, 40]])
    ref_calls = jnp.array([[10], [10]])
    got = replanning_efficiency_reward(success, calls, ref_calls, delta_plus=0.5, delta_minus=0.1)
    eta = np.tanh(np.log(10.0 / np.asarray(calls, np.float64)))
    expected = np.asarray(success) * (1 + 0.5 * np.maximum(eta, 0) + 0.1 * np.minimum(eta, 0))
    np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-6)


def test_success_reward_and_jit():
    np.testing.assert_array_equal(np.asarray(success_reward(jnp.array([True, False]))), [1.0, 0.0])
    jitted = jax.jit(jax.vmap(replanning_efficiency_reward))(jnp.ones(4), jnp.array([5, 10, 20, 40]), jnp.full(4, 10))
    np.testing.assert_allclose(np.asarray(jitted)[:3], [1.42, 1.0, 0.82], rtol=1e-6)
