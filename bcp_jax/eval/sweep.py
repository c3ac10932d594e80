"""`eval.py sweep` for one task: fixed E with the first chunk shortened to phi = phase actions,
every phase on the same instances (paper Table 1 / Fig. 1), and the gap between the best and
the worst phase with bootstrap and held-out intervals."""

from __future__ import annotations

import time

import numpy as np

from bcp_jax.eval.config import EvalConfig
from bcp_jax.eval.registry import Strategy
from bcp_jax.eval.strategy_rollout import make_strategy_rollout


def sweep_task(env, policy, candidates, keys, cfg: EvalConfig, task: str) -> dict:
    """Success of fixed `cfg.sweep.horizon` at every phase of `cfg.sweep.phases()` on the same
    instances `keys (n, ...)`: {"phases", "success_by_phase" (P,), "original" (phi = E),
    "best_phase", "worst_phase", and `bcp_jax.stats.gap_statistics`'s fields}."""
    from bcp_jax.stats import gap_statistics, run_batched

    horizon = cfg.sweep.horizon
    phases = cfg.sweep.phases()
    tic = time.time()
    run = make_strategy_rollout(env, policy.apply, policy.params, Strategy("fixed", horizon=horizon), candidates,
                                phase_values=phases)
    # phase-major: instance i at phase p is row p * n + i, so every phase sees the same instances
    all_keys = np.concatenate([keys] * len(phases))
    all_phases = np.repeat(np.asarray(phases, np.int32), len(keys))
    out = run_batched(run, all_keys, all_phases, batch_size=cfg.batch_size)
    success = out["success"].reshape(len(phases), len(keys))  # (P, n)
    gap = gap_statistics(success, seed=cfg.seed)
    original = float(success[-1].mean())
    print(f"{task}: E={horizon} original {original:.3f}, upper {gap['upper']:.3f} (phi={phases[gap['best_index']]}), "
          f"lower {gap['lower']:.3f} (phi={phases[gap['worst_index']]}), gap {gap['gap']:.3f} "
          f"[{gap['boot_lo']:.3f}, {gap['boot_hi']:.3f}], held-out gap {gap['held_out_gap']:.3f} "
          f"[{gap['held_out_lo']:.3f}, {gap['held_out_hi']:.3f}] ({time.time() - tic:.0f}s)", flush=True)
    return dict(phases=phases, success_by_phase=success.mean(1).tolist(), original=original,
                best_phase=phases[gap["best_index"]], worst_phase=phases[gap["worst_index"]], **gap)
