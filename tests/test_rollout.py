"""Chunked rollouts and the BCP training step on a real MJX task.

The executor (`bcp_jax.rollout.chunked_rollout`) is checked episode by episode against the
lockstep design it replaced (tests/lockstep_reference.py). Compiled functions are built once per
module (each MJX compile costs tens of seconds on 2 cores).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bcp_jax
import envs_mjx
from bcp_jax.rollout import block_size_for, chunked_rollout, num_decisions_needed, phase_shift_horizon_fn
from bcp_jax.trainer import make_train_step
from flax import struct
from lockstep_reference import lockstep_rollout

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


# ----------------------------------------------------------------------------- executor vs lockstep


@struct.dataclass
class _Counter:
    """A minimal env state for executor semantics: done after `limit` steps."""

    x: jax.Array
    done: jax.Array
    metrics: dict


def _counter_step(limits):
    def step(s, a):
        x = s.x + a[:, 0]
        done = jnp.maximum(s.done, (x >= limits).astype(jnp.float32))
        new = _Counter(x, done, {"success": done})
        return jax.tree.map(lambda o, n: jnp.where(s.done > 0, o, n), s, new)

    return step


@pytest.mark.parametrize("block_size, plan_batch_size", [(1, None), (5, None), (1, 2), (5, 1)])
def test_an_episode_ending_mid_prefix_executes_and_counts_nothing_more(block_size, plan_batch_size):
    limits = jnp.array([7.0, 7.0, 7.0, 12.0])
    phases = jnp.array([1, 3, 5, 5], jnp.int32)
    s0 = _Counter(jnp.zeros(4), jnp.zeros(4), {"success": jnp.zeros(4)})
    plan = lambda s, k: (jnp.ones(s.x.shape + (5, 1)), ())
    hfn = phase_shift_horizon_fn(phases, 5)
    new = jax.jit(lambda s: chunked_rollout(_counter_step(limits), plan, hfn, s, jax.random.key(0), 8,
                                            block_size=block_size, plan_batch_size=plan_batch_size))(s0)
    old = jax.jit(lambda s: lockstep_rollout(_counter_step(limits), plan, hfn, s, jax.random.key(0), 8))(s0)
    np.testing.assert_array_equal(np.asarray(new.executed_steps), [7, 7, 7, 12])
    np.testing.assert_array_equal(np.asarray(new.calls), [1 + -(-(7 - p) // 5) for p in (1, 3, 5)] + [3])
    for a, b in zip((new.success, new.calls, new.executed_steps, new.steps_chosen, new.decision_mask), old):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def make_deterministic_expert(env, horizon=50):
    """The scripted expert planning from the true state with the instance's own mode: the same
    observation always gives the same chunk, so both executors must agree episode by episode."""

    def plan_fn(states, key):
        del key
        chunk = jax.vmap(lambda s: env.expert_chunk_from_state(s, jax.random.key(0), horizon, noisy=False))(states)
        return chunk, {"actions": chunk}

    return plan_fn


@pytest.fixture(scope="module")
def both_executors(env_place_pad):
    env = env_place_pad
    step_fn, plan_fn = jax.vmap(env.step), make_deterministic_expert(env)
    num_decisions = num_decisions_needed(env.episode_length, 15, 1)

    def horizon_fn(phases):
        # phase-shifted first chunk, then horizons that change with the decision index
        return lambda index, features, key: (jnp.where(index == 0, phases, 15 + 5 * (index % 8)), ())

    @jax.jit
    def new(keys, phases):
        states = jax.vmap(env.reset)(keys)
        return chunked_rollout(step_fn, plan_fn, horizon_fn(phases), states, jax.random.key(1), num_decisions,
                               block_size=1, max_steps=env.episode_length)

    @jax.jit
    def old(keys, phases):
        states = jax.vmap(env.reset)(keys)
        return lockstep_rollout(step_fn, plan_fn, horizon_fn(phases), states, jax.random.key(1), num_decisions)

    return new, old


def test_executor_matches_the_lockstep_design_episode_by_episode(both_executors):
    new, old = both_executors
    keys = jax.random.split(jax.random.key(11), 6)
    phases = jnp.array([1, 7, 15, 25, 50, 33], jnp.int32)
    a, b = new(keys, phases), old(keys, phases)
    success, calls, executed, chosen, made = (np.asarray(x) for x in b)
    assert success.sum() >= 1  # episodes that end by success, mid-prefix
    np.testing.assert_array_equal(np.asarray(a.success), success)
    np.testing.assert_array_equal(np.asarray(a.calls), calls)
    np.testing.assert_array_equal(np.asarray(a.executed_steps), executed)
    np.testing.assert_array_equal(np.asarray(a.steps_chosen), chosen)
    np.testing.assert_array_equal(np.asarray(a.decision_mask), made)
    # it simulated what it executed: the loop ran until the longest episode ended, no longer
    assert int(a.simulated_steps) == executed.max()


def test_trace_marks_every_replan(short_env):
    step_fn = jax.vmap(short_env.step)

    def plan_fn(states, key):
        out = hold_policy(None, states.obs, key)
        return out["actions"], out

    phases = jnp.array([3, 10], jnp.int32)
    result = jax.jit(lambda keys: chunked_rollout(
        step_fn, plan_fn, phase_shift_horizon_fn(phases, 10), jax.vmap(short_env.reset)(keys), jax.random.key(0),
        num_decisions_needed(SHORT_EPISODE, 10, 1), block_size=1, max_steps=SHORT_EPISODE,
        trace_fn=lambda s: {"qpos": s.data.qpos}))(jax.random.split(jax.random.key(2), 2))
    trace = result.trace
    assert trace.states["qpos"].shape[:2] == (2, SHORT_EPISODE + 1)
    replans = [np.flatnonzero(np.asarray(trace.replan[b])).tolist() for b in range(2)]
    assert replans == [[0, 3, 13, 23, 33], [0, 10, 20, 30]]
    assert np.asarray(trace.executed).all()
    np.testing.assert_array_equal(np.asarray(trace.chunk_index[0, :4]), [0, 0, 0, 1])
    np.testing.assert_array_equal(np.asarray(trace.horizon[0, :4]), [3, 3, 3, 10])
    assert int(result.calls[0]) == 5 and int(result.calls[1]) == 4


def test_block_size_is_the_gcd_of_the_horizons():
    assert block_size_for((15, 20, 25, 30, 35, 40, 45, 50, 50)) == 5
    assert block_size_for((20, 30, 40, 50)) == 10
    assert block_size_for((50, 1)) == 1
    with pytest.raises(ValueError):
        block_size_for((0, 5))


# ----------------------------------------------------------------------------- the train step on MJX


def _tiny_config(*extra):
    return bcp_jax.load_config(
        bcp_jax.BCPConfig,
        None,
        ["head.width=16", "head.num_heads=2", "head.num_layers=1", "grpo.group_size=4", "grpo.batch_decisions=32",
         "grpo.rollout_epochs=1", *extra],
    )


@pytest.fixture(scope="module")
def expert_training():
    env = envs_mjx.make("place_pad")
    functions = make_train_step(_tiny_config(), env, make_expert_policy(env), None, num_instances=4)
    return functions.init, jax.jit(functions.train_step), env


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
    functions = make_train_step(_tiny_config("grpo.group_size=2"), short_env, hold_policy, None, num_instances=2)
    state = functions.init(jax.random.key(1))
    new_state, metrics = jax.jit(functions.train_step)(state)
    assert float(metrics["charts/valid_groups"]) == 0.0
    assert float(metrics["losses/num_decisions"]) == 0.0
    for before, after in zip(jax.tree_util.tree_leaves(state.params), jax.tree_util.tree_leaves(new_state.params)):
        np.testing.assert_array_equal(np.asarray(before), np.asarray(after))
