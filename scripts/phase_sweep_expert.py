"""Phase sweep of the expert chunker: evidence that replan timing matters before any learning.

The expert chunker plans H=50 actions from the NOISY observation (+ episode step + the
instance's mode) and executes them open loop. Phase shift (docs/INTERFACES.md, section 2): with fixed
horizon E=50 and phase phi in 1..50 the first chunk executes phi actions, every later chunk 50.
Every phase and every fixed horizon runs on the same instances (paired). Also prints fixed
horizons 15, 20, 30, 40, 50 and, with --expert-episodes, the closed-loop expert on the true state.

    python scripts/phase_sweep_expert.py --episodes 200 --out sweep.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

import envs_mjx  # noqa: E402
from bcp_jax.expert_chunker import make_expert_rollout  # noqa: E402
from bcp_jax.stats import gap_statistics, instance_keys, run_batched, wilson  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default=",".join(envs_mjx.list_tasks()), help="comma-separated task names")
    p.add_argument("--setting", default="clean", choices=sorted(envs_mjx.SETTINGS))
    p.add_argument("--episodes", type=int, default=200, help="instances per phase / horizon")
    p.add_argument("--max-phase", type=int, default=50, help="E of the sweep; phases 1..E")
    p.add_argument("--phase-step", type=int, default=1, help="sweep every k-th phase")
    p.add_argument("--horizons", default="15,20,30,40,50", help="fixed horizons to print beside")
    p.add_argument("--expert-episodes", type=int, default=0, help="closed-loop expert episodes (0: skip)")
    p.add_argument("--batch-size", type=int, default=2048)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="", help="JSON file for all numbers")
    args = p.parse_args(argv)
    from bcp_jax.xla_cpu import avoid_cpu_lapack_deadlock, deadlock_possible

    # before the first computation; run_batched pads every batch to --batch-size
    avoid_cpu_lapack_deadlock(deadlock_possible(args.setting, args.batch_size))

    E = args.max_phase
    phases = list(range(args.phase_step, E + 1, args.phase_step))
    if phases[-1] != E:
        phases.append(E)
    horizons = [int(h) for h in args.horizons.split(",") if h]
    results = {}
    for task in args.tasks.split(","):
        t0 = time.time()
        env = envs_mjx.make(task, args.setting)
        fn = make_expert_rollout(env)
        n = args.episodes
        keys = instance_keys(args.seed, n)
        cfgs = [(ph, E) for ph in phases] + [(h, h) for h in horizons if h != E]
        K = np.concatenate([keys] * len(cfgs))
        PH = np.repeat([c[0] for c in cfgs], n).astype(np.int32)
        HZ = np.repeat([c[1] for c in cfgs], n).astype(np.int32)
        NZ = np.ones(len(PH), bool)
        if args.expert_episodes:
            ek = instance_keys(args.seed + 1, args.expert_episodes)
            K = np.concatenate([K, ek])
            PH = np.concatenate([PH, np.ones(len(ek), np.int32)])
            HZ = np.concatenate([HZ, np.ones(len(ek), np.int32)])
            NZ = np.concatenate([NZ, np.zeros(len(ek), bool)])
        succ, calls, steps = run_batched(fn, K, PH, HZ, NZ, batch_size=args.batch_size)
        m = len(cfgs) * n
        S = succ[:m].reshape(len(cfgs), n)
        sweep = S[: len(phases)]
        st = gap_statistics(sweep, seed=args.seed)
        fixed = {}
        for h in horizons:
            row = S[phases.index(E)] if h == E else S[len(phases) + [c for c in cfgs[len(phases):]].index((h, h))]
            fixed[h] = float(row.mean())
        res = {
            "phases": phases,
            "phase_success": sweep.mean(1).tolist(),
            "original": float(sweep[phases.index(E)].mean()),
            "best_phase": phases[st["best_index"]],
            "worst_phase": phases[st["worst_index"]],
            **st,
            "fixed": fixed,
            "mean_calls_E50": float(calls[:m].reshape(len(cfgs), n)[: len(phases)].mean()),
            "episodes": n,
            "seconds": time.time() - t0,
        }
        if args.expert_episodes:
            es = succ[m:]
            res["expert_success"] = float(es.mean())
            res["expert_ci"] = [float(x) for x in wilson(float(es.sum()), len(es))]
            res["expert_episodes"] = len(es)
        results[task] = res
        print(f"[{task}] {res['seconds']:.0f}s  SR by phase: " + " ".join(f"{v:.2f}" for v in res["phase_success"]), flush=True)
        if args.out:
            with open(args.out + ".tmp", "w") as f:
                json.dump({"setting": args.setting, "results": results}, f, indent=1)
            os.replace(args.out + ".tmp", args.out)

    print(f"\nPhase sweep of the expert chunker (H=E={E}, setting={args.setting}, {args.episodes} instances per phase, paired)\n")
    hdr = "| task | Original (phi=E) | Upper (phi) | Lower (phi) | Gap | bootstrap 95% | held-out gap [95%] | " + " | ".join(f"E={h}" for h in horizons) + " |"
    print(hdr)
    print("|" + "---|" * (7 + len(horizons)))
    for task, r in results.items():
        print(
            f"| {task} | {100*r['original']:.1f} | {100*r['upper']:.1f} ({r['best_phase']}) | {100*r['lower']:.1f} ({r['worst_phase']}) "
            f"| {100*r['gap']:.1f} | [{100*r['boot_lo']:.1f}, {100*r['boot_hi']:.1f}] "
            f"| {100*r['held_out_gap']:.1f} [{100*r['held_out_lo']:.1f}, {100*r['held_out_hi']:.1f}] | "
            + " | ".join(f"{100*r['fixed'][h]:.1f}" for h in horizons)
            + " |"
        )
    if args.expert_episodes:
        print("\nClosed-loop expert (true state, replans every step)\n\n| task | success % | 95% Wilson |\n|---|---|---|")
        for task, r in results.items():
            lo, hi = r["expert_ci"]
            print(f"| {task} | {100*r['expert_success']:.1f} | [{100*lo:.1f}, {100*hi:.1f}] |")
    return results


if __name__ == "__main__":
    main()
