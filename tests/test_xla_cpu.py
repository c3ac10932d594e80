"""bcp_jax.xla_cpu: the XLA:CPU pool workaround for jaxlib 0.10's batched-Cholesky deadlock is
applied before the first computation, refused (with a warning) after it, keeps a user's choice,
and with it the pure-JAX deadlock pattern (concurrent batched cho_factor calls) finishes. Each
case runs in a subprocess so this test process's backend is untouched."""
import os
import subprocess
import sys

import pytest

APPLY = """
import os, warnings, jax, jax.numpy as jnp
from bcp_jax.xla_cpu import ENV, _affected_jaxlib, avoid_cpu_lapack_deadlock as avoid
assert avoid(False) is False and ENV not in os.environ       # not needed: nothing changes
assert avoid(True) is _affected_jaxlib()
if _affected_jaxlib():
    assert os.environ[ENV] == "1"
    float(jnp.ones(2).sum())                                  # the backend starts with it
    del os.environ[ENV]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert avoid(True) is False
    assert any("already started" in str(w.message) for w in caught), caught
print("ok")
"""

# Several independent batched Cholesky factorisations (lapack potrf) in one jit: on jaxlib 0.10 with a
# multi-threaded XLA:CPU pool this pattern deadlocks (bcp_jax/xla_cpu.py); with the workaround
# it must finish.
CHOLESKY = """
import numpy as np, jax, jax.numpy as jnp
from bcp_jax.xla_cpu import avoid_cpu_lapack_deadlock
avoid_cpu_lapack_deadlock(True)
rng = np.random.default_rng(0)
a = rng.standard_normal((16, 256, 24, 24)).astype(np.float32)
mats = [jnp.asarray(m @ m.transpose(0, 2, 1) + 24 * np.eye(24, dtype=np.float32)) for m in a]
f = jax.jit(lambda *ms: [jnp.tril(jax.scipy.linalg.cho_factor(m, lower=True)[0]) for m in ms])
for _ in range(3):
    out = jax.block_until_ready(f(*mats))
np.testing.assert_allclose(np.asarray(out[0][0] @ out[0][0].T), np.asarray(mats[0][0]), rtol=1e-4, atol=1e-3)
print("ok")
"""


def _run(code, **env):
    base = {k: v for k, v in os.environ.items() if k != "PJRT_NPROC"}
    return subprocess.run([sys.executable, "-c", code], env={**base, **env}, capture_output=True, text=True, timeout=300)


def test_workaround_applied_before_backend_and_refused_after():
    out = _run(APPLY)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")


def test_user_choice_is_kept():
    out = _run("from bcp_jax.xla_cpu import avoid_cpu_lapack_deadlock as f; import os; "
               "r = f(True); print(r, os.environ['PJRT_NPROC'])", PJRT_NPROC="2")
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "2"]


def test_concurrent_batched_cholesky_finishes_with_workaround():
    try:
        out = _run(CHOLESKY)
    except subprocess.TimeoutExpired:
        pytest.fail("concurrent batched Cholesky did not finish in 300 s with the workaround")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")


def test_deadlock_possible_for_randomized_and_large_clean_batches():
    from bcp_jax.xla_cpu import SAFE_CLEAN_BATCH, deadlock_possible

    assert deadlock_possible("randomized", 16)
    assert not deadlock_possible("clean", SAFE_CLEAN_BATCH)
    assert deadlock_possible("clean", 128)  # stack_blocks' CPU-scale training batch: hung on 2 cores
    assert deadlock_possible("clean", 1024)  # the paper config's training batch: hung on 2 cores


def test_demo_collection_counts_its_batch_and_every_setting(tmp_path):
    import train
    from bcp_jax.base.config import load_base_config

    def config(*overrides):
        return load_base_config("configs/base.toml", [f"demos.dir={tmp_path}", *overrides])

    clean = config("demos.settings=[\"clean\"]", "demos.batch_envs=64")
    assert not train._demos_may_deadlock(clean)
    large = config("demos.settings=[\"clean\"]", "demos.batch_envs=128")
    assert train._demos_may_deadlock(large)  # the clean setting hangs at large batches too
    both = config("demos.settings=[\"clean\", \"randomized\"]", "demos.batch_envs=16")
    assert train._demos_may_deadlock(both)


def test_demos_on_disk_need_no_workaround(tmp_path):
    """Only collection rolls out MJX: with every task's demos on record, BC keeps the whole pool."""
    import json

    import envs_mjx
    import train
    from bcp_jax.base import demos as demos_lib
    from bcp_jax.base.config import load_base_config

    cfg = load_base_config("configs/base.toml", [f"demos.dir={tmp_path}", "demos.settings=[\"randomized\"]"])
    assert train._demos_may_deadlock(cfg)  # nothing collected yet
    directory = cfg.demos.setting_dir("randomized")
    os.makedirs(directory)
    manifest = {"tasks": {t: {} for t in envs_mjx.list_tasks()[1:]}, "horizon": cfg.model.horizon,
                "setting": "randomized", "config": {"expert_reads": cfg.demos.expert_reads}}
    with open(os.path.join(directory, demos_lib.MANIFEST), "w") as f:
        json.dump(manifest, f)
    assert train._missing_demo_tasks(cfg, "randomized") == [envs_mjx.list_tasks()[0]]
    assert train._demos_may_deadlock(cfg)  # one task is still to collect
    manifest["tasks"][envs_mjx.list_tasks()[0]] = {}
    with open(os.path.join(directory, demos_lib.MANIFEST), "w") as f:
        json.dump(manifest, f)
    assert not train._demos_may_deadlock(cfg)


# `train.py` without --config picks its file by the backend (has_accelerator starts one), so the
# workaround for the CPU fallback must be decided before that: here a randomized-setting run on the
# CPU, whose rollouts can deadlock, must get it without the "already started" warning.
NO_CONFIG = """
import os, warnings
warnings.simplefilter("error", RuntimeWarning)  # a refused workaround warns
import train
from bcp_jax.xla_cpu import ENV, _affected_jaxlib
cfg = train._bcp_config(train.build_parser().parse_args(["bcp", "setting=randomized"]))
assert cfg.setting == "randomized"
assert os.environ.get(ENV) == ("1" if _affected_jaxlib() else None), os.environ.get(ENV)
assert train.has_accelerator() or cfg.grpo.instances_per_step == 2  # configs/cpu.toml on the CPU
print("ok")
"""


def test_train_without_config_applies_the_workaround_before_the_backend():
    out = _run(NO_CONFIG)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")
