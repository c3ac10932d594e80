"""BCP training: GRPO with a fixed-horizon reference rollout, rollout and update in one jitted step.

Reads top to bottom like the paper's algorithm (Sec. 3.3):

  1. sample `rollout_epochs x I` task instances; replicate each G times (G-1 adaptive rollouts + 1
     reference), so all members of a group start from the same initial state;
  2. one batched chunked rollout (`bcp_jax.rollout.chunked_rollout`, simulating only executed
     steps): adaptive members sample horizons from the head at the sampling temperature, the
     reference executes the fixed horizon (E = e_M unless configured);
  3. trajectory rewards (RER or success only), group advantages with the reference inside the
     statistics; all-zero groups dropped;
  4. `update_epochs` passes of clipped-surrogate minibatches of `batch_decisions` decisions over
     the recorded base-policy features (no base-policy forward pass in the update). A step whose
     loss, gradients or new parameters are not finite is not applied (`guard/nonfinite`).

The paper's rollout epochs (4) all use the same head parameters, so they are collected as one
batch of `rollout_epochs x I x G` envs: the same episodes as four sequential collections, in one
rollout.

`make_train_step(...)` returns pure `init(key) -> TrainState` and `train_step(TrainState) ->
(TrainState, metrics)`; `make_train(...)` scans the step over a whole run (`train(key)`, one
program: `jax.vmap` it over seeds). `bcp_jax.run_loop.train` is the library run loop (checkpoints,
metrics, resume, time limit) that `train.py` calls; this module knows nothing of files.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from bcp_jax.config import BCPConfig, OptimConfig
from bcp_jax.distribution import horizon_entropy, selected_log_prob
from bcp_jax.grpo import group_advantages, grpo_loss
from bcp_jax.heads import ContinuationHead, make_head
from bcp_jax.policy import head_log_probs_fn, make_horizon_policy
from bcp_jax.reward import replanning_efficiency_reward, success_reward
from bcp_jax.rollout import RolloutResult, block_size_for, chunked_rollout, num_decisions_needed

# policy_fn(params, obs (B, ...), key) -> {"actions" (B, H, d_a), "velocity" (B, H, d_u), "tokens" (B, N, d_v)}
BasePolicyFn = Callable[[Any, Any, jax.Array], dict]
FEATURES = ("tokens", "actions", "velocity")


@struct.dataclass
class TrainState:
    """Loop state of BCP training (head params only: the base policy is frozen).

    nonfinite_streak: consecutive training steps whose update was refused as non-finite.
    """

    params: Any
    opt_state: Any
    step: jax.Array
    key: jax.Array
    nonfinite_streak: jax.Array


@struct.dataclass
class Decision:
    """The GRPO samples of a training step, one row per decision (flat `(N, ...)` leaves).

    index: `(N,)` int32 chosen candidate; logp_old: `(N,)` its log-prob when sampled;
    features: {"tokens" (N, T, d_v), "actions" (N, H, d_a), "velocity" (N, H, d_u)} the base-policy
    features the head read; advantage: `(N,)` the trajectory's group advantage; mask: `(N,)` 1 for
    a real decision of a valid group, 0 for padding and dropped groups.
    """

    index: jax.Array
    logp_old: jax.Array
    features: dict
    advantage: jax.Array
    mask: jax.Array


class TrainFunctions(NamedTuple):
    """What `make_train_step` builds. `rollout(params, key) -> RolloutResult` and
    `learn(state, result, key)` are the two halves of `train_step` (for benchmarks)."""

    init: Callable[[jax.Array], TrainState]
    train_step: Callable[[TrainState], tuple[TrainState, dict]]
    head: ContinuationHead
    rollout: Callable[[Any, jax.Array], RolloutResult]
    learn: Callable
    num_envs: int
    num_decisions: int
    block_size: int


def make_optimizer(optim: OptimConfig) -> optax.GradientTransformation:
    """AdamW with global-norm clipping. The learning rate is a hyperparameter set before every
    minibatch update (`learning_rate_at`), so a schedule follows the run's update count."""

    def chain(learning_rate):
        return optax.chain(
            optax.clip_by_global_norm(optim.grad_clip),
            optax.adamw(learning_rate, weight_decay=optim.weight_decay),
        )

    return optax.inject_hyperparams(chain)(learning_rate=optim.learning_rate)


def learning_rate_at(optim: OptimConfig, update_index: jax.Array, total_updates: int) -> jax.Array:
    """Learning rate of optimizer update `update_index` of `total_updates` in the whole run
    (minibatch slots x update epochs x training steps): constant, or cosine decaying to zero at the
    run's last update."""
    if optim.schedule == "cosine":
        return optax.cosine_decay_schedule(optim.learning_rate, total_updates)(update_index)
    return jnp.asarray(optim.learning_rate, jnp.float32)


def minibatches(decisions: Decision, key: jax.Array, batch_size: int) -> Decision:
    """Shuffled minibatches `(num_minibatches, batch_size, ...)` of a flat Decision set.

    Real decisions come first (in random order), so the minibatches are full of them and the
    empty ones at the end can be skipped; when `batch_size` does not divide N the last minibatch
    wraps around, and the repeated entries get mask 0 so none counts twice.
    """
    total = decisions.mask.shape[0]
    batch_size = min(batch_size, total)
    num_minibatches = -(-total // batch_size)
    padded = num_minibatches * batch_size
    order = jnp.argsort(jnp.where(decisions.mask > 0, 0.0, 1.0) + jax.random.uniform(key, (total,)) * 0.5)
    if padded > total:
        order = jnp.concatenate([order, order[: padded - total]])
    shape = lambda x: x[order].reshape((num_minibatches, batch_size) + x.shape[1:])
    batches = jax.tree_util.tree_map(shape, decisions)
    repeated = jnp.arange(padded).reshape(num_minibatches, batch_size) >= total
    return batches.replace(mask=jnp.where(repeated, 0.0, batches.mask))


def _all_finite(tree) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.asarray(True)


def data_mesh(devices=None) -> jax.sharding.Mesh:
    """A 1-D mesh named "data" over `devices` (default: all visible), with an automatically
    partitioned axis: the env batch is split over it and XLA inserts the reductions."""
    devices = list(jax.devices() if devices is None else devices)
    return jax.sharding.Mesh(np.asarray(devices), ("data",), axis_types=(jax.sharding.AxisType.Auto,))


def data_sharding(mesh: jax.sharding.Mesh | None):
    """Constrains `(B, ...)` leaves to be split over the mesh's "data" axis (a no-op without one)."""
    if mesh is None:
        return lambda tree: tree
    spec = jax.sharding.PartitionSpec("data")
    sharding = jax.sharding.NamedSharding(mesh, spec)
    return lambda tree: jax.tree_util.tree_map(lambda x: jax.lax.with_sharding_constraint(x, sharding), tree)


def place_state(state: TrainState, mesh: jax.sharding.Mesh | None = None) -> TrainState:
    """Commits a fresh or restored TrainState to the devices the train step runs on (replicated
    over the mesh, else the default device).

    Why: a state built eagerly (or restored) is *uncommitted*, while the step's outputs are
    committed as soon as the step calls a `jax.export`ed base policy; the second step then sees
    other input shardings and XLA compiles the whole step again (34 s on an H100, minutes on a
    CPU). Committed from the start, the step compiles once.
    """
    if mesh is None:
        sharding = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    else:
        sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    return jax.device_put(state, sharding)


def make_train_step(
    config: BCPConfig,
    env: Any,
    policy_fn: BasePolicyFn,
    base_params: Any,
    num_instances: int | None = None,
    episode_length: int | None = None,
    mesh: jax.sharding.Mesh | None = None,
) -> TrainFunctions:
    """Builds the pure functions of BCP training on one task.

    Args:
      config: validated BCPConfig.
      env: an env with `reset(key)`, `step(state, action)`, `episode_length` (unbatched).
      policy_fn: frozen base policy `(params, obs (B, ...), key) -> {actions, velocity, tokens}`.
      base_params: its parameters (closed over as constants).
      num_instances: I, task instances (groups) per rollout epoch (default
        `config.grpo.instances_per_step`); `rollout_epochs x I x G` envs run in parallel.
      episode_length: step limit override (defaults to the env's).
      mesh: a `jax.sharding.Mesh` with a "data" axis to split the env batch over its devices
        (data parallel: the rollout is split, gradients and metrics are global means); None runs
        on the default device.
    Returns:
      TrainFunctions.
    """
    grpo = config.grpo
    candidates = config.horizons.candidates
    group = grpo.group_size
    reference_steps = config.horizons.reference_steps
    head = make_head(config.head, len(candidates))
    optimizer = make_optimizer(config.optim)
    episode_length = episode_length or env.episode_length
    num_instances = grpo.rollout_epochs * (num_instances or grpo.instances_per_step)
    num_envs = num_instances * group
    if mesh is not None and num_envs % mesh.devices.size:
        raise ValueError(f"data parallel over {mesh.devices.size} devices needs the env batch "
                         f"(rollout_epochs x instances x G = {num_envs}) to be a multiple of {mesh.devices.size}")
    num_decisions = num_decisions_needed(episode_length, min(candidates[0], reference_steps))
    block_size = block_size_for((*candidates, reference_steps))
    plan_batch = {-1: max(1, -(-num_envs // 4)), 0: None}.get(grpo.plan_batch, grpo.plan_batch)
    is_reference = (jnp.arange(num_envs) % group) == group - 1  # last member of every group
    step_fn = jax.vmap(env.step)
    shard = data_sharding(mesh)
    decide = make_horizon_policy(head, config.head.kind, candidates, grpo.temperature)
    log_probs_fn = head_log_probs_fn(head, config.head.kind, grpo.temperature)
    # Minibatch slots per training step are static: the schedule runs over all of them.
    adaptive_decisions = num_instances * (group - 1) * num_decisions
    slots_per_epoch = -(-adaptive_decisions // min(grpo.batch_decisions, adaptive_decisions))
    total_updates = config.optim.train_steps * grpo.update_epochs * slots_per_epoch

    def init(key: jax.Array) -> TrainState:
        init_key, obs_key, policy_key, key = jax.random.split(key, 4)
        obs = jax.tree_util.tree_map(lambda x: x[None], env.reset(obs_key).obs)
        features = policy_fn(base_params, obs, policy_key)
        params = head.init(init_key, *(features[name] for name in FEATURES))
        return TrainState(params=params, opt_state=optimizer.init(params), step=jnp.zeros((), jnp.int32), key=key,
                          nonfinite_streak=jnp.zeros((), jnp.int32))

    # ------------------------------------------------------------------ 1-2. grouped rollout
    def rollout(params, key) -> RolloutResult:
        instance_key, rollout_key = jax.random.split(key)
        instance_keys = jax.random.split(instance_key, num_instances)
        # Every member of a group starts from the same instance (same reset key).
        states = shard(jax.vmap(env.reset)(jnp.repeat(instance_keys, group, axis=0)))

        def plan_fn(states, key):
            features = policy_fn(base_params, states.obs, key)
            return features["actions"], {name: features[name] for name in FEATURES}

        def horizon_fn(decision_index, features, key):
            del decision_index
            decision = decide(params, features, key)
            steps = jnp.where(is_reference, reference_steps, decision.steps)
            return steps, {"index": decision.index, "logp_old": decision.log_prob, **features}

        return chunked_rollout(step_fn, plan_fn, horizon_fn, states, rollout_key, num_decisions,
                               block_size=block_size, max_steps=episode_length, plan_batch_size=plan_batch)

    # ------------------------------------------------------------------ 3. rewards and advantages
    def score(result: RolloutResult):
        by_group = lambda x: x.reshape((num_instances, group) + x.shape[1:])
        success, calls = by_group(result.success), by_group(result.calls)
        adaptive_success, reference_success = success[:, :-1], success[:, -1]
        if config.reward.kind == "rer":
            rewards = replanning_efficiency_reward(
                adaptive_success, calls[:, :-1], calls[:, -1:], config.reward.delta_plus, config.reward.delta_minus
            )
        else:
            rewards = success_reward(adaptive_success)
        # The reference's reward is its success (eta_ref = 0).
        advantages, valid = group_advantages(rewards, reference_success)
        return rewards, advantages, valid

    def decisions_of(result: RolloutResult, advantages, valid) -> Decision:
        """The adaptive members' decisions as a flat set; a trajectory's advantage is shared by its
        decisions, the reference contributes none."""
        adaptive = lambda x: x.reshape((num_instances, group) + x.shape[1:])[:, :-1]
        flat = lambda x: x.reshape((-1,) + x.shape[3:])
        records = jax.tree_util.tree_map(lambda x: flat(adaptive(x)), result.records)
        mask = adaptive(result.decision_mask) & valid[:, None, None]
        return Decision(
            index=records["index"],
            logp_old=records["logp_old"],
            features={name: records[name] for name in FEATURES},
            advantage=flat(jnp.broadcast_to(advantages[..., None], mask.shape)),
            mask=flat(mask).astype(jnp.float32),
        )

    # ------------------------------------------------------------------ 4. clipped-surrogate updates
    def loss_fn(params, batch: Decision):
        log_probs = log_probs_fn(params, batch.features)
        logp_new = selected_log_prob(log_probs, batch.index)
        return grpo_loss(logp_new, batch.logp_old, batch.advantage, batch.mask, grpo.clip_low, grpo.clip_high,
                         horizon_entropy(log_probs), grpo.entropy_coef)

    def update(params, opt_state, decisions: Decision, key, train_step_index):
        epoch_keys = jax.random.split(key, grpo.update_epochs)

        def epoch(carry, epoch_input):
            epoch_index, epoch_key = epoch_input
            batches = minibatches(decisions, epoch_key, grpo.batch_decisions)

            def minibatch(carry, slot_input):
                slot, batch = slot_input
                params, opt_state = carry
                has_data = jnp.sum(batch.mask) > 0

                def apply(params, opt_state):
                    (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, batch)
                    update_index = (train_step_index * grpo.update_epochs + epoch_index) * slots_per_epoch + slot
                    hyper = dict(opt_state.hyperparams, learning_rate=learning_rate_at(
                        config.optim, update_index, total_updates))
                    opt_state = opt_state._replace(hyperparams=hyper)
                    updates, opt_state = optimizer.update(grads, opt_state, params)
                    metrics = dict(metrics, loss=loss, grad_norm=optax.tree.norm(grads),
                                   finite=_all_finite((loss, grads)).astype(jnp.float32))
                    return optax.apply_updates(params, updates), opt_state, metrics

                def skip(params, opt_state):
                    # A minibatch without a real decision must not move the weights (AdamW's decay
                    # would), and costs no gradient: the real decisions sort first.
                    shapes = jax.eval_shape(apply, params, opt_state)[2]
                    return params, opt_state, jax.tree_util.tree_map(
                        lambda s: jnp.ones(s.shape, s.dtype), shapes)

                params, opt_state, metrics = jax.lax.cond(has_data, apply, skip, params, opt_state)
                return (params, opt_state), (metrics, has_data)

            slots = jnp.arange(batches.mask.shape[0])
            return jax.lax.scan(minibatch, carry, (slots, batches))

        (params, opt_state), (metrics, has_data) = jax.lax.scan(
            epoch, (params, opt_state), (jnp.arange(grpo.update_epochs), epoch_keys))
        weight = has_data.astype(jnp.float32)
        mean = lambda x: jnp.sum(x * weight) / jnp.maximum(jnp.sum(weight), 1.0)
        finite = jnp.all(jnp.where(has_data, metrics.pop("finite") > 0, True))
        return params, opt_state, {name: mean(value) for name, value in metrics.items()}, finite

    def learn(state: TrainState, result: RolloutResult, update_key):
        """Steps 3-4 on a finished rollout: -> (new TrainState without the key split, metrics)."""
        rewards, advantages, valid = score(result)
        decisions = decisions_of(result, advantages, valid)
        params, opt_state, loss_metrics, finite = update(state.params, state.opt_state, decisions, update_key,
                                                          state.step)
        finite = finite & _all_finite(params)
        # Guard: a non-finite step is not applied; the run loop stops after three in a row.
        params = jax.tree_util.tree_map(lambda new, old: jnp.where(finite, new, old), params, state.params)
        opt_state = jax.tree_util.tree_map(lambda new, old: jnp.where(finite, new, old), opt_state, state.opt_state)
        streak = jnp.where(finite, 0, state.nonfinite_streak + 1)

        by_group = lambda x: x.reshape(num_instances, group)
        adaptive = lambda x: x.reshape((num_instances, group) + x.shape[1:])[:, :-1]
        adaptive_mask = adaptive(result.decision_mask)
        chosen = adaptive(result.steps_chosen)
        metrics = {
            "charts/success_rate": jnp.mean(by_group(result.success)[:, :-1]),
            "charts/reference_success_rate": jnp.mean(by_group(result.success)[:, -1]),
            "charts/calls": jnp.mean(by_group(result.calls)[:, :-1]),
            "charts/reference_calls": jnp.mean(by_group(result.calls)[:, -1]),
            "charts/executed_steps": jnp.mean(by_group(result.executed_steps)[:, :-1]),
            "charts/mean_horizon": jnp.sum(chosen * adaptive_mask) / jnp.maximum(jnp.sum(adaptive_mask), 1),
            "charts/reward": jnp.mean(rewards),
            "charts/valid_groups": jnp.mean(valid.astype(jnp.float32)),
            "charts/learning_rate": params_lr(opt_state),
            "perf/executed_env_steps": jnp.sum(result.executed_steps).astype(jnp.float32),
            "perf/simulated_env_steps": (result.simulated_steps * num_envs).astype(jnp.float32),
            "guard/nonfinite": 1.0 - finite.astype(jnp.float32),
            **{f"losses/{name}": value for name, value in loss_metrics.items()},
        }
        return state.replace(params=params, opt_state=opt_state, step=state.step + 1, nonfinite_streak=streak), metrics

    def params_lr(opt_state):
        return jnp.asarray(opt_state.hyperparams["learning_rate"], jnp.float32)

    def train_step(state: TrainState):
        key, rollout_key, update_key = jax.random.split(state.key, 3)
        result = rollout(state.params, rollout_key)
        new_state, metrics = learn(state, result, update_key)
        return new_state.replace(key=key), metrics

    return TrainFunctions(init, train_step, head, rollout, learn, num_envs, num_decisions, block_size)


def make_train(config: BCPConfig, env: Any, policy_fn: BasePolicyFn, base_params: Any,
               num_steps: int | None = None, **kwargs):
    """A whole run as one program (PureJaxRL's `make_train`): `train(key) -> (TrainState, metrics)`
    with metrics stacked over `num_steps` (default `optim.train_steps`) training steps.
    `jax.jit(jax.vmap(train))(keys)` trains several seeds at once."""
    functions = make_train_step(config, env, policy_fn, base_params, **kwargs)
    num_steps = num_steps or config.optim.train_steps

    def train(key: jax.Array):
        state = functions.init(key)
        return jax.lax.scan(lambda state, _: functions.train_step(state), state, None, length=num_steps)

    return train

