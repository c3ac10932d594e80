"""Batched expert evaluation used by scripts/expert_success.py and scripts/phase_sweep_expert.py.

One compiled function per task runs episodes that differ only in data: the instance key, the
first-chunk length (phase), the later-chunk length (horizon) and whether the expert reads the
noisy observation (expert chunker) or the true state (closed-loop expert, phase = horizon = 1).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx.chunking import execute_schedule

CHUNK_SIZE = 50  # H of the expert chunker (paper: 50 actions = 1 s at 50 Hz)


def make_expert_rollout(env, chunk_size: int = CHUNK_SIZE):
    """jit(vmap) of `(key, phase, horizon, noisy) -> (success, calls, executed_steps)`."""

    def rollout(key, phase, horizon, noisy):
        k_reset, k_run = jax.random.split(key)
        state = env.reset(k_reset)

        def plan(s, k):
            obs = jax.tree.map(lambda a, b: jnp.where(noisy, a, b), s.obs, env.true_obs(s))
            return env.expert_chunk(obs, s.info["step"], k, chunk_size, mode=s.info["mode"])

        def horizon_fn(idx, k):
            return jnp.where(idx == 0, phase, horizon)

        r = execute_schedule(env.step, plan, horizon_fn, state, k_run, chunk_size, env.episode_length)
        return r.success, r.calls, r.executed_steps

    return jax.jit(jax.vmap(rollout))


def run_batched(fn, *arrays, batch_size: int):
    """Runs `fn(*batch_arrays)` over all episodes in fixed-size batches (one compile).

    The last batch is padded by repeating its last episode (and the padding dropped), so every
    call has the same shapes. `fn` returns any pytree of `(batch, ...)` arrays; the result is the
    same pytree of numpy arrays over all episodes.
    """
    n = len(arrays[0])
    outputs = []
    for i in range(0, n, batch_size):
        j = min(i + batch_size, n)
        pad = batch_size - (j - i)
        sl = lambda a: np.concatenate([a[i:j], np.repeat(a[j - 1 : j], pad, 0)]) if pad else a[i:j]
        result = fn(*(jnp.asarray(sl(np.asarray(a))) for a in arrays))
        outputs.append(jax.tree.map(lambda r: np.asarray(r)[: j - i], result))
    return jax.tree.map(lambda *parts: np.concatenate(parts), *outputs)


def instance_keys(seed: int, n: int) -> np.ndarray:
    return np.asarray(jax.random.split(jax.random.PRNGKey(seed), n))


def wilson(k: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for k successes out of n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, c - h), min(1.0, c + h))


def gap_statistics(success: np.ndarray, seed: int = 0, n_boot: int = 2000) -> dict:
    """Best-minus-worst phase gap with intervals; success is (n_phases, n_instances), paired.

    - `gap`: max - min of the per-phase success rates;
    - `boot_lo/hi`: 95 % percentile bootstrap interval of the gap (instances resampled);
    - `held_out_gap` and its paired 95 % interval: best and worst phase chosen on the even
      instances, their difference measured on the odd ones (free of the max-min selection bias).
    """
    sr = success.mean(1)
    best, worst = int(np.argmax(sr)), int(np.argmin(sr))
    rng = np.random.default_rng(seed)
    n = success.shape[1]
    boots = []
    for _ in range(n_boot):
        idx = rng.integers(0, n, n)
        s = success[:, idx].mean(1)
        boots.append(s.max() - s.min())
    a, b = success[:, 0::2], success[:, 1::2]
    sa = a.mean(1)
    hb, hw = int(np.argmax(sa)), int(np.argmin(sa))
    d = b[hb] - b[hw]
    se = d.std(ddof=1) / math.sqrt(len(d)) if len(d) > 1 else 0.0
    return {
        "best_index": best,
        "worst_index": worst,
        "upper": float(sr[best]),
        "lower": float(sr[worst]),
        "gap": float(sr[best] - sr[worst]),
        "boot_lo": float(np.percentile(boots, 2.5)),
        "boot_hi": float(np.percentile(boots, 97.5)),
        "held_out_gap": float(d.mean()),
        "held_out_lo": float(d.mean() - 1.96 * se),
        "held_out_hi": float(d.mean() + 1.96 * se),
    }
