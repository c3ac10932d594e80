"""Seconds per BCP training step against the limit the simulator sets, per configuration.

    python bench/bench_bcp_step.py --task hang_ring --base flow --instances 32            # paper: 4 x 32 x 8 = 1024 episodes
    python bench/bench_bcp_step.py --task hang_ring --base flow --instances 32 --seeds 1,4 --out bcp.json
    python bench/bench_bcp_step.py --task place_pad --base expert --instances 2 --overrides grpo.rollout_epochs=1

`--base` is a shipped base policy name / export directory, or `expert`: the task's scripted expert
as a stand-in chunked policy (reads the noisy observation, picks its approach mode at random per
call). The config is the paper's default (`configs/default.toml` values: 4 rollout epochs, G=8,
candidates 15..50, 2 update epochs of 512-decision minibatches) with `--instances` groups per
rollout epoch, plus `--overrides`.

Per configuration it prints: the first three step times (compile, second, third: a slow second
step would be a recompile), seconds per step split into rollout and update (each jitted and timed
on its own), executed env steps per second inside the rollout, the env-only throughput of the same
task at the same batch size (`bench_envs.bench_task`, in this process), their ratio, simulated /
executed steps, batched planner calls per rollout, and the base-policy and head time per call (on
the whole batch) and per decision (divided by the batch). `--seeds 1,4` adds rows for N seeds
vmapped in one program (`train.py seeds=N`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import bcp_jax  # noqa: E402
import envs_mjx  # noqa: E402
from bench_envs import bench_task  # noqa: E402
from bcp_jax.trainer import FEATURES, make_train_step, place_state  # noqa: E402


def expert_policy(env, horizon=50):
    """The scripted expert as a base policy `(params, obs, key) -> {actions, velocity, tokens}`."""

    def policy(params, obs, key):
        del params
        batch = obs["proprio"].shape[0]
        step = jnp.round(obs["proprio"][:, -1] * env.episode_length).astype(jnp.int32)
        actions = jax.vmap(lambda o, s, k: env.expert_chunk(o, s, k, horizon))(obs, step, jax.random.split(key, batch))
        return {"actions": actions, "velocity": jnp.zeros_like(actions), "tokens": obs["objects"]}

    return policy


def _median_time(fn, *args, repeats=3):
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        tic = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - tic)
    return float(np.median(times)), times


def bench_config(env, policy_fn, params, cfg, seeds, steps, env_only):
    functions = make_train_step(cfg, env, policy_fn, params)
    envs = functions.num_envs
    keys = jax.random.split(jax.random.key(0), seeds)
    if seeds == 1:
        init, train_step = jax.jit(functions.init), jax.jit(functions.train_step)
        state = init(keys[0])
    else:
        init, train_step = jax.jit(jax.vmap(functions.init)), jax.jit(jax.vmap(functions.train_step))
        state = init(keys)
    state = place_state(state)
    first = []
    for _ in range(3 + steps):
        tic = time.perf_counter()
        state, metrics = train_step(state)
        jax.block_until_ready(metrics)
        first.append(time.perf_counter() - tic)
    step_s = float(np.median(first[2:]))
    row = {"device": jax.devices()[0].device_kind, "task": env.__class__.__name__, "envs": envs, "seeds": seeds,
           "episodes_per_step": envs * seeds, "first_step_s": first[0], "second_step_s": first[1],
           "third_step_s": first[2], "step_s": step_s,
           "success_rate": float(np.mean(metrics["charts/success_rate"]))}
    if seeds == 1:
        rollout = jax.jit(functions.rollout)
        rollout_s, _ = _median_time(rollout, state.params, jax.random.key(7))
        result = rollout(state.params, jax.random.key(7))
        learn = jax.jit(functions.learn)
        update_s, _ = _median_time(learn, state, result, jax.random.key(8))
        executed = int(jnp.sum(result.executed_steps))
        simulated = int(result.simulated_steps) * envs
        obs = result.final_state.obs
        policy = jax.jit(policy_fn)
        base_s, _ = _median_time(policy, params, obs, jax.random.key(1))
        features = {name: value for name, value in policy(params, obs, jax.random.key(1)).items() if name in FEATURES}
        head = jax.jit(functions.head.apply)
        head_s, _ = _median_time(head, state.params, *(features[name] for name in FEATURES))
        row.update(
            rollout_s=rollout_s, update_s=update_s, executed_steps=executed, simulated_steps=simulated,
            simulated_per_executed=simulated / max(executed, 1), planner_calls=int(result.planner_calls),
            decisions=int(jnp.sum(result.calls)), executed_steps_per_s=executed / rollout_s,
            env_only_steps_per_s=env_only, throughput_ratio=executed / rollout_s / env_only,
            base_call_ms=base_s * 1e3, base_ms_per_decision=base_s * 1e3 / envs,
            head_call_ms=head_s * 1e3, head_ms_per_decision=head_s * 1e3 / envs,
            planner_s_per_rollout=base_s * int(result.planner_calls),
        )
    return row


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="hang_ring")
    p.add_argument("--base", default="flow")
    p.add_argument("--instances", default="32", help="comma-separated I per rollout epoch (envs = epochs * I * G)")
    p.add_argument("--seeds", default="1", help="comma-separated seed counts (vmapped in one program)")
    p.add_argument("--steps", type=int, default=3, help="timed steps after the first three")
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
    rows = []
    env_only = {}
    for instances in [int(x) for x in args.instances.split(",")]:
        cfg = bcp_jax.load_config(bcp_jax.BCPConfig, None, [f"grpo.instances_per_step={instances}", *args.overrides])
        envs = cfg.grpo.rollout_epochs * instances * cfg.grpo.group_size
        if envs not in env_only:
            env_only[envs] = bench_task(args.task, "clean", [envs], env.episode_length)[envs]["steps_per_s"]
        for seeds in [int(x) for x in args.seeds.split(",")]:
            row = bench_config(env, policy_fn, params, cfg, seeds, args.steps, env_only[envs])
            row.update(task=args.task, base=args.base, overrides=args.overrides)
            rows.append(row)
            print(json.dumps(row), flush=True)
    print("\n| device | task | base | episodes/step | seeds | 1st / 2nd / 3rd step (s) | s / step | rollout (s) "
          "| update (s) | executed steps/s | env-only steps/s | ratio | simulated / executed | planner calls "
          "| base ms per call (per decision) | head ms per call (per decision) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "rollout_s" in r:
            extra = (f"{r['rollout_s']:.2f} | {r['update_s']:.2f} | {r['executed_steps_per_s']:,.0f} | "
                     f"{r['env_only_steps_per_s']:,.0f} | {r['throughput_ratio']:.2f} | {r['simulated_per_executed']:.2f} | "
                     f"{r['planner_calls']} | {r['base_call_ms']:.1f} ({r['base_ms_per_decision']:.4f}) | "
                     f"{r['head_call_ms']:.1f} ({r['head_ms_per_decision']:.4f})")
        else:
            extra = " | ".join(["-"] * 9)
        print(f"| {r['device']} | {r['task']} | {r['base']} | {r['episodes_per_step']} | {r['seeds']} | "
              f"{r['first_step_s']:.1f} / {r['second_step_s']:.2f} / {r['third_step_s']:.2f} | {r['step_s']:.2f} | {extra} |")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
