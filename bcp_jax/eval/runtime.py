"""What an episode costs in wall time: the base's inference time and the runtime estimate of
paper Table 6 (calls * t_infer + executed steps / control rate)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

PAPER_INFERENCE_SECONDS = 0.93810
"""Paper Table 6: the measured LingBot-VLA inference time, for rows comparable with the paper's."""
CONTROL_HZ = 50.0


def measure_inference_seconds(policy_fn: Callable, params: Any, obs: dict, repeats: int = 20) -> float:
    """Median wall time of one jitted base-policy call on `obs` (batch as given)."""
    fn = jax.jit(policy_fn)
    key = jax.random.key(0)
    jax.block_until_ready(fn(params, obs, key))
    times = []
    for i in range(repeats):
        tic = time.perf_counter()
        jax.block_until_ready(fn(params, obs, jax.random.fold_in(key, i)))
        times.append(time.perf_counter() - tic)
    return float(np.median(times))


def estimated_runtime(calls: np.ndarray, executed_steps: np.ndarray, inference_seconds: float,
                      control_hz: float = CONTROL_HZ) -> np.ndarray:
    """Seconds per episode: calls * t_infer + executed_steps / control_hz; `(n,)` -> `(n,)`."""
    return np.asarray(calls) * inference_seconds + np.asarray(executed_steps) / control_hz
