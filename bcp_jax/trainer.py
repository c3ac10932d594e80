"""BCP training: GRPO with a fixed-horizon reference rollout, rollout and update in one jitted step.

Reads top to bottom like the paper's algorithm (Sec. 3.3):

  1. sample I task instances; replicate each G times (G-1 adaptive rollouts + 1 reference), so all
     members of a group start from the same initial state;
  2. one batched chunked rollout: adaptive members sample horizons from the head at the sampling
     temperature, the reference executes the fixed horizon (E = e_M unless configured);
  3. trajectory rewards (RER or success only), group advantages with the reference inside the
     statistics; all-zero groups dropped;
  4. `update_epochs` passes of clipped-surrogate minibatches of `batch_decisions` decisions over
     the recorded base-policy features (no base-policy forward pass in the update).

`make_train_step(...)` returns pure `init(key) -> TrainState` and
`train_step(TrainState) -> (TrainState, metrics)`; jit the step once and loop in Python (checkpoints,
progress), or `jax.lax.scan` it for a whole run in one program (vmap over seeds for free).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from bcp_jax.config import BCPConfig, HeadConfig, OptimConfig
from bcp_jax.distribution import horizon_entropy, horizon_log_probs, sample_horizon, selected_log_prob
from bcp_jax.grpo import group_advantages, grpo_loss
from bcp_jax.heads import ContinuationHead
from bcp_jax.reward import replanning_efficiency_reward, success_reward
from bcp_jax.rollout import chunked_rollout, num_decisions_needed

BasePolicyFn = Callable[[Any, Any, jax.Array], dict]


@struct.dataclass
class TrainState:
    """Loop state of BCP training (head params only: the base policy is frozen)."""

    params: Any
    opt_state: Any
    step: jax.Array
    key: jax.Array


def make_head(head: HeadConfig, num_candidates: int) -> ContinuationHead:
    """The continuation (or softmax) head a config describes."""
    return ContinuationHead(
        num_candidates=num_candidates,
        kind=head.kind,
        width=head.width,
        num_layers=head.num_layers,
        num_heads=head.num_heads,
        mlp_ratio=head.mlp_ratio,
        init_std=head.init_std,
    )


def make_optimizer(optim: OptimConfig) -> optax.GradientTransformation:
    """AdamW with global-norm clipping; constant or cosine learning rate over the optimizer steps."""
    if optim.schedule == "cosine":
        learning_rate = optax.cosine_decay_schedule(optim.learning_rate, optim.train_steps)
    else:
        learning_rate = optim.learning_rate
    return optax.chain(
        optax.clip_by_global_norm(optim.grad_clip),
        optax.adamw(learning_rate, weight_decay=optim.weight_decay),
    )


def make_train_step(
    config: BCPConfig,
    env: Any,
    policy_fn: BasePolicyFn,
    base_params: Any,
    num_instances: int,
    episode_length: int | None = None,
):
    """Builds the pure functions of BCP training on one task.

    Args:
      config: validated BCPConfig.
      env: an envs_mjx env (`reset(key)`, `step(state, action)`, `episode_length`), unbatched.
      policy_fn: frozen base policy `(params, obs (B, ...), key) -> {actions, velocity, tokens}`.
      base_params: its parameters (closed over as constants).
      num_instances: I, task instances (groups) per training step; I * G envs run in parallel.
      episode_length: step limit override (defaults to the env's).
    Returns:
      (init, train_step, head): `init(key) -> TrainState`, `train_step(state) -> (state, metrics)`.
    """
    candidates = config.horizons.candidates
    group = config.grpo.group_size
    reference_steps = config.horizons.reference_steps
    head = make_head(config.head, len(candidates))
    optimizer = make_optimizer(config.optim)
    episode_length = episode_length or env.episode_length
    num_decisions = num_decisions_needed(episode_length, min(candidates[0], reference_steps))
    num_envs = num_instances * group
    is_reference = (jnp.arange(num_envs) % group) == group - 1  # last member of every group
    candidate_steps = jnp.asarray(candidates, jnp.int32)
    step_fn = jax.vmap(env.step)

    def head_log_probs(params, features):
        logits = head.apply(params, features["tokens"], features["actions"], features["velocity"])
        return horizon_log_probs(logits, config.head.kind, config.grpo.temperature)

    def init(key: jax.Array) -> TrainState:
        init_key, obs_key, policy_key, key = jax.random.split(key, 4)
        obs = jax.tree_util.tree_map(lambda x: x[None], env.reset(obs_key).obs)
        features = policy_fn(base_params, obs, policy_key)
        params = head.init(init_key, features["tokens"], features["actions"], features["velocity"])
        return TrainState(params=params, opt_state=optimizer.init(params), step=jnp.zeros((), jnp.int32), key=key)

    # ------------------------------------------------------------------ 1-2. grouped rollout
    def rollout(params, key):
        instance_key, rollout_key = jax.random.split(key)
        instance_keys = jax.random.split(instance_key, num_instances)
        # Every member of a group starts from the same instance (same reset key).
        states = jax.vmap(env.reset)(jnp.repeat(instance_keys, group, axis=0))

        def plan_fn(states, key):
            features = policy_fn(base_params, states.obs, key)
            return features["actions"], features

        def horizon_fn(decision_index, features, key):
            log_probs = head_log_probs(params, features)
            index = sample_horizon(key, log_probs)
            steps = jnp.where(is_reference, reference_steps, candidate_steps[index])
            record = {
                "index": index,
                "logp_old": selected_log_prob(log_probs, index),
                "tokens": features["tokens"],
                "actions": features["actions"],
                "velocity": features["velocity"],
            }
            return steps, record

        return chunked_rollout(step_fn, plan_fn, horizon_fn, states, rollout_key, num_decisions)

    # ------------------------------------------------------------------ 3. rewards and advantages
    def score(result):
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

    # ------------------------------------------------------------------ 4. clipped-surrogate updates
    def loss_fn(params, batch):
        log_probs = head_log_probs(params, batch)
        logp_new = selected_log_prob(log_probs, batch["index"])
        return grpo_loss(
            logp_new,
            batch["logp_old"],
            batch["advantage"],
            batch["mask"],
            config.grpo.clip_low,
            config.grpo.clip_high,
            horizon_entropy(log_probs),
            config.grpo.entropy_coef,
        )

    def update(params, opt_state, decisions, key):
        total = decisions["mask"].shape[0]
        batch_size = min(config.grpo.batch_decisions, total)
        num_minibatches = -(-total // batch_size)
        padded = num_minibatches * batch_size

        def epoch(carry, epoch_key):
            params, opt_state = carry
            # Real decisions first (in random order), so minibatches are full of them; padding and
            # dropped decisions sort last.
            order = jnp.argsort(jnp.where(decisions["mask"] > 0, 0.0, 1.0) + jax.random.uniform(epoch_key, (total,)) * 0.5)
            order = jnp.concatenate([order, order[: padded - total]]) if padded > total else order
            shuffled = jax.tree_util.tree_map(lambda x: x[order].reshape((num_minibatches, batch_size) + x.shape[1:]), decisions)
            if padded > total:  # the wrapped-around entries must not count twice
                duplicate = jnp.arange(padded).reshape(num_minibatches, batch_size) >= total
                shuffled["mask"] = jnp.where(duplicate, 0.0, shuffled["mask"])

            def minibatch(carry, batch):
                params, opt_state = carry
                (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, batch)
                updates, new_opt_state = optimizer.update(grads, opt_state, params)
                new_params = optax.apply_updates(params, updates)
                # A minibatch without a real decision must not move the weights (AdamW's decay would).
                has_data = metrics["num_decisions"] > 0
                keep = lambda new, old: jax.tree_util.tree_map(lambda a, b: jnp.where(has_data, a, b), new, old)
                metrics = dict(metrics, loss=loss)
                return (keep(new_params, params), keep(new_opt_state, opt_state)), (metrics, has_data)

            (params, opt_state), (metrics, has_data) = jax.lax.scan(minibatch, (params, opt_state), shuffled)
            return (params, opt_state), (metrics, has_data)

        epoch_keys = jax.random.split(key, config.grpo.update_epochs)
        (params, opt_state), (metrics, has_data) = jax.lax.scan(epoch, (params, opt_state), epoch_keys)
        weight = has_data.astype(jnp.float32)
        mean = lambda x: jnp.sum(x * weight) / jnp.maximum(jnp.sum(weight), 1.0)
        return params, opt_state, {name: mean(value) for name, value in metrics.items()}

    def train_step(state: TrainState):
        key, rollout_key, update_key = jax.random.split(state.key, 3)
        result = rollout(state.params, rollout_key)
        rewards, advantages, valid = score(result)

        # Adaptive decisions as a flat dataset; a trajectory's advantage is shared by its decisions.
        adaptive = lambda x: x.reshape((num_instances, group) + x.shape[1:])[:, :-1]
        flat = lambda x: x.reshape((-1,) + x.shape[3:])
        records = jax.tree_util.tree_map(lambda x: flat(adaptive(x)), result.records)
        decision_mask = adaptive(result.decision_mask) & valid[:, None, None]
        per_decision_advantage = jnp.broadcast_to(advantages[..., None], decision_mask.shape)
        decisions = {
            "index": records["index"],
            "logp_old": records["logp_old"],
            "tokens": records["tokens"],
            "actions": records["actions"],
            "velocity": records["velocity"],
            "advantage": flat(per_decision_advantage),
            "mask": flat(decision_mask).astype(jnp.float32),
        }
        params, opt_state, loss_metrics = update(state.params, state.opt_state, decisions, update_key)

        by_group = lambda x: x.reshape(num_instances, group)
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
            **{f"losses/{name}": value for name, value in loss_metrics.items()},
        }
        new_state = TrainState(params=params, opt_state=opt_state, step=state.step + 1, key=key)
        return new_state, metrics

    return init, train_step, head
