"""Your own chunk policy as the frozen base of BCP: (a) a plain JAX function, (b) the same function
as a `jax.export` artifact reloaded through `bcp_jax.base.load_policy`; then a tiny BCP head
trained with GRPO on it, on a shipped task.

    python examples/custom_policy.py                 # small defaults, about 2 minutes on 2 CPU cores
    python examples/custom_policy.py --base export   # head on the reloaded artifact
    python examples/custom_policy.py --tiny          # the CI config: a smoke test, nothing is learned

The head reads three arrays of every base-policy call (docs/BASE_POLICY.md, "The protocol"):
`actions (B, H, d_a)`, `velocity (B, H, d_u)` and context `tokens (B, N, d_v)`. A policy that
returns `(chunk, features)` is mapped onto them below; nothing else of it is needed.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from bcp_jax import BCPConfig, GRPOConfig, HeadConfig, HorizonConfig, OptimConfig
from bcp_jax.base import (BasePolicy, PolicySpec, export_policy, load_policy, obs_shapes_from_spec,
                          read_policy_manifest, validate_policy)
from bcp_jax.run_loop import train
from bcp_jax.xla_cpu import avoid_cpu_lapack_deadlock, deadlock_possible

TASK = "press_buttons"  # a shipped task; any name of envs_mjx.list_tasks() works
HORIZON = 50  # H: actions per chunk
FEATURES = 64  # width of your policy's feature vector


# ------------------------------------------------------------------------------- 1. your policy
def make_my_policy(env):
    """Stands in for your policy: `my_policy(params, obs, key) -> chunk (B, H, 5), features (B, F)`.

    Its chunk comes from the task's scripted planner (`env.expert_chunk`), which reads only the
    noisy observation and draws the approach side from `key`, so the policy samples like a
    generative one and its open-loop chunks go stale as the observation sharpens. Its features are a
    one-layer encoder of the observation with weights `params`. Replace the body by your model.
    """

    def my_policy(params, obs, key):
        batch = obs["proprio"].shape[0]
        step = jnp.round(obs["proprio"][:, -1] * env.episode_length).astype(jnp.int32)  # (B,) from the time feature
        keys = jax.random.split(key, batch)  # one key per example: each draws its own approach side
        chunk = jax.vmap(lambda o, s, k: env.expert_chunk(o, s, k, HORIZON))(obs, step, keys)  # (B, H, 5)
        x = jnp.concatenate([obs["proprio"], obs["objects"].reshape(batch, -1)], axis=-1)  # (B, 12 + 4 * 8)
        features = jnp.tanh(x @ params["w"] + params["b"])  # (B, F)
        return chunk, features

    return my_policy


def init_my_params(key, obs_dim: int = 12 + 4 * 8):
    return {"w": jax.random.normal(key, (obs_dim, FEATURES)) / np.sqrt(obs_dim), "b": jnp.zeros((FEATURES,))}


# ------------------------------------------------------------------------------- 2. onto the protocol
def as_base_policy_fn(my_policy, ctrl_dt: float):
    """`(params, obs, key) -> {"actions", "velocity", "tokens"}`: the shapes BCP's head reads."""

    def policy_fn(params, obs, key):
        chunk, features = my_policy(params, obs, key)
        # A policy without a flow has no denoising velocity: the chunk's own velocity (per-step
        # differences from the command applied before it, in units per second) stands in, so the
        # head still sees where the chunk moves fast. Zeros of this shape would also be accepted.
        last = obs["proprio"][:, None, 6:11]  # (B, 1, 5) the last applied command
        velocity = jnp.diff(chunk, axis=1, prepend=last) / ctrl_dt  # (B, H, 5)
        tokens = features[:, None, :]  # (B, N=1, F): one context token
        return {"actions": chunk.astype(jnp.float32), "velocity": velocity.astype(jnp.float32),
                "tokens": tokens.astype(jnp.float32)}

    return policy_fn


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tiny", action="store_true", help="CI sizes: a smoke test of every stage")
    p.add_argument("--base", default="function", choices=("function", "export"),
                   help="train the head on (a) the plain function or (b) the reloaded jax.export artifact")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--grpo-steps", type=int, default=20)
    p.add_argument("--instances", type=int, default=8, help="task instances (GRPO groups) per step")
    p.add_argument("--group-size", type=int, default=8, help="G: G-1 adaptive rollouts + 1 fixed-horizon reference")
    p.add_argument("--export-dir", default="", help="where the artifact goes (default: a temporary directory)")
    p.add_argument("--out-dir", default="", help="run directory of the head (default runs/examples/<name>)")
    args = p.parse_args(argv)
    if args.tiny:
        args.grpo_steps, args.instances, args.group_size = 2, 1, 4
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    # jaxlib 0.10's CPU backend can deadlock on large MJX batches: one XLA thread then (before any jax call)
    avoid_cpu_lapack_deadlock(deadlock_possible("clean", args.instances * args.group_size))
    params_key, obs_key, call_key = jax.random.split(jax.random.key(args.seed), 3)
    env = envs_mjx.make(TASK)

    # (a) the plain function, checked against the protocol (jax.eval_shape: nothing runs)
    params = init_my_params(params_key)
    policy_fn = as_base_policy_fn(make_my_policy(env), env.config.ctrl_dt)
    spec = PolicySpec(horizon=HORIZON, action_dim=env.action_size, velocity_dim=env.action_size, num_tokens=1,
                      token_dim=FEATURES, obs_shapes=obs_shapes_from_spec(envs_mjx.OBS_SPEC), tasks=(TASK,),
                      kind="my_planner")  # a kind other than "act": BCP treats the base as sampling
    validate_policy(policy_fn, params, spec)  # raises naming the key and both shapes on a mismatch
    function_base = BasePolicy(policy_fn, params, spec)

    # (b) the same function exported with its params baked in, and loaded back by the library's
    # loader, which checks the manifest against what this caller needs
    export_dir = args.export_dir or tempfile.mkdtemp(prefix="my_policy_")
    export_policy(policy_fn, params, spec, export_dir)
    export_base = load_policy(export_dir, expect={"horizon": HORIZON, "action_dim": env.action_size,
                                                  "obs_shapes": envs_mjx.OBS_SPEC, "tasks": [TASK]})
    obs = jax.jit(jax.vmap(env.reset))(jax.random.split(obs_key, 4)).obs  # leaves (4, ...)
    a = jax.jit(function_base.apply)(function_base.params, obs, call_key)
    b = jax.jit(export_base.apply)(export_base.params, obs, call_key)
    export_error = max(float(jnp.max(jnp.abs(a[k] - b[k]))) for k in a)
    print(f"exported to {export_dir}: max |function - artifact| = {export_error:.2e}")

    # 3. a small BCP head on the frozen base: GRPO against the fixed-horizon reference (E = 50)
    policy = function_base if args.base == "function" else export_base
    run_name = f"{TASK}__{args.base}__seed{args.seed}__{int(time.time())}"
    out_dir = args.out_dir or os.path.join("runs", "examples", run_name)
    cfg = BCPConfig(
        seed=args.seed, task=TASK, base_policy=export_dir if args.base == "export" else "in-memory",
        out_dir=out_dir, head=HeadConfig(num_layers=1, num_heads=2, width=32),
        horizons=HorizonConfig(prediction_horizon=HORIZON, candidates=(10, 20, 30, 40, 50)),
        grpo=GRPOConfig(group_size=args.group_size, instances_per_step=args.instances, rollout_epochs=1,
                        batch_decisions=256),
        optim=OptimConfig(learning_rate=1e-3, train_steps=args.grpo_steps),
        checkpoint_every=max(args.grpo_steps, 1))
    cfg.validate()

    def progress(step, row):  # adaptive members vs the reference, on the same instances
        print(f"grpo step {step}: success {row['charts/success_rate']:.2f} (fixed-50 "
              f"{row['charts/reference_success_rate']:.2f}), calls {row['charts/calls']:.2f} "
              f"(fixed-50 {row['charts/reference_calls']:.2f}), mean horizon {row['charts/mean_horizon']:.1f}")

    # the run manifest records the base's spec (and, for the artifact, its sha256, checked on resume)
    base_manifest = read_policy_manifest(export_dir) if args.base == "export" else {"spec": spec.to_dict()}
    run = train(cfg, env, policy, progress, log=print, base_manifest=base_manifest)
    last = run.history[-1]
    print(f"head saved in {run.out_dir} (bcp_jax.checkpoint.load_head reads it)")
    return {"export_error": export_error, "export_dir": export_dir, "steps": run.step, "out_dir": run.out_dir,
            **{name: last[f"charts/{name}"] for name in ("success_rate", "reference_success_rate", "calls",
                                                         "reference_calls", "mean_horizon")}}


if __name__ == "__main__":
    main()
