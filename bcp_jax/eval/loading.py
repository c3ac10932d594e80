"""What an evaluation loads before it compiles: the trained head, the base it was trained on, and
the strategies of the config. Every failure a user can cause is a `ConfigError` of one line.

    head = load_head("flow/hang_ring")          # a shipped head, or a train.py run directory
    base = resolve_base(cfg, head.config)       # "flow": the head's own base
"""

from __future__ import annotations

import os

from bcp_jax.config import ConfigError
from bcp_jax.eval.config import EvalConfig
from bcp_jax.eval.registry import PREDICTION_HORIZON, Strategy, parse_strategy_name


def _first_line(error: BaseException) -> str:
    return (str(error).strip().splitlines() or [type(error).__name__])[0]


def load_head(source: str, key: str = "head"):
    """The trained head `source` names: a train.py run directory (its newest readable checkpoint)
    or a shipped head's name. Returns a `bcp_jax.checkpoint.LoadedHead` (head, params, config,
    step, ...); ConfigError naming `key` and the shipped heads where `source` is neither."""
    from bcp_jax import checkpoint

    if os.path.isdir(source):
        try:
            return checkpoint.load_head(source)
        except FileNotFoundError as error:
            raise ConfigError(f"{key}={source!r}: {_first_line(error)}") from None
    from bcp_jax.head_assets import list_shipped_heads, load_shipped_head

    names = list_shipped_heads()
    if source not in names:
        raise ConfigError(f"{key}={source!r} is neither a run directory nor a shipped head; shipped heads: "
                          f"{', '.join(names) or 'none in this install'}")

    try:
        return load_shipped_head(source)
    except (OSError, ValueError, KeyError) as error:  # a damaged or mismatched asset: say which, in one line
        raise ConfigError(f"{key}={source!r}: {_first_line(error)}") from None


def load_head_config(source: str, key: str = "head"):
    """The `BCPConfig` a head was trained with, without restoring a run's checkpoint."""
    if os.path.isdir(source):
        from bcp_jax import checkpoint

        try:
            return checkpoint.load_run_config(source)
        except FileNotFoundError as error:
            raise ConfigError(f"{key}={source!r}: {_first_line(error)}") from None
    return load_head(source, key).config


def resolve_base(cfg: EvalConfig, head_config) -> str:
    """The base policy evaluated: the head's own (a different `cfg.base` is refused), else
    `cfg.base`, else flow."""
    if head_config is None:
        return cfg.base or "flow"
    # a head is evaluated on the base it was trained on
    if cfg.base and cfg.base != head_config.base_policy:
        key = "head" if cfg.head else "bcp_run"
        raise ConfigError(f"base={cfg.base!r}, but {key}={cfg.head_source()!r} was trained on base_policy="
                          f"{head_config.base_policy!r}; drop base (or pass the head's own)")
    return head_config.base_policy


def load_base(base: str):
    """The base policy `base` (a shipped name or an export directory), checked against the envs'
    observation and action layout."""
    import envs_mjx
    from bcp_jax.base import load_policy

    try:
        return load_policy(base, expect={"horizon": PREDICTION_HORIZON, "action_dim": envs_mjx.ACTION_DIM,
                                         "obs_shapes": envs_mjx.OBS_SPEC})
    except FileNotFoundError as error:
        raise ConfigError(f"base={base!r}: {_first_line(error)}") from None


def make_strategies(cfg: EvalConfig, base: str, head=None) -> list[Strategy]:
    """The Strategy of every name in `cfg.strategies`, built by its registry entry (`head`: a
    LoadedHead, for the entries that need one)."""
    out = []
    for i, name in enumerate(cfg.strategies):
        kind, horizon = parse_strategy_name(f"strategies[{i}]", name)
        out.append(kind.build(horizon, cfg, base, head if kind.needs_head else None))
    return out
