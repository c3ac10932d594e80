"""The horizon rules of the baseline strategies (the SR-runtime comparison of paper Fig. 4).

Each strategy reads the same base-policy features as the head — `actions (B, H, d_a)`, and where
it needs them extra chunk samples `samples (B, K, H, d_a)` (drawn from the base policy with other
noise: they cost extra inference time, not extra calls) — and returns the number of actions to
execute, `(B,)` int32, already one of the candidates. All are pure and jit-able. Which rule a
strategy name runs, and with which inputs, is `bcp_jax.eval.registry`.

Heuristic cuts are snapped to the *largest candidate not past the cut* (so the replan happens
before the flagged step), and clamped to [e_1, e_M].
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np


def snap_to_candidates(cut: jax.Array, candidates: Sequence[int]) -> jax.Array:
    """Largest candidate <= cut, or e_1 when the cut is before it: `(B,)` -> `(B,)` int32."""
    table = jnp.asarray(candidates, jnp.int32)
    fits = table[None, :] <= cut[:, None]
    index = jnp.maximum(jnp.sum(fits, axis=-1) - 1, 0)
    return table[index]


def fixed_horizon(batch: int, horizon: int) -> jax.Array:
    """Fixed-E: `(B,)` int32 filled with E."""
    return jnp.full((batch,), horizon, jnp.int32)


def random_horizon(key: jax.Array, batch: int, candidates: Sequence[int]) -> jax.Array:
    """Uniform over the candidates: `(B,)` int32."""
    table = jnp.asarray(candidates, jnp.int32)
    return table[jax.random.randint(key, (batch,), 0, len(candidates))]


def _first_true(flags: jax.Array, default: int) -> jax.Array:
    """Index of the first True along the last axis, `default` where there is none."""
    steps = jnp.arange(flags.shape[-1])
    return jnp.min(jnp.where(flags, steps, default), axis=-1)


def action_trigger_horizon(actions: jax.Array, threshold: float, candidates: Sequence[int]) -> jax.Array:
    """Cut before the first step whose action delta ||a_{j+1} - a_j|| exceeds `threshold`.

    With 0-based steps, a jump between a_j and a_{j+1} executes a_0..a_j (j + 1 actions); no jump
    executes the whole chunk. actions `(B, H, d_a)` -> `(B,)` int32.
    """
    horizon = actions.shape[1]
    deltas = jnp.linalg.norm(actions[:, 1:] - actions[:, :-1], axis=-1)  # (B, H-1)
    first = _first_true(deltas > threshold, horizon - 1)
    return snap_to_candidates(first + 1, candidates)


def uncertainty_horizon(samples: jax.Array, threshold: float, candidates: Sequence[int]) -> jax.Array:
    """Cut before the first step whose spread across K sampled chunks exceeds `threshold`.

    The spread is the per-step std across samples, averaged over action dims.
    samples `(B, K, H, d_a)` -> `(B,)` int32.
    """
    horizon = samples.shape[2]
    spread = jnp.mean(jnp.std(samples, axis=1), axis=-1)  # (B, H)
    first = _first_true(spread > threshold, horizon)
    return snap_to_candidates(jnp.maximum(first, 1), candidates)


def _gaussian_entropy(samples: jax.Array, ridge: float) -> jax.Array:
    """Entropy of a Gaussian fit per step: samples `(B, K, H, d)` -> `(B, H)`."""
    dim = samples.shape[-1]
    centred = samples - jnp.mean(samples, axis=1, keepdims=True)
    covariance = jnp.einsum("bkhi,bkhj->bhij", centred, centred) / samples.shape[1]
    covariance = covariance + ridge * jnp.eye(dim)
    _, logdet = jnp.linalg.slogdet(covariance)
    return 0.5 * (dim * jnp.log(2.0 * jnp.pi * jnp.e) + logdet)


def _bernoulli_entropy(p: jax.Array) -> jax.Array:
    p = jnp.clip(p, 1e-6, 1.0 - 1e-6)
    return -(p * jnp.log(p) + (1.0 - p) * jnp.log(1.0 - p))


def aac_horizon(
    samples: jax.Array,
    alpha: float = 3.0,
    *,
    action_scale: jax.Array | np.ndarray | Sequence[float],
    gripper_dim: int | None = -1,
    gripper_threshold: float = 0.5,
    ridge: float = 1e-6,
    min_horizon: int = 2,
) -> jax.Array:
    """Adaptive action chunking by entropy (AAC).

    Per step t: H_t = 0.5 (d log(2 pi e) + logdet(Sigma_t + ridge I)) over the samples' continuous
    dims, plus the Bernoulli entropy of the thresholded gripper. Ebar(h) = mean_{t<h} H_t;
    h_e = argmax_h [Ebar(h+1) - Ebar(h)] over h >= min_horizon. Movement floor h_m: the first h at
    which the cumulative displacement of sample 0 (plus gripper switches) exceeds `alpha`.
    Executes min(H, max(h_e, h_m)) actions of sample 0 — not snapped to candidates (AAC picks
    any length).

    The displacement is measured on actions normalised per dimension: ||(a_{t+1} - a_t) / s||
    over the continuous dims, with `action_scale` s `(d_a,)` the per-dimension std of the demo
    actions the base policy was trained on (`bcp_jax.base.action_scale(policy)`, the base's own
    `stats["action_std"]`), so `alpha` is in units of that std and mixes metres and radians on
    an equal footing. (Raw absolute targets in metres made alpha = 3 all but unreachable: a
    chunk moves some centimetres.) A gripper switch adds 1 as before; the gripper's entry of s
    is unused. `action_scale = ones(d_a)` gives the raw-unit floor. The entropy term is left in
    raw units: a per-dimension scale shifts every H_t by the same constant, so h_e does not
    change (up to the ridge).

    samples `(B, K, H, d_a)`, action_scale `(d_a,)` -> `(B,)` int32.
    """
    horizon, dim = samples.shape[2], samples.shape[3]
    scale = jnp.asarray(action_scale, jnp.float32)
    if scale.shape != (dim,):
        raise ValueError(f"action_scale has shape {scale.shape}, expected ({dim},) (one std per action dim)")
    if not isinstance(scale, jax.core.Tracer) and not bool(jnp.all(scale > 0)):
        raise ValueError(f"action_scale must be positive; got {np.asarray(scale).tolist()}")
    if gripper_dim is not None:
        gripper_dim = gripper_dim % dim
        keep = [i for i in range(dim) if i != gripper_dim]
        continuous = samples[..., keep]
        continuous_scale = scale[jnp.asarray(keep)]
        closed = (samples[..., gripper_dim] > gripper_threshold).astype(jnp.float32)  # (B, K, H)
        entropy = _gaussian_entropy(continuous, ridge) + _bernoulli_entropy(jnp.mean(closed, axis=1))
    else:
        continuous, continuous_scale = samples, scale
        entropy = _gaussian_entropy(samples, ridge)
    prefix_mean = jnp.cumsum(entropy, axis=-1) / jnp.arange(1, horizon + 1)  # Ebar(h), h = 1..H
    increase = prefix_mean[:, 1:] - prefix_mean[:, :-1]  # Ebar(h+1) - Ebar(h), h = 1..H-1
    h_values = jnp.arange(1, horizon)
    increase = jnp.where(h_values >= min_horizon, increase, -jnp.inf)
    h_entropy = h_values[jnp.argmax(increase, axis=-1)]

    first = samples[:, 0]
    steps = jnp.diff(continuous[:, 0], axis=1) / continuous_scale  # (B, H-1, d_c), in stds
    displacement = jnp.linalg.norm(steps, axis=-1)  # (B, H-1)
    if gripper_dim is not None:
        switches = jnp.abs(jnp.diff((first[..., gripper_dim] > gripper_threshold).astype(jnp.float32), axis=1))
        displacement = displacement + switches
    cumulative = jnp.cumsum(displacement, axis=-1)  # after h = 2..H actions
    h_movement = _first_true(cumulative > alpha, horizon - 1) + 2
    return jnp.minimum(horizon, jnp.maximum(h_entropy, h_movement)).astype(jnp.int32)

