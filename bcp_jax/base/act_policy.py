"""ACT-like deterministic chunk policy (Zhao et al. 2023, without the CVAE), Flax Linen.

The same observation encoder as the flow policy produces the context tokens; ``H`` learned
queries (one per future step) pass through the same decoder blocks (self-attention over the
queries, cross-attention to the context) and regress the normalised chunk with an L1 loss.

Outputs (protocol of :mod:`bcp_jax.base.protocol`):
  actions  (B, H, d_a): the regressed chunk in environment units;
  velocity (B, H, d_a): **zeros** -- ACT has no flow, so there is no final-step velocity. The
                        shape is kept so the BCP head's input layout is the same for every base;
                        the head then learns from tokens and actions alone.
  tokens   (B, N, d_v): the context tokens (padded-object rows are zero).
``key`` is accepted and unused: the policy is deterministic.
"""
from __future__ import annotations

from typing import Mapping

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp

from bcp_jax.base.encoder import DecoderBlock, ObservationEncoder, normalise_obs


class ACTPolicyNet(nn.Module):
    """Normalised observation -> ``(chunk (B,H,d_a) normalised, tokens (B,N,W))``."""

    horizon: int
    action_dim: int
    width: int = 128
    heads: int = 4
    encoder_layers: int = 1
    decoder_layers: int = 2
    num_object_types: int = 16
    num_tasks: int = 16

    @nn.compact
    def __call__(self, obs):
        tokens, mask = ObservationEncoder(self.width, self.heads, self.encoder_layers,
                                          self.num_object_types, self.num_tasks, name="encoder")(obs)
        b = tokens.shape[0]
        queries = self.param("queries", nn.initializers.normal(0.02), (self.horizon, self.width))
        x = jnp.broadcast_to(queries[None], (b, self.horizon, self.width))
        for i in range(self.decoder_layers):
            x = DecoderBlock(self.width, self.heads, name=f"dec_block_{i}")(x, tokens, mask)
        chunk = nn.Dense(self.action_dim, name="out")(nn.LayerNorm(name="out_norm")(x))
        return chunk, tokens


def make_act_policy(net: ACTPolicyNet):
    """Return the pure ``policy_fn(params, obs, key)``; ``key`` is unused (deterministic)."""

    def policy_fn(params, obs, key):
        del key
        stats = params["stats"]
        chunk, tokens = net.apply({"params": params["net"]}, normalise_obs(obs, stats))
        actions = chunk * stats["action_std"] + stats["action_mean"]
        return {"actions": actions.astype(jnp.float32),
                "velocity": jnp.zeros_like(actions, jnp.float32),
                "tokens": tokens}

    return policy_fn


def chunk_l1_loss(net: ACTPolicyNet, net_params, stats: Mapping[str, jax.Array], batch, key):
    """L1 chunk regression in normalised action space, mean over ``(B, H, d_a)``.

    ``batch = {"obs": {...}, "actions": (B, H, d_a)}``; ``key`` unused. Returns ``(loss, metrics)``.
    """
    del key
    a = (batch["actions"] - stats["action_mean"]) / stats["action_std"]
    chex.assert_rank(a, 3)
    chunk, _ = net.apply({"params": net_params}, normalise_obs(batch["obs"], stats))
    loss = jnp.mean(jnp.abs(chunk - a))
    return loss, {"l1": loss}
