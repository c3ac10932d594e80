"""Interval statistics for success rates and phase sweeps (shared by eval.py and envs_mjx scripts)."""

from __future__ import annotations

import math

import numpy as np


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
