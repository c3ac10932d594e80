"""Batched runs and the interval statistics shared by eval.py and the scripts.

`run_batched` runs a compiled episode function over fixed-size batches (one compile); `wilson`
is the success rate's 95 % interval; `gap_statistics` the phase sweep's gap with bootstrap and
held-out intervals; `mcnemar` the paired test of two strategies on the same instances; `holm`
the step-down adjustment of a family of p-values.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np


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


def mcnemar(success_a: np.ndarray, success_b: np.ndarray) -> dict:
    """Exact McNemar test of two strategies on the same (paired) instances.

    b = instances where only A succeeded, c = only B; p = two-sided binomial test of b against
    b + c at 1/2. Returns {"only_a", "only_b", "p_value", "difference"} (difference = SR_A - SR_B).
    """
    from scipy import stats as scipy_stats

    a, b = np.asarray(success_a) > 0.5, np.asarray(success_b) > 0.5
    only_a, only_b = int(np.sum(a & ~b)), int(np.sum(~a & b))
    n = only_a + only_b
    p_value = 1.0 if n == 0 else float(scipy_stats.binomtest(only_a, n, 0.5).pvalue)
    return {"only_a": only_a, "only_b": only_b, "p_value": p_value, "difference": float(a.mean() - b.mean())}


def holm(p_values) -> np.ndarray:
    """Holm's step-down adjustment of a family of p-values (controls the family-wise error rate).

    Sort the m p-values ascending, multiply the i-th smallest (i = 0, 1, ...) by m - i, take the
    running maximum so that the adjusted values keep the raw order, and cap at 1. Returns the
    adjusted p-values in the input's order; a test is rejected at level alpha when its adjusted
    p-value is at most alpha. An empty family gives an empty array.
    """
    p = np.asarray(p_values, dtype=float).reshape(-1)
    if np.any(np.isnan(p)) or np.any((p < 0) | (p > 1)):
        raise ValueError(f"holm: p-values must lie in [0, 1], got {p.tolist()}")
    m = len(p)
    order = np.argsort(p, kind="stable")
    scaled = np.minimum(1.0, np.maximum.accumulate(p[order] * (m - np.arange(m))))
    adjusted = np.empty(m)
    adjusted[order] = scaled
    return adjusted
