"""Seconds per BCP training step (rollout + GRPO update in one jit) against the number of envs.

    python bench/bench_bcp_step.py --task hang_ring --instances 4,32 --base flow
    python bench/bench_bcp_step.py --task hang_ring --instances 32,128 --base expert --out $OUT/bcp.json

`--base` is a shipped base policy name / export directory, or `expert`: the task's scripted expert
as a stand-in chunked policy (reads the noisy observation, picks its approach mode at random per
call), so the benchmark runs before any base policy is trained. The config is the paper's default
(G=8, candidates 15..50, 2 update epochs of 512-decision minibatches) with `--instances` groups.
Prints compile time, seconds per step (median of `--steps` after the first) and env steps/s
(executed and simulated, the latter including the masked steps of the lockstep prefix scan).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import bcp_jax  # noqa: E402
import envs_mjx  # noqa: E402
from bcp_jax.rollout import num_decisions_needed  # noqa: E402
from bcp_jax.trainer import make_train_step  # noqa: E402


def expert_policy(env, horizon=50):
    """The scripted expert as a base policy `(params, obs, key) -> {actions, velocity, tokens}`."""

    def policy(params, obs, key):
        del params
        batch = obs["proprio"].shape[0]
        step = jnp.round(obs["proprio"][:, -1] * env.episode_length).astype(jnp.int32)
        actions = jax.vmap(lambda o, s, k: env.expert_chunk(o, s, k, horizon))(obs, step, jax.random.split(key, batch))
        return {"actions": actions, "velocity": jnp.zeros_like(actions), "tokens": obs["objects"]}

    return policy


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="hang_ring")
    p.add_argument("--base", default="expert")
    p.add_argument("--instances", default="4,32", help="comma-separated I (envs = I * G)")
    p.add_argument("--steps", type=int, default=3, help="timed steps after the compiling one")
    p.add_argument("--overrides", nargs="*", default=[], help="BCPConfig key=value overrides")
    p.add_argument("--out", default="")
    args = p.parse_args(argv)
    env = envs_mjx.make(args.task)
    if args.base == "expert":
        policy_fn, params = expert_policy(env), None
    else:
        from bcp_jax.base import load_policy

        policy = load_policy(args.base)
        policy_fn, params = policy.apply, policy.params
    device = jax.devices()[0].device_kind
    rows = []
    for instances in [int(x) for x in args.instances.split(",")]:
        cfg = bcp_jax.load_config(bcp_jax.BCPConfig, None, [f"grpo.instances_per_step={instances}", *args.overrides])
        init, train_step, _ = make_train_step(cfg, env, policy_fn, params, instances)
        step = jax.jit(train_step)
        state = init(jax.random.key(0))
        tic = time.time()
        state, metrics = step(state)
        jax.block_until_ready(metrics)
        compile_s = time.time() - tic
        times, executed = [], []
        for _ in range(args.steps):
            tic = time.time()
            state, metrics = step(state)
            jax.block_until_ready(metrics)
            times.append(time.time() - tic)
            executed.append(float(metrics["charts/executed_steps"]))
        envs = instances * cfg.grpo.group_size
        decisions = num_decisions_needed(env.episode_length, cfg.horizons.candidates[0])
        seconds = float(np.median(times))
        row = {
            "device": device, "task": args.task, "base": args.base, "instances": instances, "envs": envs,
            "compile_s": compile_s, "step_s": seconds,
            "executed_env_steps_per_s": envs * float(np.mean(executed)) / seconds,
            "simulated_env_steps_per_s": envs * decisions * cfg.horizons.prediction_horizon / seconds,
            "success_rate": float(metrics["charts/success_rate"]),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    print("\n| device | task | base | envs | compile (s) | s / BCP step | executed env steps/s | simulated env steps/s |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['device']} | {r['task']} | {r['base']} | {r['envs']} | {r['compile_s']:.0f} | {r['step_s']:.2f} "
              f"| {r['executed_env_steps_per_s']:,.0f} | {r['simulated_env_steps_per_s']:,.0f} |")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
