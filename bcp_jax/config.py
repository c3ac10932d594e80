"""Typed, validated configs: frozen dataclasses with the paper's simulation values as defaults
(Table "Simulation hyperparameters", ACT / RoboTwin column), loaded from a TOML file plus
`section.key=value` overrides.

Loading never guesses: an unknown key, a value of the wrong type or a value out of range fails
before anything compiles, with a message that names the key, the value and what is allowed.
The loader (`from_dict`, `apply_overrides`, `load_config`) is generic over any config dataclass,
so other parts (base-policy training) reuse it.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from bcp_jax.distribution import HEAD_KINDS
from bcp_jax.horizons import validate_horizons

T = TypeVar("T")


class ConfigError(ValueError):
    """A config key or value that is not allowed."""


# ----------------------------------------------------------------------------- the BCP configs


@dataclasses.dataclass(frozen=True)
class HeadConfig:
    """The continuation head (paper Sec. 3.2)."""

    kind: str = "bernoulli"
    """"bernoulli" (BCP) or "softmax" (ablation)."""
    num_layers: int = 2
    """Paper: 2 (ablation: 1 / 4 / 6)."""
    num_heads: int = 8
    """Paper: 8."""
    width: int = 256
    """Not given by the paper."""
    mlp_ratio: int = 4
    init_std: float = 0.02
    """"normal" init."""

    def validate(self, prefix: str = "head") -> None:
        check_choice(f"{prefix}.kind", self.kind, HEAD_KINDS)
        check_finite_range(f"{prefix}.num_layers", self.num_layers, low=1)
        check_finite_range(f"{prefix}.num_heads", self.num_heads, low=1)
        check_finite_range(f"{prefix}.width", self.width, low=1)
        if self.width % self.num_heads:
            raise ConfigError(
                f"{prefix}.width={self.width} must be divisible by {prefix}.num_heads={self.num_heads}"
            )
        check_finite_range(f"{prefix}.mlp_ratio", self.mlp_ratio, low=1)
        check_finite_range(f"{prefix}.init_std", self.init_std, low=0.0, low_open=True)


@dataclasses.dataclass(frozen=True)
class HorizonConfig:
    """Prediction horizon H and the candidate execution horizons (paper: H=50, {15, 20, ..., 50})."""

    prediction_horizon: int = 50
    candidates: tuple[int, ...] = (15, 20, 25, 30, 35, 40, 45, 50)
    # Horizon of the fixed-strategy reference rollout; 0 means e_M (the largest candidate).
    reference_horizon: int = 0

    def validate(self, prefix: str = "horizons") -> None:
        check_finite_range(f"{prefix}.prediction_horizon", self.prediction_horizon, low=1)
        try:
            validate_horizons(self.candidates, self.prediction_horizon)
        except ValueError as error:
            raise ConfigError(f"{prefix}.candidates={list(self.candidates)}: {error}") from None
        check_finite_range(f"{prefix}.reference_horizon", self.reference_horizon, low=0, high=self.prediction_horizon)

    @property
    def reference_steps(self) -> int:
        return self.reference_horizon or self.candidates[-1]


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Trajectory reward: Replanning-Efficiency Reward ("rer") or success only ("success")."""

    kind: str = "rer"
    delta_plus: float = 0.7
    delta_minus: float = 0.3

    def validate(self, prefix: str = "reward") -> None:
        check_choice(f"{prefix}.kind", self.kind, ("rer", "success"))
        check_finite_range(f"{prefix}.delta_plus", self.delta_plus, low=0.0)
        check_finite_range(f"{prefix}.delta_minus", self.delta_minus, low=0.0)


@dataclasses.dataclass(frozen=True)
class GRPOConfig:
    """GRPO with a fixed-horizon reference rollout (paper Sec. 3.3)."""

    group_size: int = 8
    """G: G-1 adaptive rollouts + 1 reference."""
    instances_per_step: int = 32
    """I task instances per rollout epoch: rollout_epochs x I x G = 4 x 32 x 8 = 1024 episodes per step (paper)."""
    temperature: float = 1.0
    """Sampling temperature (ablation: 1.6)."""
    clip_low: float = 0.2
    clip_high: float = 0.28
    entropy_coef: float = 0.05
    update_epochs: int = 2
    batch_decisions: int = 512
    """Global batch size, in decisions."""
    plan_batch: int = -1
    """Envs per base-policy call at a block boundary of the rollout: only the envs whose prefix ran
    out are planned, in passes of this many (-1 = a quarter of the env batch, 0 = always the whole
    batch). Changes speed only (and which noise a stochastic base draws)."""
    rollout_epochs: int = 4
    """Paper: 4; each step collects rollout_epochs x instances_per_step x G episodes."""

    def episodes_per_step(self) -> int:
        """rollout_epochs x instances_per_step x G: the episodes one GRPO step rolls out."""
        return self.rollout_epochs * self.instances_per_step * self.group_size

    def validate(self, prefix: str = "grpo") -> None:
        check_finite_range(f"{prefix}.group_size", self.group_size, low=2)
        check_finite_range(f"{prefix}.instances_per_step", self.instances_per_step, low=1)
        check_finite_range(f"{prefix}.temperature", self.temperature, low=0.0, low_open=True)
        check_finite_range(f"{prefix}.clip_low", self.clip_low, low=0.0, high=1.0)
        check_finite_range(f"{prefix}.clip_high", self.clip_high, low=0.0)
        if self.clip_high < self.clip_low:
            raise ConfigError(
                f"{prefix}.clip_high={self.clip_high} must be >= {prefix}.clip_low={self.clip_low}"
            )
        check_finite_range(f"{prefix}.entropy_coef", self.entropy_coef, low=0.0)
        check_finite_range(f"{prefix}.update_epochs", self.update_epochs, low=1)
        check_finite_range(f"{prefix}.batch_decisions", self.batch_decisions, low=1)
        check_finite_range(f"{prefix}.rollout_epochs", self.rollout_epochs, low=1)
        check_finite_range(f"{prefix}.plan_batch", self.plan_batch, low=-1)


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """AdamW (paper: lr 1e-4 constant, weight decay 0.001, grad clip 1.0, 300 steps)."""

    learning_rate: float = 1e-4
    schedule: str = "constant"
    """Or "cosine" (ablation)."""
    weight_decay: float = 0.001
    grad_clip: float = 1.0
    train_steps: int = 300

    def validate(self, prefix: str = "optim") -> None:
        check_finite_range(f"{prefix}.learning_rate", self.learning_rate, low=0.0, low_open=True)
        check_choice(f"{prefix}.schedule", self.schedule, ("constant", "cosine"))
        check_finite_range(f"{prefix}.weight_decay", self.weight_decay, low=0.0)
        check_finite_range(f"{prefix}.grad_clip", self.grad_clip, low=0.0, low_open=True)
        check_finite_range(f"{prefix}.train_steps", self.train_steps, low=1)


@dataclasses.dataclass(frozen=True)
class BCPConfig:
    """One BCP experiment. Defaults are the paper's simulation values."""

    seed: int = 0
    task: str = "hang_ring"
    setting: str = "clean"
    base_policy: str = "flow"
    """Name of a shipped base policy, or a path to an exported one."""
    head: HeadConfig = HeadConfig()
    horizons: HorizonConfig = HorizonConfig()
    reward: RewardConfig = RewardConfig()
    grpo: GRPOConfig = GRPOConfig()
    optim: OptimConfig = OptimConfig()
    out_dir: str = "runs/default"
    checkpoint_every: int = 10
    """Training steps between orbax checkpoints (and at the end)."""
    episode_length: int = 0
    """Step limit of the task's episodes; 0 = the task's own (quick looks and tests use less)."""
    seeds: int = 1
    """Seeds trained at once on one device (jax.vmap); seed k uses seed + k."""
    data_parallel: bool = True
    """Split the env batch over all visible devices (seeds = 1)."""

    def validate(self, prefix: str = "") -> None:
        check_finite_range(f"{prefix}seed", self.seed, low=0)
        check_finite_range(f"{prefix}seeds", self.seeds, low=1)
        check_finite_range(f"{prefix}episode_length", self.episode_length, low=0)
        check_finite_range(f"{prefix}checkpoint_every", self.checkpoint_every, low=1)
        check_choice(f"{prefix}setting", self.setting, ("clean", "randomized"))
        check_nonempty(f"{prefix}out_dir", self.out_dir)
        check_nonempty(f"{prefix}base_policy", self.base_policy)
        for field in ("head", "horizons", "reward", "grpo", "optim"):
            getattr(self, field).validate(f"{prefix}{field}")


# ----------------------------------------------------------------------------- validation helpers


def check_choice(key: str, value: Any, allowed: Sequence[Any]) -> None:
    """Raise ConfigError naming ``key``, ``value`` and the allowed values unless ``value`` is one."""
    if value not in allowed:
        raise ConfigError(f"{key}={value!r} is not allowed; allowed: {', '.join(map(repr, allowed))}")


def check_finite_range(key: str, value: Any, low=None, high=None, low_open: bool = False) -> None:
    """Raise ConfigError naming ``key`` and the bound unless ``value`` is a finite number with
    ``low <= value <= high`` (``low <`` with ``low_open``); a bound of None is not checked.

    nan compares false with every bound and inf passes a lower bound, so both are refused first:
    a range check that lets them through lets them reach the jitted step."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{key}={value!r} must be a number")
    if not math.isfinite(value):
        raise ConfigError(f"{key}={value!r} must be a finite number")
    if low is not None and (value <= low if low_open else value < low):
        raise ConfigError(f"{key}={value!r} must be {'>' if low_open else '>='} {low}")
    if high is not None and value > high:
        raise ConfigError(f"{key}={value!r} must be <= {high}")



def check_nonempty(key: str, value: str) -> None:
    """Raise ConfigError unless ``value`` is a non-blank string (a path or a name)."""
    if not value.strip():
        raise ConfigError(f"{key}={value!r} must not be empty")


# ----------------------------------------------------------------------------- generic loading


def _coerce(key: str, value: Any, annotation: Any) -> Any:
    """Checks `value` against a field annotation; ints are accepted for floats, lists for tuples."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(annotation)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _coerce(key, value, option)
            except ConfigError as error:
                errors.append(str(error))
        raise ConfigError(errors[0] if errors else f"{key}={value!r} has the wrong type")
    if origin is tuple:
        args = typing.get_args(annotation)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}={value!r} must be a list, e.g. [15, 20, 25]")
        element = args[0] if args else Any
        return tuple(_coerce(f"{key}[{i}]", item, element) for i, item in enumerate(value))
    if dataclasses.is_dataclass(annotation):
        if isinstance(value, annotation):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key} must be a table of {annotation.__name__} fields, got {value!r}")
        return from_dict(annotation, value, prefix=f"{key}.")
    if annotation is Any:
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}={value!r} must be true or false")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}={value!r} must be an integer")
        return value
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}={value!r} must be a number")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}={value!r} must be a string")
        return value
    raise ConfigError(f"{key}: unsupported field type {annotation!r}")


def from_dict(cls: type[T], values: Mapping[str, Any], prefix: str = "") -> T:
    """Builds config dataclass `cls` from a (nested) mapping; unknown keys are refused.

    Does not run `validate()` (so that overrides can be applied first): `load_config` does.
    """
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - fields)
    if unknown:
        raise ConfigError(_unknown_key_message(cls, prefix, str(unknown[0])))
    kwargs = {name: _coerce(f"{prefix}{name}", value, hints[name]) for name, value in values.items()}
    return cls(**kwargs)


def config_keys(cls, prefix: str = "") -> list[str]:
    """Every leaf key of config dataclass `cls` as a dotted name (`optim.train_steps`)."""
    hints = typing.get_type_hints(cls)
    keys = []
    for field in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[field.name]):
            keys.extend(config_keys(hints[field.name], f"{prefix}{field.name}."))
        else:
            keys.append(prefix + field.name)
    return keys


def closest_key(wrong: str, keys: Sequence[str]) -> str | None:
    """The known key a mistyped one most likely meant: one whose last part is the same word
    (`train_steps` -> `optim.train_steps`), else the closest spelling (difflib), else None."""
    leaf = wrong.split(".")[-1]
    same_leaf = [key for key in keys if key.split(".")[-1] == leaf]
    if same_leaf:
        return same_leaf[0]
    close = difflib.get_close_matches(wrong, keys, n=1, cutoff=0.6)
    if close:
        return close[0]
    close = difflib.get_close_matches(leaf, [key.split(".")[-1] for key in keys], n=1, cutoff=0.7)
    return next((key for key in keys if close and key.split(".")[-1] == close[0]), None)


def _unknown_key_message(cls, prefix: str, wrong: str, root=None) -> str:
    """'unknown config key X (did you mean Y?); allowed keys here: ...'; the suggestion is searched
    over the whole config (`root`), since a key is most often put in the wrong section."""
    fields = sorted(f.name for f in dataclasses.fields(cls))
    keys = config_keys(root) if root is not None else [prefix + key for key in config_keys(cls)]
    suggestion = closest_key(prefix + wrong, keys)
    hint = f" (did you mean {suggestion}?)" if suggestion else ""
    return (f"unknown config key {prefix}{wrong}{hint}; allowed keys here: "
            f"{', '.join(prefix + name for name in fields)}")


def _parse_value(text: str) -> Any:
    """Parses an override's value as a TOML value (`1e-4`, `[20, 30]`, `true`, `"x"`); bare words
    that are not TOML values are taken as strings (`head.kind=softmax`)."""
    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(config: T, overrides: Sequence[str]) -> T:
    """Returns `config` with `section.key=value` overrides applied (each checked like a file value)."""
    for override in overrides:
        if "=" not in override:
            raise ConfigError(f"override {override!r} must look like section.key=value")
        dotted, text = override.split("=", 1)
        path = dotted.strip().split(".")
        config = _replace_path(config, path, _parse_value(text.strip()), prefix="", root=type(config))
    return config


def _replace_path(config, path, value, prefix, root):
    name = path[0]
    fields = {f.name for f in dataclasses.fields(config)}
    if name not in fields:
        raise ConfigError(_unknown_key_message(type(config), prefix, ".".join(path), root))
    hints = typing.get_type_hints(type(config))
    if len(path) == 1:
        return dataclasses.replace(config, **{name: _coerce(prefix + name, value, hints[name])})
    child = getattr(config, name)
    if not dataclasses.is_dataclass(child):
        raise ConfigError(f"{prefix}{name} is a value, not a section: cannot set {prefix}{'.'.join(path)}")
    return dataclasses.replace(config, **{name: _replace_path(child, path[1:], value, f"{prefix}{name}.", root)})


def resolve_config_path(path: str | Path) -> Path:
    """`path` itself when it exists; else, for a `configs/...` path, the copy installed with the
    package (`bcp_jax.configs`), so `bcp-train` and `bcp-eval` find the default configs from any
    directory. Returns `path` unchanged when neither exists (the caller reports it)."""
    path = Path(path)
    if path.is_file() or not path.parts or path.parts[0] != "configs":
        return path
    from importlib import resources

    try:
        installed = Path(str(resources.files("bcp_jax.configs").joinpath(*path.parts[1:])))
    except ModuleNotFoundError:
        return path
    return installed if installed.is_file() else path


def load_config(cls: type[T], path: str | Path | None = None, overrides: Sequence[str] = ()) -> T:
    """Loads `cls` from an optional TOML file, applies overrides, validates, and returns it."""
    values: dict[str, Any] = {}
    if path is not None:
        path = resolve_config_path(path)
        if not path.is_file():
            raise ConfigError(f"config file {path} does not exist")
        try:
            values = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as error:
            raise ConfigError(f"config file {path} is not valid TOML: {error}") from None
    config = apply_overrides(from_dict(cls, values), overrides)
    validate = getattr(config, "validate", None)
    if validate is not None:
        validate()
    return config


def to_dict(config) -> dict[str, Any]:
    """A config as plain nested dicts and lists (for manifests, logs and TOML round trips)."""
    return _plain(dataclasses.asdict(config))


def _plain(value):
    if isinstance(value, dict):
        return {key: _plain(val) for key, val in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(val) for val in value]
    return value


# ----------------------------------------------------------------------------- self-description


def field_docs(cls) -> dict[str, str]:
    """Attribute docstrings of a config dataclass (the string literal right below each field)."""
    import ast
    import inspect
    import textwrap

    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, after in zip(body, body[1:] + [None]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str):
                docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def describe_config(cls, prefix: str = "") -> str:
    """Every key of config dataclass `cls` (nested sections as `section.key`) with type, default
    and doc, one per line: what `train.py --show-config` prints."""
    lines = []
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    default = cls()
    for field in dataclasses.fields(cls):
        value = getattr(default, field.name)
        if dataclasses.is_dataclass(value):
            lines.append(f"[{prefix}{field.name}]  {' '.join((type(value).__doc__ or '').split())}")
            lines.append(describe_config(type(value), f"{prefix}{field.name}."))
            continue
        kind = getattr(hints[field.name], "__name__", str(hints[field.name]))
        lines.append(f"  {prefix}{field.name}: {kind} = {value!r}  -- {docs.get(field.name, '')}")
    return "\n".join(lines)
