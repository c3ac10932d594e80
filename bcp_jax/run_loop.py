"""The BCP run loop as a library call: `train(cfg, env, policy, progress_fn) -> RunResult`.

    result = bcp_jax.run_loop.train(cfg, envs_mjx.make(cfg.task), load_policy("flow"), progress_fn)

It owns what a long run needs and the jitted step does not: the run directory (manifest,
`metrics.jsonl`, orbax checkpoints, curves), resume from the newest readable checkpoint, a time
limit (checkpoint and stop cleanly before it), a one-file archive at every checkpoint, the
non-finite guard's stop rule (three refused steps in a row), `cfg.seeds` seeds at once with
`jax.vmap`, and data parallelism over all visible devices. Data leaves it only through
`progress_fn(step, row)` and `log(text)`; `train.py` draws the progress bar.

It never trains on something it has not checked: a resume must have the run's own config and
base policy (`checkpoint.check_same_run`), every checkpoint is verified against its digest, and a
directory holding an earlier run's metrics or checkpoints but nothing usable is refused rather
than started over at step 0.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from bcp_jax import checkpoint
from bcp_jax.io import atomic_write_bytes
from bcp_jax.config import BCPConfig, check_finite_range
from bcp_jax.trainer import data_mesh, make_train_step, place_state

MAX_NONFINITE_STEPS = 3


class NonFiniteError(RuntimeError):
    """Training stopped after MAX_NONFINITE_STEPS refused (non-finite) steps in a row."""


@dataclasses.dataclass
class RunResult:
    """What a call of `train` did. `finished` is False when it stopped at the time limit."""

    out_dir: str
    step: int
    finished: bool
    history: list[dict]
    state: Any = None


def _seed_dirs(cfg: BCPConfig) -> list[str]:
    if cfg.seeds == 1:
        return [cfg.out_dir]
    return [os.path.join(cfg.out_dir, f"seed_{k}") for k in range(cfg.seeds)]


def _metrics_rows(run_dir: str) -> list[dict]:
    """metrics.jsonl's rows; a line torn by a kill mid-write is skipped."""
    path = os.path.join(run_dir, checkpoint.METRICS)
    rows = []
    if os.path.exists(path):
        with open(path) as f:
            for line in f.read().splitlines():
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError:
                    continue
    return rows


def _read_metrics(run_dir: str, upto: int) -> list[dict]:
    """metrics.jsonl rows up to step `upto`; the file is rewritten to match the restored
    checkpoint, since the steps after it will be redone."""
    history = [row for row in _metrics_rows(run_dir) if row.get("step", 0) <= upto]
    atomic_write_bytes(os.path.join(run_dir, checkpoint.METRICS), "".join(json.dumps(row) + "\n" for row in history).encode())
    return history


def training_plot(history: list[dict], title: str) -> bytes:
    """PNG of success (vs the fixed-horizon reference), calls, mean horizon and entropy per step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [row["step"] for row in history]
    panels = [("success rate", ["charts/success_rate", "charts/reference_success_rate"]),
              ("base-policy calls", ["charts/calls", "charts/reference_calls"]),
              ("mean horizon", ["charts/mean_horizon"]),
              ("entropy", ["losses/entropy"])]
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.2))
    for ax, (label, names) in zip(axes, panels):
        for name in names:
            ax.plot(steps, [row.get(name, np.nan) for row in history], label=name.split("/")[-1])
        ax.set_title(label)
        ax.set_xlabel("training step")
        ax.grid(True, alpha=0.3)
        if len(names) > 1:
            ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


def _killed_before_its_first_checkpoint(run_dir: str, found: list[str]) -> bool:
    """Whether all an earlier run left is metrics of steps before its first checkpoint was due
    (killed before it): those steps are redone identically, so starting at step 0 loses nothing."""
    manifest_path = os.path.join(run_dir, checkpoint.MANIFEST)
    if len(found) != 1 or not found[0].startswith(checkpoint.METRICS) or not os.path.exists(manifest_path):
        return False
    every = checkpoint.read_manifest(run_dir).get("run_config", {}).get("checkpoint_every")
    steps = [row.get("step", 0) for row in _metrics_rows(run_dir)]
    return isinstance(every, int) and max(steps, default=0) < every


def _refuse_to_start_over(run_dirs: list[str], log: Callable[[str], None]) -> None:
    """Starting at step 0 rewrites metrics.jsonl and, in time, the checkpoints: refused where an
    earlier run left work there (metrics, checkpoints, set-aside checkpoints) that no usable
    checkpoint carries on."""
    for run_dir in run_dirs:
        found = checkpoint.history_in(run_dir)
        if found and _killed_before_its_first_checkpoint(run_dir, found):
            log(f"{run_dir}: the earlier run stopped before its first checkpoint; starting at step 0")
        elif found:
            raise checkpoint.RunError(
                f"{run_dir} holds {'; '.join(found)} but no usable checkpoint: refusing to start over at step 0 "
                f"on top of them; add --fresh to move them to {run_dir}/{checkpoint.PREVIOUS_RUNS}/ and start "
                f"anew, or use another out_dir")


def _stop_message(step: int, total: int, why: str, last_good: int | None, run_dir: str) -> str:
    """The non-finite stop, naming a checkpoint that exists (or saying that none was written)."""
    kept = (f"the last good checkpoint is step {last_good} in {run_dir}/{checkpoint.CHECKPOINTS}"
            if last_good is not None else "no checkpoint was written yet")
    return (f"training stopped at step {step} of {total}: {why}; {kept} "
            f"(lower optim.learning_rate or check the base policy's features)")


def default_mesh(cfg: BCPConfig):
    """A 1-D "data" mesh over all visible devices when data parallelism applies, else None."""
    devices = jax.devices()
    if not cfg.data_parallel or len(devices) == 1 or cfg.seeds > 1:
        return None
    return data_mesh(devices)


def train(
    cfg: BCPConfig,
    env: Any,
    policy: Any,
    progress_fn: Callable[[int, dict], None] | None = None,
    *,
    log: Callable[[str], None] = print,
    time_limit: float | None = None,
    archive: str | None = None,
    base_manifest: dict | None = None,
    mesh: Any = "auto",
    start_time: float | None = None,
) -> RunResult:
    """Trains (or resumes) the BCP head of `cfg` on `env` with the frozen base `policy`.

    Args:
      cfg: validated BCPConfig; `cfg.out_dir` is the run directory (with `cfg.seeds` > 1, one
        sub-directory `seed_k` per seed, each a complete single-seed run directory).
      env: the task env (`reset`, `step`, `episode_length`).
      policy: the frozen base policy, with `.apply(params, obs, key)` and `.params`.
      progress_fn: called after every step with the step and its metrics row (seed 0's).
      log: one-line messages (resume, skipped checkpoints, refused steps, the time limit).
      time_limit: seconds from `start_time` (default: now); the loop checkpoints and returns
        before a step that would not finish in time (`RunResult.finished` False).
      archive: a `.tar.gz` path rewritten with the run (latest checkpoint) at every checkpoint.
      base_manifest: the base policy's manifest, recorded in the run manifest.
      mesh: a data mesh, None, or "auto" (`default_mesh(cfg)`).
    Raises:
      NonFiniteError after three refused steps in a row, or when the last step was refused (the
        last good checkpoint is kept and named).
      checkpoint.RunError for a directory that holds another run (config or base policy), an
        earlier run's work but no usable checkpoint, or cannot be written.
      ConfigError for a time limit that is not a positive number.
    """
    start_time = time.time() if start_time is None else start_time
    if time_limit is not None:
        check_finite_range("time_limit", time_limit, low=0.0, low_open=True)
    mesh = default_mesh(cfg) if mesh == "auto" else mesh
    seeds, run_dirs = cfg.seeds, _seed_dirs(cfg)
    for run_dir in run_dirs:
        checkpoint.check_writable(run_dir)
    # every directory is checked before any manifest is written: a refused resume changes nothing
    for run_dir in run_dirs:
        if os.path.exists(os.path.join(run_dir, checkpoint.MANIFEST)):
            checkpoint.check_same_run(checkpoint.read_manifest(run_dir), cfg, run_dir, base_manifest)
    functions = make_train_step(cfg, env, policy.apply, policy.params, mesh=mesh)
    managers = [checkpoint.manager(d) for d in run_dirs]

    init = jax.jit(functions.init)
    states = [init(jax.random.key(cfg.seed + k)) for k in range(seeds)]
    restored = [checkpoint.restore_latest(m, s, log=log) for m, s in zip(managers, states)]
    if any(r is not None for r in restored):
        common = min(int(r.step) if r is not None else 0 for r in restored)
        if any(r is None or int(r.step) != common for r in restored):  # seeds stopped at different steps
            restored = [checkpoint.restore_latest(m, s, log=log, step=common) if common else None
                        for m, s in zip(managers, states)]
        states = [r if r is not None else s for r, s in zip(restored, states)]
        if int(states[0].step):
            for m in managers:
                checkpoint.set_aside_newer(m, int(states[0].step), log=log)
            log(f"resuming {cfg.out_dir} from step {int(states[0].step)}")
    if int(states[0].step) == 0:
        _refuse_to_start_over(run_dirs, log)
    for k, run_dir in enumerate(run_dirs):
        seed_cfg = dataclasses.replace(cfg, seed=cfg.seed + k, seeds=1, out_dir=run_dir)
        checkpoint.write_manifest(run_dir, seed_cfg, base_manifest, run_config=cfg, num_envs=functions.num_envs,
                                  rollout_epochs=cfg.grpo.rollout_epochs, seed_group=cfg.seed, seeds=seeds)
    start_step = int(states[0].step)
    histories = [_read_metrics(d, start_step) for d in run_dirs]

    if seeds == 1:
        state, step_fn = states[0], jax.jit(functions.train_step)
    else:  # seeds as a batch dimension: one program for all of them
        state = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *states)
        step_fn = jax.jit(jax.vmap(functions.train_step))
    state = place_state(state, mesh)  # committed like the step's outputs: the step compiles once
    unstack = (lambda tree, k: tree) if seeds == 1 else (lambda tree, k: jax.tree_util.tree_map(lambda x: x[k], tree))

    def save(state, step):
        for k, m in enumerate(managers):
            checkpoint.save_state(m, unstack(state, k))
        for m in managers:
            m.wait_until_finished()
        for k, run_dir in enumerate(run_dirs):
            if histories[k]:
                atomic_write_bytes(os.path.join(run_dir, "training.png"),
                                   training_plot(histories[k], f"BCP on {cfg.task} (seed {cfg.seed + k})"))
        if archive:
            if seeds == 1:
                checkpoint.write_archive(run_dirs[0], archive, step)
            else:
                for k, run_dir in enumerate(run_dirs):
                    checkpoint.write_archive(run_dir, archive.replace(".tar.gz", f"_seed{k}.tar.gz"), step)

    total = cfg.optim.train_steps
    step = start_step
    last_good = start_step if start_step else None  # the newest checkpoint on disk
    step_seconds: list[float] = []
    save_seconds = 5.0
    finished = True
    while step < total:
        if time_limit is not None and step_seconds:
            # the next step (the slowest seen, compile excluded when possible) plus a checkpoint
            expected = max(step_seconds[1:] or step_seconds) * 1.2 + save_seconds + 2.0
            if time.time() - start_time + expected > time_limit:
                if step > (last_good or 0) and int(np.max(np.asarray(state.nonfinite_streak))) == 0:
                    save(state, step)  # what was trained since the last checkpoint
                log(f"stopping at step {step} of {total} before the time limit ({time_limit:.0f} s): "
                    f"resume with the same command (or --resume-from the archive)")
                finished = False
                break
        tic = time.time()
        state, metrics = step_fn(state)
        metrics = jax.device_get(metrics)
        step = int(np.asarray(state.step).reshape(-1)[0])
        step_seconds.append(time.time() - tic)
        for k in range(seeds):
            row = {"step": step, "seconds": step_seconds[-1],
                   **{name: float(np.asarray(value).reshape(-1)[k if seeds > 1 else 0]) for name, value in metrics.items()}}
            histories[k].append(row)
            with open(os.path.join(run_dirs[k], checkpoint.METRICS), "a") as f:  # a torn last line is skipped on resume
                f.write(json.dumps(row) + "\n")
        streak = int(np.max(np.asarray(state.nonfinite_streak)))
        if streak:
            log(f"step {step}: non-finite loss, gradient or parameters: update not applied ({streak} in a row)")
            if streak >= MAX_NONFINITE_STEPS:
                raise NonFiniteError(_stop_message(step, total, f"{streak} non-finite steps in a row", last_good,
                                                   run_dirs[0]))
        if progress_fn is not None:
            progress_fn(step, histories[0][-1])
        if (step % cfg.checkpoint_every == 0 or step == total) and streak == 0:
            tic = time.time()
            save(state, step)
            save_seconds = max(save_seconds, time.time() - tic)
            last_good = step
    for m in managers:
        m.wait_until_finished()
        m.close()
    streak = int(np.max(np.asarray(state.nonfinite_streak)))
    if streak and finished:  # the last steps were refused: what they trained was never saved
        raise NonFiniteError(_stop_message(step, total, f"the last {streak} step(s) were non-finite and not applied",
                                           last_good, run_dirs[0]))
    return RunResult(cfg.out_dir, step, finished, histories[0], state)
