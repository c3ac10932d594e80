"""Horizon distributions: the Bernoulli-continuation factorisation and the softmax ablation.

The Bernoulli-continuation policy (paper Sec. 3.2) reads M-1 logits z; p_i = sigmoid(z_i) is the
probability of continuing past candidate e_i. Then

    P(E = e_k) = prod_{i<k} p_i * (1 - p_k)   for k < M,     P(E = e_M) = prod_{i<M} p_i.

Everything is computed in log space with log_sigmoid(z) = log p and log_sigmoid(-z) = log(1-p), so
the distribution stays finite and exactly normalised for |z| up to 1e4 and beyond.
All functions broadcast over leading batch dimensions and are jit/vmap-able.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

HEAD_KINDS = ("bernoulli", "softmax")


def _check_has_candidate_axis(logits: jax.Array, what: str) -> None:
    chex.assert_type(logits, float)
    if logits.ndim < 1 or logits.shape[-1] < 1:
        raise ValueError(f"{what} need a last axis of length >= 1, got shape {logits.shape}")


def continuation_log_probs(logits: jax.Array) -> jax.Array:
    """Log-probabilities of each candidate horizon under the continuation factorisation.

    Args:
      logits: `(..., M-1)` continue logits z.
    Returns:
      `(..., M)` log P(E = e_k).
    """
    _check_has_candidate_axis(logits, "continue logits (..., M-1)")
    log_continue = jax.nn.log_sigmoid(logits)  # log p_i
    log_stop = jax.nn.log_sigmoid(-logits)  # log (1 - p_i)
    zeros = jnp.zeros(logits.shape[:-1] + (1,), logits.dtype)
    # sum_{i<k} log p_i for k = 1..M (exclusive cumulative sum).
    log_reach = jnp.concatenate([zeros, jnp.cumsum(log_continue, axis=-1)], axis=-1)
    # The last candidate has no stop decision: its stop term is log 1 = 0.
    log_stop_here = jnp.concatenate([log_stop, zeros], axis=-1)
    return log_reach + log_stop_here


def categorical_log_probs(logits: jax.Array) -> jax.Array:
    """Softmax-head ablation: `(..., M)` logits -> `(..., M)` log-probabilities."""
    _check_has_candidate_axis(logits, "softmax logits (..., M)")
    return jax.nn.log_softmax(logits, axis=-1)


def _check_temperature(temperature) -> None:
    # A traced temperature cannot be checked here; a concrete one can, before it is baked in.
    if isinstance(temperature, (int, float)) and not temperature > 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")


def horizon_log_probs(logits: jax.Array, kind: str = "bernoulli", temperature: float = 1.0) -> jax.Array:
    """The head's horizon distribution at a sampling temperature.

    The temperature divides the head's logits *before* the distribution is formed, for both head
    kinds, so the log-probs an update stores are those of the distribution that was sampled.

    Args:
      logits: `(..., M-1)` for kind "bernoulli" or `(..., M)` for kind "softmax".
      kind: "bernoulli" or "softmax".
      temperature: > 0.
    Returns:
      `(..., M)` log-probabilities.
    """
    if kind not in HEAD_KINDS:
        raise ValueError(f"head kind must be one of {HEAD_KINDS}, got {kind!r}")
    _check_temperature(temperature)
    scaled = logits / temperature
    if kind == "bernoulli":
        return continuation_log_probs(scaled)
    return categorical_log_probs(scaled)


def sample_horizon(key: jax.Array, log_probs: jax.Array) -> jax.Array:
    """Samples a horizon index from `(..., M)` log-probabilities; returns `(...)` int32."""
    return jax.random.categorical(key, log_probs, axis=-1).astype(jnp.int32)


def horizon_entropy(log_probs: jax.Array) -> jax.Array:
    """Entropy `(...)` of the horizon distribution given `(..., M)` log-probabilities."""
    probs = jnp.exp(log_probs)
    # 0 * log 0 := 0; `where` keeps -inf entries (possible for user-given log-probs) from making NaN.
    terms = jnp.where(probs > 0, probs * log_probs, 0.0)
    return -jnp.sum(terms, axis=-1)


def selected_log_prob(log_probs: jax.Array, horizon_index: jax.Array) -> jax.Array:
    """log P(E = e_k) of the chosen index: `(..., M)`, `(...)` -> `(...)`."""
    return jnp.take_along_axis(log_probs, horizon_index[..., None].astype(jnp.int32), axis=-1)[..., 0]
