"""Typed configuration of base-policy training (``python train.py base``).

Loaded from TOML with :func:`load_base_config` (``bcp_jax.config.load_config`` underneath);
``configs/base.toml`` holds the defaults. :meth:`BaseTrainConfig.validate` runs before anything
compiles; each error names the key, the value and what is allowed.
"""
from __future__ import annotations

import dataclasses
from typing import Sequence

from bcp_jax.config import ConfigError, load_config

KINDS = ("flow", "act")
TIME_SCHEDULES = ("beta", "uniform")
LR_SCHEDULES = ("cosine", "constant")


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Base-policy network."""

    kind: str = "flow"
    """"flow" (pi0-like flow matching) or "act" (ACT-like L1 chunk regression)."""
    horizon: int = 50
    """Prediction horizon H (actions per chunk)."""
    width: int = 64
    """Transformer width = context-token dim d_v."""
    heads: int = 4
    encoder_layers: int = 1
    """Self-attention layers over the context tokens."""
    decoder_layers: int = 2
    """Action-expert / ACT decoder layers."""
    num_denoise_steps: int = 10
    """Euler steps when sampling the flow policy."""
    num_object_types: int = 16
    """Size of the object-type embedding table (type ids must be smaller)."""
    num_tasks: int = 16
    """Size of the task-instruction embedding table (task ids must be smaller)."""
    time_schedule: str = "beta"
    """Flow-time sampling for training: "beta" (pi0) or "uniform"."""


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """Scripted-expert demonstrations (collected if ``dir`` has none)."""

    tasks: tuple[str, ...] = ()
    """Tasks to collect and train on; empty = every task of envs_mjx.list_tasks()."""
    episodes_per_task: int = 128
    batch_envs: int = 64
    """Episodes rolled out in parallel (one jit, vmapped)."""
    record_every: int = 2
    """Record one (observation, expert chunk) pair every this many control steps."""
    replan_every: int = 10
    """The expert re-plans from a fresh noisy observation every this many steps while collecting."""
    expert_reads: str = "noisy"
    """What the recorded expert chunk is planned from: "true" (the true state) or "noisy" (the recorded
    noisy observation, i.e. imitate the expert chunker). The recorded observation is always the
    noisy one; the executed plan always comes from the true state."""
    settings: tuple[str, ...] = ("clean",)
    """Settings the demos come from (envs_mjx.SETTINGS): ["clean"], or ["clean", "randomized"] for
    a base that works in both. Each setting's demos live in ``<dir>/<setting>/``."""
    setting_weights: tuple[float, ...] = ()
    """Share of every BC batch drawn from each setting, in the order of ``settings`` (they must sum
    to 1); empty = equal shares. The batch composition is fixed: round(batch_size * weight) pairs per
    setting, so a setting with fewer pairs is not drowned out by one with more."""
    only_success: bool = True
    """Keep only pairs from episodes the expert finished successfully."""
    seed: int = 0
    dir: str = "runs/demos_noisy"
    """Demo root: setting ``s`` is collected into and loaded from ``<dir>/<s>/``."""

    def setting_dir(self, setting: str) -> str:
        """Where the demos of ``setting`` live."""
        import os
        return os.path.join(self.dir, setting)

    def task_names(self) -> tuple[str, ...]:
        """``tasks``, or every task of envs_mjx.list_tasks() when it is empty."""
        import envs_mjx
        return tuple(self.tasks) or tuple(envs_mjx.list_tasks())

    def weights(self) -> tuple[float, ...]:
        """The batch share of each setting (``setting_weights`` or equal shares)."""
        return tuple(self.setting_weights) or tuple(1.0 / len(self.settings) for _ in self.settings)


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    lr: float = 1e-3
    lr_schedule: str = "cosine"
    warmup_steps: int = 100
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    batch_size: int = 128
    steps: int = 5000


@dataclasses.dataclass(frozen=True)
class BaseTrainConfig:
    """``python train.py base --config configs/base.toml key=value ...``"""

    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    demos: DemoConfig = dataclasses.field(default_factory=DemoConfig)
    optim: OptimConfig = dataclasses.field(default_factory=OptimConfig)
    seed: int = 0
    out_dir: str = "runs/base/{kind}"
    """Checkpoints, loss curve and export go here; ``{kind}`` is replaced by model.kind."""
    export_dir: str = ""
    """Where the exported artifact goes; empty = ``<out_dir>/export``."""
    log_every: int = 100
    """Training steps per jitted chunk (one progress update / loss-curve point each)."""
    checkpoint_every: int = 500
    max_to_keep: int = 2

    def validate(self) -> "BaseTrainConfig":
        def bad(key, value, allowed):
            raise ConfigError(f"{key}={value!r} is not allowed; expected {allowed}")

        m, d, o = self.model, self.demos, self.optim
        if m.kind not in KINDS:
            bad("model.kind", m.kind, f"one of {KINDS}")
        if m.time_schedule not in TIME_SCHEDULES:
            bad("model.time_schedule", m.time_schedule, f"one of {TIME_SCHEDULES}")
        for key, v in [("model.horizon", m.horizon), ("model.width", m.width), ("model.heads", m.heads),
                       ("model.decoder_layers", m.decoder_layers), ("model.num_denoise_steps", m.num_denoise_steps),
                       ("model.num_object_types", m.num_object_types), ("model.num_tasks", m.num_tasks),
                       ("demos.episodes_per_task", d.episodes_per_task), ("demos.batch_envs", d.batch_envs),
                       ("demos.record_every", d.record_every), ("demos.replan_every", d.replan_every),
                       ("optim.batch_size", o.batch_size), ("optim.steps", o.steps), ("log_every", self.log_every),
                       ("checkpoint_every", self.checkpoint_every), ("max_to_keep", self.max_to_keep)]:
            if not isinstance(v, int) or v < 1:
                bad(key, v, "an integer >= 1")
        if m.encoder_layers < 0:
            bad("model.encoder_layers", m.encoder_layers, "an integer >= 0")
        if m.width % m.heads:
            bad("model.width", m.width, f"a multiple of model.heads = {m.heads}")
        if m.width % 2:
            bad("model.width", m.width, "an even integer")
        if d.replan_every > m.horizon:
            bad("demos.replan_every", d.replan_every, f"<= model.horizon = {m.horizon}")
        if d.expert_reads not in ("true", "noisy"):
            bad("demos.expert_reads", d.expert_reads, "one of ('true', 'noisy')")
        allowed_settings = ("clean", "randomized")
        if not d.settings or any(x not in allowed_settings for x in d.settings) or len(set(d.settings)) < len(d.settings):
            bad("demos.settings", list(d.settings), f"a non-empty list of distinct names from {list(allowed_settings)}")
        if d.setting_weights:
            w = d.setting_weights
            if len(w) != len(d.settings):
                bad("demos.setting_weights", list(w), f"one weight per entry of demos.settings = {list(d.settings)} (or [])")
            if any(not x > 0 for x in w) or abs(sum(w) - 1.0) > 1e-6:
                bad("demos.setting_weights", list(w), "positive weights that sum to 1")
        for s_name, n in zip(d.settings, setting_batch_counts(o.batch_size, d.weights())):
            if n < 1:
                bad("optim.batch_size", o.batch_size, f"large enough for at least one pair of setting {s_name!r} per batch "
                    f"(weights {list(d.weights())})")
        if o.lr_schedule not in LR_SCHEDULES:
            bad("optim.lr_schedule", o.lr_schedule, f"one of {LR_SCHEDULES}")
        if not o.lr > 0:
            bad("optim.lr", o.lr, "a float > 0")
        if o.weight_decay < 0:
            bad("optim.weight_decay", o.weight_decay, "a float >= 0")
        if not o.grad_clip > 0:
            bad("optim.grad_clip", o.grad_clip, "a float > 0")
        if o.warmup_steps < 0 or o.warmup_steps >= o.steps:
            bad("optim.warmup_steps", o.warmup_steps, f"an integer in [0, optim.steps = {o.steps})")
        return self

    def resolved_out_dir(self) -> str:
        return self.out_dir.replace("{kind}", self.model.kind)

    def resolved_export_dir(self) -> str:
        import os
        return self.export_dir.replace("{kind}", self.model.kind) or os.path.join(self.resolved_out_dir(), "export")


def setting_batch_counts(batch_size: int, weights: Sequence[float]) -> tuple[int, ...]:
    """Pairs per setting in a BC batch: ``round(batch_size * w)``, the rounding remainder given to
    the largest share, so the counts sum to ``batch_size``."""
    counts = [int(round(batch_size * w)) for w in weights]
    counts[max(range(len(counts)), key=lambda i: weights[i])] += batch_size - sum(counts)
    return tuple(counts)


def load_base_config(path: str | None = None, overrides: Sequence[str] = ()) -> BaseTrainConfig:
    """Load ``BaseTrainConfig`` from TOML plus ``key=value`` overrides, then validate it."""
    return load_config(BaseTrainConfig, path, overrides).validate()
