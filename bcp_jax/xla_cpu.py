"""Work around a deadlock of jaxlib 0.10.x's CPU backend in large or randomized-setting MJX rollouts.

Symptom: a batched rollout never returns; the main thread waits in ``BlockUntilReady`` and every
XLA:CPU worker is parked. Cause (gdb stacks): jaxlib 0.10's batched CPU Cholesky
(``lapack_spotrf_ffi``, from MJX's dense mass-matrix factorisation and Newton solver) splits a
large batch into chunks, queues them on the same XLA:CPU thread pool and waits for them
(``jax::ParallelBatchMap`` -> ``absl::BlockingCounter::Wait``). When XLA runs several such calls
at once, each holds a pool thread while waiting for chunks no free thread can run. It needs big
enough factorisations: the randomized setting's distractor cubes double ``nv`` (12 -> 24) and its
per-env mass/friction lets the calls run concurrently; batch 64 hangs on 2 cores, 32 does not. The
clean setting hangs too at a large enough batch, on 2 cores: stack_blocks (the most bodies) at 128
envs in a train step and 200 in an evaluation batch, where 96 and 50 run; the paper config's 1024
envs per training step on press_buttons (ACT base; the same stacks), where 256 run. Every other
task trained at 128, and hang_ring, press_buttons and put_in_basket evaluated at 200. A pure-JAX
reproducer (no MJX): several independent ``jax.scipy.linalg.cho_factor`` calls on
``(256, 24, 24)`` batches in one jit. A public write-up of the same stack (PyAutoLabs/PyAutoHeart)
reports the parallel path off in open-source jaxlib >= 0.11.1.

Workaround: one thread in XLA:CPU's pool (``PJRT_NPROC=1``), which the pool reads when the CPU
backend starts; same results (checked: identical rollouts), fewer cores for XLA. The often-cited
``--xla_cpu_multi_thread_eigen=false`` (PyAutoFit#1530) does not help here: tried, still hangs.
"""

from __future__ import annotations

import os
import warnings

ENV = "PJRT_NPROC"
SAFE_CLEAN_BATCH = 96
"""The largest clean-setting batch seen to run on every task on 2 cores with the full pool
(stack_blocks hung at 128). Above it the pool gets one thread: slower, never hung."""


def _affected_jaxlib() -> bool:
    import jaxlib

    version = tuple(int(x) for x in jaxlib.__version__.split(".")[:3] if x.isdigit())
    return (0, 10, 0) <= version < (0, 11, 1)


def deadlock_possible(setting: str, batch: int) -> bool:
    """Whether a rollout of ``batch`` envs in ``setting`` can hit the deadlock: any randomized batch
    (64 hung), or a clean batch above ``SAFE_CLEAN_BATCH``."""
    return setting == "randomized" or batch > SAFE_CLEAN_BATCH


def avoid_cpu_lapack_deadlock(needed: bool = True) -> bool:
    """Give XLA:CPU one pool thread when ``needed`` (``deadlock_possible`` for the rollouts to run) and
    this jaxlib has the deadlock; call before the first computation. A ``PJRT_NPROC`` the user
    set is kept. Returns True when the workaround is (now) in effect.
    """
    if not needed or not _affected_jaxlib():
        return False
    if ENV in os.environ:
        return os.environ[ENV] == "1"
    try:  # private, hence guarded: without it we cannot tell "too late" apart, so just set it
        from jax._src.xla_bridge import backends_are_initialized
    except ImportError:  # pragma: no cover - depends on the jax version
        backends_are_initialized = None
    if backends_are_initialized is not None and backends_are_initialized():
        warnings.warn(f"{ENV}=1 not applied: a JAX backend already started; large or randomized-setting rollouts on "
                      f"the CPU may deadlock (bcp_jax/xla_cpu.py); set {ENV}=1 before running", RuntimeWarning,
                      stacklevel=2)
        return False
    os.environ[ENV] = "1"
    return True
