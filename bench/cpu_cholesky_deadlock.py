"""Reproducer: two independent batched Choleskys in one jit can deadlock XLA:CPU on 2 cores.

Why this is here: on a 2-core CPU (jax/jaxlib 0.10.2) a stack_blocks training step with 128
envs, and a stack_blocks evaluation with 200 envs in one batch, hang forever with no CPU use. A gdb
backtrace of a hung train.py shows both threads of XLA's intra-op pool inside
`lapack_spotrf_ffi` -> `jax::ParallelBatchMap` -> `BlockingCounter::Wait`. MJX factorises one
matrix per env with jax.scipy.linalg.cho_factor; each batched Cholesky splits its batch into tasks
on the same pool and waits for them, and with two such calls running at once no worker is left
to run the tasks. Smaller batches are not split, so they do not hang (stack_blocks trains at 96 envs and
evaluates at batches of 50).

    python bench/cpu_cholesky_deadlock.py --tries 10          # exits 1 if any try hangs
    XLA_FLAGS=--xla_cpu_enable_concurrency_optimized_scheduler=false \
      python bench/cpu_cholesky_deadlock.py --tries 10

Each try runs in a fresh process (the hang is a race, so it does not happen every time) and is
killed after --timeout seconds. Run it pinned to two cores (`taskset -c 0,1`) to test a larger
machine.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import time

_CHILD = """
import jax, jax.numpy as jnp
size, batch = {size}, {batch}
key_a, key_b = jax.random.split(jax.random.key(0))
def spd(key):
    x = jax.random.normal(key, (batch, size, size))
    return x @ jnp.swapaxes(x, 1, 2) + size * jnp.eye(size)
@jax.jit
def two_choleskys(a, b):  # independent: XLA may run them at the same time
    return jnp.linalg.cholesky(a).sum() + jnp.linalg.cholesky(2.0 * b).sum()
print(float(two_choleskys(spd(key_a), spd(key_b))))
"""


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=60, help="matrix size (default 60)")
    parser.add_argument("--batch", type=int, default=1024, help="matrices per Cholesky (default 1024)")
    parser.add_argument("--tries", type=int, default=5, help="fresh processes to run (default 5)")
    parser.add_argument("--timeout", type=float, default=30.0, help="seconds before a try counts as hung")
    args = parser.parse_args(argv)
    if args.size < 1 or args.batch < 1 or args.tries < 1 or args.timeout <= 0:
        parser.error("--size, --batch and --tries must be at least 1 and --timeout positive")
    code = _CHILD.format(size=args.size, batch=args.batch)
    hung = 0
    for attempt in range(1, args.tries + 1):
        start = time.time()
        try:
            child = subprocess.run([sys.executable, "-c", code], timeout=args.timeout,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        except subprocess.TimeoutExpired:
            hung += 1
            outcome = f"hung (killed after {args.timeout:.0f}s)"
        else:
            if child.returncode != 0:  # a crash is not a hang: show why instead of counting it
                sys.exit(f"try {attempt}: the child exited with {child.returncode}:\n{child.stderr[-2000:]}")
            outcome = f"finished in {time.time() - start:.1f}s"
        print(f"try {attempt}/{args.tries}: {outcome}", flush=True)
    print(f"{hung} of {args.tries} tries hung (size {args.size}, batch {args.batch})")
    return 1 if hung else 0


if __name__ == "__main__":
    sys.exit(main())
