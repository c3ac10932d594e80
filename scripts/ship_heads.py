"""Ship the trained heads the README and RESULTS report: final parameters only, with a manifest.

For each head, the run archive (docs/results/runs/<run>/run.tar.gz: orbax checkpoint with
optimizer state, run manifest, metrics) is unpacked into a temporary directory, the run is checked
to be finished (its last checkpoint and metrics line at the configured `optim.train_steps`), and
the final parameters are written to bcp_jax/assets/heads/<base>/<task>/params.npz with a
manifest.json: training config, base policy (name, sha256, spec), trained step, seed, the commit
that last changed the archive, the archive's and params.npz's sha256, parameter shapes and count.

  python scripts/ship_heads.py                     # all shipped heads (params.npz rewritten only if it changed)
  python scripts/ship_heads.py --references        # also record reference outcomes (see below)
  python scripts/ship_heads.py flow/hang_ring --heads-dir /tmp/heads   # one head, elsewhere

`--references` evaluates the *archive's* checkpoint (not params.npz) on a few whole episodes and
records the per-instance outcomes in the manifest of the heads in REFERENCE_HEADS (or those named),
so tests/test_shipped_heads.py can show that the shipped file behaves exactly as the run did.
Reference outcomes recorded earlier are kept while params.npz stays the same.

The archives leave the tree once their heads are shipped; each head's manifest names the commit
whose tree still holds its archive (`training.commit`), where this script runs again.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import envs_mjx  # noqa: E402
from bcp_jax import checkpoint, head_assets  # noqa: E402
from bcp_jax.base.export import read_policy_manifest  # noqa: E402
from bcp_jax.config import BCPConfig, from_dict, to_dict  # noqa: E402
from bcp_jax.eval.outcomes import reference_outcomes  # noqa: E402
from bcp_jax.io import atomic_write_json, sha256_bytes, sha256_file, versions  # noqa: E402

RUNS = "docs/results/runs"
# shipped head -> the run (under RUNS) whose numbers the README and RESULTS report
HEAD_RUNS = {
    "flow/hang_ring": "main_hang_ring",
    "flow/peg_insert": "main_peg_insert",
    "flow/place_pad": "main_place_pad",
    "flow/press_buttons": "main_press_buttons",
    "flow/put_in_basket": "main_put_in_basket",
    "flow/stack_blocks": "main_stack_blocks",
    "act/hang_ring": "act_hang_ring",
    "act/press_buttons": "act_press_buttons",
    "act/put_in_basket": "act_put_in_basket",
}
# One head per base is enough to show a shipped file equals its run; each costs a rollout compile.
REFERENCE_HEADS = ("flow/hang_ring", "act/hang_ring")
# A few whole episodes (the task's own length): their successes and the horizon sampled at every
# decision tell two parameter sets apart. The rollout's compile (about a minute on a CPU) is the
# cost, not the episodes (seconds), so whole episodes cost a test no more than short ones.
REFERENCE = {"instances": 8, "episode_length": 0, "seed": 0, "setting": "clean"}
ARCHIVE_FORMAT_VERSION = 2  # the run format of the archives shipped here


class ShipError(RuntimeError):
    """A run that cannot be shipped (unfinished, modified archive, base changed since training)."""


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()


def training_commit(archive: str) -> str:
    """The commit that last changed the run's archive: the one whose tree holds the trained run."""
    if not os.path.isfile(os.path.join(ROOT, archive)):
        raise ShipError(f"{archive} is not in this checkout; run this in the tree of the commit that "
                        "the head's manifest names (training.commit)")
    if git("status", "--porcelain", "--", archive):
        raise ShipError(f"{archive} differs from the committed archive; ship only committed runs")
    commit = git("log", "-1", "--format=%H", "--", archive)
    if not commit:
        raise ShipError(f"{archive} is not in git history")
    return commit


def base_at_commit(base: str, commit: str) -> dict:
    """The base-policy manifest in the tree of `commit`: the base the run was trained and
    archived with (the run manifest names the base, not its sha256)."""
    return json.loads(git("show", f"{commit}:bcp_jax/assets/base/{base}/manifest.json"))


def last_metrics_step(run_dir: str) -> int:
    with open(os.path.join(run_dir, checkpoint.METRICS)) as f:
        lines = [line for line in f if line.strip()]
    return int(json.loads(lines[-1])["step"]) if lines else 0


def load_archived_head(run_dir: str) -> checkpoint.LoadedHead:
    """The final head of an unpacked run archive, as a `LoadedHead`. The archives hold run format
    2 (one orbax item: the TrainState), which is read here directly, so shipping does not depend on
    which run formats the current checkpoint code restores."""
    manifest = checkpoint.read_manifest(run_dir)
    if manifest.get("format_version") != ARCHIVE_FORMAT_VERSION:
        raise ShipError(f"{run_dir}: run format_version {manifest.get('format_version')!r}; "
                        f"allowed: {ARCHIVE_FORMAT_VERSION}")
    config = from_dict(BCPConfig, manifest["config"])
    checkpoints = ocp.CheckpointManager(os.path.join(run_dir, "checkpoints"))
    step = checkpoints.latest_step()
    if step is None:
        raise ShipError(f"{run_dir}/checkpoints holds no checkpoint")
    # every array onto this process's device: the runs were trained on a GPU, shipping runs on a CPU
    here = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    tree = checkpoints.restore(step, args=ocp.args.StandardRestore(fallback_sharding=here))
    params = jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)), tree["params"])
    if int(np.asarray(tree["step"])) != step:
        raise ShipError(f"{run_dir}/checkpoints/{step} holds step {int(np.asarray(tree['step']))}")
    if not all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(params)):
        raise ShipError(f"{run_dir}/checkpoints/{step} holds non-finite parameters")
    head = head_assets.make_head_for(config)
    return checkpoint.LoadedHead(head, params, config, manifest.get("base_spec"), step, manifest)


def check_finished(name: str, loaded, run_dir: str) -> None:
    wanted = loaded.config.optim.train_steps
    metrics_step = last_metrics_step(run_dir)
    if loaded.step != wanted or metrics_step != wanted:
        raise ShipError(f"{name}: the run is unfinished (checkpoint step {loaded.step}, last metrics step "
                        f"{metrics_step}, optim.train_steps {wanted})")


def head_manifest(name: str, loaded, flat: dict, params_sha: str, archive: str, commit: str,
                  base_manifest: dict, reference: dict | None) -> dict:
    """The manifest of one shipped head (no timestamps: shipping twice gives the same file)."""
    run = loaded.manifest
    manifest = {
        "format": head_assets.FORMAT,
        "name": name,
        "task": loaded.config.task,
        "config": to_dict(loaded.config),
        "base": {"name": loaded.config.base_policy, "sha256": base_manifest["sha256"], "spec": run["base_spec"]},
        "training": {
            "step": loaded.step,
            "seed": loaded.config.seed,
            "commit": commit,
            "archive": archive,
            "archive_sha256": sha256_file(os.path.join(ROOT, archive)),
            "num_envs": run.get("num_envs"),
            "run_format_version": run.get("format_version"),
            "versions": run.get("versions"),
        },
        "params": {
            "file": head_assets.PARAMS_FILE,
            "sha256": params_sha,
            "count": int(sum(v.size for v in flat.values())),
            "dtype": "float32",
            "shapes": head_assets.param_shapes(flat),
        },
    }
    if reference is not None:
        manifest["reference"] = reference
    return manifest


def compute_reference(loaded) -> dict:
    """Reference outcomes of the run's own checkpoint (`loaded` from the archive)."""
    # the length written out, so the reference does not move if a task's default ever does
    settings = {**REFERENCE, "episode_length": REFERENCE["episode_length"]
                or envs_mjx.default_config(loaded.config.task, REFERENCE["setting"]).episode_length}
    outcomes = reference_outcomes(loaded, **settings)
    return {**settings, "temperature": loaded.config.grpo.temperature, "greedy": False,
            "computed_from": "the run archive's checkpoint", "versions": versions(), "outcomes": outcomes}


def ship(name: str, heads_dir: str, with_reference: bool, log=print) -> dict:
    """Ships one head; returns its manifest."""
    archive = f"{RUNS}/{HEAD_RUNS[name]}/run.tar.gz"
    commit = training_commit(archive)
    target = os.path.join(heads_dir, *name.split("/"))
    with tempfile.TemporaryDirectory(prefix="bcp-ship-") as tmp:
        run_dir = os.path.join(tmp, "run")
        checkpoint.extract_archive(os.path.join(ROOT, archive), run_dir)
        loaded = load_archived_head(run_dir)
        check_finished(name, loaded, run_dir)
        if f"{loaded.config.base_policy}/{loaded.config.task}" != name:
            raise ShipError(f"{archive} trained {loaded.config.base_policy}/{loaded.config.task}, not {name}")
        base_manifest = base_at_commit(loaded.config.base_policy, commit)
        shipped_sha = read_policy_manifest(loaded.config.base_policy)["sha256"]
        if base_manifest["sha256"] != shipped_sha:
            raise ShipError(f"{name}: trained on base sha256 {base_manifest['sha256']} (at {commit}), "
                            f"but the shipped base is {shipped_sha}")
        flat = head_assets.flatten_params(loaded.params)
        data = head_assets.params_npz_bytes(flat)
        params_sha = sha256_bytes(data)
        params_path = os.path.join(target, head_assets.PARAMS_FILE)
        unchanged = os.path.isfile(params_path) and sha256_file(params_path) == params_sha
        if not unchanged:  # the files are large: rewrite only what changed
            os.makedirs(target, exist_ok=True)
            head_assets.write_params_npz(params_path, flat)
        reference = None
        if with_reference:
            log(f"{name}: evaluating the archive's checkpoint for reference outcomes ...")
            reference = compute_reference(loaded)
        elif unchanged:
            try:
                reference = head_assets.read_head_manifest(target).get("reference")
            except head_assets.ShippedHeadError:
                reference = None
    manifest = head_manifest(name, loaded, flat, params_sha, archive, commit, base_manifest, reference)
    atomic_write_json(os.path.join(target, head_assets.MANIFEST_FILE), manifest)
    shipped = head_assets.load_head_dir(target)  # what was written verifies, and holds the run's values
    if head_assets.flatten_params(shipped.params).keys() != flat.keys() or not all(
            np.array_equal(value, flat[key]) for key, value in head_assets.flatten_params(shipped.params).items()):
        raise ShipError(f"{params_path} does not read back as the run's parameters")
    log(f"{name}: step {loaded.step}, {manifest['params']['count']} parameters, "
        f"{os.path.getsize(params_path) / 1e6:.2f} MB{' (unchanged)' if unchanged else ''}"
        f"{', reference outcomes recorded' if with_reference else ''}")
    return manifest


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("heads", nargs="*", help=f"heads to ship (default: all): {', '.join(HEAD_RUNS)}")
    parser.add_argument("--references", action="store_true",
                        help=f"record reference outcomes from the archive's checkpoint (default heads: "
                             f"{', '.join(REFERENCE_HEADS)}; with names: those)")
    parser.add_argument("--heads-dir", default=head_assets.HEADS_DIR, help="where to write (default: the package's)")
    args = parser.parse_args(argv)
    unknown = [h for h in args.heads if h not in HEAD_RUNS]
    if unknown:
        print(f"ship_heads.py: unknown head {unknown[0]!r}; allowed: {', '.join(HEAD_RUNS)}", file=sys.stderr)
        return 2
    names = args.heads or list(HEAD_RUNS)
    reference_names = set(args.heads or REFERENCE_HEADS) if args.references else set()
    try:
        for name in names:
            ship(name, args.heads_dir, name in reference_names)
    except (ShipError, checkpoint.RunError, head_assets.ShippedHeadError) as error:
        print(f"ship_heads.py: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
