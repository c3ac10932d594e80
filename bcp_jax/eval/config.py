"""The typed config of `eval.py`: which tasks, strategies and episodes, loaded like a training
config (`bcp_jax.config.load_config`: a TOML file, then `key=value` overrides, then `validate`).

    cfg = load_config(EvalConfig, "my_eval.toml", ["episodes=200", "tasks=hang_ring,place_pad"])

`eval.py compare` evaluates `strategies` side by side; `eval.py sweep` sweeps the first-chunk
phase of one fixed horizon (`sweep.horizon`). `python eval.py --show-config` lists every key.
Checks that need nothing but the config run in `validate` (before anything compiles); those that
need a trained head (its candidates and base) run in `bcp_jax.eval.loading`.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
import typing
from collections.abc import Sequence

from bcp_jax.config import ConfigError, check_choice, check_finite_range
from bcp_jax.eval.registry import PREDICTION_HORIZON, allowed_names, parse_strategy_name
from bcp_jax.horizons import validate_horizons

MAX_SAMPLES = 256
"""Chunks a sampling strategy may draw per decision (each one is a base-policy call's work)."""
MAX_SEED = 2**32 - 1


@dataclasses.dataclass(frozen=True)
class BaselineConfig:
    """Parameters of the baseline strategies (their rules: bcp_jax.eval.strategies; how each is
    built from these: bcp_jax.eval.registry)."""

    trigger_threshold: float = 0.02
    """action_trigger: replan where consecutive actions of the chunk differ by more than this (m)."""
    uncertainty_samples: int = 8
    """uncertainty: chunks sampled per decision (extra inference time, not extra calls)."""
    uncertainty_threshold: float = 0.01
    """uncertainty: per-step std across the samples (m) above which the chunk is cut."""
    aac_samples: int = 20
    """aac: chunks sampled per decision."""
    aac_alpha: float = 3.0
    """aac: movement floor, in stds of the base's demo actions per dimension."""

    def validate(self, prefix: str = "baselines") -> None:
        check_finite_range(f"{prefix}.trigger_threshold", self.trigger_threshold, low=0.0)
        check_finite_range(f"{prefix}.uncertainty_samples", self.uncertainty_samples, low=2, high=MAX_SAMPLES)
        check_finite_range(f"{prefix}.uncertainty_threshold", self.uncertainty_threshold, low=0.0)
        check_finite_range(f"{prefix}.aac_samples", self.aac_samples, low=2, high=MAX_SAMPLES)
        check_finite_range(f"{prefix}.aac_alpha", self.aac_alpha, low=0.0)


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """`eval.py sweep`: the first chunk executes phi actions, every later one E (paper Table 1)."""

    horizon: int = 50
    """E, the fixed horizon swept."""
    phase_step: int = 1
    """Sweep every k-th phase phi = k, 2k, ... (E itself is always included)."""

    def validate(self, prefix: str = "sweep") -> None:
        check_finite_range(f"{prefix}.horizon", self.horizon, low=1, high=PREDICTION_HORIZON)
        check_finite_range(f"{prefix}.phase_step", self.phase_step, low=1, high=self.horizon)

    def phases(self) -> list[int]:
        """phase_step, 2 phase_step, ..., and always E."""
        phases = list(range(self.phase_step, self.horizon + 1, self.phase_step))
        return phases if phases[-1] == self.horizon else phases + [self.horizon]


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """`eval.py compare --render K`: videos of the first K instances under every strategy."""

    episodes: int = 0
    """K episodes rendered per task (0: none); a separate traced batch on the evaluation's first K instances."""
    width: int = 320
    """MP4 frame width (px) of each strategy's image."""
    height: int = 240
    """MP4 frame height (px)."""
    gif_width: int = 160
    """GIF frame width (px); GIFs show every second control step."""
    gif_height: int = 120
    """GIF frame height (px)."""

    def validate(self, prefix: str = "render") -> None:
        check_finite_range(f"{prefix}.episodes", self.episodes, low=0)
        for name in ("width", "height", "gif_width", "gif_height"):
            check_finite_range(f"{prefix}.{name}", getattr(self, name), low=16, high=2048)


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """One evaluation: tasks, strategies (compare) or a phase sweep (sweep), on a frozen base."""

    tasks: tuple[str, ...] = ("hang_ring",)
    """Task names, or ["all"] (on the command line: hang_ring,place_pad or all)."""
    setting: str = "clean"
    """"clean" or "randomized"."""
    base: str = ""
    """Base policy: a shipped name (flow, act) or an export directory; "" = the head's own base, else flow (a head is evaluated on its own base only)."""
    head: str = ""
    """The trained head of the "bcp" strategy: a shipped head (e.g. flow/hang_ring) or a train.py output directory; its base, candidates and temperature come with it."""
    bcp_run: str = ""
    """train.py output directory of a trained head (the same as head=DIR)."""
    greedy: bool = False
    """BCP picks its most likely horizon; false (the tables' protocol, as the paper): BCP samples at the head's training temperature grpo.temperature."""
    strategies: tuple[str, ...] = ("fixed-20", "fixed-30", "fixed-40", "fixed-50", "random", "action_trigger",
                                   "uncertainty", "aac")
    """compare: fixed-E (E in 1..50), random, action_trigger, uncertainty, aac, bcp (bcp_jax.eval.registry)."""
    candidates: tuple[int, ...] = (15, 20, 25, 30, 35, 40, 45, 50)
    """Candidate horizons of the non-fixed strategies (with a head: the head's own candidates instead)."""
    episodes: int = 100
    """Instances per strategy (per phase in a sweep); every strategy runs on the same instances."""
    batch_size: int = 100
    """Episodes per compiled batch."""
    compile_workers: int = 0
    """compare: strategies whose rollouts compile at once, in threads (XLA compiles outside the GIL); 0 = one per CPU core, 1 = one after another. No gain on a 2-core CPU (docs/BENCHMARKS.md)."""
    seed: int = 0
    """Seed of the instance keys (and of the sweep's bootstrap)."""
    out: str = "runs/eval"
    """Output directory: results.json, table.md, plots, videos/."""
    episode_length: int = 0
    """Control steps per episode; 0 = each task's own limit. Shorter ones are for tests and quick looks (the observation's episode time changes with it)."""
    baselines: BaselineConfig = BaselineConfig()
    sweep: SweepConfig = SweepConfig()
    render: RenderConfig = RenderConfig()

    def validate(self, prefix: str = "") -> None:
        from envs_mjx.tasks import TASKS  # task names only: builds no model

        if self.tasks != ("all",):
            if not self.tasks:
                raise ConfigError(f"{prefix}tasks is empty; allowed: task names ({', '.join(TASKS)}) or [\"all\"]")
            for i, task in enumerate(self.tasks):
                if task not in TASKS:
                    raise ConfigError(f"{prefix}tasks[{i}]={task!r} is not allowed; allowed: {', '.join(TASKS)} "
                                      f"(or \"all\" alone)")
        check_choice(f"{prefix}setting", self.setting, ("clean", "randomized"))
        if not self.strategies:
            raise ConfigError(f"{prefix}strategies is empty; allowed: {allowed_names()}")
        for i, name in enumerate(self.strategies):
            kind, _ = parse_strategy_name(f"{prefix}strategies[{i}]", name)
            if kind.needs_head and not self.head_source():
                raise ConfigError(f"{prefix}strategies has {name!r}, which needs {prefix}head (a shipped head "
                                  f"such as flow/hang_ring, or a train.py output directory) or {prefix}bcp_run")
        if len(set(self.strategies)) != len(self.strategies):
            raise ConfigError(f"{prefix}strategies={list(self.strategies)} names a strategy twice")
        if self.head and self.bcp_run and self.head != self.bcp_run:
            raise ConfigError(f"{prefix}head={self.head!r} and {prefix}bcp_run={self.bcp_run!r} name two heads; "
                              "give one")
        try:
            validate_horizons(self.candidates, PREDICTION_HORIZON)
        except ValueError as error:
            raise ConfigError(f"{prefix}candidates={list(self.candidates)}: {error}") from None
        check_finite_range(f"{prefix}episodes", self.episodes, low=1, high=1_000_000)
        check_finite_range(f"{prefix}batch_size", self.batch_size, low=1, high=100_000)
        check_finite_range(f"{prefix}compile_workers", self.compile_workers, low=0, high=256)
        check_finite_range(f"{prefix}seed", self.seed, low=0, high=MAX_SEED)
        check_finite_range(f"{prefix}episode_length", self.episode_length, low=0, high=600)
        for name in ("baselines", "sweep", "render"):
            getattr(self, name).validate(f"{prefix}{name}")
        if self.render.episodes > self.episodes:
            raise ConfigError(f"{prefix}render.episodes={self.render.episodes} must be <= {prefix}episodes="
                              f"{self.episodes} (videos show the evaluation's first instances)")

    def head_source(self) -> str:
        """The head to evaluate: `head`, else `bcp_run` ("" for none)."""
        return self.head or self.bcp_run

    def task_names(self) -> list[str]:
        """`tasks` with ["all"] expanded (in `envs_mjx.list_tasks()` order)."""
        from envs_mjx.tasks import TASKS

        return list(TASKS) if self.tasks == ("all",) else list(self.tasks)


# ----------------------------------------------------------------------------- command-line values


def _field_type(cls, path: Sequence[str]):
    """The annotation of dotted key `path` in config dataclass `cls`, or None if there is none."""
    for i, name in enumerate(path):
        hints = typing.get_type_hints(cls)
        if name not in hints:
            return None
        if i == len(path) - 1:
            return hints[name]
        cls = hints[name]
        if not dataclasses.is_dataclass(cls):
            return None
    return None


def _toml_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def shell_overrides(cls, overrides: Sequence[str]) -> list[str]:
    """`key=value` overrides as typed on a shell, made exact for the generic loader: a list key
    takes a comma-separated value (`tasks=hang_ring,place_pad`, `candidates=20,30`) as well as a
    TOML array, and a string key takes any text (`base=1`, `out=runs/x`). Other overrides, and
    keys `cls` does not have, pass unchanged (the loader reports those)."""
    out = []
    for override in overrides:
        if "=" not in override:
            out.append(override)
            continue
        key, text = (part.strip() for part in override.split("=", 1))
        kind = _field_type(cls, key.split("."))
        if typing.get_origin(kind) is tuple and not text.startswith("["):
            element = (typing.get_args(kind) or (str,))[0]
            items = [item.strip() for item in text.split(",") if item.strip()]
            values = [item if element is str else _toml_value(item) for item in items]
            override = f"{key}={json.dumps(values, default=str)}"
        elif kind is str and not text.startswith(('"', "'")):
            override = f"{key}={json.dumps(text)}"
        out.append(override)
    return out
