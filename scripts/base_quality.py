"""Quality report of the base policies: success rate per task with a fixed horizon, and the phase
sweep (docs/INTERFACES.md, section 2) of the learned flow policy.

For every policy x task x setting: episodes with fixed execution horizon E (default 50) through
bcp_jax.rollout.chunked_rollout (one base-policy call per chunk), success rate with a 95 % Wilson
interval. Phase sweep: first chunk executes phi actions, later chunks E; Original = SR at phi=E,
Upper / Lower = best / worst over phi, Gap = Upper - Lower (with bcp_jax.stats' paired
bootstrap and held-out gap intervals).

  python scripts/base_quality.py                                    # shipped flow + act, all tasks
  python scripts/base_quality.py --policies runs/base/flow/export --episodes 200 --phase-episodes 200
  python scripts/base_quality.py --settings clean --phases 10 20 30 40 50 --tasks hang_ring

Writes <out>/base_quality.json, <out>/base_quality.md and <out>/phase_sweep.png.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402


def make_policy_rollout(env, policy, horizon: int, phases=None):
    """`(keys (B,), phase (B,)) -> (success, calls, executed_steps)` with the base policy at fixed
    horizon E (the first chunk `phase` actions), through the one chunk executor."""
    from bcp_jax.eval.registry import Strategy
    from bcp_jax.eval.strategy_rollout import make_strategy_rollout

    run = make_strategy_rollout(env, policy.apply, policy.params, Strategy("fixed", horizon=horizon), [horizon],
                                phase_values=phases or [horizon])

    def rollout(keys, phase):
        out = run(keys, phase)
        return out["success"], out["calls"], out["executed_steps"]

    return rollout


def main(argv=None) -> int:
    import envs_mjx
    from bcp_jax.base.export import load_policy
    from bcp_jax.stats import gap_statistics, instance_keys, run_batched, wilson

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policies", nargs="+", default=["flow", "act"], help="shipped names or export dirs")
    ap.add_argument("--tasks", nargs="+", default=None, help="default: every task")
    ap.add_argument("--settings", nargs="*", default=["clean", "randomized"], help="settings of the quality rows")
    ap.add_argument("--episodes", type=int, default=100, help="episodes per policy x task x setting")
    ap.add_argument("--horizon", type=int, default=50, help="fixed execution horizon E")
    ap.add_argument("--batch", type=int, default=50, help="episodes per compiled batch")
    ap.add_argument("--phase-policy", default="flow", help="policy of the phase sweep ('' = no sweep)")
    ap.add_argument("--phase-settings", "--phase-setting", nargs="*", dest="phase_settings",
                    default=["clean", "randomized"], help="settings of the phase sweep")
    ap.add_argument("--phases", type=int, nargs="+", default=[5, 10, 15, 20, 25, 30, 35, 40, 45, 50])
    ap.add_argument("--phase-episodes", type=int, default=100, help="instances per phase (paired across phases)")
    ap.add_argument("--seed", type=int, default=1234, help="instance seed (demos use other keys)")
    ap.add_argument("--out", default="runs/base_quality")
    ap.add_argument("--compile-cache", default="runs/jax_cache", help="persistent XLA cache ('' = off)")
    ap.add_argument("--jobs", type=int, default=1,
                    help="run in this many parallel processes (one per task and setting; compiles are CPU-bound "
                         "and 200-episode batches leave a GPU mostly idle, so on a many-core GPU host 12 jobs take "
                         "about the time of one)")
    ap.add_argument("--task-timeout", type=float, default=0,
                    help="run each task in its own process and kill it after this many seconds (0 = off); "
                         "a killed task is reported as failed, the others are still merged")
    ap.add_argument("--from-json", default="", help="only re-render the tables and the plot of this results JSON")
    args = ap.parse_args(argv)
    from bcp_jax.xla_cpu import avoid_cpu_lapack_deadlock, deadlock_possible

    # run_batched pads every batch (quality rows and phase sweep) to --batch
    avoid_cpu_lapack_deadlock(any(deadlock_possible(s, args.batch) for s in {*args.settings, *args.phase_settings}))
    if args.from_json:
        with open(args.from_json) as f:
            results = json.load(f)
        out = os.path.dirname(os.path.abspath(args.from_json))
        with open(os.path.join(out, "base_quality.md"), "w") as f:
            f.write("\n".join(render_tables(results)) + "\n")
        plot_phase_sweep(results, os.path.join(out, "phase_sweep.png"))
        print("\n".join(render_tables(results)))
        return 0
    if args.jobs > 1 or args.task_timeout > 0:
        return run_parallel(args, argv if argv is not None else sys.argv[1:])
    if args.compile_cache:
        jax.config.update("jax_compilation_cache_dir", os.path.abspath(args.compile_cache))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 5.0)

    tasks = args.tasks or list(envs_mjx.list_tasks())
    os.makedirs(args.out, exist_ok=True)
    expect = {"horizon": 50, "action_dim": envs_mjx.ACTION_DIM, "obs_shapes": envs_mjx.OBS_SPEC}
    policies = {p: load_policy(p, expect=expect) for p in args.policies}
    results = {"args": vars(args), "device": str(jax.devices()[0]), "device_kind": jax.devices()[0].device_kind, "quality": [], "phase_sweep": []}
    lines = [f"| policy | task | setting | SR (E={args.horizon}) | 95% CI | calls | steps |",
             "| --- | --- | --- | --- | --- | --- | --- |"]

    def save():
        with open(os.path.join(args.out, "base_quality.json"), "w") as f:
            json.dump(results, f, indent=2, default=float)
        with open(os.path.join(args.out, "base_quality.md"), "w") as f:
            f.write("\n".join(lines) + "\n")

    for task in tasks:
        for setting in dict.fromkeys([*args.settings, *args.phase_settings]):
            env = envs_mjx.make(task, setting)
            for name, policy in policies.items():
                sweep = name == args.phase_policy and setting in args.phase_settings and args.phases
                if setting not in args.settings and not sweep:
                    continue
                t0 = time.time()
                fn = make_policy_rollout(env, policy, args.horizon, phases=[args.horizon, *(args.phases or [])])
                if setting in args.settings:
                    keys = instance_keys(args.seed + 7919 * (setting == "randomized"), args.episodes)
                    succ, calls, steps = run_batched(fn, keys, np.full(args.episodes, args.horizon, np.int32), batch_size=args.batch)
                    lo, hi = (float(x) for x in wilson(float(succ.sum()), len(succ)))
                    row = {"policy": name, "task": task, "setting": setting, "sr": float(succ.mean()),
                           "ci95": [lo, hi], "episodes": int(len(succ)), "calls": float(calls.mean()),
                           "steps": float(steps.mean()), "seconds": time.time() - t0}
                    results["quality"].append(row)
                    lines.append(f"| {name} | {task} | {setting} | {row['sr']:.2f} | [{lo:.2f}, {hi:.2f}] | "
                                 f"{row['calls']:.1f} | {row['steps']:.0f} |")
                    print(lines[-1], f"({row['seconds']:.0f}s)", flush=True)
                    save()
                if sweep:
                    t0 = time.time()
                    n = args.phase_episodes
                    keys = instance_keys(args.seed + 1 + 7919 * (setting == "randomized"), n)
                    ph = np.asarray(args.phases)
                    s, _, _ = run_batched(fn, np.tile(keys, (len(ph), 1)), np.repeat(np.asarray(ph, np.int32), n), batch_size=args.batch)
                    s = s.reshape(len(ph), n)
                    sr = s.mean(1)
                    g = gap_statistics(s)
                    i_orig = int(np.where(ph == args.horizon)[0][0]) if args.horizon in ph else None
                    row = {"policy": name, "task": task, "setting": setting, "phases": ph.tolist(),
                           "sr": sr.tolist(), "original": float(sr[i_orig]) if i_orig is not None else None,
                           "upper": float(sr.max()), "lower": float(sr.min()), "gap": float(sr.max() - sr.min()),
                           "best_phase": int(ph[np.argmax(sr)]), "worst_phase": int(ph[np.argmin(sr)]),
                           "gap_stats": {k: (float(v) if np.ndim(v) == 0 else np.asarray(v).tolist())
                                         for k, v in g.items()}, "episodes": n, "seconds": time.time() - t0}
                    results["phase_sweep"].append(row)
                    print(f"phase sweep {name} {task} {setting}: orig {row['original']} upper {row['upper']:.2f} "
                          f"lower {row['lower']:.2f} gap {row['gap']:.2f} ({row['seconds']:.0f}s) "
                          f"SR by phase {dict(zip(ph.tolist(), np.round(sr, 2).tolist()))}", flush=True)
                    save()

    lines = render_tables(results)
    save()
    plot_phase_sweep(results, os.path.join(args.out, "phase_sweep.png"))
    print("\n".join(lines))
    return 0


def plot_phase_sweep(results: dict, path: str) -> None:
    """SR against the first chunk's length phi, one line per task, with 95 % Wilson bands."""
    if not results["phase_sweep"]:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bcp_jax.stats import wilson

    settings = list(dict.fromkeys(r["setting"] for r in results["phase_sweep"]))
    fig, axes = plt.subplots(1, len(settings), figsize=(7 * len(settings), 4), squeeze=False)
    a = results["args"]
    for ax, setting in zip(axes[0], settings):
        for r in results["phase_sweep"]:
            if r["setting"] != setting:
                continue
            ph, sr, n = np.asarray(r["phases"]), np.asarray(r["sr"]), r["episodes"]
            lo, hi = zip(*(wilson(float(p * n), n) for p in sr))
            (line,) = ax.plot(ph, sr, marker="o", label=f"{r['task']} (gap {r['gap']:.2f})")
            ax.fill_between(ph, lo, hi, color=line.get_color(), alpha=0.12)
        ax.set(xlabel="first chunk length phi (later chunks E = %d)" % a["horizon"], ylabel="success rate",
               title=f"phase sweep of the {a['phase_policy']} base ({setting}, {a['phase_episodes']} paired instances)",
               ylim=(0, 1))
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def render_tables(results: dict) -> list[str]:
    """Markdown lines: the quality table, then the phase-sweep table (if any)."""
    args = results["args"]
    lines = [f"| policy | task | setting | SR (E={args['horizon']}) | 95% CI | calls | steps |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for row in results["quality"]:
        lo, hi = row["ci95"]
        lines.append(f"| {row['policy']} | {row['task']} | {row['setting']} | {row['sr']:.2f} | [{lo:.2f}, {hi:.2f}] | "
                     f"{row['calls']:.1f} | {row['steps']:.0f} |")
    for setting in dict.fromkeys(r["setting"] for r in results["phase_sweep"]):
        rows = [r for r in results["phase_sweep"] if r["setting"] == setting]
        lines += ["", f"Phase sweep ({args['phase_policy']}, {setting}, E={args['horizon']}, "
                  f"{args['phase_episodes']} paired instances per phase):", "",
                  "| task | Original | Upper | Lower | Gap | held-out gap [95% CI] | best / worst phase |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]
        for r in rows:
            gs = r["gap_stats"]
            ho = gs.get("held_out_gap")
            ho_ci = gs.get("held_out_lo"), gs.get("held_out_hi")
            ho_txt = f"{ho:.2f} [{ho_ci[0]:.2f}, {ho_ci[1]:.2f}]" if ho is not None and None not in ho_ci else str(ho)
            orig = "-" if r["original"] is None else f"{r['original']:.2f}"
            lines.append(f"| {r['task']} | {orig} | {r['upper']:.2f} | {r['lower']:.2f} | {r['gap']:.2f} | "
                         f"{ho_txt} | {r['best_phase']} / {r['worst_phase']} |")
        gaps = [r["gap"] for r in rows]
        positive = [r["task"] for r in rows if (r["gap_stats"].get("held_out_lo") or 0) > 0]
        lines.append(f"\nmean gap over tasks: {np.mean(gaps):.3f}; held-out gap's 95 % interval above zero on "
                     f"{len(positive)} of {len(rows)} tasks ({', '.join(positive) or 'none'})")
    return lines


def _reap_overdue(running, timeout: float) -> None:
    """Kill task processes running longer than ``timeout`` s (XLA:CPU has been seen to hang in a
    randomized-setting rollout, every thread idle on a futex)."""
    for task, proc, started in running:
        if timeout > 0 and proc.poll() is None and time.time() - started > timeout:
            print(f"{task}: killed after {timeout:.0f}s (timeout)", flush=True)
            proc.kill()
            proc.wait()


def run_parallel(args, argv: list[str]) -> int:
    """One subprocess per task (at most ``args.jobs`` at a time), then one merged report."""
    import subprocess

    import envs_mjx

    tasks = args.tasks or list(envs_mjx.list_tasks())
    passthrough, skip = [], False
    for a in argv:  # drop --jobs/--tasks/--out (and their values); the children get their own
        if skip:
            if a.startswith("--"):
                skip = False
            else:
                continue
        if a.split("=")[0] in ("--jobs", "--tasks", "--out", "--task-timeout", "--settings", "--phase-settings",
                               "--phase-setting"):
            skip = "=" not in a
            continue
        passthrough.append(a)
    os.makedirs(args.out, exist_ok=True)
    running, failed = [], []
    settings = list(dict.fromkeys([*args.settings, *args.phase_settings]))
    parts = [(task, setting) for task in tasks for setting in settings]
    for task, setting in parts:
        while sum(proc.poll() is None for _, proc, _ in running) >= args.jobs:
            _reap_overdue(running, args.task_timeout)
            time.sleep(1)
        part = f"{task}_{setting}"
        cmd = [sys.executable, os.path.abspath(__file__), *passthrough, "--jobs", "1", "--tasks", task,
               "--settings", *([setting] if setting in args.settings else []),
               "--phase-settings", *([setting] if setting in args.phase_settings else []),
               "--out", os.path.join(args.out, part)]
        log = open(os.path.join(args.out, f"{part}.log"), "w")
        running.append((part, subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), time.time()))
        print(f"started {part} (log {log.name})", flush=True)
        _reap_overdue(running, args.task_timeout)
    while any(proc.poll() is None for _, proc, _ in running):
        _reap_overdue(running, args.task_timeout)
        time.sleep(1)
    for part, proc, _ in running:
        if proc.returncode != 0:
            failed.append(part)
    merged = None
    for task, setting in parts:
        path = os.path.join(args.out, f"{task}_{setting}", "base_quality.json")
        if not os.path.isfile(path):
            failed.append(f"{task}_{setting}")
            continue
        with open(path) as f:
            r = json.load(f)
        if merged is None:
            merged = {**r, "args": {**r["args"], "tasks": tasks, "settings": args.settings,
                                    "phase_settings": args.phase_settings, "jobs": args.jobs, "out": args.out},
                      "quality": [], "phase_sweep": []}
        merged["quality"] += r["quality"]
        merged["phase_sweep"] += r["phase_sweep"]
    if merged is None:
        print(f"every task failed: see {args.out}/<task>.log", file=sys.stderr)
        return 1
    lines = render_tables(merged)
    with open(os.path.join(args.out, "base_quality.json"), "w") as f:
        json.dump(merged, f, indent=2, default=float)
    plot_phase_sweep(merged, os.path.join(args.out, "phase_sweep.png"))
    with open(os.path.join(args.out, "base_quality.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    if failed:
        print(f"FAILED tasks: {sorted(set(failed))} (logs in {args.out})", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
