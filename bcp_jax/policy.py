"""The head's decision logic in one place (Brax's `make_inference_fn`): params -> horizon policy.

    decide = make_horizon_policy(head, head_kind, candidates, temperature, greedy=False)
    decision = decide(params, features, key)   # steps (B,), index (B,), log_prob (B,), log_probs (B, M)

Training samples at the GRPO sampling temperature; evaluation uses the same closure (the tables
sample at the training temperature, as the paper does; `greedy=True` takes the mode instead).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from bcp_jax.distribution import horizon_log_probs, sample_horizon, selected_log_prob


@struct.dataclass
class HorizonDecision:
    """One decision per env: the chosen candidate and its log-probability.

    steps: `(B,)` int32 the chosen horizon; index: `(B,)` int32 its candidate index;
    log_prob: `(B,)` log P(index); log_probs: `(B, M)` the whole horizon distribution.
    """

    steps: jax.Array
    index: jax.Array
    log_prob: jax.Array
    log_probs: jax.Array


def head_log_probs_fn(head: Any, head_kind: str, temperature: float = 1.0):
    """`(params, features) -> (B, M)` log P(E = e_k) of the head on base-policy features
    (`tokens (B, N, d_v)`, `actions (B, H, d_a)`, `velocity (B, H, d_u)`)."""

    def log_probs(params, features) -> jax.Array:
        logits = head.apply(params, features["tokens"], features["actions"], features["velocity"])
        return horizon_log_probs(logits, head_kind, temperature)

    return log_probs


def make_horizon_policy(head: Any, head_kind: str, candidates: Sequence[int], temperature: float = 1.0,
                        greedy: bool = False):
    """`(params, features, key) -> HorizonDecision`: logits -> temperature -> sample (or argmax)
    -> steps. The one implementation used by training (`bcp_jax.trainer`) and evaluation."""
    candidate_steps = jnp.asarray(candidates, jnp.int32)
    log_probs_fn = head_log_probs_fn(head, head_kind, temperature)

    def decide(params, features, key) -> HorizonDecision:
        log_probs = log_probs_fn(params, features)
        index = jnp.argmax(log_probs, -1) if greedy else sample_horizon(key, log_probs)
        index = index.astype(jnp.int32)
        return HorizonDecision(candidate_steps[index], index, selected_log_prob(log_probs, index), log_probs)

    return decide
