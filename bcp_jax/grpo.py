"""GRPO with a fixed-horizon reference rollout (paper Sec. 3.3, Eq. 6-7).

Group advantages follow RLinf's GRPO (the paper's framework): mean and *sample* standard deviation
(ddof=1, as torch's `Tensor.std`) over the G rewards of a group, the reference included, with
`ADVANTAGE_EPS` added to the std. The clipped surrogate follows google/tunix `algo_core.py` and
DAPO: asymmetric clip (0.2 / 0.28) and a token-mean over every valid decision of the batch.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

# Added to the group std so a group of equal rewards gives zero advantages, not NaN (RLinf: 1e-6).
ADVANTAGE_EPS = 1e-6
# Sample std (N-1 denominator), as RLinf / torch.std compute the GRPO group statistics.
ADVANTAGE_STD_DDOF = 1
# exp() of a log-ratio above this overflows float32's useful range; clipping it changes no ratio
# that the surrogate's clip range does not already cap.
MAX_LOG_RATIO = 20.0


def group_advantages(rewards: jax.Array, ref_reward: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Group-normalised advantages anchored by the reference rollout.

    A_i = (R_i - mean(R)) / (std(R) + ADVANTAGE_EPS) with R = {R_1..R_{G-1}, R_ref}.

    Args:
      rewards: `(..., G-1)` rewards of the adaptive rollouts of each group.
      ref_reward: `(...)` reward of each group's reference rollout (its success S_ref).
    Returns:
      advantages: `(..., G-1)` float32 (zeros for invalid groups);
      valid: `(...)` bool, False where all G rewards (reference included) are 0: such groups are
        dropped from the update.
    """
    rewards = jnp.asarray(rewards, jnp.float32)
    ref_reward = jnp.asarray(ref_reward, jnp.float32)
    chex.assert_equal_shape_prefix((rewards, ref_reward), ref_reward.ndim)
    if rewards.ndim != ref_reward.ndim + 1:
        raise ValueError(
            f"rewards must be (..., G-1) and ref_reward (...); got {rewards.shape} and {ref_reward.shape}"
        )
    group = jnp.concatenate([rewards, ref_reward[..., None]], axis=-1)  # (..., G)
    if group.shape[-1] < 2:
        raise ValueError(f"a group needs G >= 2 rewards (G-1 >= 1 adaptive rollouts), got G={group.shape[-1]}")
    mean = jnp.mean(group, axis=-1, keepdims=True)
    std = jnp.std(group, axis=-1, keepdims=True, ddof=ADVANTAGE_STD_DDOF)
    advantages = (rewards - mean) / (std + ADVANTAGE_EPS)
    valid = jnp.any(group != 0.0, axis=-1)
    return jnp.where(valid[..., None], advantages, 0.0), valid


def grpo_loss(
    logp_new: jax.Array,
    logp_old: jax.Array,
    advantages: jax.Array,
    mask: jax.Array,
    clip_low: float = 0.2,
    clip_high: float = 0.28,
    entropy: jax.Array | None = None,
    entropy_coef: float = 0.05,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Per-decision clipped surrogate, averaged over all valid decisions, minus an entropy bonus.

    loss = -(1 / sum(mask)) * sum_t mask_t * min(r_t A_t, clip(r_t, 1 - clip_low, 1 + clip_high) A_t)
           - entropy_coef * (1 / sum(mask)) * sum_t mask_t * entropy_t,   r_t = exp(logp_new - logp_old).

    Args:
      logp_new: `(...)` log pi_theta(E_t | s_t) of the stored decisions (e.g. `(B, T)`).
      logp_old: `(...)` log pi_theta_old of the same decisions (those that were sampled).
      advantages: broadcastable to `logp_new` (a trajectory's advantage is shared by its decisions:
        pass `(B, 1)` for `(B, T)` decisions).
      mask: `(...)` 1 for a real decision of a valid group, 0 for padding / dropped groups.
      clip_low, clip_high: the asymmetric clip range; clip_high < clip_low is refused.
      entropy: optional `(...)` entropy of the current horizon distribution per decision.
      entropy_coef: weight of the entropy bonus.
    Returns:
      (loss scalar, metrics): a dict of scalars averaged over valid decisions: "policy_loss",
      "entropy" (mean entropy; 0 without `entropy`), "clip_fraction", "approx_kl", "ratio_mean",
      "num_decisions".
    """
    if clip_low < 0 or clip_high < 0:
        raise ValueError(f"clip ranges must be >= 0, got clip_low={clip_low}, clip_high={clip_high}")
    if clip_high < clip_low:
        raise ValueError(
            f"clip_high ({clip_high}) must be >= clip_low ({clip_low}) (DAPO's clip-higher); "
            "swap them or use equal values for symmetric PPO clipping"
        )
    chex.assert_equal_shape((logp_new, logp_old, mask))
    mask = jnp.asarray(mask, jnp.float32)
    advantages = jnp.broadcast_to(jnp.asarray(advantages, jnp.float32), logp_new.shape)
    num_decisions = jnp.sum(mask)
    denominator = jnp.maximum(num_decisions, 1.0)

    def masked_mean(values):
        return jnp.sum(values * mask) / denominator

    log_ratio = jnp.clip(logp_new - logp_old, -MAX_LOG_RATIO, MAX_LOG_RATIO)
    ratio = jnp.exp(log_ratio)
    unclipped = ratio * advantages
    clipped = jnp.clip(ratio, 1.0 - clip_low, 1.0 + clip_high) * advantages
    surrogate = jnp.minimum(unclipped, clipped)
    policy_loss = -masked_mean(surrogate)

    if entropy is None:
        mean_entropy = jnp.zeros((), jnp.float32)
        loss = policy_loss
    else:
        chex.assert_equal_shape((entropy, logp_new))
        mean_entropy = masked_mean(entropy)
        loss = policy_loss - entropy_coef * mean_entropy

    # A decision is clipped when the clipped branch is the active (smaller) one.
    clip_fraction = masked_mean((clipped < unclipped).astype(jnp.float32))
    # k3 estimator of KL(old || new): non-negative, low variance (Schulman, "Approximating KL").
    approx_kl = masked_mean(ratio - 1.0 - log_ratio)
    metrics = {
        "policy_loss": policy_loss,
        "entropy": mean_entropy,
        "clip_fraction": clip_fraction,
        "approx_kl": jax.lax.stop_gradient(approx_kl),
        "ratio_mean": jax.lax.stop_gradient(masked_mean(ratio)),
        "num_decisions": num_decisions,
    }
    return loss, metrics
