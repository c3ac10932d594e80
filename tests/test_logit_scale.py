"""experiments/logit_scale.py: the effective output map of a head, on parameters built here and on a
committed run archive (no simulator involved: it only reads parameters)."""
from __future__ import annotations

import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from bcp_jax.checkpoint import RunError  # noqa: E402
from experiments import logit_scale  # noqa: E402


def _params(kernel, bias, norm_scale):
    return {"params": {"logits": {"kernel": kernel, "bias": bias}, "final_norm": {"scale": norm_scale}}}


def test_output_scale_folds_the_final_norm_into_the_kernel():
    rng = np.random.default_rng(0)
    kernel, bias, norm_scale = rng.normal(size=(8, 3)), rng.normal(size=3), rng.uniform(0.5, 2.0, size=8)
    kernel_norm, bias_norm = logit_scale.output_scale(_params(kernel, bias, norm_scale))
    assert kernel_norm == pytest.approx(np.sqrt(np.sum((norm_scale[:, None] * kernel) ** 2)))
    assert bias_norm == pytest.approx(np.linalg.norm(bias))
    # what a head trained at temperature T can do to undo it: grow the map by T
    grown, _ = logit_scale.output_scale(_params(1.6 * kernel, bias, norm_scale))
    assert grown == pytest.approx(1.6 * kernel_norm)
    same, _ = logit_scale.output_scale(_params(kernel / 2, bias, 2 * norm_scale))
    assert same == pytest.approx(kernel_norm)


def test_a_folder_without_checkpoints_or_archive_is_refused(tmp_path, capsys):
    with pytest.raises(RunError, match="neither a checkpoints/ folder nor a run.tar.gz"):
        logit_scale.load_run(str(tmp_path), str(tmp_path / "scratch"))
    assert logit_scale.main([str(tmp_path)]) == 1
    assert "neither a checkpoints/ folder" in capsys.readouterr().err


def test_a_committed_archive_is_read_with_its_temperature(capsys):
    run = os.path.join(ROOT, "docs", "results", "runs", "abl_temperature_1_6")  # an archive of the tree
    assert logit_scale.main([run]) == 0
    row = capsys.readouterr().out.strip().splitlines()[-1].split("|")
    name, step, temperature, kernel_norm, _, kernel_over_t, _ = [cell.strip() for cell in row[1:-1]]
    assert (name, step, temperature) == ("abl_temperature_1_6", "300", "1.6")
    assert float(kernel_over_t) == pytest.approx(float(kernel_norm) / 1.6, abs=2e-3)


def test_a_shipped_head_is_read_with_its_temperature(capsys):
    # the default config's head at T = 1: its output map divided by T is the map itself
    assert logit_scale.main(["flow/hang_ring"]) == 0
    row = capsys.readouterr().out.strip().splitlines()[-1].split("|")
    name, step, temperature, kernel_norm, _, kernel_over_t, _ = [cell.strip() for cell in row[1:-1]]
    assert (name, step, temperature) == ("hang_ring", "300", "1")
    assert float(kernel_over_t) == pytest.approx(float(kernel_norm)) and float(kernel_norm) > 0
