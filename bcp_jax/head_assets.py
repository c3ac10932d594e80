"""Trained BCP heads shipped with the package: final parameters only, each with a manifest.

    bcp_jax/assets/heads/<base>/<task>/params.npz     the head's parameters, float32
    bcp_jax/assets/heads/<base>/<task>/manifest.json  what trained it and what loading checks

    from bcp_jax.head_assets import list_shipped_heads, load_shipped_head
    list_shipped_heads()                      # ["act/hang_ring", ..., "flow/stack_blocks"]
    loaded = load_shipped_head("flow/hang_ring")
    logits = loaded.head.apply(loaded.params, tokens, actions, velocity)
    # tokens (B, N, d_v), actions (B, H, d_a), velocity (B, H, d_u) -> (B, M-1) continue logits

The manifest (JSON) holds:

    format     "bcp_jax.head/1"
    name, task "flow/hang_ring", "hang_ring"
    config     the training BCPConfig (as `bcp_jax.config.to_dict` writes it)
    base       {"name", "sha256", "spec"}: the base policy the head was trained on
    training   {"step", "seed", "commit", "archive", "archive_sha256", ...}: the run it came from;
               `commit` is the commit whose tree holds the run archive (`archive`, with optimizer state)
    params     {"file", "sha256", "count", "dtype", "shapes": {"params/cls": [1, 1, 256], ...}}
    reference  optional: per-instance outcomes of the run's own checkpoint (scripts/ship_heads.py)

A shipped head loads as the same `LoadedHead` that `checkpoint.load_head(run_dir)` restores from a
training run, so evaluation takes either. `params.npz` is an `np.load`-able archive (a ZIP of
`.npy` files, no pickle) whose keys are the parameter tree's paths joined by "/", e.g.
"params/layer_0/Dense_0/kernel". It is written byte-stable (sorted keys, fixed timestamps), so
shipping the same run twice gives the same file and the same sha256.

Loading verifies, and refuses with one line naming the file, what is wrong and what is allowed:
the manifest's format, the sha256 of params.npz, that the base policy it was trained on is the
shipped base of that name (by sha256), and that every parameter has the shape the manifest records
and the head its config describes needs.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from bcp_jax.base.export import read_policy_manifest
from bcp_jax.checkpoint import LoadedHead
from bcp_jax.config import BCPConfig, ConfigError, from_dict
from bcp_jax.heads import make_head
from bcp_jax.io import atomic_write_bytes, sha256_file

FORMAT = "bcp_jax.head/1"
PARAMS_FILE = "params.npz"
MANIFEST_FILE = "manifest.json"
HEADS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "assets", "heads")
# what loading reads from a manifest, by section
REQUIRED_KEYS = {"base": ("name", "sha256", "spec"), "training": ("step",), "params": ("sha256", "shapes")}
# ZIP entries carry a modification time; a fixed one keeps params.npz byte-stable (1980 is the
# earliest a ZIP can record).
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


class ShippedHeadError(ConfigError):
    """A shipped head that cannot be used: unknown name, damaged file or mismatched manifest.
    The message is one line naming the file."""


# ----------------------------------------------------------------------------- parameter files


def _tree_key(path) -> str:
    """A parameter's tree path as a params.npz key: dict keys joined by "/"."""
    names = []
    for entry in path:
        if not isinstance(entry, jax.tree_util.DictKey):
            raise TypeError(f"parameter tree holds a non-dict node at {jax.tree_util.keystr(path)}")
        names.append(str(entry.key))
    return "/".join(names)


def flatten_params(params: Mapping) -> dict[str, np.ndarray]:
    """A nested parameter dict -> {"a/b/c": array}, keys sorted (the order params.npz stores)."""
    flat = {_tree_key(path): np.asarray(leaf) for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]}
    return dict(sorted(flat.items()))


def unflatten_params(flat: Mapping[str, np.ndarray]) -> dict:
    """{"a/b/c": array} -> the nested dict `flatten_params` came from (arrays as jax arrays)."""
    tree: dict = {}
    for key in sorted(flat):
        *parents, leaf = key.split("/")
        node = tree
        for name in parents:
            node = node.setdefault(name, {})
        node[leaf] = jnp.asarray(flat[key])
    return tree


def params_npz_bytes(flat: Mapping[str, np.ndarray]) -> bytes:
    """The bytes of a byte-stable params.npz: `np.savez`'s layout (an uncompressed ZIP of `.npy`
    files) with sorted keys and fixed timestamps (np.savez stamps each entry with the time of day)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_STORED) as archive:
        for key in sorted(flat):
            entry = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_TIME)
            entry.create_system = 3  # unix, whatever machine ships it
            entry.external_attr = 0o644 << 16
            array = io.BytesIO()
            np.lib.format.write_array(array, np.ascontiguousarray(flat[key]), allow_pickle=False)
            archive.writestr(entry, array.getvalue())
    return buffer.getvalue()


def write_params_npz(path: str, flat: Mapping[str, np.ndarray]) -> None:
    """Writes `params_npz_bytes(flat)` to `path` atomically."""
    atomic_write_bytes(path, params_npz_bytes(flat))


def read_params_npz(path: str) -> dict[str, np.ndarray]:
    """{"a/b/c": array} of a params.npz (no pickle); a file that is no npz is a ShippedHeadError."""
    try:
        with np.load(path, allow_pickle=False) as archive:
            return {key: archive[key] for key in sorted(archive.files)}
    except (OSError, ValueError, zipfile.BadZipFile) as error:
        raise ShippedHeadError(f"{path}: not a readable params.npz ({type(error).__name__}: "
                               f"{str(error).splitlines()[0] if str(error) else ''})") from None


def param_shapes(flat: Mapping[str, np.ndarray]) -> dict[str, list[int]]:
    """{"a/b/c": shape as a list}: what a manifest records."""
    return {key: list(np.shape(value)) for key, value in sorted(flat.items())}


# ----------------------------------------------------------------------------- the head a config needs


def make_head_for(config: BCPConfig):
    """The (untrained) head module a training config describes."""
    return make_head(config.head, len(config.horizons.candidates))


def expected_param_shapes(config: BCPConfig, base_spec: Mapping) -> dict[str, list[int]]:
    """{"a/b/c": shape} of the head `config` describes on a base with `base_spec` (num_tokens,
    token_dim, horizon, action_dim, velocity_dim), found by tracing `init` (no arrays made)."""
    head = make_head_for(config)
    tokens = jax.ShapeDtypeStruct((1, base_spec["num_tokens"], base_spec["token_dim"]), jnp.float32)
    actions = jax.ShapeDtypeStruct((1, base_spec["horizon"], base_spec["action_dim"]), jnp.float32)
    velocity = jax.ShapeDtypeStruct((1, base_spec["horizon"], base_spec["velocity_dim"]), jnp.float32)
    abstract = jax.eval_shape(head.init, jax.random.key(0), tokens, actions, velocity)
    leaves = jax.tree_util.tree_flatten_with_path(abstract)[0]
    return dict(sorted((_tree_key(path), list(leaf.shape)) for path, leaf in leaves))


# ----------------------------------------------------------------------------- shipped heads


def list_shipped_heads(heads_dir: str = HEADS_DIR) -> list[str]:
    """Names of the shipped heads, "<base>/<task>" (e.g. "flow/hang_ring"), sorted."""
    if not os.path.isdir(heads_dir):
        return []
    return sorted(f"{base}/{task}" for base in os.listdir(heads_dir)
                  if os.path.isdir(os.path.join(heads_dir, base))
                  for task in os.listdir(os.path.join(heads_dir, base))
                  if os.path.isfile(os.path.join(heads_dir, base, task, MANIFEST_FILE)))


def shipped_head_dir(name: str, heads_dir: str = HEADS_DIR) -> str:
    """The directory of shipped head `name` ("<base>/<task>"); an unknown name lists the shipped ones."""
    available = list_shipped_heads(heads_dir)
    if name not in available:
        raise ShippedHeadError(f"unknown shipped head {name!r}; allowed: {', '.join(available) or 'none shipped'}")
    return os.path.join(heads_dir, *name.split("/"))


def read_head_manifest(directory: str) -> dict:
    """The manifest.json of a head directory (format checked)."""
    path = os.path.join(directory, MANIFEST_FILE)
    try:
        with open(path) as f:
            manifest = json.load(f)
    except FileNotFoundError:
        raise ShippedHeadError(f"{path}: missing; a head directory holds {MANIFEST_FILE} and {PARAMS_FILE}") from None
    except json.JSONDecodeError as error:
        raise ShippedHeadError(f"{path}: not JSON ({error.msg} at line {error.lineno})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        found = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise ShippedHeadError(f"{path}: format {found!r}; allowed: {FORMAT!r}")
    for section, keys in REQUIRED_KEYS.items():
        missing = [key for key in keys if not isinstance(manifest.get(section), dict) or key not in manifest[section]]
        if missing:
            raise ShippedHeadError(f"{path}: {section}.{missing[0]} is missing; a head manifest has "
                                   + "; ".join(f"{s}: {', '.join(k)}" for s, k in REQUIRED_KEYS.items()))
    if not isinstance(manifest.get("config"), dict):
        raise ShippedHeadError(f"{path}: config is missing (the training BCPConfig)")
    return manifest


def _check_base(manifest: dict, manifest_path: str) -> None:
    """The base the head was trained on must be the shipped base of that name, byte for byte: a
    head is only meaningful on the features of the exact base policy it learned from."""
    base = manifest.get("base", {})
    name, trained_sha = base.get("name"), base.get("sha256")
    try:
        shipped = read_policy_manifest(name)
    except (FileNotFoundError, TypeError) as error:
        raise ShippedHeadError(f"{manifest_path}: base {name!r} is not a shipped base policy "
                               f"({str(error).splitlines()[0]})") from None
    if shipped.get("sha256") != trained_sha:
        raise ShippedHeadError(f"{manifest_path}: the head was trained on base {name!r} with sha256 {trained_sha}, "
                               f"but the shipped {name!r} base has sha256 {shipped.get('sha256')}; "
                               "allowed: a head trained on the shipped base")
    if base.get("spec") != shipped.get("spec"):
        raise ShippedHeadError(f"{manifest_path}: base.spec differs from the shipped {name!r} base's spec; "
                               "allowed: the spec of the base the head was trained on")


def _check_params(flat: Mapping[str, np.ndarray], manifest: dict, config: BCPConfig, params_path: str) -> None:
    """Every parameter is float32 and finite, with the shape the manifest records and the head its
    config describes needs (the first mismatch is named)."""
    recorded = manifest["params"]["shapes"]
    needed = expected_param_shapes(config, manifest["base"]["spec"])
    if recorded != needed:
        raise ShippedHeadError(f"{params_path}: the manifest's parameter shapes do not match its head config "
                               f"({_first_difference(recorded, needed)})")
    found = param_shapes(flat)
    if found != needed:
        raise ShippedHeadError(f"{params_path}: parameters do not fit the head of its manifest "
                               f"({_first_difference(found, needed)})")
    for key, value in flat.items():
        if value.dtype != np.float32:
            raise ShippedHeadError(f"{params_path}: {key} has dtype {value.dtype}; allowed: float32")
        if not np.all(np.isfinite(value)):
            raise ShippedHeadError(f"{params_path}: {key} holds non-finite values")


def _first_difference(found: Mapping[str, list], needed: Mapping[str, list]) -> str:
    missing = sorted(set(needed) - set(found))
    if missing:
        return f"{missing[0]} is missing" + (f" and {len(missing) - 1} more" if len(missing) > 1 else "")
    extra = sorted(set(found) - set(needed))
    if extra:
        return f"{extra[0]} is not a parameter of this head" + (f" ({len(extra) - 1} more)" if len(extra) > 1 else "")
    key = next(k for k in sorted(needed) if found[k] != needed[k])
    return f"{key} has shape {tuple(found[key])}, the head needs {tuple(needed[key])}"


def load_head_dir(directory: str) -> LoadedHead:
    """A head directory (manifest.json + params.npz) verified and loaded as a `LoadedHead`:
    `head` (ContinuationHead), `params` ({"params": {...}} of jax float32 arrays), `config`
    (the training BCPConfig), `base_spec` (dict), `step` (the trained step), `manifest` (the head's).
    Raises ShippedHeadError (one line) on any mismatch."""
    manifest = read_head_manifest(directory)
    manifest_path = os.path.join(directory, MANIFEST_FILE)
    params_path = os.path.join(directory, PARAMS_FILE)
    if not os.path.isfile(params_path):
        raise ShippedHeadError(f"{params_path}: missing; the manifest {manifest_path} describes it")
    recorded_sha = manifest["params"]["sha256"]
    found_sha = sha256_file(params_path)
    if found_sha != recorded_sha:
        raise ShippedHeadError(f"{params_path}: sha256 {found_sha} does not match the manifest's {recorded_sha} "
                               "(damaged or replaced); allowed: the file the manifest was written for")
    _check_base(manifest, manifest_path)
    try:
        config = from_dict(BCPConfig, manifest["config"])
    except (ConfigError, TypeError, KeyError) as error:
        raise ShippedHeadError(f"{manifest_path}: config is not a BCPConfig ({str(error).splitlines()[0]})") from None
    flat = read_params_npz(params_path)
    _check_params(flat, manifest, config, params_path)
    return LoadedHead(make_head_for(config), unflatten_params(flat), config, manifest["base"]["spec"],
                      int(manifest["training"]["step"]), manifest)


def load_shipped_head(name: str, heads_dir: str = HEADS_DIR) -> LoadedHead:
    """Shipped head `name` ("<base>/<task>", see `list_shipped_heads`) verified and loaded: the same
    `LoadedHead` as `checkpoint.load_head(run_dir)` of the run it came from. `params` is
    {"params": {...}}; `head.apply(params, tokens (B, N, d_v), actions (B, H, d_a), velocity
    (B, H, d_u))` gives `(B, M-1)` continue logits. Raises ShippedHeadError (one line)."""
    return load_head_dir(shipped_head_dir(name, heads_dir))
