"""A one-minute tour of the BCP maths on random base-policy features (no simulator needed).

    python scripts/demo_head.py [--config configs/default.toml] [key=value ...]

Builds the continuation head from the config, samples horizons for a batch of decisions, scores a
made-up GRPO group with the Replanning-Efficiency Reward and takes one AdamW step on the clipped
GRPO loss. Prints what each step produced.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
import optax

import bcp_jax


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="configs/default.toml", help="TOML config file")
    parser.add_argument("overrides", nargs="*", help="section.key=value overrides")
    args = parser.parse_args(argv)
    config = bcp_jax.load_config(bcp_jax.BCPConfig, args.config, args.overrides)
    candidates = config.horizons.candidates
    horizon = config.horizons.prediction_horizon
    group = config.grpo.group_size

    head = bcp_jax.ContinuationHead(
        num_candidates=len(candidates),
        kind=config.head.kind,
        width=config.head.width,
        num_layers=config.head.num_layers,
        num_heads=config.head.num_heads,
        mlp_ratio=config.head.mlp_ratio,
        init_std=config.head.init_std,
    )
    key = jax.random.key(config.seed)
    k_tokens, k_actions, k_velocity, k_init, k_sample = jax.random.split(key, 5)
    batch = group - 1
    tokens = jax.random.normal(k_tokens, (batch, 6, 64))
    actions = jax.random.normal(k_actions, (batch, horizon, 5))
    velocity = jax.random.normal(k_velocity, (batch, horizon, 5))
    params = head.init(k_init, tokens, actions, velocity)
    print(f"head: kind={config.head.kind}, {config.head.num_layers} layers, width {config.head.width}, "
          f"{bcp_jax.count_params(params):,} parameters, candidates {list(candidates)}")

    def log_probs_fn(p):
        logits = head.apply(p, tokens, actions, velocity)
        return bcp_jax.horizon_log_probs(logits, config.head.kind, config.grpo.temperature)

    log_probs = log_probs_fn(params)
    index = bcp_jax.sample_horizon(k_sample, log_probs)
    print("P(E = e_k) of decision 0:", np.round(np.exp(np.asarray(log_probs[0])), 3), "sums to", float(jnp.exp(log_probs[0]).sum()))
    print("sampled horizons:", np.asarray(bcp_jax.horizon_steps(index, candidates)).tolist())

    # A made-up group: each adaptive rollout made `calls` base-policy calls; the reference made 12.
    success = jnp.array([1, 1, 0, 1, 1, 0, 1][:batch], jnp.float32)
    calls = jnp.array([9, 12, 14, 16, 10, 20, 8][:batch], jnp.float32)
    if config.reward.kind == "rer":
        rewards = bcp_jax.replanning_efficiency_reward(success, calls, 12.0, config.reward.delta_plus, config.reward.delta_minus)
    else:
        rewards = bcp_jax.success_reward(success)
    advantages, valid = bcp_jax.group_advantages(rewards[None], jnp.ones((1,)))
    print("rewards:", [round(float(r), 3) for r in rewards])
    print("advantages (reference succeeded):", [round(float(a), 3) for a in advantages[0]], "valid:", bool(valid[0]))

    logp_old = bcp_jax.selected_log_prob(log_probs, index)

    def loss_fn(p):
        new_log_probs = log_probs_fn(p)
        logp_new = bcp_jax.selected_log_prob(new_log_probs, index)
        return bcp_jax.grpo_loss(
            logp_new, logp_old, advantages[0], jnp.ones_like(logp_new),
            config.grpo.clip_low, config.grpo.clip_high,
            bcp_jax.horizon_entropy(new_log_probs), config.grpo.entropy_coef,
        )

    optimizer = optax.chain(
        optax.clip_by_global_norm(config.optim.grad_clip),
        optax.adamw(config.optim.learning_rate, weight_decay=config.optim.weight_decay),
    )
    opt_state = optimizer.init(params)
    (loss, metrics), grads = jax.jit(jax.value_and_grad(loss_fn, has_aux=True))(params)
    updates, opt_state = optimizer.update(grads, opt_state, params)
    params = optax.apply_updates(params, updates)
    loss_after, _ = jax.jit(loss_fn)(params)
    print(f"GRPO loss {float(loss):.5f} -> {float(loss_after):.5f} after one AdamW step; "
          f"entropy {float(metrics['entropy']):.3f}, clip fraction {float(metrics['clip_fraction']):.2f}")


if __name__ == "__main__":
    main()
