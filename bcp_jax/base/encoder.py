"""Observation encoder -> context tokens, and the Transformer blocks shared by both bases.

Context tokens (pi0-like prefix, one token per observation part):
  ``[proprio, object_1 .. object_K, task]`` -> ``tokens (B, N = K + 2, d_v)``, ``mask (B, N)``.
Padded objects (``object_mask=False``) are masked out of every attention and their output
tokens are zeroed, so the BCP head sees zeros there.

Observation normalisation uses dataset statistics held in ``stats`` (not trained; see
:func:`bcp_jax.base.bc.dataset_stats`).
"""
from __future__ import annotations

from typing import Mapping

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp


def normalise_obs(obs: Mapping[str, jax.Array], stats: Mapping[str, jax.Array]) -> dict[str, jax.Array]:
    """Standardise ``proprio`` (B, P) and ``objects`` (B, K, D_o) with dataset mean/std."""
    out = dict(obs)
    out["proprio"] = (obs["proprio"] - stats["proprio_mean"]) / stats["proprio_std"]
    out["objects"] = (obs["objects"] - stats["objects_mean"]) / stats["objects_std"]
    return out


class MLP(nn.Module):
    width: int
    ratio: int = 4

    @nn.compact
    def __call__(self, x):
        h = nn.Dense(self.width * self.ratio)(x)
        return nn.Dense(self.width)(nn.gelu(h))


class SelfAttentionBlock(nn.Module):
    """Pre-LN Transformer encoder block. ``x (B, L, W)``, ``mask (B, L)`` bool over keys."""

    width: int
    heads: int

    @nn.compact
    def __call__(self, x, mask):
        attn_mask = None if mask is None else mask[:, None, None, :]
        h = nn.LayerNorm()(x)
        x = x + nn.MultiHeadDotProductAttention(num_heads=self.heads, qkv_features=self.width)(h, h, mask=attn_mask)
        return x + MLP(self.width)(nn.LayerNorm()(x))


class DecoderBlock(nn.Module):
    """Action-expert block: self-attention over the H action tokens (bidirectional), then
    cross-attention to the context tokens (masked), then an MLP.

    ``x (B, H, W)``, ``ctx (B, N, W)``, ``ctx_mask (B, N)``.
    """

    width: int
    heads: int

    @nn.compact
    def __call__(self, x, ctx, ctx_mask):
        h = nn.LayerNorm()(x)
        x = x + nn.MultiHeadDotProductAttention(num_heads=self.heads, qkv_features=self.width)(h, h)
        h = nn.LayerNorm()(x)
        x = x + nn.MultiHeadDotProductAttention(num_heads=self.heads, qkv_features=self.width)(
            h, ctx, mask=ctx_mask[:, None, None, :])
        return x + MLP(self.width)(nn.LayerNorm()(x))


class ObservationEncoder(nn.Module):
    """Normalised observation -> context tokens.

    Returns ``tokens (B, N, width)`` float32 with padded-object rows zeroed, ``mask (B, N)`` bool.
    """

    width: int
    heads: int
    layers: int = 1
    num_object_types: int = 16
    num_tasks: int = 16

    @nn.compact
    def __call__(self, obs):
        proprio, objects = obs["proprio"], obs["objects"]
        chex.assert_rank(proprio, 2)
        chex.assert_rank(objects, 3)
        b, k, _ = objects.shape
        kind = nn.Embed(3, self.width, name="part_embed")  # 0 proprio, 1 object, 2 task
        p_tok = nn.Dense(self.width, name="proprio_proj")(proprio)[:, None, :] + kind(jnp.zeros((1, 1), jnp.int32))
        o_tok = (nn.Dense(self.width, name="object_proj")(objects)
                 + nn.Embed(self.num_object_types, self.width, name="object_type_embed")(obs["object_type"])
                 + kind(jnp.ones((1, 1), jnp.int32)))
        t_tok = nn.Embed(self.num_tasks, self.width, name="task_embed")(obs["task_id"])[:, None, :] + kind(
            jnp.full((1, 1), 2, jnp.int32))
        tokens = jnp.concatenate([p_tok, o_tok, t_tok], axis=1)
        mask = jnp.concatenate([jnp.ones((b, 1), bool), obs["object_mask"].astype(bool), jnp.ones((b, 1), bool)], axis=1)
        for i in range(self.layers):
            tokens = SelfAttentionBlock(self.width, self.heads, name=f"ctx_block_{i}")(tokens, mask)
        tokens = nn.LayerNorm(name="ctx_norm")(tokens)
        tokens = tokens * mask[..., None].astype(tokens.dtype)
        return tokens.astype(jnp.float32), mask


def sinusoidal_embedding(t: jax.Array, dim: int, max_period: float = 100.0) -> jax.Array:
    """``t (B,)`` in [0, 1] -> ``(B, dim)`` sin/cos features (pi0-style time embedding)."""
    half = dim // 2
    freqs = max_period ** (jnp.arange(half, dtype=jnp.float32) / max(half - 1, 1))  # 1 .. max_period
    ang = jnp.pi * t[:, None].astype(jnp.float32) * freqs[None, :]
    return jnp.concatenate([jnp.sin(ang), jnp.cos(ang)], axis=-1)
