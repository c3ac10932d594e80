"""Closed-loop success of the scripted experts (true state, replanning every control step).

    python scripts/expert_success.py --episodes 200 [--setting clean] [--noisy]

Prints success per task with a 95% Wilson interval. `--noisy` makes the expert read the noisy
observation instead (still replanning every step).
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
from bcp_jax.stats import instance_keys, run_batched, wilson  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default=",".join(envs_mjx.list_tasks()))
    p.add_argument("--setting", default="clean", choices=sorted(envs_mjx.SETTINGS))
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--noisy", action="store_true", help="read the noisy observation")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default="")
    args = p.parse_args(argv)
    from bcp_jax.xla_cpu import avoid_cpu_lapack_deadlock, deadlock_possible

    batch = min(args.batch_size, args.episodes)  # every rollout below runs this many envs at once
    avoid_cpu_lapack_deadlock(deadlock_possible(args.setting, batch))  # before the first computation
    rows = {}
    print(f"| task | success % | 95% Wilson | episodes | mean steps |\n|---|---|---|---|---|")
    for task in args.tasks.split(","):
        t0 = time.time()
        env = envs_mjx.make(task, args.setting)
        fn = make_expert_rollout(env)
        n = args.episodes
        keys = instance_keys(args.seed, n)
        one = np.ones(n, np.int32)
        succ, calls, steps = run_batched(fn, keys, one, one, np.full(n, args.noisy), batch_size=batch)
        lo, hi = (float(x) for x in wilson(float(succ.sum()), n))
        rows[task] = {"success": float(succ.mean()), "ci": [lo, hi], "episodes": n, "seconds": time.time() - t0}
        print(f"| {task} | {100*succ.mean():.1f} | [{100*lo:.1f}, {100*hi:.1f}] | {n} | {steps.mean():.0f} |", flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"setting": args.setting, "noisy": args.noisy, "results": rows}, f, indent=1)
    return rows


if __name__ == "__main__":
    main()
