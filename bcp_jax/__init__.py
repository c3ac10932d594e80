"""bcp-jax: the Bernoulli-Continuation Policy (BCP) in JAX.

A pure-function library: every formula of the paper has one implementation here, imported by the
training loop, the evaluation scripts and the tests alike.
"""

from bcp_jax.config import (
    BCPConfig,
    ConfigError,
    GRPOConfig,
    HeadConfig,
    HorizonConfig,
    OptimConfig,
    RewardConfig,
    apply_overrides,
    from_dict,
    load_config,
    to_dict,
)
from bcp_jax.distribution import (
    HEAD_KINDS,
    categorical_log_probs,
    continuation_log_probs,
    horizon_entropy,
    horizon_log_probs,
    sample_horizon,
    selected_log_prob,
)
from bcp_jax.grpo import ADVANTAGE_EPS, group_advantages, grpo_loss
from bcp_jax.heads import ContinuationHead, count_params
from bcp_jax.horizons import horizon_steps, validate_horizons
from bcp_jax.reward import replanning_efficiency_reward, success_reward

__version__ = "0.1.0"

__all__ = [
    "ADVANTAGE_EPS",
    "BCPConfig",
    "ConfigError",
    "ContinuationHead",
    "GRPOConfig",
    "HEAD_KINDS",
    "HeadConfig",
    "HorizonConfig",
    "OptimConfig",
    "RewardConfig",
    "apply_overrides",
    "categorical_log_probs",
    "continuation_log_probs",
    "count_params",
    "from_dict",
    "group_advantages",
    "grpo_loss",
    "horizon_entropy",
    "horizon_log_probs",
    "horizon_steps",
    "load_config",
    "replanning_efficiency_reward",
    "sample_horizon",
    "selected_log_prob",
    "success_reward",
    "to_dict",
    "validate_horizons",
]
