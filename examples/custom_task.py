"""Your own task under BCP: a new MJX task in one file, then expert demos -> a tiny flow base ->
a tiny BCP head trained with GRPO.

    python examples/custom_task.py           # small defaults: about 10 minutes on 2 CPU cores
    python examples/custom_task.py --tiny    # the CI config: a smoke test, nothing is learned

The task, LiftCube, reuses the gantry arm and the cube of `envs_mjx` (`place_pad.xml`; its pad
marker has no collision geometry and is not observed). `envs_mjx.GantryEnv` implements the env
contract of docs/INTERFACES.md: pure, vmappable `reset(key)` and `step(state, action)`, the shared
observation layout, the noise model of `EnvConfig` and the chunked expert. A task adds three
hooks: `_sample_instance` (what `reset` randomises), `_keyframes` (the scripted expert: poses at
fixed control steps, which `env.expert_chunk` turns into min-jerk chunks) and `_success` (the
predicate `step` checks every control step; the episode ends when it first holds).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from bcp_jax import BCPConfig, GRPOConfig, HeadConfig, HorizonConfig, OptimConfig
from bcp_jax.base import BasePolicy, ModelConfig, bc, obs_shapes_from_spec
from bcp_jax.base.config import OptimConfig as BCOptimConfig
from bcp_jax.base.demos import make_collect_fn
from bcp_jax.run_loop import train
from bcp_jax.xla_cpu import avoid_cpu_lapack_deadlock, deadlock_possible
from envs_mjx.expert import kf, obj_xy, obj_yaw, square_yaw, wrap_angle
from envs_mjx.gantry import GantryEnv, ObjectSpec


# ------------------------------------------------------------------------------- 1. the task
class LiftCube(GantryEnv):
    """Grasp a 4 cm cube and lift it at least 3 cm off the table.

    Keyframes (index: control step): 0 home, 1 above the cube (offset to the instance's approach
    side), 2 fingers around the cube, 3 closed (the precision-critical grasp), 4 lifted.
    """

    name = "lift_cube"
    xml = "place_pad.xml"  # the arm, the cube and two distractor cubes (randomized setting only)
    objects = (ObjectSpec("cube", "cube", (0.02, 0.02, 0.02), free=True),)  # observed: one token
    kf_times = (0, 35, 60, 72, 95)  # the same for every instance: the grasp is at steps 60-72
    critical_keyframes = ((2, 3),)  # what docs/PHASE_GAP.md would measure: the grasp only
    default_episode_length = 120
    main_object = "cube"  # the randomized setting's mid-episode knock moves this body

    def _sample_instance(self, key):
        # the cube on either side of the arm, as in the shipped tasks (ranges from EnvConfig)
        cfg, (k_side, k_x, k_y, k_yaw) = self.config, jax.random.split(key, 4)
        side = jnp.where(jax.random.bernoulli(k_side), 1.0, -1.0)
        x = side * jax.random.uniform(k_x, minval=cfg.x_near, maxval=cfg.x_far)
        y = jax.random.uniform(k_y, minval=-cfg.y_range, maxval=cfg.y_range)
        yaw = jax.random.uniform(k_yaw, minval=-cfg.yaw_range, maxval=cfg.yaw_range)
        return {"free": {"cube": (x, y, jnp.asarray(0.02), yaw)}, "static": {}}

    def _keyframes(self, step, proprio, objects, mode):
        # reads only the (noisy) observation: the expert is what a base policy imitates
        tcp_xy, tcp_yaw = proprio[0:2], jnp.arctan2(proprio[3], proprio[4])
        xy, yaw = obj_xy(objects, 0), wrap_angle(square_yaw(obj_yaw(objects, 0)) + mode * jnp.pi / 2)
        held = step >= self.kf_times[3]  # once closed, keep the hand where it is: the cube is in it
        xy, yaw = jnp.where(held, tcp_xy, xy), jnp.where(held, tcp_yaw, yaw)
        side = jnp.array([0.0, 0.03]) * jnp.where(mode > 0, 1.0, -1.0)  # two modes: a multi-modal expert
        home = jnp.asarray(self.home, jnp.float32)
        return jnp.stack([kf(home[0:2], home[2], 0.0, 0.0), kf(xy + side, 0.10, yaw, 0.0),
                          kf(xy, 0.026, yaw, 0.0), kf(xy, 0.026, yaw, 1.0), kf(xy, 0.12, yaw, 1.0)])  # (5, 5)

    def _success(self, data, info):
        cube, tcp = data.xpos[self._body_id["cube"]], self.tcp(data)
        return (cube[2] > 0.05) & (jnp.linalg.norm(cube - tcp) < 0.03)  # off the table and in the hand


def make_env(setting: str = "clean", **overrides) -> LiftCube:
    """The task in `setting`, like `envs_mjx.make` (which only knows the shipped tasks)."""
    config = dataclasses.replace(envs_mjx.SETTINGS[setting], episode_length=LiftCube.default_episode_length)
    # task_id: the next id after the shipped tasks (a base's task embedding has 16 slots)
    return LiftCube(dataclasses.replace(config, **overrides), task_id=len(envs_mjx.list_tasks()))


# ------------------------------------------------------------------------------- 2-4. the pipeline
def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tiny", action="store_true", help="CI sizes: a smoke test of every stage")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--setting", default="clean", choices=sorted(envs_mjx.SETTINGS))
    p.add_argument("--demo-episodes", type=int, default=64)
    p.add_argument("--bc-steps", type=int, default=2000)
    p.add_argument("--base-width", type=int, default=64)
    p.add_argument("--grpo-steps", type=int, default=20)
    p.add_argument("--instances", type=int, default=8, help="task instances (GRPO groups) per step")
    p.add_argument("--group-size", type=int, default=8, help="G: G-1 adaptive rollouts + 1 fixed-horizon reference")
    p.add_argument("--out-dir", default="", help="run directory of the head (default runs/examples/<name>)")
    args = p.parse_args(argv)
    if args.tiny:
        args.demo_episodes, args.bc_steps, args.base_width = 8, 50, 32
        args.grpo_steps, args.instances, args.group_size = 2, 1, 4
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    # jaxlib 0.10's CPU backend can deadlock on large MJX batches: one XLA thread then (before any jax call)
    batch = max(args.demo_episodes, args.instances * args.group_size)  # the most envs stepped at once
    avoid_cpu_lapack_deadlock(deadlock_possible(args.setting, batch))
    key = jax.random.key(args.seed)
    env = make_env(args.setting)
    horizon = 50  # H: actions per chunk (1 s at 50 Hz, as the paper's bases)

    # 2. expert demos: (noisy observation, expert chunk planned from it) pairs from episodes the
    # arm executes open loop in chunks, so the visited states look like a chunked policy's
    key, demo_key = jax.random.split(key)
    collect = make_collect_fn(env, horizon, batch_envs=args.demo_episodes, record_every=2, replan_every=10,
                              label_noisy=True)
    out = jax.device_get(collect(demo_key))  # leaves (T_rec, episodes, ...)
    expert_success = float(np.mean(out["success"]))
    keep = out["valid"] & (out["success"][None] > 0.5)  # (T_rec, episodes): successful episodes, before done
    demo_obs = {k: v[keep] for k, v in out["obs"].items()}  # (M, ...)
    demo_actions = out["actions"][keep]  # (M, H, 5) absolute targets
    print(f"demos: expert success {expert_success:.2f}, {len(demo_actions)} pairs")

    # 3. a small flow base by behaviour cloning (the library's BC pieces, no files)
    obs_shapes = obs_shapes_from_spec(jax.eval_shape(env.reset, jax.random.key(0)).obs)
    model_cfg = ModelConfig(kind="flow", horizon=horizon, width=args.base_width, heads=2, encoder_layers=1,
                            decoder_layers=1)
    model = bc.make_base_model(model_cfg, obs_shapes, tasks=(env.name,), settings=(args.setting,))
    chunk = min(args.bc_steps, 250)  # optimiser steps per jitted lax.scan
    optimizer = bc.make_optimizer(BCOptimConfig(steps=args.bc_steps, warmup_steps=min(100, args.bc_steps // 10)))
    train_chunk = bc.make_train_chunk(model, optimizer, batch_size=128, steps=chunk)
    stats = bc.dataset_stats(demo_obs, demo_actions)  # normalisation, stored with the params
    data = {"obs": {k: jnp.asarray(v) for k, v in demo_obs.items()}, "actions": jnp.asarray(demo_actions)}
    key, bc_key = jax.random.split(key)
    bc_state = jax.jit(lambda k: bc.init_train_state(model, optimizer, k))(bc_key)  # jitted: faster than op by op
    for _ in range(-(-args.bc_steps // chunk)):
        bc_state, metrics = train_chunk(bc_state, data, stats)
        print(f"bc step {int(bc_state.step)}: loss {float(metrics['loss']):.4f}")
    policy = BasePolicy(model.policy_fn, bc.policy_params(bc_state, stats), model.spec)

    # 4. a small BCP head on the frozen base: GRPO against the fixed-horizon reference (E = 50)
    out_dir = args.out_dir or os.path.join("runs", "examples", f"{env.name}__seed{args.seed}__{int(time.time())}")
    cfg = BCPConfig(
        seed=args.seed, task=env.name, setting=args.setting, base_policy="in-memory", out_dir=out_dir,
        head=HeadConfig(num_layers=1, num_heads=2, width=32),
        horizons=HorizonConfig(prediction_horizon=horizon, candidates=(10, 20, 30, 40, 50)),
        grpo=GRPOConfig(group_size=args.group_size, instances_per_step=args.instances, rollout_epochs=1,
                        batch_decisions=256),
        optim=OptimConfig(learning_rate=1e-3, train_steps=args.grpo_steps),
        checkpoint_every=max(args.grpo_steps, 1))
    cfg.validate()

    def progress(step, row):  # adaptive members vs the reference, on the same instances
        print(f"grpo step {step}: success {row['charts/success_rate']:.2f} (fixed-50 "
              f"{row['charts/reference_success_rate']:.2f}), calls {row['charts/calls']:.2f} "
              f"(fixed-50 {row['charts/reference_calls']:.2f}), mean horizon {row['charts/mean_horizon']:.1f}")

    run = train(cfg, env, policy, progress, log=print, base_manifest={"spec": model.spec.to_dict()})
    last = run.history[-1]
    print(f"head saved in {run.out_dir} (bcp_jax.checkpoint.load_head reads it)")
    return {"expert_success": expert_success, "demo_pairs": int(len(demo_actions)),
            "bc_loss": float(metrics["loss"]), "steps": run.step, "out_dir": run.out_dir,
            **{name: last[f"charts/{name}"] for name in ("success_rate", "reference_success_rate", "calls",
                                                         "reference_calls", "mean_horizon")}}


if __name__ == "__main__":
    main()
