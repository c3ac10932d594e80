"""One evaluation from a validated `EvalConfig`: load the head and its base, run `compare` or
`sweep` on every task, and write the outputs.

    results = evaluate("compare", load_config(EvalConfig, None, ["tasks=place_pad", "episodes=20"]))

`results.json` is rewritten after every strategy with `"complete": false`, so an evaluation
stopped midway keeps the rows it finished; the last write says `"complete": true`.
"""

from __future__ import annotations

import os

import numpy as np

from bcp_jax.config import ConfigError, to_dict
from bcp_jax.eval.config import EvalConfig
from bcp_jax.io import provenance

COMMANDS = ("compare", "sweep")


def check_command(command: str, cfg: EvalConfig) -> None:
    """Refuses what `command` cannot do with `cfg` before anything compiles."""
    if command not in COMMANDS:
        raise ConfigError(f"command {command!r} is not allowed; allowed: {', '.join(COMMANDS)}")
    if command == "sweep" and cfg.render.episodes:
        raise ConfigError(f"render.episodes={cfg.render.episodes}: videos are made by `eval.py compare` only")
    if command == "compare" and cfg.render.episodes:
        from envs_mjx.render import select_gl_backend

        try:
            select_gl_backend()  # fail early, saying what to install
        except RuntimeError as error:
            raise ConfigError(f"render.episodes={cfg.render.episodes}: {error}") from None


def evaluate(command: str, cfg: EvalConfig) -> dict:
    """Runs `compare` or `sweep` for `cfg` and writes results.json, table.md, plots (and videos)
    into `cfg.out`; returns the results."""
    from bcp_jax.xla_cpu import avoid_cpu_lapack_deadlock, deadlock_possible

    avoid_cpu_lapack_deadlock(deadlock_possible(cfg.setting, cfg.batch_size))  # before the first computation
    check_command(command, cfg)
    import jax
    import jax.numpy as jnp

    import envs_mjx
    from bcp_jax import io as bcp_io  # by module: tests watch what is written
    from bcp_jax.base.export import read_policy_manifest
    from bcp_jax.eval.compare import compare_task
    from bcp_jax.eval.loading import load_base, load_head, load_head_config, make_strategies, resolve_base
    from bcp_jax.eval.registry import parse_strategy_name
    from bcp_jax.eval.render import render_task
    from bcp_jax.eval.report import paired_tests, write_outputs
    from bcp_jax.eval.runtime import measure_inference_seconds
    from bcp_jax.eval.sweep import sweep_task

    # the head: restored only where a strategy runs it; else its config alone (base, candidates)
    source, key = cfg.head_source(), ("head" if cfg.head else "bcp_run")
    kinds = [parse_strategy_name(f"strategies[{i}]", name)[0] for i, name in enumerate(cfg.strategies)]
    head, head_config = None, None
    if source:
        if command == "compare" and any(kind.needs_head for kind in kinds):
            head = load_head(source, key)
            head_config = head.config
        else:
            head_config = load_head_config(source, key)
    if head_config is not None and command == "compare" and head_config.task not in cfg.task_names():
        # allowed (the head reads features, not the task), but rarely what was meant
        print(f"note: {key}={source!r} was trained on task {head_config.task!r}; evaluating it on "
              f"{', '.join(cfg.task_names())}", flush=True)
    candidates = head_config.horizons.candidates if head_config is not None else cfg.candidates
    base = resolve_base(cfg, head_config)
    policy = load_base(base)
    strategies = make_strategies(cfg, base, head) if command == "compare" else []
    os.makedirs(cfg.out, exist_ok=True)
    device = jax.devices()[0].device_kind
    print(f"{command}: base policy {base} ({policy.spec.kind}); device {device}; {cfg.episodes} episodes per row, "
          f"setting {cfg.setting}", flush=True)

    keys = np.asarray(jax.random.key_data(jax.random.split(jax.random.key(cfg.seed), cfg.episodes)))
    # which artifact, exactly: rows of separate evaluations are paired only on the same base
    results = {"command": command, "config": to_dict(cfg), "base": base,
               "base_sha256": read_policy_manifest(base).get("sha256"), "device_kind": device,
               "provenance": provenance(),
               "candidates": list(candidates),
               "bcp_run_config": to_dict(head_config) if head_config is not None else None, "tasks": {}}
    overrides = {"episode_length": cfg.episode_length} if cfg.episode_length else {}
    # t_infer: one call on one observation of the env's layout (the networks' cost does not depend
    # on the values; a real reset would cost an MJX compile, an eager one 20-30 s on 2 CPU cores)
    obs1 = {k: jnp.ones((1, *s.shape), s.dtype) for k, s in envs_mjx.OBS_SPEC.items()}
    t_infer = measure_inference_seconds(policy.apply, policy.params, obs1)
    for task in cfg.task_names():
        env = envs_mjx.make(task, cfg.setting, **overrides)
        task_rows = {"inference_seconds": t_infer, "episode_length": env.episode_length,
                     "critical_stages": [list(stage) for stage in env.critical_stages()], "rows": []}
        if command == "sweep":
            task_rows.update(sweep_task(env, policy, candidates, keys, cfg, task))
        else:
            def save_partial(rows, task=task, task_rows=task_rows):
                results["tasks"][task] = {**task_rows, "rows": list(rows)}
                bcp_io.atomic_write_json(os.path.join(cfg.out, "results.json"), {**results, "complete": False})

            rows, successes = compare_task(env, policy, strategies, candidates, keys, cfg, t_infer, task,
                                           on_row=save_partial)
            task_rows["rows"] = rows
            task_rows["paired"] = paired_tests(rows, successes)
            for p in task_rows["paired"]:
                print(f"  {task:14s} McNemar {p['a']} vs {p['b']}: SR difference {p['difference']:+.3f}, only "
                      f"{p['a']} {p['only_a']}, only {p['b']} {p['only_b']}, p = {p['p_value']:.3g}")
            if cfg.render.episodes:
                ran = [s for s, r in zip(strategies, rows) if not r.get("not_applicable")]
                task_rows["videos"] = render_task(env, policy, ran, candidates, keys, cfg, task)
        results["tasks"][task] = task_rows

    results["complete"] = True  # every task and strategy ran (saved partial files say False)
    table = write_outputs(results, command, cfg)
    print(table)
    print(f"wrote {cfg.out}/results.json, table.md and plots" + (" and videos/" if cfg.render.episodes else ""))
    return results
