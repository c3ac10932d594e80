"""The continuation head (paper Sec. 3.2): a small Transformer over features the base policy already
computed, so choosing a horizon costs no extra base-policy forward pass.

    h_j = Proj_a([u_j; a_j]),  F^ = Proj_v(F),  X = [CLS, F^, h_1..h_H] -> encoder -> CLS -> logits

Kind "bernoulli" gives M-1 continue logits (for `continuation_log_probs`), kind "softmax" gives M
class logits (for `categorical_log_probs`, the paper's softmax-head ablation).
"""

from __future__ import annotations

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp

from bcp_jax.config import HeadConfig
from bcp_jax.distribution import HEAD_KINDS

# The paper's "normal" init mode; 0.02 is the BERT/ViT convention (the paper gives no std).
DEFAULT_INIT_STD = 0.02


class EncoderLayer(nn.Module):
    """Pre-LayerNorm Transformer encoder layer: self-attention, then a GELU MLP."""

    width: int
    num_heads: int
    mlp_ratio: int
    init_std: float

    @nn.compact
    def __call__(self, x: jax.Array, attention_mask: jax.Array) -> jax.Array:
        """x `(B, L, d)`, attention_mask `(B, 1, L, L)` bool -> `(B, L, d)`."""
        kernel_init = nn.initializers.normal(self.init_std)
        y = nn.LayerNorm()(x)
        y = nn.MultiHeadDotProductAttention(
            num_heads=self.num_heads, qkv_features=self.width, kernel_init=kernel_init
        )(y, y, mask=attention_mask)
        x = x + y
        y = nn.LayerNorm()(x)
        y = nn.Dense(self.mlp_ratio * self.width, kernel_init=kernel_init)(y)
        y = nn.gelu(y)
        y = nn.Dense(self.width, kernel_init=kernel_init)(y)
        return x + y


class ContinuationHead(nn.Module):
    """Horizon head over base-policy features.

    Attributes:
      num_candidates: M, the number of candidate horizons.
      kind: "bernoulli" (M-1 continue logits) or "softmax" (M class logits).
      width: d, the shared token width (the paper gives none; RoboDojo's re-implementation guesses 512).
      num_layers, num_heads: encoder depth and heads (paper: 2 / 8).
      mlp_ratio: MLP hidden width = mlp_ratio * d.
      init_std: std of the "normal" initialisation of every kernel and embedding.
    """

    num_candidates: int
    kind: str = "bernoulli"
    width: int = 256
    num_layers: int = 2
    num_heads: int = 8
    mlp_ratio: int = 4
    init_std: float = DEFAULT_INIT_STD

    def __post_init__(self):
        if self.kind not in HEAD_KINDS:
            raise ValueError(f"head kind must be one of {HEAD_KINDS}, got {self.kind!r}")
        if self.num_candidates < 2:
            raise ValueError(f"num_candidates (M) must be >= 2, got {self.num_candidates}")
        if self.width % self.num_heads:
            raise ValueError(f"width ({self.width}) must be divisible by num_heads ({self.num_heads})")
        if self.num_layers < 1:
            raise ValueError(f"num_layers must be >= 1, got {self.num_layers}")
        super().__post_init__()

    @property
    def num_logits(self) -> int:
        return self.num_candidates - 1 if self.kind == "bernoulli" else self.num_candidates

    @nn.compact
    def __call__(
        self,
        tokens: jax.Array,
        actions: jax.Array,
        velocity: jax.Array,
        token_mask: jax.Array | None = None,
    ) -> jax.Array:
        """Horizon logits from one decision's base-policy features.

        Args:
          tokens: `(B, N, d_v)` context tokens F.
          actions: `(B, H, d_a)` denoised action chunk a.
          velocity: `(B, H, d_u)` final-step flow velocity u.
          token_mask: optional `(B, N)` bool, False for padded context tokens.
        Returns:
          `(B, M-1)` continue logits ("bernoulli") or `(B, M)` class logits ("softmax").
        """
        chex.assert_rank([tokens, actions, velocity], 3)
        chex.assert_equal_shape_prefix([tokens, actions, velocity], 1)
        chex.assert_equal_shape_prefix([actions, velocity], 2)
        batch, num_tokens, _ = tokens.shape
        horizon = actions.shape[1]
        if token_mask is None:
            token_mask = jnp.ones((batch, num_tokens), bool)
        chex.assert_shape(token_mask, (batch, num_tokens))

        init = nn.initializers.normal(self.init_std)
        context = nn.Dense(self.width, kernel_init=init, name="proj_v")(tokens)
        action_features = jnp.concatenate([velocity, actions], axis=-1)  # [u_j; a_j]
        steps = nn.Dense(self.width, kernel_init=init, name="proj_a")(action_features)
        # Without positions the encoder is permutation-invariant over action steps, and the step
        # index is what a stopping decision is about; the paper leaves this detail open.
        steps = steps + self.param("step_position", init, (horizon, self.width))
        # Tell context and action tokens apart (they come from different projections anyway).
        segment = self.param("segment_embedding", init, (2, self.width))
        context = context + segment[0]
        steps = steps + segment[1]
        cls = jnp.broadcast_to(self.param("cls", init, (1, 1, self.width)), (batch, 1, self.width))
        x = jnp.concatenate([cls, context, steps], axis=1)  # (B, 1 + N + H, d)

        key_mask = jnp.concatenate(
            [jnp.ones((batch, 1), bool), token_mask.astype(bool), jnp.ones((batch, horizon), bool)], axis=1
        )
        attention_mask = nn.make_attention_mask(jnp.ones_like(key_mask), key_mask)  # (B, 1, L, L)
        for layer in range(self.num_layers):
            x = EncoderLayer(self.width, self.num_heads, self.mlp_ratio, self.init_std, name=f"layer_{layer}")(
                x, attention_mask
            )
        cls_out = nn.LayerNorm(name="final_norm")(x[:, 0])
        return nn.Dense(self.num_logits, kernel_init=init, name="logits")(cls_out)


def count_params(params) -> int:
    """Number of scalar parameters in a parameter pytree."""
    return int(sum(x.size for x in jax.tree_util.tree_leaves(params)))


def make_head(head: HeadConfig, num_candidates: int) -> ContinuationHead:
    """The continuation (or softmax) head a config describes: the one constructor the trainer and
    the checkpoint loader share, so a restored head has the trained one's shape."""
    return ContinuationHead(
        num_candidates=num_candidates,
        kind=head.kind,
        width=head.width,
        num_layers=head.num_layers,
        num_heads=head.num_heads,
        mlp_ratio=head.mlp_ratio,
        init_std=head.init_std,
    )
