"""Export a base policy with ``jax.export`` (params baked in) and load it back as the same pure fn.

Artifact = a directory with
  ``policy.jaxexport``  the serialized ``jax.export.Exported`` (StableHLO bytecode, no pickle);
  ``manifest.json``     ``{"format": "bcp_jax.base_policy/1", "spec": PolicySpec.to_dict(),
                          "platforms", "input_signature", "sha256", "stats", "train", "versions"}``.
The exported function takes plain arrays: ``(obs dict with leading symbolic batch "b", key_data
uint32[2])`` and returns the plain dict ``{"actions", "velocity", "tokens"}``; it is lowered for
``("cpu", "cuda")`` so one artifact runs on both, and its StableHLO is written for
``STABLEHLO_TARGET`` so that the oldest jax this project supports can read what a newer one
exported (see :func:`retarget_stablehlo`). :func:`load_policy` returns a
:class:`~bcp_jax.base.protocol.BasePolicy` whose ``apply(params, obs, key)`` follows the
protocol (``params`` is ``{}`` and ignored: the weights are inside the artifact) and checks the
manifest against what the caller expects first, refusing a mismatch with a message naming both.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from bcp_jax.io import atomic_write_bytes, atomic_write_json, versions
from bcp_jax.base.protocol import BasePolicy, PolicySpec, as_typed_key, check_observation, check_spec_matches

FORMAT = "bcp_jax.base_policy/1"
BLOB = "policy.jaxexport"
MANIFEST = "manifest.json"
PLATFORMS = ("cpu", "cuda")
ASSETS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "assets", "base")
# StableHLO version the artifacts are written for. jax writes the version of ~4 weeks before its
# own release (jax 0.10.2: 1.15.0, and it reads up to 1.17.0), so an artifact exported by jax
# 0.11.2 used ops jax 0.10.2 cannot read ("unregistered operation 'vhlo.custom_call_v2'") and the
# shipped bases, made on a GPU with the newer jax, failed on a CPU install. Writing 1.15.0 keeps
# every jax in pyproject's range (>= 0.10) able to load every artifact.
STABLEHLO_TARGET = "1.15.0"


def _version(v: str) -> tuple[int, ...]:
    return tuple(int(x) for x in v.split("."))


def stablehlo_versions() -> dict[str, str]:
    """``{"current", "default_target"}``: the newest StableHLO this jax reads, and what it writes."""
    from jax._src.lib.mlir.dialects import hlo  # private: the version API has no public alias

    return {"current": str(hlo.get_current_version()),
            "default_target": str(hlo.get_version_from_compatibility_requirement(
                hlo.StablehloCompatibilityRequirement.WEEK_4))}


def serialize_stablehlo(module, target: str, with_sdy: bool | None = None) -> bytes:
    """Portable-artifact bytes of ``module`` (an ``ir.Module`` or its text) for StableHLO ``target``.

    jax's private serializer, the one ``jax.export`` itself calls, with another target version;
    ``with_sdy`` defaults to the backend's choice, as in ``jax.export``.
    """
    from jax._src import xla_bridge
    from jax._src.lib import _jax

    if with_sdy is None:
        with_sdy = xla_bridge.get_backend().serialize_with_sdy
    try:
        return _jax.mlir.serialize_portable_artifact(module, target, with_sdy)
    except TypeError:  # older signature without the Shardy flag
        return _jax.mlir.serialize_portable_artifact(module, target)


def retarget_stablehlo(exp: "jax.export.Exported", target: str = STABLEHLO_TARGET) -> tuple["jax.export.Exported", str]:
    """Re-serialize ``exp``'s module for StableHLO ``target`` when this jax would write a newer one.

    Returns ``(exported, version written)``. The module is the same program (VHLO downgrades op
    versions; an op with no older form raises).
    """
    from jax._src.interpreters import mlir
    from jax._src.lib import _jax

    default_target = stablehlo_versions()["default_target"]
    if _version(default_target) <= _version(target):
        return exp, default_target
    with mlir.make_ir_context():
        module = _jax.mlir.deserialize_portable_artifact(exp.mlir_module_serialized)
        blob = serialize_stablehlo(module, target)
    return dataclasses.replace(exp, mlir_module_serialized=blob), target


def export_policy(policy_fn, params, spec: PolicySpec, directory: str, platforms=PLATFORMS,
                  extra: Mapping[str, Any] | None = None) -> dict:
    """Export ``policy_fn(params, obs, key)`` with ``params`` baked in; write blob + manifest atomically.

    Returns the manifest.
    """
    params = jax.tree.map(jnp.asarray, params)

    def exported_fn(obs, key_data):
        out = policy_fn(params, obs, jax.random.wrap_key_data(key_data))
        return {k: out[k] for k in ("actions", "velocity", "tokens")}

    obs_struct = spec.obs_struct("b")
    key_struct = jax.ShapeDtypeStruct((2,), jnp.uint32)
    exp = jax.export.export(jax.jit(exported_fn), platforms=tuple(platforms))(obs_struct, key_struct)
    exp, stablehlo = retarget_stablehlo(exp)
    blob = bytes(exp.serialize())
    atomic_write_bytes(os.path.join(directory, BLOB), blob)
    manifest = {
        "format": FORMAT,
        "spec": spec.to_dict(),
        "platforms": list(exp.platforms),
        "input_signature": {"obs": {k: {"shape": ["b", *v[0]], "dtype": v[1]} for k, v in spec.obs_shapes.items()},
                            "key_data": {"shape": [2], "dtype": "uint32"}},
        "output_signature": {k: ["b", *s] for k, s in spec.output_shapes().items()},
        "sha256": hashlib.sha256(blob).hexdigest(),
        "blob": BLOB,
        "stablehlo": stablehlo,
        "versions": versions(),
        **(dict(extra) if extra else {}),
    }
    atomic_write_json(os.path.join(directory, MANIFEST), manifest)
    return manifest


def resolve_policy_path(name_or_path: str) -> str:
    """A shipped default (``"flow"``, ``"act"``: ``bcp_jax/assets/base/<name>``) or a directory."""
    if os.path.isdir(name_or_path):
        return name_or_path
    shipped = os.path.join(ASSETS, name_or_path)
    if os.path.isdir(shipped):
        return shipped
    avail = sorted(d for d in os.listdir(ASSETS) if os.path.isdir(os.path.join(ASSETS, d))) if os.path.isdir(ASSETS) else []
    raise FileNotFoundError(f"base policy {name_or_path!r} is neither a directory nor a shipped default "
                            f"(shipped: {avail} in {ASSETS})")


def read_policy_manifest(name_or_path: str) -> dict:
    path = os.path.join(resolve_policy_path(name_or_path), MANIFEST)
    with open(path) as f:
        man = json.load(f)
    if man.get("format") != FORMAT:
        raise ValueError(f"{path}: format {man.get('format')!r}, expected {FORMAT!r}")
    return man


def load_policy(name_or_path: str, expect: Mapping[str, Any] | PolicySpec | None = None,
                check_inputs: bool = True) -> BasePolicy:
    """Load an exported base policy; return ``BasePolicy(apply, params={}, spec)``.

    ``expect``: fields the caller needs, e.g. ``{"horizon": 50, "action_dim": 5,
    "obs_shapes": envs_mjx.OBS_SPEC, "tasks": ["lift_cube"]}`` (or a full ``PolicySpec``). A
    mismatch raises ``ValueError`` naming the artifact's value and the expected one. The blob's
    sha256 is checked against the manifest. ``apply`` is jit-able (not vmappable: batch instead).
    """
    directory = resolve_policy_path(name_or_path)
    man = read_policy_manifest(directory)
    spec = PolicySpec.from_dict(man["spec"])
    if expect is not None:
        check_spec_matches(spec, expect, what=f"exported base policy {directory}")
    exp, man = read_exported(directory)
    _check_readable(exp, man, directory)
    obs_keys = tuple(spec.obs_shapes)

    @jax.custom_batching.custom_vmap
    def call(obs, key_data):
        return dict(exp.call(obs, key_data))

    @call.def_vmap
    def _batched_call(axis_size, in_batched, obs, key_data):
        # A deserialized export cannot be vmapped (e.g. over seeds): one call on the flattened
        # batch instead. A batched key: the first one draws the noise of the whole call (each
        # example still gets its own rows of that draw).
        obs_batched, key_batched = in_batched
        obs = {k: v if obs_batched[k] else jnp.broadcast_to(v, (axis_size,) + v.shape) for k, v in obs.items()}
        out = call({k: v.reshape((-1,) + v.shape[2:]) for k, v in obs.items()}, key_data[0] if key_batched else key_data)
        return {k: v.reshape((axis_size, -1) + v.shape[1:]) for k, v in out.items()}, {k: True for k in out}

    def apply(params, obs, key):
        del params
        if check_inputs:
            check_observation(obs, spec)
        key_data = jax.random.key_data(as_typed_key(key))
        return call({k: obs[k] for k in obs_keys}, key_data)

    return BasePolicy(apply, {}, spec)


def _check_readable(exp, man: dict, directory: str) -> None:
    """Refuse, at load time and with both versions named, an artifact this jax cannot read (the
    module is otherwise only deserialized at the first call, deep inside a trace)."""
    from jax._src.interpreters import mlir
    from jax._src.lib import _jax

    try:
        with mlir.make_ir_context():
            _jax.mlir.deserialize_portable_artifact(exp.mlir_module_serialized)
    except Exception as error:  # noqa: BLE001 - jaxlib raises a bare RuntimeError/ValueError
        made = man.get("versions", {}).get("jax", "?")
        raise ValueError(
            f"{directory}: this jax ({jax.__version__}, StableHLO <= {stablehlo_versions()['current']}) cannot "
            f"read the artifact (exported with jax {made}, StableHLO {man.get('stablehlo', 'unrecorded')}): "
            f"{str(error).splitlines()[-1] if str(error) else type(error).__name__}. Upgrade jax, or re-export it "
            f"for StableHLO {STABLEHLO_TARGET} with `python scripts/retarget_base.py {directory}` under the "
            f"jax that made it.") from error


def read_exported(directory: str) -> tuple["jax.export.Exported", dict]:
    """The artifact's ``Exported`` and its manifest, after checking the blob's sha256 (its module
    is not deserialized yet: see ``_check_readable``)."""
    man = read_policy_manifest(directory)
    with open(os.path.join(directory, man.get("blob", BLOB)), "rb") as f:
        blob = f.read()
    digest = hashlib.sha256(blob).hexdigest()
    if digest != man["sha256"]:
        raise ValueError(f"{directory}: blob sha256 {digest} does not match the manifest's {man['sha256']}")
    return jax.export.deserialize(bytearray(blob)), man


def replace_exported(directory: str, exp: "jax.export.Exported", stablehlo: str, **retargeted) -> dict:
    """Write ``exp`` over the artifact's blob, with its sha256, StableHLO version and how
    (``retargeted``) in the manifest; return the manifest."""
    man = read_policy_manifest(directory)
    blob = bytes(exp.serialize())
    atomic_write_bytes(os.path.join(directory, man.get("blob", BLOB)), blob)
    man = {**man, "sha256": hashlib.sha256(blob).hexdigest(), "stablehlo": stablehlo,
           "retargeted": {**retargeted, "versions": versions()}}
    atomic_write_json(os.path.join(directory, MANIFEST), man)
    return man


def retarget_artifact(directory: str, target: str = STABLEHLO_TARGET) -> dict:
    """Rewrite an exported artifact's blob for StableHLO ``target`` in place (manifest updated)."""
    exp, _ = read_exported(directory)
    exp, written = retarget_stablehlo(exp, target)
    return replace_exported(directory, exp, written, target=target)


def manifest_stats(man: dict) -> dict[str, np.ndarray]:
    return {k: np.asarray(v, np.float32) for k, v in man.get("stats", {}).items()}


def vmappable(policy: BasePolicy):
    """Per-example view of a batched base policy that can sit under ``jax.vmap``.

    Returns ``fn(obs, key) -> {"actions": (H, d_a), "velocity": (H, d_u), "tokens": (N, d_v)}`` on
    one unbatched observation. A deserialized ``jax.export`` function cannot be vmapped, so
    ``fn`` carries a ``jax.custom_batching.custom_vmap`` rule: under ``vmap`` (nested vmaps too,
    e.g. groups x envs) it makes one batched call of ``policy.apply`` on the flattened batch.
    Under ``vmap`` with per-example keys, the first key of the batch draws the noise of the whole
    batched call (each example still gets its own noise: its own rows of one draw).
    """
    shapes = {k: tuple(s) for k, (s, _) in policy.spec.obs_shapes.items()}

    @jax.custom_batching.custom_vmap
    def batched_call(obs, key_data):
        """obs with leading dims L (any number >= 1) -> outputs with the same leading dims."""
        first = next(iter(shapes))
        lead = obs[first].shape[: obs[first].ndim - len(shapes[first])]
        flat = {k: v.reshape((-1,) + shapes[k]) for k, v in obs.items()}
        out = policy.apply(policy.params, flat, jax.random.wrap_key_data(key_data))
        return {k: v.reshape(tuple(lead) + v.shape[1:]) for k, v in out.items()}

    @batched_call.def_vmap
    def _rule(axis_size, in_batched, obs, key_data):
        obs_b, key_b = in_batched
        obs = {k: (v if obs_b[k] else jnp.broadcast_to(v, (axis_size,) + v.shape)) for k, v in obs.items()}
        if key_b:
            key_data = key_data[0]
        out = batched_call(obs, key_data)
        return out, {k: True for k in out}

    def fn(obs, key):
        obs = {k: obs[k][None] for k in shapes}
        out = batched_call(obs, jax.random.key_data(as_typed_key(key)))
        return {k: v[0] for k, v in out.items()}

    return fn


def action_scale(policy: BasePolicy | str | os.PathLike) -> np.ndarray:
    """Per-dimension std of the demo actions the base was trained on, ``(d_a,)`` float32.

    The base's own normalisation statistic ``stats["action_std"]`` (``bc.dataset_stats``, floored
    at ``bc.MIN_STD``). ``policy`` is an in-memory :class:`BasePolicy` whose params hold
    ``{"stats": ...}`` (a trained ``policy_params``), or the name or directory of an exported
    artifact (``"flow"``, ``"act"``, a path), read from its manifest's ``"stats"``. A policy
    returned by ``load_policy`` has ``params == {}``: pass its name or directory instead.
    Raises ``ValueError`` naming the source when the statistic is absent or malformed.
    """
    if isinstance(policy, BasePolicy):
        stats = policy.params.get("stats") if isinstance(policy.params, Mapping) else None
        if stats is None:
            raise ValueError(
                f"base policy (kind {policy.spec.kind!r}) carries no params['stats'] (an exported artifact "
                "loaded with load_policy has params == {}); pass the artifact's name or directory, e.g. "
                "action_scale('flow'), to read the stats from its manifest")
        where, action_dim = "policy.params['stats']", policy.spec.action_dim
    else:
        where = os.path.join(resolve_policy_path(os.fspath(policy)), "manifest.json")
        manifest = read_policy_manifest(os.fspath(policy))
        stats, action_dim = manifest.get("stats", {}), int(manifest["spec"]["action_dim"])
    if "action_std" not in stats:
        raise ValueError(f"{where} has no 'action_std' (has {sorted(stats)}); the base's action statistics "
                         "are needed to normalise actions (export the base with its training stats)")
    scale = np.asarray(stats["action_std"], np.float32)
    if scale.shape != (action_dim,) or not np.all(np.isfinite(scale) & (scale > 0)):
        raise ValueError(f"{where}: action_std {scale.tolist()} must be {action_dim} positive finite numbers")
    return scale
