"""BCP run directories: verified orbax checkpoints of the head's TrainState, a JSON manifest,
one-file archives.

    <out_dir>/bcp_manifest.json        config, candidates, task, base policy and its sha256, versions
    <out_dir>/checkpoints/<step>/      orbax: item "state" (the TrainState) and item "digest" (JSON:
                                       the sha256 of every part of "state")
    <out_dir>/metrics.jsonl            one line of metrics per training step
    <out_dir>/training.png             curves
    <out_dir>/damaged_checkpoints/     checkpoints that failed their digest, set aside for inspection
    <out_dir>/superseded_checkpoints/  checkpoints newer than the step a run resumed from (another
                                       seed of the run had no such step), kept: orbax saves only
                                       steps newer than every checkpoint in the folder
    <out_dir>/previous_runs/<UTC>/     an older run moved aside by `move_previous_run` (`--fresh`)
    PATH.tar.gz                        `write_archive`: all of the above with the latest checkpoint only

Nothing is trusted unread: every checkpoint is read back and compared with its digest right after
it is written, and again at every restore; a checkpoint that fails is set aside with one line and
the previous one is used. Archives are read completely (gzip CRC and length, every tar header)
before anything is unpacked. The digest is saved in the same orbax checkpoint as the state, so a
process killed mid-write leaves both or neither.

This module sits below the run loop: it imports only the config, the head and file helpers.
"""

from __future__ import annotations

import contextlib
import gzip
import hashlib
import json
import logging
import os
import shutil
import tarfile
import tempfile
import time
import zlib
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from bcp_jax.config import BCPConfig, from_dict, to_dict
from bcp_jax.heads import make_head
from bcp_jax.io import atomic_write_json

MANIFEST = "bcp_manifest.json"
METRICS = "metrics.jsonl"
CHECKPOINTS = "checkpoints"
DAMAGED = "damaged_checkpoints"
SUPERSEDED = "superseded_checkpoints"
PREVIOUS_RUNS = "previous_runs"
FORMAT_VERSION = 3  # 3: a digest item in every checkpoint, the whole run config in the manifest
UNVERIFIED_FORMAT_VERSION = 2  # runs with no digest (the committed result runs): load_head reads them, saying so
KEEP = 3  # checkpoints kept per run (plus, always, the newest verified one)
# The config keys a resumed run may change: how long it runs, how often it saves, and where its
# directory is (an archive unpacked elsewhere). Anything else would make a different run.
RESUMABLE_KEYS = ("optim.train_steps", "checkpoint_every", "out_dir")


class RunError(RuntimeError):
    """A run directory, checkpoint or archive that cannot be used; the message names the file."""


def _first_line(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0] if text else ''}"[:300]


# ----------------------------------------------------------------------------- the manifest


def write_manifest(out_dir: str, config: BCPConfig, base_manifest: dict | None = None,
                   run_config: BCPConfig | None = None, **extra: Any) -> dict:
    """Writes the run manifest (atomically) and returns it. `config` is this directory's own
    (one seed's); `run_config` the whole run's (default: `config`), which a resume is checked
    against."""
    manifest = {
        "format_version": FORMAT_VERSION,
        "config": to_dict(config),
        "run_config": to_dict(run_config or config),
        "task": config.task,
        "candidates": list(config.horizons.candidates),
        "prediction_horizon": config.horizons.prediction_horizon,
        "head_kind": config.head.kind,
        "base_policy": config.base_policy,
        "base_spec": (base_manifest or {}).get("spec"),
        "base_sha256": (base_manifest or {}).get("sha256"),
        "versions": {"jax": jax.__version__},
        **extra,
    }
    atomic_write_json(os.path.join(out_dir, MANIFEST), manifest)
    return manifest


def read_manifest(out_dir: str) -> dict:
    path = os.path.join(out_dir, MANIFEST)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{out_dir} is not a BCP run: {MANIFEST} is missing")
    try:
        with open(path) as f:
            manifest = json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise RunError(f"{path} is not valid JSON ({_first_line(error)})") from None
    if not isinstance(manifest, dict):
        raise RunError(f"{path} is not a BCP run manifest (a JSON object)")
    return manifest


def _flat(tree: Any, prefix: str = "") -> dict[str, Any]:
    """A nested config dict as {"section.key": value}."""
    if not isinstance(tree, dict):
        return {prefix.rstrip("."): tree}
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        flat.update(_flat(value, f"{prefix}{key}."))
    return flat


def check_same_run(manifest: dict, config: BCPConfig, out_dir: str, base_manifest: dict | None = None) -> None:
    """Refuses to resume `out_dir` with anything but the run's own config (RESUMABLE_KEYS aside)
    and base policy bytes: a resumed run mixing two configs would be recorded as one of them."""
    how = (f"to start a new run, use another out_dir or --fresh (moves the old files to "
           f"{out_dir}/{PREVIOUS_RUNS}/)")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise RunError(f"{out_dir} holds a BCP run of format_version={manifest.get('format_version')!r}, "
                       f"this bcp-jax writes {FORMAT_VERSION}; {how}")
    found = _flat(manifest.get("run_config", manifest.get("config", {})))
    wanted = _flat(to_dict(config))
    for key in sorted(set(found) | set(wanted)):
        if key in RESUMABLE_KEYS or found.get(key) == wanted.get(key):
            continue
        raise RunError(f"{out_dir} holds a run with {key}={found.get(key)!r}, but this config has "
                       f"{key}={wanted.get(key)!r}; only {', '.join(RESUMABLE_KEYS)} and --time-limit may change "
                       f"when resuming: {how}")
    recorded, now = manifest.get("base_sha256"), (base_manifest or {}).get("sha256")
    if recorded is not None and now is not None and recorded != now:
        raise RunError(f"{out_dir} was trained on a base policy with sha256 {recorded[:16]}..., but "
                       f"base_policy={config.base_policy!r} now has sha256 {now[:16]}...; {how}")


def load_run_config(out_dir: str) -> BCPConfig:
    """The config a run was trained with."""
    return from_dict(BCPConfig, read_manifest(out_dir)["config"])


def history_in(run_dir: str) -> list[str]:
    """What a run directory holds of an earlier run's work, in words (empty: nothing)."""
    found = []
    metrics = os.path.join(run_dir, METRICS)
    if os.path.isfile(metrics):
        with open(metrics, "rb") as f:
            rows = sum(1 for line in f if line.strip())
        if rows:
            found.append(f"{METRICS} ({rows} rows)")
    for name, what in ((CHECKPOINTS, "checkpoints"), (DAMAGED, "set-aside checkpoints")):
        directory = os.path.join(run_dir, name)
        entries = sorted(os.listdir(directory)) if os.path.isdir(directory) else []
        # a checkpoints/ entry that is not a step is a write a kill interrupted: nothing to carry on
        entries = [e for e in entries if not e.startswith(".") and (name != CHECKPOINTS or e.isdigit())]
        if entries:
            found.append(f"{name}/ ({len(entries)} {what}: {', '.join(entries[:4])}{', ...' if len(entries) > 4 else ''})")
    return found


def move_previous_run(out_dir: str, log=print) -> str | None:
    """Moves everything in `out_dir` (but earlier moved runs) to `<out_dir>/previous_runs/<UTC>/`,
    so that a new run starts in an empty directory and nothing of the old one is lost. Returns
    the folder, or None when there was nothing to move."""
    if not os.path.isdir(out_dir):
        return None
    names = [n for n in sorted(os.listdir(out_dir)) if n != PREVIOUS_RUNS]
    if not names:
        return None
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    target = os.path.join(out_dir, PREVIOUS_RUNS, stamp)
    suffix = 1
    while os.path.exists(target):  # two --fresh within a second
        target = os.path.join(out_dir, PREVIOUS_RUNS, f"{stamp}-{suffix}")
        suffix += 1
    os.makedirs(target)
    for name in names:
        shutil.move(os.path.join(out_dir, name), os.path.join(target, name))
    log(f"moved the previous run in {out_dir} ({', '.join(names)}) to {target}")
    return target


def check_writable(directory: str) -> None:
    """Refuses a run directory this process cannot create or write, before anything compiles."""
    try:
        os.makedirs(directory, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".write-test-"):
            pass
    except OSError as error:
        raise RunError(f"out_dir={directory!r} cannot be written ({error.strerror or _first_line(error)}): "
                       "pick a directory you can write") from None


# ----------------------------------------------------------------------------- digests


def _leaf_digest(leaf: Any) -> str:
    array = np.asarray(jax.device_get(leaf))
    return hashlib.sha256(f"{array.dtype.str}{array.shape}".encode() + np.ascontiguousarray(array).tobytes()).hexdigest()


def tree_digest(tree: Any) -> str:
    """sha256 of every array in `tree` (dtype, shape and bytes). The leaves' digests are sorted, so
    the same arrays give the same digest whether restored into the TrainState's structure or as
    orbax's plain dicts (whose leaf order differs): any changed byte still changes it."""
    leaves = sorted(_leaf_digest(leaf) for leaf in jax.tree_util.tree_leaves(tree))
    return hashlib.sha256("".join(leaves).encode()).hexdigest()


def part_digests(tree: dict) -> dict[str, str]:
    """{part: tree_digest} for each part of a checkpoint tree (params, opt_state, step, ...)."""
    return {part: tree_digest(value) for part, value in sorted(tree.items())}


def _check_digests(tree: dict, digest: Any, parts: tuple[str, ...] | None = None) -> None:
    recorded = digest.get("sha256") if isinstance(digest, dict) else None
    if not isinstance(recorded, dict):
        raise RunError("its digest is missing or unreadable")
    actual = part_digests(tree)
    for part in parts or tuple(sorted(set(recorded) | set(actual))):
        if recorded.get(part) != actual.get(part):
            raise RunError(f"{part} does not match its sha256 digest")


# ----------------------------------------------------------------------------- checkpoints


def manager(out_dir: str) -> ocp.CheckpointManager:
    """The orbax manager of `<out_dir>/checkpoints`. It deletes nothing itself: `save_state`
    prunes only after the new checkpoint has been read back, so a verified one always survives."""
    with quiet_orbax():  # it reads every step's metadata: a damaged one is reported by the restore
        return ocp.CheckpointManager(os.path.abspath(os.path.join(out_dir, CHECKPOINTS)),
                                     options=ocp.CheckpointManagerOptions(max_to_keep=None, create=True))


def _to_tree(state) -> dict:
    return {
        "params": state.params,
        "opt_state": state.opt_state,
        "step": state.step,
        "key_data": jax.random.key_data(state.key),
        "nonfinite_streak": state.nonfinite_streak,
    }


def _drop_closed_loop_errors(hook):
    """A `sys.unraisablehook` that drops "Event loop is closed" from tensorstore's threads: when a
    restore fails, orbax closes its asyncio loop while reads of the damaged files are still
    finishing, and each of them would print a traceback (hundreds of lines) at an unrelated time."""

    def filtered(unraisable):
        value = unraisable.exc_value
        if isinstance(value, RuntimeError) and str(value) == "Event loop is closed":
            return
        hook(unraisable)

    filtered.drops_closed_loop_errors = True
    return filtered


@contextlib.contextmanager
def quiet_orbax():
    """Silences what orbax, absl and asyncio log while a damaged checkpoint fails to restore (a
    truncated file gives thousands of lines of asynchronous tracebacks): the caller says in one
    line which checkpoint it skipped and why. The filter of closed-loop errors stays installed,
    since the abandoned reads end after the restore has returned."""
    import gc
    import sys

    if not getattr(sys.unraisablehook, "drops_closed_loop_errors", False):
        sys.unraisablehook = _drop_closed_loop_errors(sys.unraisablehook)
    names = ("absl", "asyncio", "orbax", "tensorstore")
    loggers = [logging.getLogger(name) for name in names]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        gc.collect()  # "Task exception was never retrieved" is logged when a failed task is collected
        for logger, level in zip(loggers, levels):
            logger.setLevel(level)


def save_tree(checkpoints: ocp.CheckpointManager, step: int, tree: dict) -> None:
    """Saves `tree` with its digest as checkpoint `step` and waits until it is on disk. A
    checkpoint of the same step already there (a redone step after a fallback) is deleted first:
    orbax would otherwise keep the old one and report no error."""
    if step in checkpoints.all_steps():
        checkpoints.delete(step)
    digest = {"step": step, "sha256": part_digests(tree)}
    checkpoints.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(tree),
                                                   digest=ocp.args.JsonSave(digest)))
    checkpoints.wait_until_finished()


def save_state(checkpoints: ocp.CheckpointManager, state, keep: int = KEEP) -> None:
    """Saves `state` under its step, reads it back against its digest, then keeps the `keep`
    newest checkpoints. Raises RunError when the checkpoint does not read back as written."""
    step = int(state.step)
    save_tree(checkpoints, step, _to_tree(state))
    try:
        _restore_step(checkpoints, step, state)
    except Exception as error:  # the disk or orbax lost the write: stop before trusting it
        raise RunError(f"checkpoint {checkpoints.directory}/{step} does not read back as written "
                       f"({_first_line(error)}); the checkpoints before it are kept") from None
    prune(checkpoints, keep, verified=step)


def prune(checkpoints: ocp.CheckpointManager, keep: int, verified: int) -> None:
    """Deletes all but the `keep` newest checkpoints, never the `verified` one."""
    for step in sorted(checkpoints.all_steps())[:-keep]:
        if step != verified:
            checkpoints.delete(step)


def _restore_step(checkpoints: ocp.CheckpointManager, step: int, like):
    abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, _to_tree(like))
    with quiet_orbax():
        restored = checkpoints.restore(step, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(abstract), digest=ocp.args.JsonRestore()))
    tree = restored["state"]
    _check_digests(tree, restored["digest"])
    state = like.replace(
        params=tree["params"],
        opt_state=tree["opt_state"],
        step=jnp.asarray(tree["step"], jnp.int32),
        key=jax.random.wrap_key_data(jnp.asarray(tree["key_data"], jnp.uint32)),
        nonfinite_streak=jnp.asarray(tree["nonfinite_streak"], jnp.int32),
    )
    floats = [x for x in jax.tree_util.tree_leaves((state.params, state.opt_state))
              if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)]
    if not all(bool(jnp.all(jnp.isfinite(x))) for x in floats):
        raise RunError("it holds non-finite parameters or optimizer state")
    if int(state.step) != step:
        raise RunError(f"it holds step {int(state.step)}")
    return state


def restore_latest(checkpoints: ocp.CheckpointManager, like, log=print, step: int | None = None):
    """The newest checkpoint that matches its digest, restored into the structure of `like`, or
    None if there is none. A damaged one is set aside (`<out_dir>/damaged_checkpoints/`) with a
    one-line note (`log`) naming its step and the error. With `step`, only checkpoints at or
    before it are tried."""
    with quiet_orbax():
        steps = sorted(checkpoints.all_steps(), reverse=True)
    if step is not None:
        steps = [s for s in steps if s <= step]
    for candidate in steps:
        try:
            return _restore_step(checkpoints, candidate, like)
        except Exception as error:  # orbax/tensorstore raise many types; the note says which
            moved = _set_aside(checkpoints, candidate)
            log(f"skipping damaged checkpoint {checkpoints.directory}/{candidate}: {_first_line(error)} "
                f"(moved to {moved})")
    if steps:
        raise RunError(f"no readable checkpoint in {checkpoints.directory} (tried steps {steps}; all set aside "
                       f"in {os.path.dirname(str(checkpoints.directory))}/{DAMAGED})")
    return None


def set_aside_newer(checkpoints: ocp.CheckpointManager, step: int, log=print) -> None:
    """Moves the checkpoints newer than `step` (the one a run resumes from) to
    `<out_dir>/superseded_checkpoints/`: orbax skips, with only a warning, every save of a step
    older than its newest checkpoint, so the resumed run would write nothing."""
    newer = sorted(s for s in checkpoints.all_steps() if s > step)
    moved = [_set_aside(checkpoints, s, SUPERSEDED) for s in newer]
    if moved:
        log(f"resuming at step {step}: moved the newer checkpoints {newer} of {checkpoints.directory} to "
            f"{os.path.dirname(moved[0])}")


def _set_aside(checkpoints: ocp.CheckpointManager, step: int, folder: str = DAMAGED) -> str:
    """Moves a checkpoint out of the manager's directory (so the step can be written again) into
    `<out_dir>/<folder>/` (damaged ones by default), kept for inspection."""
    source = os.path.join(str(checkpoints.directory), str(step))
    target_dir = os.path.join(os.path.dirname(str(checkpoints.directory)), folder)
    os.makedirs(target_dir, exist_ok=True)
    base = os.path.join(target_dir, f"{step}-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}")
    target, suffix = base, 1
    while os.path.exists(target):  # the same step set aside twice within a second
        target, suffix = f"{base}.{suffix}", suffix + 1
    shutil.move(source, target)
    with quiet_orbax():  # it rereads the metadata of the steps left, damaged ones too
        checkpoints.reload()
    return target


# ----------------------------------------------------------------------------- the trained head


class LoadedHead(NamedTuple):
    """A trained head for evaluation: `head.apply(params, tokens, actions, velocity)`."""

    head: Any
    params: Any
    config: BCPConfig
    base_spec: dict | None
    step: int
    manifest: dict


def _restore_here() -> ocp.args.StandardRestore:
    """Restore arguments that put every array on this process's first device. Without a target
    tree orbax restores onto the shardings saved in the checkpoint, and a run trained on a GPU
    then fails on a CPU ("Topology mismatch"): evaluating a GPU run on a laptop is a normal use."""
    here = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    try:
        return ocp.args.StandardRestore(fallback_sharding=here)
    except TypeError:  # an orbax without `fallback_sharding`: the saved shardings it is
        return ocp.args.StandardRestore()


def _read_params(checkpoints: ocp.CheckpointManager, step: int, verified: bool):
    """The head parameters of checkpoint `step`, in the saved structure; with `verified`, after
    checking every part against the checkpoint's digest (format 2 checkpoints have none: one
    orbax item holding the TrainState)."""
    with quiet_orbax():
        if not verified:
            return checkpoints.restore(step, args=_restore_here())["params"]
        restored = checkpoints.restore(step, args=ocp.args.Composite(state=_restore_here(),
                                                                     digest=ocp.args.JsonRestore()))
    _check_digests(restored["state"], restored["digest"])
    return restored["state"]["params"]


def load_head(run_dir: str, log=print) -> LoadedHead:
    """Restores the head parameters of a `train.py` run (its newest checkpoint that matches its
    digest) with the run's config and base-policy spec; no optimizer state is built. A damaged
    checkpoint is skipped with one line (`log`) and left where it is (evaluation changes no run)."""
    manifest = read_manifest(run_dir)
    version = manifest.get("format_version")
    if version not in (FORMAT_VERSION, UNVERIFIED_FORMAT_VERSION):
        raise RunError(f"{run_dir} is a run of format_version {version!r}; this bcp-jax reads format_version "
                       f"{FORMAT_VERSION} (and {UNVERIFIED_FORMAT_VERSION}, unverified)")
    config = from_dict(BCPConfig, manifest["config"])
    checkpoints = manager(run_dir)
    steps = sorted(checkpoints.all_steps(), reverse=True)
    if not steps:
        raise RunError(f"{run_dir}/{CHECKPOINTS} holds no checkpoint")
    for step in steps:
        try:
            params = _read_params(checkpoints, step, verified=version == FORMAT_VERSION)
            break
        except Exception as error:
            log(f"skipping damaged checkpoint {run_dir}/{CHECKPOINTS}/{step}: {_first_line(error)}")
    else:
        raise RunError(f"no readable checkpoint in {run_dir}/{CHECKPOINTS} (tried steps {steps})")
    if version != FORMAT_VERSION:
        log(f"{run_dir}: a run of format_version {version}, whose checkpoints carry no digest: "
            f"checkpoint {step} was read unverified")
    head = make_head(config.head, len(config.horizons.candidates))
    return LoadedHead(head, jax.tree_util.tree_map(jnp.asarray, params), config, manifest.get("base_spec"),
                      step, manifest)


# ----------------------------------------------------------------------------- one-file archives


def write_archive(out_dir: str, path: str, step: int) -> None:
    """Writes the run (manifest, metrics, plots and checkpoint `step`) as one tar.gz, atomically,
    and reads it back completely before it replaces the previous archive."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-" + os.path.basename(path))
    os.close(fd)
    try:
        with tarfile.open(tmp, "w:gz") as tar:
            for name in sorted(os.listdir(out_dir)):
                full = os.path.join(out_dir, name)
                if os.path.isfile(full) and not name.startswith(".tmp"):
                    tar.add(full, arcname=name)
            tar.add(os.path.join(out_dir, CHECKPOINTS, str(step)), arcname=f"{CHECKPOINTS}/{step}")
        verify_archive(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def verify_archive(path: str) -> list[str]:
    """Reads a run archive through to its end, unpacking nothing, and returns its member names.
    gzip checks its CRC and length only at the end of the stream, and tarfile stops at the last
    header without reading that far: so the whole stream is read through gzip first, then every
    tar header. Raises RunError naming the file."""
    if not os.path.isfile(path):
        raise RunError(f"{path}: run archive not found")
    try:
        with gzip.open(path, "rb") as stream:
            while stream.read(1 << 20):
                pass
        with tarfile.open(path, "r:gz") as tar:
            members = tar.getmembers()
    except (OSError, EOFError, zlib.error, tarfile.TarError) as error:
        raise RunError(f"{path}: damaged run archive ({_first_line(error)}); nothing was unpacked") from None
    names = [member.name for member in members]
    if MANIFEST not in names:
        raise RunError(f"{path}: not a BCP run archive ({MANIFEST} missing); nothing was unpacked")
    for member in members:
        if member.name.startswith(("/", "..")) or ".." in member.name.split("/") or not (member.isfile() or member.isdir()):
            raise RunError(f"{path}: unexpected member {member.name!r} in a run archive; nothing was unpacked")
    return names


def extract_archive(path: str, out_dir: str) -> None:
    """Unpacks a `write_archive` file into `out_dir` (which must hold no run yet), after
    `verify_archive` has read all of it."""
    verify_archive(path)
    if os.path.exists(os.path.join(out_dir, MANIFEST)) or history_in(out_dir):
        raise RunError(f"{out_dir} already holds a run: resume it there, or --resume-from into a new out_dir "
                       "(or add --fresh to move the old files aside)")
    # stage beside out_dir (same filesystem, so the moves below are renames); on a fresh machine
    # its parent (e.g. runs/) may not exist yet
    parent = os.path.dirname(os.path.abspath(out_dir))
    os.makedirs(parent, exist_ok=True)
    staging = tempfile.mkdtemp(dir=parent, prefix=".extract-")
    try:
        with tarfile.open(path, "r:gz") as tar:
            tar.extractall(staging, filter="data")
        os.makedirs(out_dir, exist_ok=True)
        for name in os.listdir(staging):
            shutil.move(os.path.join(staging, name), os.path.join(out_dir, name))
    except (tarfile.TarError, EOFError, zlib.error, OSError) as error:
        raise RunError(f"{path}: damaged run archive ({_first_line(error)})") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
