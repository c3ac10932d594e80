"""Every execution strategy in one table: `STRATEGIES`, one `StrategyKind` entry per strategy.

An entry says everything the evaluation needs to know about a strategy: how its name is written
(`fixed-30` for a kind that takes a horizon), how it is built from the config, which inputs it
reads (extra chunk samples, a trained head), which horizons it can execute and its horizon rule.
Every caller (config validation, `eval.py compare`, the rollout, the tables) reads this table; no
other module tests a strategy's name.

To add a strategy, write its rule `(strategy, features, candidates, key) -> steps (B,) int32`
(pure JAX; `features` holds the base's `actions (B, H, d_a)`, and `samples (B, K, H, d_a)` when
the strategy draws K > 1 chunks per decision) and add one `StrategyKind` to `STRATEGIES` below.
Its numeric knobs, if any, go in `bcp_jax.eval.config.BaselineConfig`, which `build` reads.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax

from bcp_jax.config import ConfigError
from bcp_jax.eval import strategies as rules

PREDICTION_HORIZON = 50
"""H of the shipped base policies (checked against the base's spec on load): every strategy
executes at most H actions of a chunk."""


@dataclasses.dataclass(frozen=True)
class Strategy:
    """One strategy, ready to run: a `STRATEGIES` kind and its settings.

    horizon: E of a kind that takes a horizon (`fixed-E`), else unused. samples: chunks the base
    draws per decision (the executed chunk is sample 0; the others use other noise and cost
    inference time, not calls). settings: the kind's own parameters (`{"threshold": 0.02}`; the
    trained head of `bcp`), read by its entry's functions only.
    """

    kind: str
    horizon: int = PREDICTION_HORIZON
    samples: int = 1
    settings: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def entry(self) -> StrategyKind:
        return kind_named(self.kind)

    @property
    def name(self) -> str:
        """The row's label: `fixed-30`, `aac`, `bcp (step 300)`."""
        return self.entry.label(self)


# features (dict of (B, ...) arrays), candidates, key -> (B,) int32 actions to execute
StepsFn = Callable[[Strategy, dict, Sequence[int], jax.Array], jax.Array]


@dataclasses.dataclass(frozen=True)
class StrategyKind:
    """What the evaluation knows of one strategy.

    name: the config's name (`fixed` is written `fixed-E`: `takes_horizon`).
    summary: one line for help texts and error messages.
    build: `(horizon, cfg, base, head) -> Strategy` from an EvalConfig, the base policy's name and a
      loaded head (`bcp_jax.checkpoint.LoadedHead`, None unless `needs_head`).
    steps: the horizon rule (`StepsFn`), traced inside the rollout.
    horizons: `(strategy, candidates) -> tuple` every number of actions the rule can return (the
      executor plans for the shortest and checks for replans at their gcd).
    first_chunk: `strategy -> int` the first chunk's length without a phase shift. It sets the
      executor's block size, and with it the noise every episode sees: changing it changes the
      numbers of earlier evaluations.
    exact_phase: a phase-shifted run executes exactly `phase` actions first (fixed-E's sweep);
      otherwise `min(phase, the rule's choice)`.
    needs_head: reads a trained head (`--head` / `--bcp-run`).
    needs_stochastic_base: compares chunk samples, which a deterministic base (ACT) makes all
      equal: the tables mark it n/a there (`bcp_jax.base.is_stochastic`).
    label: `strategy -> str` the row's label (default: the name).
    row_extras: `strategy -> dict` extra fields of its result row.
    """

    name: str
    summary: str
    build: Callable[..., Strategy]
    steps: StepsFn
    horizons: Callable[[Strategy, Sequence[int]], tuple[int, ...]]
    first_chunk: Callable[[Strategy], int] = lambda strategy: PREDICTION_HORIZON
    exact_phase: bool = False
    takes_horizon: bool = False
    needs_head: bool = False
    needs_stochastic_base: bool = False
    label: Callable[[Strategy], str] | None = None
    row_extras: Callable[[Strategy], dict] = lambda strategy: {}

    @property
    def written(self) -> str:
        """How the config writes it: `fixed-E`, `random`."""
        return f"{self.name}-E" if self.takes_horizon else self.name

    def __post_init__(self):
        if self.label is None:
            object.__setattr__(self, "label", lambda strategy: self.name)


# ----------------------------------------------------------------------------- the entries


def _candidates(strategy: Strategy, candidates: Sequence[int]) -> tuple[int, ...]:
    return tuple(candidates)


def _aac_steps(strategy: Strategy, features: dict, candidates: Sequence[int], key: jax.Array) -> jax.Array:
    if "action_scale" not in strategy.settings:
        raise ValueError("AAC needs settings['action_scale'] (the base's per-dimension demo action std: "
                         "bcp_jax.base.action_scale)")
    return rules.aac_horizon(features["samples"], strategy.settings["alpha"],
                             action_scale=strategy.settings["action_scale"])


def _build_aac(horizon, cfg, base, head) -> Strategy:
    from bcp_jax.base import action_scale

    scale = tuple(float(x) for x in action_scale(base))
    return Strategy("aac", samples=cfg.baselines.aac_samples,
                    settings={"alpha": cfg.baselines.aac_alpha, "action_scale": scale})


def _bcp_steps(strategy: Strategy, features: dict, candidates: Sequence[int], key: jax.Array) -> jax.Array:
    from bcp_jax.policy import make_horizon_policy

    s = strategy.settings
    decide = make_horizon_policy(s["head"], s["head_kind"], candidates, s["temperature"], s["greedy"])
    return decide(s["params"], features, key).steps


def _build_bcp(horizon, cfg, base, head) -> Strategy:
    """BCP samples its horizon at the head's training temperature (`grpo.temperature`, the paper's
    protocol) unless `cfg.greedy`."""
    return Strategy("bcp", settings={"head": head.head, "head_kind": head.config.head.kind, "params": head.params,
                                     "temperature": head.config.grpo.temperature, "greedy": cfg.greedy,
                                     "trained_step": head.step})


def _bcp_label(strategy: Strategy) -> str:
    step = strategy.settings.get("trained_step")
    greedy = "-greedy" if strategy.settings.get("greedy") else ""
    return "bcp" if step is None else f"bcp{greedy} (step {step})"


def _bcp_row(strategy: Strategy) -> dict:
    # the head's size: paper Tables 7, 8 list trainable parameters
    from bcp_jax.heads import count_params

    return {"trainable_params": count_params(strategy.settings["params"]),
            "trained_step": strategy.settings.get("trained_step")}


STRATEGIES: dict[str, StrategyKind] = {kind.name: kind for kind in (
    StrategyKind(
        "fixed", "execute E actions of every chunk (fixed-E, E in 1..50)",
        build=lambda horizon, cfg, base, head: Strategy("fixed", horizon=horizon),
        steps=lambda s, features, candidates, key: rules.fixed_horizon(features["actions"].shape[0], s.horizon),
        horizons=lambda s, candidates: (s.horizon,),
        first_chunk=lambda s: s.horizon,
        exact_phase=True, takes_horizon=True,
        label=lambda s: f"fixed-{s.horizon}"),
    StrategyKind(
        "random", "a candidate horizon uniformly at random",
        build=lambda horizon, cfg, base, head: Strategy("random"),
        steps=lambda s, features, candidates, key: rules.random_horizon(key, features["actions"].shape[0], candidates),
        horizons=_candidates),
    StrategyKind(
        "action_trigger", "replan before the first action jump above baselines.trigger_threshold",
        build=lambda horizon, cfg, base, head: Strategy(
            "action_trigger", settings={"threshold": cfg.baselines.trigger_threshold}),
        steps=lambda s, features, candidates, key: rules.action_trigger_horizon(
            features["actions"], s.settings["threshold"], candidates),
        horizons=_candidates),
    StrategyKind(
        "uncertainty", "replan where sampled chunks spread past baselines.uncertainty_threshold",
        build=lambda horizon, cfg, base, head: Strategy(
            "uncertainty", samples=cfg.baselines.uncertainty_samples,
            settings={"threshold": cfg.baselines.uncertainty_threshold}),
        steps=lambda s, features, candidates, key: rules.uncertainty_horizon(
            features["samples"], s.settings["threshold"], candidates),
        horizons=_candidates, needs_stochastic_base=True),
    StrategyKind(
        "aac", "adaptive action chunking by entropy, any length 2..H",
        build=_build_aac, steps=_aac_steps,
        horizons=lambda s, candidates: tuple(range(2, PREDICTION_HORIZON + 1)),
        needs_stochastic_base=True),
    StrategyKind(
        "bcp", "the trained continuation head (needs --head or --bcp-run)",
        build=_build_bcp, steps=_bcp_steps, horizons=_candidates, needs_head=True,
        label=_bcp_label, row_extras=_bcp_row),
)}


# ----------------------------------------------------------------------------- reading the table


def allowed_names() -> str:
    """`fixed-E, random, ...`: the names a config may use."""
    return ", ".join(kind.written for kind in STRATEGIES.values())


def kind_named(kind: str) -> StrategyKind:
    """The entry of kind `kind` (`"fixed"`, not `"fixed-30"`); ValueError for an unknown kind."""
    try:
        return STRATEGIES[kind]
    except KeyError:
        raise ValueError(f"unknown strategy kind {kind!r}; allowed: {', '.join(STRATEGIES)}") from None


def parse_strategy_name(key: str, name: str) -> tuple[StrategyKind, int]:
    """`"fixed-30"` -> (the fixed entry, 30), `"aac"` -> (the aac entry, 0); any other name raises
    ConfigError naming the config key `key` and the allowed names."""
    for kind in STRATEGIES.values():
        if kind.takes_horizon and name.startswith(f"{kind.name}-"):
            text = name[len(kind.name) + 1:]
            if not text.isdigit() or not 1 <= int(text) <= PREDICTION_HORIZON:
                raise ConfigError(f"{key}={name!r}: {kind.written} needs an integer E in 1..{PREDICTION_HORIZON}, "
                                  f"e.g. {kind.name}-30")
            return kind, int(text)
        if not kind.takes_horizon and name == kind.name:
            return kind, 0
    raise ConfigError(f"{key}={name!r} is not allowed; allowed: {allowed_names()}")


def needs_stochastic_base(kind: str) -> bool:
    """Whether strategy kind `kind` (a `STRATEGIES` name) compares samples of the base."""
    return kind_named(kind).needs_stochastic_base


def first_chunk(strategy: Strategy) -> int:
    """The first chunk's length when nothing shifts the phase (the strategy's own choice, at most H)."""
    return strategy.entry.first_chunk(strategy)
