"""Chunked flow-matching policy (pi0-like), multi-task, Flax Linen.

Observation encoder -> context tokens ``(B, N, d_v)``; an action expert Transformer over ``H``
action tokens (noisy action + flow-time embedding + position embedding) that cross-attends to the
context (padded objects masked). Trained with conditional flow matching on the linear path
(Lipman et al. 2023; pi0, Black et al. 2024):

    x_t = (1 - t) * eps + t * a,   eps ~ N(0, I),   target velocity  u = a - eps,

in normalised action space (``a`` standardised with dataset statistics). Sampling integrates
``dx/dt = v(x, t)`` with ``num_denoise_steps`` (10) Euler steps from ``t = 0`` (noise) to ``t = 1``.

Outputs (protocol of :mod:`bcp_jax.base.protocol`):
  actions  (B, H, d_a): the denoised chunk, de-normalised to environment units;
  velocity (B, H, d_a): the last Euler step's velocity prediction ``v(x_{0.9}, 0.9)``, scaled
                        by the action std so it is in action units per unit flow time;
  tokens   (B, N, d_v): the context tokens (padded-object rows are zero).
"""
from __future__ import annotations

from typing import Mapping

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp

from bcp_jax.base.encoder import DecoderBlock, ObservationEncoder, normalise_obs, sinusoidal_embedding


class FlowPolicyNet(nn.Module):
    """``(obs_normalised, x_t (B,H,d_a), t (B,)) -> v (B,H,d_a)``; ``encode``/``velocity`` split it."""

    horizon: int
    action_dim: int
    width: int = 128
    heads: int = 4
    encoder_layers: int = 1
    decoder_layers: int = 2
    num_object_types: int = 16
    num_tasks: int = 16

    def setup(self):
        self.encoder = ObservationEncoder(self.width, self.heads, self.encoder_layers,
                                          self.num_object_types, self.num_tasks)
        self.action_in = nn.Dense(self.width)
        self.time_in = nn.Dense(self.width)
        self.action_time_mix = nn.Dense(self.width)
        self.pos_embed = self.param("pos_embed", nn.initializers.normal(0.02), (self.horizon, self.width))
        self.blocks = [DecoderBlock(self.width, self.heads) for _ in range(self.decoder_layers)]
        self.out_norm = nn.LayerNorm()
        self.out = nn.Dense(self.action_dim, kernel_init=nn.initializers.zeros)

    def encode(self, obs):
        """Normalised observation -> ``tokens (B, N, d_v)``, ``mask (B, N)``."""
        return self.encoder(obs)

    def velocity(self, tokens, mask, x_t, t):
        """``tokens (B,N,W)``, ``mask (B,N)``, ``x_t (B,H,d_a)``, ``t (B,)`` -> ``v (B,H,d_a)``."""
        chex.assert_rank(x_t, 3)
        b, h, _ = x_t.shape
        # pi0's action-time token: MLP([W_a a ; phi(t)]).
        t_feat = jnp.broadcast_to(self.time_in(sinusoidal_embedding(t, self.width))[:, None, :], (b, h, self.width))
        x = self.action_time_mix(nn.swish(jnp.concatenate([self.action_in(x_t), t_feat], axis=-1)))
        x = x + self.pos_embed[None]
        for blk in self.blocks:
            x = blk(x, tokens, mask)
        return self.out(self.out_norm(x))

    def __call__(self, obs, x_t, t):
        tokens, mask = self.encode(obs)
        return self.velocity(tokens, mask, x_t, t)


def make_flow_policy(net: FlowPolicyNet, num_denoise_steps: int = 10):
    """Return the pure ``policy_fn(params, obs, key)`` with ``params = {"net": ..., "stats": ...}``."""

    def policy_fn(params, obs, key):
        stats = params["stats"]
        obs_n = normalise_obs(obs, stats)
        variables = {"params": params["net"]}
        tokens, mask = net.apply(variables, obs_n, method=FlowPolicyNet.encode)
        b = tokens.shape[0]
        x0 = jax.random.normal(key, (b, net.horizon, net.action_dim), jnp.float32)
        dt = 1.0 / num_denoise_steps

        def euler_step(carry, i):
            x, _ = carry
            t = jnp.full((b,), i * dt, jnp.float32)
            v = net.apply(variables, tokens, mask, x, t, method=FlowPolicyNet.velocity)
            return (x + dt * v, v), None

        (x1, v_last), _ = jax.lax.scan(euler_step, (x0, jnp.zeros_like(x0)),
                                       jnp.arange(num_denoise_steps, dtype=jnp.float32))
        std = stats["action_std"]
        return {"actions": (x1 * std + stats["action_mean"]).astype(jnp.float32),
                "velocity": (v_last * std).astype(jnp.float32),
                "tokens": tokens}

    return policy_fn


def sample_flow_time(key: jax.Array, shape, schedule: str = "beta") -> jax.Array:
    """Flow time for training. ``"beta"``: pi0's Beta(1.5, 1) emphasis on the noisy end
    (our ``t = 0`` is noise, so ``t = 0.999 * (1 - Beta(1.5, 1))``); ``"uniform"``: U(0, 1)."""
    if schedule == "uniform":
        return jax.random.uniform(key, shape)
    return 0.999 * (1.0 - jax.random.beta(key, 1.5, 1.0, shape))


def flow_matching_loss(net: FlowPolicyNet, net_params, stats: Mapping[str, jax.Array], batch, key,
                       time_schedule: str = "beta"):
    """Conditional flow-matching loss, mean over ``(B, H, d_a)``.

    ``batch = {"obs": {...(B, ...)}, "actions": (B, H, d_a)}`` in environment units.
    Returns ``(loss, metrics)``.
    """
    a = (batch["actions"] - stats["action_mean"]) / stats["action_std"]
    chex.assert_rank(a, 3)
    k_eps, k_t = jax.random.split(key)
    eps = jax.random.normal(k_eps, a.shape, a.dtype)
    t = sample_flow_time(k_t, (a.shape[0],), time_schedule)
    x_t = (1.0 - t)[:, None, None] * eps + t[:, None, None] * a
    v = net.apply({"params": net_params}, normalise_obs(batch["obs"], stats), x_t, t)
    loss = jnp.mean(jnp.square(v - (a - eps)))
    return loss, {"flow_mse": loss}
