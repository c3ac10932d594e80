"""`eval.py compare` for one task: every strategy on the same instances, one result row each
(success with a 95% interval, calls, executed steps, chosen horizons, estimated runtime)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence

import numpy as np

from bcp_jax.eval.config import EvalConfig
from bcp_jax.eval.registry import Strategy, first_chunk
from bcp_jax.eval.runtime import PAPER_INFERENCE_SECONDS, estimated_runtime
from bcp_jax.eval.strategy_rollout import make_strategy_rollout

# Horizons by episode time (the "where do BCP's horizons fall" figure): decisions binned by the
# control step at which they were made, and by the horizon they chose.
TIME_BIN_STEPS = 25
HORIZON_BIN_EDGES = (0.5, 10.5, 20.5, 30.5, 40.5, 50.5)


def horizons_by_time(steps_chosen: np.ndarray, episode_length: int) -> dict:
    """Chosen horizons binned by episode time. steps_chosen `(B, D)` (0 where no decision was made)
    -> {"time_edges", "horizon_edges", "counts" (T, K) decisions per (time bin, horizon bin),
    "mean_horizon" (T,) mean chosen horizon per time bin (None where no decision)}."""
    steps_chosen = np.asarray(steps_chosen)
    start = np.cumsum(steps_chosen, axis=1) - steps_chosen  # control step at which each decision came
    made = steps_chosen > 0
    time_edges = np.arange(0, episode_length + TIME_BIN_STEPS, TIME_BIN_STEPS)
    counts, _, _ = np.histogram2d(start[made], steps_chosen[made], bins=[time_edges, np.asarray(HORIZON_BIN_EDGES)])
    totals = counts.sum(1)  # the horizon bins cover 1..50, every horizon a decision can choose
    sums, _ = np.histogram(start[made], bins=time_edges, weights=steps_chosen[made])
    mean = [float(s / t) if t else None for s, t in zip(sums, totals)]
    return {"time_edges": time_edges.tolist(), "horizon_edges": list(HORIZON_BIN_EDGES),
            "counts": counts.astype(int).tolist(), "mean_horizon": mean}


def applies_to(strategy: Strategy, policy) -> bool:
    """Whether `strategy` measures anything on `policy`: a sampling strategy on a deterministic
    base (ACT ignores its key) sees K copies of one chunk."""
    from bcp_jax.base import is_stochastic

    return not (strategy.entry.needs_stochastic_base and not is_stochastic(policy.spec))


def compile_rollouts(env, policy, strategies: Sequence[Strategy], candidates, keys, cfg: EvalConfig) -> list:
    """Each strategy's episode function compiled for one batch (`cfg.batch_size` episodes), the
    strategies compiling at once in `cfg.compile_workers` threads: XLA compiles outside the GIL, and
    with ten strategies a compare spends most of its time compiling (20-30 s each)."""
    from concurrent.futures import ThreadPoolExecutor

    import jax

    # run_batched pads every batch to batch_size: one shape per strategy
    key_shape = jax.ShapeDtypeStruct((cfg.batch_size, *np.shape(keys)[1:]), np.asarray(keys).dtype)
    phase_shape = jax.ShapeDtypeStruct((cfg.batch_size,), np.int32)

    def build(strategy):
        run = make_strategy_rollout(env, policy.apply, policy.params, strategy, candidates,
                                    phase_values=[first_chunk(strategy)])
        return run.lower(key_shape, phase_shape).compile()

    workers = cfg.compile_workers or os.cpu_count() or 1
    if workers == 1 or len(strategies) <= 1:
        return [build(s) for s in strategies]
    with ThreadPoolExecutor(max_workers=min(workers, len(strategies))) as pool:
        return list(pool.map(build, strategies))


def result_row(strategy: Strategy, out: dict, t_infer: float, episode_length: int) -> dict:
    """The row of one strategy from its rollout's host output `out` (dict of `(n,)` arrays and
    `steps_chosen (n, D)`); `t_infer` the measured seconds of one base call."""
    from bcp_jax.stats import wilson

    n = len(out["success"])
    k = float(np.sum(out["success"]))
    lo, hi = wilson(k, n)
    # sampling strategies pay for their extra samples in inference time, not calls
    per_call = max(1, strategy.samples)
    return {
        "strategy": strategy.name,
        "kind": strategy.kind,
        "success_rate": k / n, "ci_lo": lo, "ci_hi": hi,
        "calls": float(out["calls"].mean()),
        "executed_steps": float(out["executed_steps"].mean()),
        "mean_horizon": float(out["mean_horizon"].mean()),
        "runtime_s": float(estimated_runtime(out["calls"], out["executed_steps"], t_infer * per_call).mean()),
        "runtime_paper_s": float(estimated_runtime(out["calls"], out["executed_steps"],
                                                   PAPER_INFERENCE_SECONDS * per_call).mean()),
        "samples_per_call": strategy.samples,
        # per instance, in instance order: paired re-analysis (across tasks, other tests)
        "successes": np.asarray(out["success"]).astype(int).tolist(),
        "horizons_by_time": horizons_by_time(out["steps_chosen"], episode_length),
        **strategy.entry.row_extras(strategy),
    }


def compare_task(env, policy, strategies: Sequence[Strategy], candidates, keys, cfg: EvalConfig, t_infer: float,
                 task: str, on_row: Callable[[list], None] = lambda rows: None) -> tuple[list[dict], dict]:
    """Rows of every strategy on the same instances `keys (n, ...)`; returns (rows, per-instance
    successes `(n,)` by strategy name). `on_row(rows)` is called with the rows so far after each
    strategy (the caller saves them, so an evaluation stopped midway keeps what it finished)."""
    from bcp_jax.stats import run_batched

    rows, successes = [], {}
    # by position: a Strategy holds arrays (the head's params), so no == between strategies
    applicable = [i for i, s in enumerate(strategies) if applies_to(s, policy)]
    tic = time.time()
    compiled = dict(zip(applicable, compile_rollouts(env, policy, [strategies[i] for i in applicable], candidates,
                                                     keys, cfg)))
    print(f"  {task:14s} compiled {len(compiled)} rollouts in {time.time() - tic:.0f}s", flush=True)
    for index, strategy in enumerate(strategies):
        tic = time.time()
        if index not in compiled:
            rows.append({"strategy": strategy.name, "kind": strategy.kind, "not_applicable": True,
                         "reason": f"needs a stochastic base; {policy.spec.kind} is deterministic"})
            on_row(rows)
            print(f"  {task:14s} {strategy.name:24s} n/a (the {policy.spec.kind} base is deterministic)")
            continue
        phases = np.full(len(keys), first_chunk(strategy), np.int32)
        out = run_batched(compiled[index], keys, phases, batch_size=cfg.batch_size)
        row = result_row(strategy, out, t_infer, env.episode_length)
        row["seconds"] = time.time() - tic
        rows.append(row)
        on_row(rows)
        successes[strategy.name] = np.asarray(out["success"])
        print(f"  {task:14s} {row['strategy']:24s} SR {row['success_rate']:.3f} [{row['ci_lo']:.3f}, "
              f"{row['ci_hi']:.3f}]  calls {row['calls']:.2f}  steps {row['executed_steps']:.1f}  "
              f"E {row['mean_horizon']:.1f}  runtime {row['runtime_s']:.2f}s / paper-t "
              f"{row['runtime_paper_s']:.2f}s  ({row['seconds']:.0f}s)", flush=True)
    return rows, successes
