"""Chunked rollouts: every env executes a variable-length prefix of its own chunk, and only the
steps it executes are simulated.

One *decision* = one base-policy call on the current observation (a chunk of H actions and its
features) plus a chosen horizon n; the env then executes actions 1..n of the chunk (docs/INTERFACES.md,
section 2). Envs choose different horizons, so they reach their next decision at different
control steps. The executor is a loop over *blocks* of `block_size` control steps:

  - at a block boundary, the envs whose prefix has run out need a new chunk; if any does, the base
    policy runs once on the whole batch and its chunk, features and horizon are taken per env
    (`lax.cond` skips the call when no env needs one, e.g. fixed horizons longer than a block);
  - inside a block every env executes the next action of its current chunk, unless its prefix
    has run out (it idles until the boundary) or its episode has ended.

With every horizon a multiple of `block_size` (training: `gcd(candidates, reference)` = 5 at the
paper's config) no env ever idles, so the simulated env steps equal the executed ones up to the
episodes that end early (a success mid-prefix); the loop stops as soon as every episode has ended.
Horizons that are not multiples of the block (phase shifts) stay exact: the env idles to the
boundary, it never executes past its horizon. `block_size=1` wastes nothing and calls the planner
check every step.

The previous design (a scan over decisions with an inner scan over all H steps of every chunk,
masking the ones past n) simulated `D * H` steps per env, about 3.3x the executed ones at the
paper's config; it is kept in `tests/lockstep_reference.py` as the reference the tests compare
this executor against, episode by episode.

Everything is batched over envs and jit-able; the caller vmaps `env.step` into `step_fn`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

# plan_fn(states (B, ...), key) -> (chunk (B, H, d_a), features pytree with leading B). A base policy
# reads only `states.obs`; a scripted expert chunker may read more (e.g. the instance's mode).
PlanFn = Callable[[Any, jax.Array], tuple[jax.Array, Any]]
# horizon_fn(decision_index (B,) int32, features, key) -> (steps (B,) int32, record pytree, leading B).
# decision_index is per env: envs reach their d-th decision at different control steps.
HorizonFn = Callable[[jax.Array, Any, jax.Array], tuple[jax.Array, Any]]
# trace_fn(states (B, ...)) -> pytree with leading B, recorded after reset and after every step.
TraceFn = Callable[[Any], Any]


@struct.dataclass
class RolloutTrace:
    """Per-control-step record of a batch of episodes (only when `trace_fn` is given).

    Attributes:
      states: `trace_fn(states)` after reset (index 0) and after each control step, `(B, T+1, ...)`.
      replan: `(B, T)` bool — a new chunk was taken at this step (a base-policy call).
      horizon: `(B, T)` int32 — the chosen horizon of the chunk executing at this step.
      chunk_index: `(B, T)` int32 — the decision index of that chunk.
      executed: `(B, T)` bool — the step was applied (false once the episode has ended).
    """

    states: Any
    replan: jax.Array
    horizon: jax.Array
    chunk_index: jax.Array
    executed: jax.Array


@struct.dataclass
class RolloutResult:
    """What a batch of chunked episodes did.

    Attributes:
      final_state: the env states after the last executed step, `(B, ...)`.
      success: `(B,)` float32 — the task's success predicate held at some step.
      calls: `(B,)` int32 — base-policy calls (decisions made while the episode was running).
      executed_steps: `(B,)` int32 — control steps actually applied.
      decision_mask: `(B, D)` bool — decision d was made (the episode was running at its start).
      steps_chosen: `(B, D)` int32 — the prefix length chosen at each decision (0 where not made).
      records: the horizon_fn records stored as `(B, D, ...)` (zeros where no decision was made).
      simulated_steps: `()` int32 — control steps the batch simulated per env (blocks run x block).
      planner_calls: `()` int32 — batched planner calls (block boundaries where some env replanned).
      trace: a RolloutTrace, or None.
    """

    final_state: Any
    success: jax.Array
    calls: jax.Array
    executed_steps: jax.Array
    decision_mask: jax.Array
    steps_chosen: jax.Array
    records: Any
    simulated_steps: jax.Array
    planner_calls: jax.Array
    trace: Any = None


def num_decisions_needed(episode_length: int, shortest_horizon: int, first_horizon: int | None = None) -> int:
    """Decisions that cover a whole episode when every prefix is >= `shortest_horizon` steps
    (the first one `first_horizon` steps, e.g. a phase shift)."""
    first = shortest_horizon if first_horizon is None else first_horizon
    if first < 1 or shortest_horizon < 1:
        raise ValueError(f"horizons must be >= 1, got first={first}, shortest={shortest_horizon}")
    if first >= episode_length:
        return 1
    return 1 + math.ceil((episode_length - first) / shortest_horizon)


def block_size_for(horizons: Sequence[int]) -> int:
    """The largest block that every horizon in `horizons` is a multiple of (their gcd)."""
    values = [int(h) for h in horizons]
    if not values or min(values) < 1:
        raise ValueError(f"horizons must be >= 1, got {values}")
    return math.gcd(*values)


def _select(mask: jax.Array, new, old):
    """Per-env `where` over a pytree of `(B, ...)` leaves."""

    def pick(a, b):
        return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - mask.ndim)), a, b)

    return jax.tree_util.tree_map(pick, new, old)


@struct.dataclass
class _Carry:
    state: Any  # env states (B, ...)
    chunk: jax.Array  # (B, H, d_a) the chunk each env is executing
    position: jax.Array  # (B,) int32 next action index into the chunk
    horizon: jax.Array  # (B,) int32 prefix length of the current chunk
    decisions: jax.Array  # (B,) int32 decisions made so far
    stalled: jax.Array  # (B,) bool ran out of decision slots (num_decisions) before the end
    executed: jax.Array  # (B,) int32
    steps_chosen: jax.Array  # (B, D) int32
    records: Any  # (B, D, ...)
    block: jax.Array  # () int32 blocks run
    planner_calls: jax.Array  # () int32
    trace: Any  # trace buffers or ()


def chunked_rollout(
    step_fn: Callable[[Any, jax.Array], Any],
    plan_fn: PlanFn,
    horizon_fn: HorizonFn,
    state: Any,
    key: jax.Array,
    num_decisions: int,
    block_size: int = 1,
    max_steps: int | None = None,
    trace_fn: TraceFn | None = None,
    plan_batch_size: int | None = None,
) -> RolloutResult:
    """Runs chunked episodes on a batch of env states until every one has ended.

    Args:
      step_fn: batched env step, `(states (B, ...), actions (B, d_a)) -> states`; its states carry
        `obs`, `done` `(B,)` and `metrics["success"]` `(B,)` (MuJoCo Playground layout).
      plan_fn: one base-policy call on the batch: `(states, key) -> (chunk (B, H, d_a), features)`;
        a base policy reads `states.obs` only.
      horizon_fn: `(decision_index (B,), features, key) -> (steps (B,) int32, record)`; steps are
        clipped to [1, H].
      state: batched initial states (from a vmapped `reset`).
      key: PRNG key; the planner call at block k uses `fold_in(key, k)`.
      num_decisions: D, decision slots per env (see `num_decisions_needed`); an env that would
        need more stops where it is (as the lockstep design did).
      block_size: control steps between planner checks (static); see the module docstring.
      max_steps: bound on control steps (static); defaults to `num_decisions * H`. Episodes end
        by themselves at the env's step limit, so this only guards a step_fn that never ends.
      trace_fn: if given, `trace_fn(states)` is recorded after reset and after every control step
        (for videos); needs `max_steps`.
      plan_batch_size: K (static). None plans on the whole batch at a boundary; K < B gathers the
        envs that need a chunk into passes of K (as many as needed) and runs the planner on those
        only, scattering chunks and features back. `horizon_fn` still sees the whole batch (its
        rows for the other envs are ignored). Same results for a deterministic planner; cheaper
        when few envs replan at once (training: about 1 in 5 at a boundary).
    Returns:
      RolloutResult.
    """
    if block_size < 1:
        raise ValueError(f"block_size must be >= 1, got {block_size}")
    batch = state.done.shape[0]
    chunk_shape, feature_shapes = jax.eval_shape(plan_fn, state, key)
    horizon = chunk_shape.shape[1]
    _, record_shapes = jax.eval_shape(
        lambda f, k: horizon_fn(jnp.zeros((batch,), jnp.int32), f, k), feature_shapes, key
    )
    if max_steps is None:
        if trace_fn is not None:
            raise ValueError("trace_fn needs max_steps (the episode's step limit)")
        max_steps = num_decisions * horizon
    max_blocks = -(-max_steps // block_size)
    rows = jnp.arange(batch)

    def zeros(shape_tree, lead):
        return jax.tree_util.tree_map(lambda s: jnp.zeros(lead + s.shape[1:], s.dtype), shape_tree)

    def running(carry: _Carry) -> jax.Array:
        return (carry.state.done <= 0) & ~carry.stalled

    def decide_horizons(decisions, features, horizon_key):
        steps, record = horizon_fn(decisions, features, horizon_key)
        return jnp.clip(jnp.asarray(steps, jnp.int32), 1, horizon), record

    def plan(states, decisions, need, block_key):
        """A chunk, features and horizon for every env (one planner call on the batch)."""
        del need
        plan_key, horizon_key = jax.random.split(block_key)
        chunk, features = plan_fn(states, plan_key)
        steps, record = decide_horizons(decisions, features, horizon_key)
        return chunk.astype(chunk_shape.dtype), steps, record

    compact = plan_batch_size is not None and plan_batch_size < batch
    if compact:
        k_batch = int(plan_batch_size)
        if k_batch < 1:
            raise ValueError(f"plan_batch_size must be >= 1, got {plan_batch_size}")
        padded = -(-batch // k_batch) * k_batch
        chunk_dtype = chunk_shape.dtype

        def plan_compacted(states, decisions, need, block_key):
            """Planner passes over the envs in `need` only, K at a time."""
            plan_key, horizon_key = jax.random.split(block_key)
            count = jnp.sum(need.astype(jnp.int32))
            order = jnp.argsort(jnp.where(need, 0, 1), stable=True)  # the needing envs first
            order = jnp.concatenate([order, jnp.zeros((padded - batch,), order.dtype)])
            buffers = (jnp.zeros(chunk_shape.shape, chunk_dtype), zeros(feature_shapes, (batch,)))

            def one_pass(p, buffers):
                rows_p = jax.lax.dynamic_slice(order, (p * k_batch,), (k_batch,))
                valid = p * k_batch + jnp.arange(k_batch) < count
                sub = jax.tree_util.tree_map(lambda x: x[rows_p], states)
                chunk, features = plan_fn(sub, jax.random.fold_in(plan_key, p))
                target = jnp.where(valid, rows_p, batch)  # out of range: dropped
                return jax.tree_util.tree_map(lambda buf, v: buf.at[target].set(v.astype(buf.dtype), mode="drop"),
                                              buffers, (chunk, features))

            chunk, features = jax.lax.fori_loop(0, -(-count // k_batch), one_pass, buffers)
            steps, record = decide_horizons(decisions, features, horizon_key)
            return chunk, steps, record

    planner = plan_compacted if compact else plan

    def skip(states, decisions, need, block_key):
        del states, decisions, need, block_key
        return (jnp.zeros(chunk_shape.shape, chunk_shape.dtype), jnp.ones((batch,), jnp.int32),
                zeros(record_shapes, (batch,)))

    def run_block(carry: _Carry) -> _Carry:
        block_key = jax.random.fold_in(key, carry.block)
        live = running(carry)
        out_of_prefix = carry.position >= carry.horizon
        stalled = carry.stalled | (live & out_of_prefix & (carry.decisions >= num_decisions))
        need = live & out_of_prefix & (carry.decisions < num_decisions)
        any_need = jnp.any(need)
        chunk, steps, record = jax.lax.cond(any_need, planner, skip, carry.state, carry.decisions, need, block_key)
        slot = jnp.where(need, carry.decisions, num_decisions)  # out of range: dropped
        steps_chosen = carry.steps_chosen.at[rows, slot].set(steps, mode="drop")
        records = jax.tree_util.tree_map(lambda buf, new: buf.at[rows, slot].set(new, mode="drop"),
                                         carry.records, record)
        carry = carry.replace(
            chunk=_select(need, chunk, carry.chunk),
            position=jnp.where(need, 0, carry.position),
            horizon=jnp.where(need, steps, carry.horizon),
            decisions=carry.decisions + need.astype(jnp.int32),
            stalled=stalled,
            steps_chosen=steps_chosen,
            records=records,
            planner_calls=carry.planner_calls + any_need.astype(jnp.int32),
        )

        def control_step(inner, offset):
            carry, replanned = inner
            execute = running(carry) & (carry.position < carry.horizon)
            action = jnp.take_along_axis(
                carry.chunk, jnp.minimum(carry.position, horizon - 1)[:, None, None], axis=1
            )[:, 0]
            next_state = step_fn(carry.state, action)
            new = carry.replace(
                state=_select(execute, next_state, carry.state),
                position=carry.position + execute.astype(jnp.int32),
                executed=carry.executed + execute.astype(jnp.int32),
            )
            if trace_fn is not None:
                t = carry.block * block_size + offset
                row = lambda buf, value: jax.lax.dynamic_update_index_in_dim(buf, value, t, axis=1)
                states_buf, replan_buf, horizon_buf, index_buf, exec_buf = carry.trace
                new = new.replace(trace=(
                    jax.tree_util.tree_map(lambda b, v: jax.lax.dynamic_update_index_in_dim(b, v, t + 1, 1),
                                           states_buf, trace_fn(new.state)),
                    row(replan_buf, replanned & execute),
                    row(horizon_buf, carry.horizon),
                    row(index_buf, carry.decisions - 1),
                    row(exec_buf, execute),
                ))
            return (new, jnp.zeros_like(replanned)), None

        (carry, _), _ = jax.lax.scan(control_step, (carry, need), jnp.arange(block_size))
        return carry.replace(block=carry.block + 1)

    def keep_going(carry: _Carry) -> jax.Array:
        return jnp.any(running(carry)) & (carry.block < max_blocks)

    trace = ()
    if trace_fn is not None:
        first = trace_fn(state)
        states_buf = jax.tree_util.tree_map(
            lambda x: jnp.zeros((batch, max_steps + block_size + 1) + x.shape[1:], x.dtype).at[:, 0].set(x), first)
        length = max_steps + block_size
        trace = (states_buf, jnp.zeros((batch, length), bool), jnp.zeros((batch, length), jnp.int32),
                 jnp.zeros((batch, length), jnp.int32), jnp.zeros((batch, length), bool))
    zeros_b = jnp.zeros((batch,), jnp.int32)
    init = _Carry(
        state=state,
        chunk=jnp.zeros(chunk_shape.shape, chunk_shape.dtype),
        position=zeros_b,
        horizon=zeros_b,  # position >= horizon: every env takes a chunk at the first boundary
        decisions=zeros_b,
        stalled=jnp.zeros((batch,), bool),
        executed=zeros_b,
        steps_chosen=jnp.zeros((batch, num_decisions), jnp.int32),
        records=zeros(record_shapes, (batch, num_decisions)),
        block=jnp.zeros((), jnp.int32),
        planner_calls=jnp.zeros((), jnp.int32),
        trace=trace,
    )
    final = jax.lax.while_loop(keep_going, run_block, init)
    decision_mask = jnp.arange(num_decisions)[None, :] < final.decisions[:, None]
    rollout_trace = None
    if trace_fn is not None:
        states_buf, replan_buf, horizon_buf, index_buf, exec_buf = final.trace
        cut = lambda x: x[:, :max_steps]
        rollout_trace = RolloutTrace(
            states=jax.tree_util.tree_map(lambda x: x[:, : max_steps + 1], states_buf),
            replan=cut(replan_buf), horizon=cut(horizon_buf), chunk_index=cut(index_buf), executed=cut(exec_buf),
        )
    return RolloutResult(
        final_state=final.state,
        success=jnp.asarray(final.state.metrics["success"], jnp.float32),
        calls=final.decisions,
        executed_steps=final.executed,
        decision_mask=decision_mask,
        steps_chosen=final.steps_chosen,
        records=final.records,
        simulated_steps=final.block * block_size,
        planner_calls=final.planner_calls,
        trace=rollout_trace,
    )


def phase_shift_horizon_fn(phase: jax.Array, horizon: int) -> HorizonFn:
    """Fixed horizon E with phase phi (docs/INTERFACES.md, section 2): the first chunk executes phi actions,
    every later chunk E. `phase` is `()` or `(B,)` int32 in 1..E."""

    def horizon_fn(decision_index, features, key):
        del features, key
        steps = jnp.where(decision_index == 0, phase, horizon)
        return jnp.broadcast_to(steps, decision_index.shape).astype(jnp.int32), ()

    return horizon_fn
