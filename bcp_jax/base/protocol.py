"""The one protocol every base policy follows (see docs/BASE_POLICY.md).

A base policy is a pure function

    policy_fn(params, obs, key) -> {"actions":  (B, H, d_a) float32,
                                    "velocity": (B, H, d_u) float32,
                                    "tokens":   (B, N, d_v) float32}

over a batched observation dict (leading batch dim ``B``, layout in docs/INTERFACES.md).
``actions`` are absolute targets in environment units, ``velocity`` is the final-step flow
velocity (or a documented stand-in for policies without a flow), ``tokens`` are the context
tokens the policy attended to. The BCP head reads exactly these three arrays, so any chunked
policy that returns them with fixed shapes plugs in; :class:`PolicySpec` names those shapes and
travels with every artifact as JSON.
"""
from __future__ import annotations

import dataclasses
import json
import os
from typing import Any, Callable, Mapping, NamedTuple, Protocol

import chex
import jax
import jax.numpy as jnp
import numpy as np

Params = Any
Observation = Mapping[str, jax.Array]
PolicyOutput = dict[str, jax.Array]

OUTPUT_KEYS = ("actions", "velocity", "tokens")
OBS_KEYS = ("proprio", "objects", "object_type", "object_mask", "task_id")


class BasePolicyFn(Protocol):
    """``(params, obs, key) -> {"actions": (B,H,d_a), "velocity": (B,H,d_u), "tokens": (B,N,d_v)}``."""

    def __call__(self, params: Params, obs: Observation, key: jax.Array) -> PolicyOutput: ...


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """Fixed shapes of a base policy's inputs and outputs (all unbatched).

    Attributes:
      horizon: ``H``, actions per chunk.
      action_dim: ``d_a``.
      velocity_dim: ``d_u``.
      num_tokens: ``N``, context tokens.
      token_dim: ``d_v``.
      obs_shapes: observation key -> (shape, dtype name), unbatched.
      tasks: task names the policy was trained on (``task_id`` = index in ``envs_mjx.list_tasks()``).
      kind: "flow", "act" or a user's name.
      settings: the env settings its training demos came from (e.g. ``("clean", "randomized")``;
        empty = not recorded). Informational: loading never requires it.
    """

    horizon: int
    action_dim: int
    velocity_dim: int
    num_tokens: int
    token_dim: int
    obs_shapes: Mapping[str, tuple[tuple[int, ...], str]]
    tasks: tuple[str, ...] = ()
    kind: str = "custom"
    settings: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "horizon": int(self.horizon),
            "action_dim": int(self.action_dim),
            "velocity_dim": int(self.velocity_dim),
            "num_tokens": int(self.num_tokens),
            "token_dim": int(self.token_dim),
            "obs_shapes": {k: {"shape": list(s), "dtype": d} for k, (s, d) in sorted(self.obs_shapes.items())},
            "tasks": list(self.tasks),
            "settings": list(self.settings),
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> "PolicySpec":
        try:
            return cls(
                kind=str(d.get("kind", "custom")),
                horizon=int(d["horizon"]),
                action_dim=int(d["action_dim"]),
                velocity_dim=int(d["velocity_dim"]),
                num_tokens=int(d["num_tokens"]),
                token_dim=int(d["token_dim"]),
                obs_shapes={k: (tuple(int(x) for x in v["shape"]), str(v["dtype"]))
                            for k, v in d["obs_shapes"].items()},
                tasks=tuple(d.get("tasks", ())),
                settings=tuple(d.get("settings", ())),
            )
        except KeyError as e:
            raise ValueError(f"policy spec is missing the field {e.args[0]!r}; got fields {sorted(d)}") from None

    def obs_struct(self, batch: int | str | None = None) -> dict[str, jax.ShapeDtypeStruct]:
        """Observation ``ShapeDtypeStruct``s, with a leading batch dim if ``batch`` is given."""
        lead: tuple = ()
        if isinstance(batch, str):
            lead = jax.export.symbolic_shape(batch)
        elif batch is not None:
            lead = (batch,)
        return {k: jax.ShapeDtypeStruct(lead + tuple(s), jnp.dtype(d)) for k, (s, d) in self.obs_shapes.items()}

    def output_shapes(self) -> dict[str, tuple[int, ...]]:
        return {"actions": (self.horizon, self.action_dim),
                "velocity": (self.horizon, self.velocity_dim),
                "tokens": (self.num_tokens, self.token_dim)}


# Base-policy kinds whose chunk does not depend on the key (ACT regresses one chunk; see
# act_policy.py). Every other kind, "flow" and a user's "custom" included, is taken to sample: the
# protocol hands each call a key for that.
DETERMINISTIC_KINDS = ("act",)


def is_stochastic(spec: PolicySpec) -> bool:
    """Whether the base draws a different chunk for a different key (False for kinds in DETERMINISTIC_KINDS).

    Strategies that compare samples (registry entries with ``needs_stochastic_base``,
    ``bcp_jax/eval/registry.py``) are not
    applicable to a base for which this is False.
    """
    return spec.kind not in DETERMINISTIC_KINDS


def obs_shapes_from_spec(obs_spec: Mapping[str, Any]) -> dict[str, tuple[tuple[int, ...], str]]:
    """``{key: ShapeDtypeStruct | array}`` (unbatched) -> ``{key: (shape, dtype name)}``."""
    return {k: (tuple(int(x) for x in v.shape), jnp.dtype(v.dtype).name) for k, v in obs_spec.items()}


def check_spec_matches(found: PolicySpec, expected: Mapping[str, Any] | PolicySpec, what: str = "policy") -> None:
    """Raise ``ValueError`` naming both values for every field of ``expected`` that ``found`` disagrees on.

    ``expected`` may be a full :class:`PolicySpec` or a partial dict (e.g. ``{"horizon": 50}``;
    ``obs_shapes`` may be given as ``{key: ShapeDtypeStruct}``; ``tasks`` must be a subset).
    """
    exp = expected.to_dict() if isinstance(expected, PolicySpec) else dict(expected)
    got = found.to_dict()
    problems = []
    for field, want in exp.items():
        if field == "settings" and not want:
            continue  # informational: an expectation without settings accepts any
        if field not in got:
            problems.append(f"unknown field {field!r}")
            continue
        have = got[field]
        if field == "obs_shapes":
            want = {k: ({"shape": list(v.shape), "dtype": jnp.dtype(v.dtype).name}
                        if hasattr(v, "shape") else {"shape": list(v["shape"]), "dtype": str(v["dtype"])})
                    for k, v in want.items()}
            for k in sorted(want):
                if want.get(k) != have.get(k):
                    problems.append(f"obs_shapes[{k!r}]: {what} has {have.get(k)}, expected {want.get(k)}")
        elif field == "tasks":
            missing = [t for t in want if t not in have]
            if missing:
                problems.append(f"tasks: {what} was trained on {have}, expected it to cover {list(want)} "
                                f"(missing {missing})")
        elif have != want:
            problems.append(f"{field}: {what} has {have!r}, expected {want!r}")
    if problems:
        raise ValueError(f"{what} does not match what the caller expects:\n  " + "\n  ".join(problems))


def check_observation(obs: Observation, spec: PolicySpec) -> int:
    """Check a batched observation against ``spec``; return the batch size."""
    missing = [k for k in spec.obs_shapes if k not in obs]
    if missing:
        raise ValueError(f"observation is missing keys {missing}; has {sorted(obs)}, expected {sorted(spec.obs_shapes)}")
    batch = None
    for k, (shape, dtype) in spec.obs_shapes.items():
        x = obs[k]
        if tuple(x.shape[1:]) != tuple(shape) or len(x.shape) != len(shape) + 1:
            raise ValueError(f"observation[{k!r}] has shape {tuple(x.shape)}, expected (B, *{tuple(shape)})")
        if jnp.dtype(x.dtype) != jnp.dtype(dtype):
            raise ValueError(f"observation[{k!r}] has dtype {jnp.dtype(x.dtype).name}, expected {dtype}")
        b = x.shape[0]
        if batch is None:
            batch = b
        elif not isinstance(b, int) or not isinstance(batch, int):
            pass
        elif b != batch:
            raise ValueError(f"observation[{k!r}] has batch {b}, other keys have batch {batch}")
    return batch


def check_policy_output(out: Mapping[str, jax.Array], spec: PolicySpec, batch: int | None = None) -> None:
    """chex-check one policy output dict against ``spec`` (works on arrays and ShapeDtypeStructs)."""
    if set(out) != set(OUTPUT_KEYS):
        raise ValueError(f"base policy returned keys {sorted(out)}, expected exactly {list(OUTPUT_KEYS)}")
    for k, shape in spec.output_shapes().items():
        x = out[k]
        chex.assert_rank(x, 3)
        if tuple(x.shape[1:]) != shape or (batch is not None and x.shape[0] != batch):
            raise ValueError(f"base policy output {k!r} has shape {tuple(x.shape)}, expected "
                             f"({batch if batch is not None else 'B'}, *{shape})")
        if jnp.dtype(x.dtype) != jnp.float32:
            raise ValueError(f"base policy output {k!r} has dtype {jnp.dtype(x.dtype).name}, expected float32")


class BasePolicy(NamedTuple):
    """A base policy bundle: the pure function, its params and its spec.

    ``apply(params, obs, key)`` follows :class:`BasePolicyFn`. For an exported artifact
    ``params`` is ``{}`` (the weights are baked into the artifact).
    """

    apply: BasePolicyFn
    params: Params
    spec: PolicySpec

    def __call__(self, obs: Observation, key: jax.Array) -> PolicyOutput:
        return self.apply(self.params, obs, key)


def validate_policy(policy_fn: Callable, params: Params, spec: PolicySpec, batch: int = 2) -> None:
    """Trace ``policy_fn`` abstractly (``jax.eval_shape``, nothing runs) and check its outputs.

    Use this when plugging in your own chunked policy: it raises ``ValueError`` naming the
    offending key and both shapes.
    """
    obs = spec.obs_struct(batch)
    key = jax.ShapeDtypeStruct((), jax.random.key(0).dtype)
    out = jax.eval_shape(policy_fn, params, obs, key)
    check_policy_output(out, spec, batch)


def spec_json(spec: PolicySpec) -> str:
    return json.dumps(spec.to_dict(), indent=2, sort_keys=True)


def as_typed_key(key: jax.Array) -> jax.Array:
    """Accept a typed key (``jax.random.key``) or raw ``uint32[2]`` key data; return a typed key."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return key
    key = jnp.asarray(key)
    if key.shape != (2,) or key.dtype != jnp.uint32:
        raise ValueError(f"PRNG key must be a typed key or uint32[2] key data; got {key.dtype}{tuple(key.shape)}")
    return jax.random.wrap_key_data(key)


def numpy_obs(obs: Mapping[str, Any]) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in obs.items()}
