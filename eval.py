"""Evaluate execution-horizon strategies on a frozen base policy; phase sweeps; runtime tables.

    # strategies side by side (paper Fig. 4 / Table 6): success with a 95% interval, calls,
    # executed steps, estimated runtime with the measured and with the paper's inference time
    python eval.py --tasks hang_ring --bcp-run runs/default --episodes 200

    # phase sweep of a fixed horizon (paper Table 1 / Fig. 1): phi = 1..E, paired instances
    python eval.py --tasks hang_ring,place_pad --phase-sweep --sweep-horizon 50 --episodes 200

Strategies (comma-separated, `--strategies`): fixed-E (any E), random, action_trigger,
uncertainty, aac, bcp (needs `--bcp-run`, a `train.py` output directory). Writes `results.json`,
a markdown table and plots into `--out`.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import time

import numpy as np


def parse_strategies(text: str, args, bcp=None):
    from bcp_jax.evaluation import STRATEGY_NAMES, Strategy

    out = []
    for name in [s.strip() for s in text.split(",") if s.strip()]:
        if name.startswith("fixed-"):
            try:
                horizon = int(name.split("-", 1)[1])
            except ValueError:
                raise SystemExit(f"eval.py: strategy {name!r}: fixed-E needs an integer E, e.g. fixed-30") from None
            out.append(Strategy("fixed", horizon=horizon))
        elif name == "random":
            out.append(Strategy("random"))
        elif name == "action_trigger":
            out.append(Strategy("action_trigger", threshold=args.trigger_threshold))
        elif name == "uncertainty":
            out.append(Strategy("uncertainty", samples=args.uncertainty_samples, threshold=args.uncertainty_threshold))
        elif name == "aac":
            from bcp_jax.base import action_scale

            out.append(Strategy("aac", samples=args.aac_samples, alpha=args.aac_alpha,
                                action_scale=tuple(float(x) for x in action_scale(args.base))))
        elif name == "bcp":
            if bcp is None:
                raise SystemExit("eval.py: strategy 'bcp' needs --bcp-run DIR (a train.py output directory)")
            out.append(bcp)
        else:
            raise SystemExit(f"eval.py: unknown strategy {name!r}; allowed: fixed-E, "
                             f"{', '.join(n for n in STRATEGY_NAMES if n != 'fixed')}")
    return out


def load_bcp_strategy(run_dir: str, greedy: bool):
    """The trained head of a `train.py` run as a Strategy (newest readable checkpoint). BCP samples
    its horizon at the run's training temperature (`grpo.temperature`, the paper's protocol) unless
    `greedy`."""
    from bcp_jax import checkpoint
    from bcp_jax.evaluation import Strategy

    try:
        loaded = checkpoint.load_head(run_dir)
    except (FileNotFoundError, checkpoint.RunError) as error:
        raise SystemExit(f"eval.py: {error}") from None
    config = loaded.config
    return Strategy("bcp", head=loaded.head, head_kind=config.head.kind, params=loaded.params,
                    temperature=config.grpo.temperature, greedy=greedy,
                    label=f"bcp{'-greedy' if greedy else ''} (step {loaded.step})"), config


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default="hang_ring", help="comma-separated task names (or 'all')")
    parser.add_argument("--setting", default="clean", help="clean or randomized")
    parser.add_argument("--base", default=None, help="base policy: shipped name (flow, act) or export directory "
                        "(default: the --bcp-run's own base, else flow)")
    parser.add_argument("--bcp-run", default="", help="train.py output directory of a trained head")
    parser.add_argument("--greedy", action="store_true", help="BCP picks its most likely horizon; without it (the "
                        "tables' protocol, as the paper) BCP samples at the run's training temperature grpo.temperature")
    parser.add_argument("--strategies", default="fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac")
    parser.add_argument("--candidates", default="15,20,25,30,35,40,45,50", help="candidate horizons (non-BCP strategies)")
    parser.add_argument("--episodes", type=int, default=100, help="instances per strategy (per phase in a sweep)")
    parser.add_argument("--batch-size", type=int, default=100, help="episodes per compiled batch")
    parser.add_argument("--phase-sweep", action="store_true", help="sweep the first-chunk phase of a fixed horizon")
    parser.add_argument("--sweep-horizon", type=int, default=50, help="E of the phase sweep")
    parser.add_argument("--phase-step", type=int, default=1, help="sweep every k-th phase (always includes E)")
    parser.add_argument("--trigger-threshold", type=float, default=0.02, help="action_trigger: action delta (m)")
    parser.add_argument("--uncertainty-samples", type=int, default=8)
    parser.add_argument("--uncertainty-threshold", type=float, default=0.01, help="per-step std across samples (m)")
    parser.add_argument("--aac-samples", type=int, default=20)
    parser.add_argument("--aac-alpha", type=float, default=3.0,
                        help="AAC's movement floor, in stds of the base's demo actions per dimension")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/eval", help="output directory")
    args = parser.parse_args(argv)

    from bcp_jax.xla_cpu import avoid_cpu_lapack_deadlock

    avoid_cpu_lapack_deadlock(args.setting == "randomized")  # before the first computation
    import jax

    import envs_mjx
    from bcp_jax.base import load_policy
    from bcp_jax.base.demos import atomic_write_bytes, atomic_write_json
    from bcp_jax.evaluation import (
        PAPER_INFERENCE_SECONDS,
        Strategy,
        estimated_runtime,
        make_strategy_rollout,
        measure_inference_seconds,
    )
    from bcp_jax.horizons import validate_horizons
    from bcp_jax.stats import gap_statistics, run_batched, wilson

    tasks = list(envs_mjx.list_tasks()) if args.tasks == "all" else [t.strip() for t in args.tasks.split(",")]
    for task in tasks:
        if task not in envs_mjx.list_tasks():
            raise SystemExit(f"eval.py: unknown task {task!r}; allowed: {', '.join(envs_mjx.list_tasks())}")
    if args.episodes < 1 or args.batch_size < 1:
        raise SystemExit("eval.py: --episodes and --batch-size must be >= 1")
    candidates = validate_horizons([int(c) for c in args.candidates.split(",")], 50)
    bcp = None
    if args.bcp_run:
        bcp, bcp_config = load_bcp_strategy(args.bcp_run, args.greedy)
        candidates = bcp_config.horizons.candidates
        # the head is evaluated on the base it was trained on
        if args.base is not None and args.base != bcp_config.base_policy:
            raise SystemExit(f"eval.py: --bcp-run {args.bcp_run} was trained on base_policy={bcp_config.base_policy!r}, "
                             f"not --base {args.base!r}; drop --base (or pass the run's own)")
        args.base = bcp_config.base_policy
    if args.base is None:
        args.base = "flow"
    if args.phase_sweep:
        chosen = [Strategy("fixed", horizon=args.sweep_horizon)]
    else:
        chosen = parse_strategies(args.strategies, args, bcp)
    policy = load_policy(args.base, expect={"horizon": 50, "action_dim": envs_mjx.ACTION_DIM,
                                            "obs_shapes": envs_mjx.OBS_SPEC})
    os.makedirs(args.out, exist_ok=True)
    print(f"base policy {args.base} ({policy.spec.kind}); device {jax.devices()[0].device_kind}; "
          f"{args.episodes} episodes per row, setting {args.setting}")

    keys = np.asarray(jax.random.key_data(jax.random.split(jax.random.key(args.seed), args.episodes)))
    results = {"args": vars(args), "tasks": {}}
    for task in tasks:
        env = envs_mjx.make(task, args.setting)
        obs1 = jax.tree_util.tree_map(lambda x: x[None], env.reset(jax.random.key(0)).obs)
        t_infer = measure_inference_seconds(policy.apply, policy.params, obs1)
        task_rows = {"inference_seconds": t_infer, "rows": []}
        if args.phase_sweep:
            horizon = args.sweep_horizon
            phases = list(range(args.phase_step, horizon + 1, args.phase_step))
            if phases[-1] != horizon:
                phases.append(horizon)
            run = make_strategy_rollout(env, policy.apply, policy.params, chosen[0], candidates, phase_values=phases)
            all_keys = np.concatenate([keys] * len(phases))
            all_phases = np.repeat(np.asarray(phases, np.int32), args.episodes)
            tic = time.time()
            out = run_batched(run, all_keys, all_phases, batch_size=args.batch_size)
            success = out["success"].reshape(len(phases), args.episodes)
            gap = gap_statistics(success, seed=args.seed)
            original = float(success[-1].mean())
            task_rows.update(phases=phases, success_by_phase=success.mean(1).tolist(), original=original,
                             best_phase=phases[gap["best_index"]], worst_phase=phases[gap["worst_index"]], **gap)
            print(f"{task}: E={horizon} original {original:.3f}, upper {gap['upper']:.3f} (phi={phases[gap['best_index']]}), "
                  f"lower {gap['lower']:.3f} (phi={phases[gap['worst_index']]}), gap {gap['gap']:.3f} "
                  f"[{gap['boot_lo']:.3f}, {gap['boot_hi']:.3f}], held-out gap {gap['held_out_gap']:.3f} "
                  f"[{gap['held_out_lo']:.3f}, {gap['held_out_hi']:.3f}] ({time.time() - tic:.0f}s)")
        else:
            from bcp_jax.base import is_stochastic
            from bcp_jax.strategies import needs_stochastic_base

            for strategy in chosen:
                tic = time.time()
                if needs_stochastic_base(strategy.kind) and not is_stochastic(policy.spec):
                    # a deterministic base (ACT) gives identical samples: nothing to measure
                    task_rows["rows"].append({"strategy": strategy.name, "not_applicable": True,
                                              "reason": f"needs a stochastic base; {policy.spec.kind} is deterministic"})
                    print(f"  {task:14s} {strategy.name:24s} n/a (the {policy.spec.kind} base is deterministic)")
                    continue
                # no phase shift: the first chunk is the strategy's own choice
                first = strategy.horizon if strategy.kind == "fixed" else 50
                run = make_strategy_rollout(env, policy.apply, policy.params, strategy, candidates, phase_values=[first])
                phases = np.full(args.episodes, first, np.int32)
                out = run_batched(run, keys, phases, batch_size=args.batch_size)
                n = args.episodes
                k = float(out["success"].sum())
                lo, hi = wilson(k, n)
                # sampling strategies pay for their extra samples in inference time, not calls
                t_call = t_infer * max(1, strategy.samples)
                row = {
                    "strategy": strategy.name,
                    "success_rate": k / n, "ci_lo": lo, "ci_hi": hi,
                    "calls": float(out["calls"].mean()),
                    "executed_steps": float(out["executed_steps"].mean()),
                    "mean_horizon": float(out["mean_horizon"].mean()),
                    "runtime_s": float(estimated_runtime(out["calls"], out["executed_steps"], t_call).mean()),
                    "runtime_paper_s": float(estimated_runtime(out["calls"], out["executed_steps"],
                                                               PAPER_INFERENCE_SECONDS * max(1, strategy.samples)).mean()),
                    "samples_per_call": strategy.samples,
                    "seconds": time.time() - tic,
                }
                task_rows["rows"].append(row)
                print(f"  {task:14s} {row['strategy']:24s} SR {row['success_rate']:.3f} [{lo:.3f}, {hi:.3f}]  "
                      f"calls {row['calls']:.2f}  steps {row['executed_steps']:.1f}  E {row['mean_horizon']:.1f}  "
                      f"runtime {row['runtime_s']:.2f}s / paper-t {row['runtime_paper_s']:.2f}s  ({row['seconds']:.0f}s)")
        results["tasks"][task] = task_rows

    _write_outputs(results, args, atomic_write_json, atomic_write_bytes)
    return 0


def _write_outputs(results, args, atomic_write_json, atomic_write_bytes) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    atomic_write_json(os.path.join(args.out, "results.json"), results)
    lines = []
    if args.phase_sweep:
        from scipy import stats as scipy_stats

        lines.append(f"| task | Original (phi=E) | Upper | Lower | Gap [95% CI] | held-out gap [95% CI] | best phi | worst phi |")
        lines.append("|---|---|---|---|---|---|---|---|")
        fig, ax = plt.subplots(figsize=(7, 3.5))
        best = []
        for task, r in results["tasks"].items():
            lines.append(f"| {task} | {r['original']:.3f} | {r['upper']:.3f} | {r['lower']:.3f} | {r['gap']:.3f} "
                         f"[{r['boot_lo']:.3f}, {r['boot_hi']:.3f}] | {r['held_out_gap']:.3f} "
                         f"[{r['held_out_lo']:.3f}, {r['held_out_hi']:.3f}] | {r['best_phase']} | {r['worst_phase']} |")
            ax.plot(r["phases"], r["success_by_phase"], marker=".", label=task)
            best.append(r["best_phase"])
        ax.set_xlabel("phase phi (actions in the first chunk)")
        ax.set_ylabel("success rate")
        ax.set_title(f"phase sweep, fixed E={args.sweep_horizon}")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        atomic_write_bytes(os.path.join(args.out, "phase_sweep.png"), _png(fig))
        if len(best) >= 2:  # paper appendix: best phases against uniform over phase bins
            bins = 5
            counts = np.histogram(best, bins=bins, range=(0.5, args.sweep_horizon + 0.5))[0]
            chi2, p_value = scipy_stats.chisquare(counts)
            lines.append(f"\nBest phases {best} in {bins} bins {counts.tolist()}: chi2={chi2:.2f}, p={p_value:.3f} "
                         "(uniformity test, paper: chi2=5.00, p=0.287)")
    else:
        lines.append("| task | strategy | SR [95% CI] | calls | exec. steps | mean E | runtime (s, measured t_infer) | runtime (s, paper 938.10 ms) |")
        lines.append("|---|---|---|---|---|---|---|---|")
        fig, ax = plt.subplots(figsize=(6, 4))
        for task, r in results["tasks"].items():
            for row in r["rows"]:
                if row.get("not_applicable"):
                    lines.append(f"| {task} | {row['strategy']} | n/a ({row['reason']}) | | | | | |")
                    continue
                lines.append(f"| {task} | {row['strategy']} | {row['success_rate']:.3f} [{row['ci_lo']:.3f}, {row['ci_hi']:.3f}] "
                             f"| {row['calls']:.2f} | {row['executed_steps']:.1f} | {row['mean_horizon']:.1f} "
                             f"| {row['runtime_s']:.2f} | {row['runtime_paper_s']:.2f} |")
                ax.errorbar(row["runtime_paper_s"], row["success_rate"],
                            yerr=[[row["success_rate"] - row["ci_lo"]], [row["ci_hi"] - row["success_rate"]]],
                            marker="o", capsize=3, label=f"{task}: {row['strategy']}")
        ax.set_xlabel("estimated runtime per episode (s, paper's t_infer)")
        ax.set_ylabel("success rate")
        ax.set_title("success vs runtime (paper Fig. 4)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=6)
        fig.tight_layout()
        atomic_write_bytes(os.path.join(args.out, "sr_vs_runtime.png"), _png(fig))
    table = "\n".join(lines) + "\n"
    atomic_write_bytes(os.path.join(args.out, "table.md"), table.encode())
    print(table)
    print(f"wrote {args.out}/results.json, table.md and plots")


if __name__ == "__main__":
    sys.exit(main())
