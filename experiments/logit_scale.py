"""How large a trained head's output map is, against its sampling temperature.

The horizon distribution is formed from logits / T (`bcp_jax.distribution.horizon_log_probs`), and
the logits are a linear map of the encoder's normalised CLS token (`final_norm`, then the `logits`
layer: `bcp_jax/heads.py`). A head trained at temperature T can therefore undo T by growing that
map by a factor T, and the distribution it samples from sees only the map divided by T. For each
run this prints the Frobenius norm of the effective output map, diag(final_norm.scale) @
logits.kernel, of the logits bias, the run's temperature, and both norms divided by it.

Each argument is a shipped head (`flow/hang_ring`), a train.py out_dir with its checkpoints, or
a folder holding a committed `run.tar.gz` (docs/results/runs/NAME), unpacked to a temporary
folder first:

    python experiments/logit_scale.py flow/hang_ring docs/results/runs/abl_temperature_1_6
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from bcp_jax import checkpoint, head_assets  # noqa: E402


def output_scale(params) -> tuple[float, float]:
    """(||diag(final_norm.scale) @ logits.kernel||_F, ||logits.bias||) of a head's variables
    (`checkpoint.load_head(...).params`: {"params": {...}})."""
    tree = params["params"]
    kernel = np.asarray(tree["logits"]["kernel"])  # (width, num_logits)
    bias = np.asarray(tree["logits"]["bias"])  # (num_logits,)
    norm_scale = np.asarray(tree["final_norm"]["scale"])  # (width,)
    return float(np.linalg.norm(norm_scale[:, None] * kernel)), float(np.linalg.norm(bias))


def load_run(path: str, scratch: str):
    """The head of `path`: a shipped head's name (`flow/hang_ring`), a run folder with
    checkpoints/, else one with a run.tar.gz to unpack."""
    if path in head_assets.list_shipped_heads():
        return head_assets.load_shipped_head(path)
    if os.path.isdir(os.path.join(path, "checkpoints")):
        return checkpoint.load_head(path, log=lambda text: print(text, file=sys.stderr))
    archive = os.path.join(path, "run.tar.gz")
    if not os.path.isfile(archive):
        raise checkpoint.RunError(f"{path}: neither a checkpoints/ folder nor a run.tar.gz (train.py out_dir or docs/results/runs/NAME)")
    out_dir = os.path.join(scratch, os.path.basename(os.path.normpath(path)))
    checkpoint.extract_archive(archive, out_dir)
    return checkpoint.load_head(out_dir, log=lambda text: print(text, file=sys.stderr))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="shipped heads (flow/hang_ring), train.py out_dirs or docs/results/runs/NAME folders")
    args = parser.parse_args(argv)
    print("| run | step | temperature T | output map norm | bias norm | output map norm / T | bias norm / T |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as scratch:
        for path in args.runs:
            try:
                head = load_run(path, scratch)
            except checkpoint.RunError as error:
                print(f"error: {error}", file=sys.stderr)
                return 1
            temperature = head.config.grpo.temperature
            kernel_norm, bias_norm = output_scale(head.params)
            print(f"| {os.path.basename(os.path.normpath(path))} | {head.step} | {temperature:g} | {kernel_norm:.3f} | "
                  f"{bias_norm:.3f} | {kernel_norm / temperature:.3f} | {bias_norm / temperature:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
