"""Frozen base policies for BCP: the protocol, the flow-matching (pi0-like) and ACT-like chunk
policies, behaviour cloning, demos, and ``jax.export`` artifacts. See docs/BASE_POLICY.md.

    from bcp_jax.base import load_policy
    policy = load_policy("flow", expect={"horizon": 50, "action_dim": 5})
    out = policy.apply(policy.params, obs, key)   # {"actions", "velocity", "tokens"}
"""
from bcp_jax.base.protocol import (
    DETERMINISTIC_KINDS,
    OUTPUT_KEYS,
    BasePolicy,
    BasePolicyFn,
    PolicySpec,
    check_observation,
    check_policy_output,
    check_spec_matches,
    is_stochastic,
    obs_shapes_from_spec,
    validate_policy,
)
from bcp_jax.base.config import BaseTrainConfig, DemoConfig, ModelConfig, load_base_config
from bcp_jax.base.bc import BaseModel, TrainState, dataset_stats, make_base_model, make_train_chunk, policy_params
from bcp_jax.base.flow_policy import FlowPolicyNet, flow_matching_loss, make_flow_policy
from bcp_jax.base.act_policy import ACTPolicyNet, chunk_l1_loss, make_act_policy
from bcp_jax.base.export import action_scale, export_policy, load_policy, read_policy_manifest, resolve_policy_path
from bcp_jax.base.demos import DemoSet, collect_demos, load_demos

__all__ = [
    "ACTPolicyNet", "BaseModel", "BasePolicy", "BasePolicyFn", "BaseTrainConfig", "DETERMINISTIC_KINDS",
    "DemoConfig", "DemoSet", "FlowPolicyNet", "ModelConfig", "OUTPUT_KEYS", "PolicySpec", "TrainState",
    "action_scale", "check_observation", "check_policy_output", "check_spec_matches", "chunk_l1_loss",
    "collect_demos", "dataset_stats", "export_policy", "flow_matching_loss", "is_stochastic",
    "load_base_config", "load_demos", "load_policy", "make_act_policy", "make_base_model",
    "make_flow_policy", "make_train_chunk", "obs_shapes_from_spec", "policy_params", "read_policy_manifest",
    "resolve_policy_path", "validate_policy",
]
