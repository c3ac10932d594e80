"""The two examples (examples/custom_task.py, examples/custom_policy.py) run end to end on their
`--tiny` configs: real MJX, real JAX, every stage from the task to a saved head.

Compilation is most of their time (an MJX rollout compiles in about half a minute on a CPU: the
task example compiles demo collection, BC and the GRPO step, the policy example the GRPO step), so
each example runs once, in one module-scoped fixture, and the tests below check what it returned
and wrote.
"""

from __future__ import annotations

import importlib.util
import math
import os
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load_example(name: str):
    """The example's module, imported from its file (examples/ is not a package)."""
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("examples")
    argv = {
        "custom_task": ["--tiny", "--out-dir", str(root / "task_run")],
        "custom_policy": ["--tiny", "--base", "export", "--out-dir", str(root / "policy_run"),
                          "--export-dir", str(root / "policy_export")],
    }
    return {name: load_example(name).main(args) for name, args in argv.items()}


def check_training(out: dict, episode_length: int, shortest: int, longest: int) -> None:
    """Numbers of the last GRPO step: rates in [0, 1], calls and horizons the executor allows."""
    assert out["steps"] == 2
    for name in ("success_rate", "reference_success_rate", "calls", "reference_calls", "mean_horizon"):
        assert math.isfinite(out[name]), (name, out[name])
    assert 0.0 <= out["success_rate"] <= 1.0 and 0.0 <= out["reference_success_rate"] <= 1.0
    assert 1.0 <= out["calls"] <= -(-episode_length // shortest)
    # the reference executes E = 50 every chunk: one call per 50 steps until the episode ends
    assert 1.0 <= out["reference_calls"] <= -(-episode_length // longest)
    assert shortest <= out["mean_horizon"] <= longest
    assert os.path.isfile(os.path.join(out["out_dir"], "metrics.jsonl"))


def test_custom_task_trains_a_base_and_a_head(results):
    out = results["custom_task"]
    assert out["expert_success"] >= 0.75  # the new task's scripted expert solves it
    assert out["demo_pairs"] > 100
    assert math.isfinite(out["bc_loss"]) and 0.0 < out["bc_loss"] < 10.0
    check_training(out, episode_length=120, shortest=10, longest=50)


def test_custom_policy_exports_and_trains_a_head(results):
    out = results["custom_policy"]
    assert out["export_error"] < 1e-4  # the reloaded artifact computes what the function does
    assert os.path.isfile(os.path.join(out["export_dir"], "manifest.json"))
    check_training(out, episode_length=220, shortest=10, longest=50)


def test_the_saved_head_loads(results):
    from bcp_jax.checkpoint import load_head

    loaded = load_head(results["custom_policy"]["out_dir"], log=lambda text: None)
    assert loaded.step == 2
    assert loaded.config.task == "press_buttons"
