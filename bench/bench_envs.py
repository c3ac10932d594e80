"""Control steps per second of every task against batch size (jit(vmap(step)) in a lax.scan).

    python bench/bench_envs.py --batch-sizes 16,64,256 --steps 50 --out bench.json
    python bench/bench_envs.py --batch-sizes 1024,4096 --out bench.json   # on a GPU
    python bench/bench_envs.py --batch-sizes 1024,4096 --compile-cache runs/jax_cache ...  # run twice: compile, then time

Each measurement runs `--steps` control steps (4 physics substeps each) of random-ish absolute
targets around the start pose from a batch of resets, after one warm-up (compile) run. Prints a
markdown table (control steps/s = batch * steps / seconds) and the compile time per task.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import envs_mjx  # noqa: E402


def bench_task(name: str, setting: str, batch_sizes, steps: int):
    env = envs_mjx.make(name, setting)

    def run(key):
        state = jax.vmap(env.reset)(key)
        home = jnp.asarray(env.home)

        def body(s, k):
            a = jnp.concatenate([home + 0.05 * jax.random.normal(k, (3,)), jnp.array([0.0, 0.5])])
            return jax.vmap(env.step, in_axes=(0, None))(s, a), None

        s, _ = jax.lax.scan(body, state, jax.random.split(key[0], steps))
        return s.metrics["steps"].sum()

    fn = jax.jit(run)
    out = {}
    for b in batch_sizes:
        keys = jax.random.split(jax.random.PRNGKey(0), b)
        t0 = time.time()
        jax.block_until_ready(fn(keys))
        compile_s = time.time() - t0
        t0 = time.time()
        jax.block_until_ready(fn(jax.random.split(jax.random.PRNGKey(1), b)))
        dt = time.time() - t0
        out[b] = {"steps_per_s": b * steps / dt, "seconds": dt, "first_call_s": compile_s}
        print(f"  {name} batch {b}: {b * steps / dt:,.0f} control steps/s (first call {compile_s:.1f}s)", flush=True)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default=",".join(envs_mjx.list_tasks()))
    p.add_argument("--setting", default="clean", choices=sorted(envs_mjx.SETTINGS))
    p.add_argument("--batch-sizes", default="16,64,256")
    p.add_argument("--steps", type=int, default=100, help="control steps per measurement")
    p.add_argument("--out", default="")
    p.add_argument("--compile-cache", default="",
                   help="persistent XLA cache dir: a first run compiles (e.g. alongside other work), a "
                        "second run then times on a quiet machine with 'first call' = cache load")
    args = p.parse_args(argv)
    if args.compile_cache:
        jax.config.update("jax_compilation_cache_dir", os.path.abspath(args.compile_cache))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    sizes = [int(b) for b in args.batch_sizes.split(",")]
    dev = jax.devices()[0]
    info = {"device": f"{dev.platform}:{dev.device_kind}", "cpu": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "jax": jax.__version__, "setting": args.setting, "steps": args.steps}
    print(info)
    res = {t: bench_task(t, args.setting, sizes, args.steps) for t in args.tasks.split(",")}
    print(f"\ncontrol steps/s ({info['device']}, setting={args.setting}, {args.steps} steps per run)\n")
    print("| task | " + " | ".join(f"B={b}" for b in sizes) + " |")
    print("|---|" + "---|" * len(sizes))
    for t, r in res.items():
        print(f"| {t} | " + " | ".join(f"{r[b]['steps_per_s']:,.0f}" for b in sizes) + " |")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"info": info, "results": {t: {str(b): v for b, v in r.items()} for t, r in res.items()}}, f, indent=1)


if __name__ == "__main__":
    main()
