"""One XLA:CPU setting the command-line entry points apply before their first computation.

XLA:CPU's multi-threaded Eigen pool has wedged in randomized-setting policy rollouts (every XLA
thread idle on a futex, the main thread in BlockUntilReady, the result never ready; the same
symptom and cure in PyAutoLabs/PyAutoFit#1530). Single-threaded Eigen avoids it. The flag only
affects the CPU backend; XLA reads ``XLA_FLAGS`` when the first backend starts, so setting it after
``import jax`` is enough as long as nothing has been computed yet (checked with ``--xla_dump_to``).
"""

from __future__ import annotations

import os
import warnings

FLAG = "--xla_cpu_multi_thread_eigen=false"


def use_single_threaded_eigen() -> bool:
    """Append ``FLAG`` to ``XLA_FLAGS`` unless the user set the option already.

    Returns True when the flag is (now) in effect for this process, False when it came too late
    (a backend already started: then it warns) or the user chose a value themselves.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_multi_thread_eigen" in flags:
        return FLAG in flags.split()
    try:  # private, hence guarded: without it we cannot tell "too late" apart, so just set it
        from jax._src.xla_bridge import backends_are_initialized
    except ImportError:  # pragma: no cover - depends on the jax version
        backends_are_initialized = None
    if backends_are_initialized is not None and backends_are_initialized():
        warnings.warn(f"{FLAG} not applied: a JAX backend already started; set XLA_FLAGS before running",
                      RuntimeWarning, stacklevel=2)
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {FLAG}".strip()
    return True
