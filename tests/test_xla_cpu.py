"""bcp_jax.xla_cpu: the single-threaded-Eigen flag is applied before the first computation and
refused (with a warning) after it; run in subprocesses so this test process's backend is untouched."""
import os
import subprocess
import sys

SCRIPT = """
import os, warnings, jax, jax.numpy as jnp
from bcp_jax.xla_cpu import FLAG, use_single_threaded_eigen
assert use_single_threaded_eigen() is True and FLAG in os.environ["XLA_FLAGS"].split()
assert use_single_threaded_eigen() is True  # idempotent
float(jnp.ones(2).sum())                     # the backend starts with the flag
os.environ["XLA_FLAGS"] = ""
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    assert use_single_threaded_eigen() is False
assert any("already started" in str(w.message) for w in caught), caught
print("ok")
"""


def test_flag_applied_before_backend_and_refused_after():
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")


def test_user_choice_is_kept():
    env = {**os.environ, "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=true"}
    code = "from bcp_jax.xla_cpu import use_single_threaded_eigen as f; import os; assert f() is False; print(os.environ['XLA_FLAGS'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "--xla_cpu_multi_thread_eigen=true"
