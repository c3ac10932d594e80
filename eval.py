"""Evaluate execution-horizon strategies on a frozen base policy; phase sweeps; runtime tables.

    # strategies side by side (paper Fig. 4 / Table 6): success with a 95% interval, calls,
    # executed steps, estimated runtime with the measured and with the paper's inference time;
    # with fixed-50 and bcp both listed, McNemar's paired test of BCP against fixed-50
    python eval.py compare --tasks hang_ring --bcp-run runs/default --strategies fixed-50,bcp --episodes 200

    # ... and videos of the first 2 instances under every strategy, side by side (<out>/videos/)
    python eval.py compare --tasks hang_ring --strategies fixed-50,random --render 2

    # phase sweep of a fixed horizon (paper Table 1 / Fig. 1): phi = 1..E, paired instances
    python eval.py sweep --tasks hang_ring,place_pad --sweep-horizon 50 --episodes 200

    # every key of the config (EvalConfig), with type, default and doc
    python eval.py --show-config

Each sub-command reads an `EvalConfig` (bcp_jax/eval_config.py): the defaults, then `--config
FILE` (TOML), then the flags, then `key=value` overrides (`episodes=200`, `tasks=hang_ring,place_pad`,
`baselines.aac_alpha=2`); a bad key or value stops before anything compiles, naming what is
allowed (exit status 2). `python eval.py --tasks ...` without a sub-command is `compare`
(`--phase-sweep` there means `sweep`). Strategies: fixed-E (any E in 1..50), random,
action_trigger, uncertainty, aac, bcp (needs `--bcp-run`, a `train.py` output directory; BCP
samples its horizon at the run's training temperature `grpo.temperature`, as the paper's tables,
unless `--greedy`). Writes `results.json`, `table.md` and plots into `--out`.
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import time
from collections.abc import Sequence

import numpy as np

from bcp_jax.config import ConfigError, describe_config, field_docs, load_config, to_dict
from bcp_jax.eval_config import EvalConfig, parse_strategy_name, shell_overrides
from bcp_jax.figures import set_runtime_axis

COMMANDS = ("compare", "sweep")

# flag -> config key; every flag is a shorthand of `key=value` (the same checks and messages)
COMMON_FLAGS = {
    "--tasks": "tasks",
    "--setting": "setting",
    "--base": "base",
    "--bcp-run": "bcp_run",
    "--episodes": "episodes",
    "--batch-size": "batch_size",
    "--seed": "seed",
    "--out": "out",
    "--episode-length": "episode_length",
}
COMPARE_FLAGS = {
    "--strategies": "strategies",
    "--candidates": "candidates",
    "--trigger-threshold": "baselines.trigger_threshold",
    "--uncertainty-samples": "baselines.uncertainty_samples",
    "--uncertainty-threshold": "baselines.uncertainty_threshold",
    "--aac-samples": "baselines.aac_samples",
    "--aac-alpha": "baselines.aac_alpha",
    "--render": "render.episodes",
}
SWEEP_FLAGS = {
    "--sweep-horizon": "sweep.horizon",
    "--phase-step": "sweep.phase_step",
}


# ----------------------------------------------------------------------------- command line


def _key_doc(key: str) -> tuple[str, object]:
    """(attribute docstring, default) of dotted EvalConfig key `key`."""
    cls, value = EvalConfig, EvalConfig()
    *sections, name = key.split(".")
    for section in sections:
        value = getattr(value, section)
        cls = type(value)
    return field_docs(cls).get(name, ""), getattr(value, name)


def _add_flags(parser: argparse.ArgumentParser, flags: dict[str, str]) -> None:
    for flag, key in flags.items():
        doc, default = _key_doc(key)
        if isinstance(default, tuple):
            default = ",".join(map(str, default))
        parser.add_argument(flag, dest=key, default=argparse.SUPPRESS, metavar=key.split(".")[-1].upper(),
                            help=f"{doc} [{key}; default {default!r}]".replace("%", "%%"))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="eval.py", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    helps = {"compare": "strategies side by side on the same instances (success, calls, runtime; "
                        "McNemar of bcp vs fixed-50; --render K videos)",
             "sweep": "phase sweep of one fixed horizon (gap with bootstrap and held-out intervals)"}
    for command in COMMANDS:
        p = sub.add_parser(command, help=helps[command], description=helps[command])
        p.add_argument("--config", default=None, metavar="FILE", help="TOML file of EvalConfig keys")
        p.add_argument("--show-config", action="store_true", help="print every config key with type, default and doc")
        _add_flags(p, COMMON_FLAGS)
        if command == "compare":
            p.add_argument("--greedy", dest="greedy", action="store_const", const="true", default=argparse.SUPPRESS,
                           help=field_docs(EvalConfig)["greedy"].replace("false", "without it") + " [greedy]")
            _add_flags(p, COMPARE_FLAGS)
        else:
            _add_flags(p, SWEEP_FLAGS)
        p.add_argument("overrides", nargs="*", metavar="key=value", help="EvalConfig overrides (after --config and flags)")
    return parser


def parse_command(argv: Sequence[str]) -> tuple[str, argparse.Namespace]:
    """(sub-command, parsed arguments). Without a sub-command: `compare`, or `sweep` where the
    former `--phase-sweep` flag is given."""
    argv = list(argv)
    if not argv or argv[0] not in COMMANDS + ("-h", "--help"):
        if "--phase-sweep" in argv:
            argv = ["sweep", *[a for a in argv if a != "--phase-sweep"]]
        else:
            argv = ["compare", *argv]
    args = build_parser().parse_args(argv)
    return args.command, args


def config_from_args(args: argparse.Namespace) -> EvalConfig:
    """The EvalConfig of parsed arguments: defaults < --config FILE < flags < key=value."""
    flags = COMMON_FLAGS | COMPARE_FLAGS | SWEEP_FLAGS | {"--greedy": "greedy"}
    given = vars(args)
    from_flags = [f"{key}={given[key]}" for key in flags.values() if key in given]
    return load_config(EvalConfig, args.config, shell_overrides(EvalConfig, [*from_flags, *args.overrides]))


# ----------------------------------------------------------------------------- strategies and base


def load_bcp_strategy(run_dir: str, greedy: bool):
    """The trained head of a `train.py` run as a Strategy (newest readable checkpoint), and the
    run's config. BCP samples its horizon at the run's training temperature (`grpo.temperature`,
    the paper's protocol) unless `greedy`."""
    from bcp_jax import checkpoint
    from bcp_jax.evaluation import Strategy

    try:
        loaded = checkpoint.load_head(run_dir)
    except FileNotFoundError as error:
        raise ConfigError(f"bcp_run={run_dir!r}: {error}") from None
    config = loaded.config
    return Strategy("bcp", head=loaded.head, head_kind=config.head.kind, params=loaded.params,
                    temperature=config.grpo.temperature, greedy=greedy, trained_step=loaded.step), config


def resolve_base(cfg: EvalConfig, run_config) -> str:
    """The base policy evaluated: the bcp_run's own (a different `base` is refused), else `base`
    or flow."""
    if run_config is None:
        return cfg.base or "flow"
    # the head is evaluated on the base it was trained on
    if cfg.base and cfg.base != run_config.base_policy:
        raise ConfigError(f"base={cfg.base!r}, but bcp_run={cfg.bcp_run!r} was trained on base_policy="
                          f"{run_config.base_policy!r}; drop base (or pass the run's own)")
    return run_config.base_policy


def make_strategies(cfg: EvalConfig, base: str, bcp=None) -> list:
    """Strategy objects of `cfg.strategies` (names checked by EvalConfig.validate)."""
    from bcp_jax.evaluation import Strategy

    b = cfg.baselines
    out = []
    for i, name in enumerate(cfg.strategies):
        kind, horizon = parse_strategy_name(f"strategies[{i}]", name)
        if kind == "fixed":
            out.append(Strategy("fixed", horizon=horizon))
        elif kind == "random":
            out.append(Strategy("random"))
        elif kind == "action_trigger":
            out.append(Strategy("action_trigger", threshold=b.trigger_threshold))
        elif kind == "uncertainty":
            out.append(Strategy("uncertainty", samples=b.uncertainty_samples, threshold=b.uncertainty_threshold))
        elif kind == "aac":
            from bcp_jax.base import action_scale

            out.append(Strategy("aac", samples=b.aac_samples, alpha=b.aac_alpha,
                                action_scale=tuple(float(x) for x in action_scale(base))))
        elif kind == "bcp":
            out.append(bcp)
    return out


def first_horizon(strategy) -> int:
    """No phase shift: the first chunk is the strategy's own choice (at most H)."""
    return strategy.horizon if strategy.kind == "fixed" else 50


# ----------------------------------------------------------------------------- statistics


def paired_tests(rows: Sequence[dict], successes: dict[str, np.ndarray]) -> list[dict]:
    """McNemar's exact test of every BCP row against the fixed-50 row of one task.

    rows: the task's result rows (`strategy`, `kind`, `not_applicable`); successes: per-instance
    success `(n,)` by strategy name, on the same instances. Returns one entry per BCP row
    ({"a": bcp name, "b": "fixed-50", "n", "only_a", "only_b", "p_value", "difference" = SR_a - SR_b}),
    none without a fixed-50 row.
    """
    from bcp_jax.stats import mcnemar

    ran = [r for r in rows if not r.get("not_applicable")]
    if not any(r["strategy"] == "fixed-50" for r in ran):
        return []
    reference = successes["fixed-50"]
    return [{"a": r["strategy"], "b": "fixed-50", "n": int(len(reference)),
             **mcnemar(successes[r["strategy"]], reference)} for r in ran if r.get("kind") == "bcp"]


# Horizons by episode time (the "where do BCP's horizons fall" figure): decisions binned by the
# control step at which they were made, and by the horizon they chose.
TIME_BIN_STEPS = 25
HORIZON_BIN_EDGES = (0.5, 10.5, 20.5, 30.5, 40.5, 50.5)


def horizons_by_time(steps_chosen: np.ndarray, episode_length: int) -> dict:
    """Chosen horizons binned by episode time. steps_chosen `(B, D)` (0 where no decision was made)
    -> {"time_edges", "horizon_edges", "counts" (T, K) decisions per (time bin, horizon bin),
    "mean_horizon" (T,) mean chosen horizon per time bin (None where no decision)}."""
    steps_chosen = np.asarray(steps_chosen)
    start = np.cumsum(steps_chosen, axis=1) - steps_chosen  # control step at which each decision came
    made = steps_chosen > 0
    time_edges = np.arange(0, episode_length + TIME_BIN_STEPS, TIME_BIN_STEPS)
    counts, _, _ = np.histogram2d(start[made], steps_chosen[made], bins=[time_edges, np.asarray(HORIZON_BIN_EDGES)])
    totals = counts.sum(1)  # the horizon bins cover 1..50, every horizon a decision can choose
    sums, _ = np.histogram(start[made], bins=time_edges, weights=steps_chosen[made])
    mean = [float(s / t) if t else None for s, t in zip(sums, totals)]
    return {"time_edges": time_edges.tolist(), "horizon_edges": list(HORIZON_BIN_EDGES),
            "counts": counts.astype(int).tolist(), "mean_horizon": mean}


# ----------------------------------------------------------------------------- the two commands


def compile_rollouts(env, policy, strategies, candidates, keys, cfg: EvalConfig) -> list:
    """Each strategy's episode function compiled for one batch (`cfg.batch_size` episodes), the
    strategies compiling at once in `cfg.compile_workers` threads: XLA compiles outside the GIL, and
    with ten strategies a compare spends most of its time compiling (20-30 s each)."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    import jax

    from bcp_jax.evaluation import make_strategy_rollout

    # run_batched pads every batch to batch_size: one shape per strategy
    key_shape = jax.ShapeDtypeStruct((cfg.batch_size, *np.shape(keys)[1:]), np.asarray(keys).dtype)
    phase_shape = jax.ShapeDtypeStruct((cfg.batch_size,), np.int32)

    def build(strategy):
        run = make_strategy_rollout(env, policy.apply, policy.params, strategy, candidates,
                                    phase_values=[first_horizon(strategy)])
        return run.lower(key_shape, phase_shape).compile()

    workers = cfg.compile_workers or os.cpu_count() or 1
    if workers == 1 or len(strategies) <= 1:
        return [build(s) for s in strategies]
    with ThreadPoolExecutor(max_workers=min(workers, len(strategies))) as pool:
        return list(pool.map(build, strategies))


def compare_task(env, policy, strategies, candidates, keys, cfg: EvalConfig, t_infer: float, task: str,
                 on_row=lambda rows: None):
    """Rows of every strategy on the same instances; returns (rows, per-instance successes).
    `on_row(rows)` is called with the rows so far after each strategy (the caller saves them, so
    an evaluation stopped midway keeps the strategies it finished)."""
    from bcp_jax.base import is_stochastic
    from bcp_jax.evaluation import PAPER_INFERENCE_SECONDS, estimated_runtime
    from bcp_jax.stats import run_batched, wilson
    from bcp_jax.strategies import needs_stochastic_base

    rows, successes = [], {}
    # by position: Strategy holds arrays (the head's params), so no == between strategies
    applicable = [i for i, s in enumerate(strategies) if not (needs_stochastic_base(s.kind) and not is_stochastic(policy.spec))]
    tic = time.time()
    compiled = dict(zip(applicable, compile_rollouts(env, policy, [strategies[i] for i in applicable], candidates, keys, cfg)))
    print(f"  {task:14s} compiled {len(compiled)} rollouts in {time.time() - tic:.0f}s", flush=True)
    for index, strategy in enumerate(strategies):
        tic = time.time()
        if index not in compiled:
            # a deterministic base (ACT) gives identical samples: nothing to measure
            rows.append({"strategy": strategy.name, "kind": strategy.kind, "not_applicable": True,
                         "reason": f"needs a stochastic base; {policy.spec.kind} is deterministic"})
            on_row(rows)
            print(f"  {task:14s} {strategy.name:24s} n/a (the {policy.spec.kind} base is deterministic)")
            continue
        first = first_horizon(strategy)
        phases = np.full(len(keys), first, np.int32)
        out = run_batched(compiled[index], keys, phases, batch_size=cfg.batch_size)
        n = len(keys)
        k = float(out["success"].sum())
        lo, hi = wilson(k, n)
        # sampling strategies pay for their extra samples in inference time, not calls
        t_call = t_infer * max(1, strategy.samples)
        row = {
            "strategy": strategy.name,
            "kind": strategy.kind,
            "success_rate": k / n, "ci_lo": lo, "ci_hi": hi,
            "calls": float(out["calls"].mean()),
            "executed_steps": float(out["executed_steps"].mean()),
            "mean_horizon": float(out["mean_horizon"].mean()),
            "runtime_s": float(estimated_runtime(out["calls"], out["executed_steps"], t_call).mean()),
            "runtime_paper_s": float(estimated_runtime(out["calls"], out["executed_steps"],
                                                       PAPER_INFERENCE_SECONDS * max(1, strategy.samples)).mean()),
            "samples_per_call": strategy.samples,
            "seconds": time.time() - tic,
            # per instance, in instance order: paired re-analysis (across tasks, other tests)
            "successes": np.asarray(out["success"]).astype(int).tolist(),
            "horizons_by_time": horizons_by_time(out["steps_chosen"], env.episode_length),
        }
        if strategy.kind == "bcp":  # the head's size (paper Tables 7, 8 list trainable parameters)
            from bcp_jax.heads import count_params

            row["trainable_params"] = count_params(strategy.params)
            row["trained_step"] = strategy.trained_step
        rows.append(row)
        on_row(rows)
        successes[strategy.name] = np.asarray(out["success"])
        print(f"  {task:14s} {row['strategy']:24s} SR {row['success_rate']:.3f} [{lo:.3f}, {hi:.3f}]  "
              f"calls {row['calls']:.2f}  steps {row['executed_steps']:.1f}  E {row['mean_horizon']:.1f}  "
              f"runtime {row['runtime_s']:.2f}s / paper-t {row['runtime_paper_s']:.2f}s  ({row['seconds']:.0f}s)",
              flush=True)
    return rows, successes


def sweep_task(env, policy, candidates, keys, cfg: EvalConfig, task: str) -> dict:
    """Success of fixed E at every phase of `cfg.sweep` on the same instances, and the gap."""
    from bcp_jax.evaluation import Strategy, make_strategy_rollout
    from bcp_jax.stats import gap_statistics, run_batched

    horizon = cfg.sweep.horizon
    phases = cfg.sweep.phases()
    tic = time.time()
    run = make_strategy_rollout(env, policy.apply, policy.params, Strategy("fixed", horizon=horizon), candidates,
                                phase_values=phases)
    all_keys = np.concatenate([keys] * len(phases))
    all_phases = np.repeat(np.asarray(phases, np.int32), len(keys))
    out = run_batched(run, all_keys, all_phases, batch_size=cfg.batch_size)
    success = out["success"].reshape(len(phases), len(keys))
    gap = gap_statistics(success, seed=cfg.seed)
    original = float(success[-1].mean())
    print(f"{task}: E={horizon} original {original:.3f}, upper {gap['upper']:.3f} (phi={phases[gap['best_index']]}), "
          f"lower {gap['lower']:.3f} (phi={phases[gap['worst_index']]}), gap {gap['gap']:.3f} "
          f"[{gap['boot_lo']:.3f}, {gap['boot_hi']:.3f}], held-out gap {gap['held_out_gap']:.3f} "
          f"[{gap['held_out_lo']:.3f}, {gap['held_out_hi']:.3f}] ({time.time() - tic:.0f}s)", flush=True)
    return dict(phases=phases, success_by_phase=success.mean(1).tolist(), original=original,
                best_phase=phases[gap["best_index"]], worst_phase=phases[gap["worst_index"]], **gap)


# ----------------------------------------------------------------------------- videos


def trace_positions(states):
    """What a video replays: positions per control step (`trace_fn` of the rollout)."""
    return {"qpos": states.data.qpos, "mocap_pos": states.data.mocap_pos, "mocap_quat": states.data.mocap_quat}


def episode_trace(task: str, strategy: str, out: dict, i: int):
    """Episode `i` of a traced rollout's host output as an `EpisodeTrace` (its executed steps only)."""
    from envs_mjx.render import EpisodeTrace

    trace = out["trace"]
    steps = np.flatnonzero(np.asarray(trace.executed[i], bool))  # control-step slots the env applied
    states = {k: np.asarray(v[i]) for k, v in trace.states.items()}
    return EpisodeTrace.from_padded(
        task, strategy,
        **{k: np.concatenate([v[:1], v[steps + 1]]) for k, v in states.items()},
        replan=np.asarray(trace.replan[i])[steps], horizon=np.asarray(trace.horizon[i])[steps],
        chunk_index=np.asarray(trace.chunk_index[i])[steps], success=out["success"][i], executed_steps=len(steps))


def render_task(env, policy, strategies, candidates, keys, cfg: EvalConfig, task: str) -> list[dict]:
    """Videos of the first `cfg.render.episodes` instances: one per strategy and, with two or
    more strategies, one side by side, as MP4 and GIF in `<out>/videos/`. The episodes run as
    their own small traced batch (positions per step, pulled to the host once), on the same
    instances as the evaluation; with a sampling base the chunks drawn differ from the
    evaluation's (the noise is drawn per batch)."""
    import jax

    from bcp_jax.evaluation import make_strategy_rollout
    from bcp_jax.video import write_episode_videos

    n = cfg.render.episodes
    traces = {}
    for strategy in strategies:
        tic = time.time()
        first = first_horizon(strategy)
        run = make_strategy_rollout(env, policy.apply, policy.params, strategy, candidates, phase_values=[first],
                                    trace_fn=trace_positions)
        out = jax.device_get(run(keys[:n], np.full(n, first, np.int32)))
        traces[strategy.name] = [episode_trace(task, strategy.name, out, i) for i in range(n)]
        print(f"  {task:14s} {strategy.name:24s} {n} traced episode(s) ({time.time() - tic:.0f}s)", flush=True)
    video_dir = os.path.join(cfg.out, "videos")
    made = []
    for i in range(n):
        episode = [traces[s.name][i] for s in strategies]
        r = cfg.render
        files = write_episode_videos(video_dir, env.mj_model, episode, stem=f"{task}_ep{i}", width=r.width,
                                     height=r.height, gif_width=r.gif_width, gif_height=r.gif_height,
                                     timeline_steps=env.episode_length)
        made.append({"instance": i,
                     "success": {t.strategy: t.success for t in episode},
                     "replans": {t.strategy: int(t.replan.sum()) for t in episode},
                     "files": sorted(os.path.relpath(p, cfg.out) for p in files.values())})
    print(f"  {task:14s} videos: {', '.join(f for m in made for f in m['files'] if f.endswith('.gif'))}", flush=True)
    return made


# ----------------------------------------------------------------------------- main


def evaluate(command: str, cfg: EvalConfig) -> dict:
    """Runs `compare` or `sweep` for `cfg` and writes results.json, table.md, plots (and videos);
    returns the results."""
    from bcp_jax.xla_cpu import avoid_cpu_lapack_deadlock, deadlock_possible

    avoid_cpu_lapack_deadlock(deadlock_possible(cfg.setting, cfg.batch_size))  # before the first computation
    if command == "sweep" and cfg.render.episodes:
        raise ConfigError(f"render.episodes={cfg.render.episodes}: videos are made by `eval.py compare` only")
    if command == "compare" and cfg.render.episodes:
        from envs_mjx.render import select_gl_backend

        try:
            select_gl_backend()  # before anything compiles: fail early, saying what to install
        except RuntimeError as error:
            raise ConfigError(f"render.episodes={cfg.render.episodes}: {error}") from None
    import jax
    import jax.numpy as jnp

    import envs_mjx
    from bcp_jax import checkpoint
    from bcp_jax.base import load_policy
    from bcp_jax.io import atomic_write_bytes, atomic_write_json
    from bcp_jax.evaluation import measure_inference_seconds

    candidates = cfg.candidates
    bcp, run_config = None, None
    if cfg.bcp_run:
        if command == "compare" and "bcp" in cfg.strategies:
            bcp, run_config = load_bcp_strategy(cfg.bcp_run, cfg.greedy)
        else:
            try:
                run_config = checkpoint.load_run_config(cfg.bcp_run)
            except FileNotFoundError as error:
                raise ConfigError(f"bcp_run={cfg.bcp_run!r}: {error}") from None
        candidates = run_config.horizons.candidates
    base = resolve_base(cfg, run_config)
    try:
        policy = load_policy(base, expect={"horizon": 50, "action_dim": envs_mjx.ACTION_DIM,
                                           "obs_shapes": envs_mjx.OBS_SPEC})
    except FileNotFoundError as error:
        raise ConfigError(f"base={base!r}: {error}") from None
    strategies = make_strategies(cfg, base, bcp) if command == "compare" else []
    os.makedirs(cfg.out, exist_ok=True)
    print(f"eval.py {command}: base policy {base} ({policy.spec.kind}); device {jax.devices()[0].device_kind}; "
          f"{cfg.episodes} episodes per row, setting {cfg.setting}", flush=True)

    keys = np.asarray(jax.random.key_data(jax.random.split(jax.random.key(cfg.seed), cfg.episodes)))
    from bcp_jax.base.export import read_policy_manifest

    # which artifact, exactly: rows of separate evaluations are paired only on the same base
    results = {"command": command, "config": to_dict(cfg), "base": base,
               "base_sha256": read_policy_manifest(base).get("sha256"), "device_kind": jax.devices()[0].device_kind,
               "candidates": list(candidates),
               "bcp_run_config": to_dict(run_config) if run_config is not None else None, "tasks": {}}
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
                # results.json after every strategy, marked incomplete until write_outputs
                results["tasks"][task] = {**task_rows, "rows": list(rows)}
                atomic_write_json(os.path.join(cfg.out, "results.json"), {**results, "complete": False})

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
    write_outputs(results, command, cfg, atomic_write_json, atomic_write_bytes)
    return results


def main(argv: Sequence[str] | None = None) -> int:
    command, args = parse_command(sys.argv[1:] if argv is None else argv)
    if args.show_config:
        print(describe_config(EvalConfig))
        return 0
    from bcp_jax.checkpoint import RunError

    try:
        cfg = config_from_args(args)  # validated before anything compiles
        evaluate(command, cfg)
    except ConfigError as error:  # a bad key or value: say which, without a traceback
        print(f"eval.py: config error: {error}", file=sys.stderr)
        return 2
    except RunError as error:  # a run directory without a readable checkpoint
        print(f"eval.py: {error}", file=sys.stderr)
        return 2
    return 0


# ----------------------------------------------------------------------------- outputs


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def write_outputs(results: dict, command: str, cfg: EvalConfig, atomic_write_json, atomic_write_bytes) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    atomic_write_json(os.path.join(cfg.out, "results.json"), results)
    lines = []
    if command == "sweep":
        from scipy import stats as scipy_stats

        lines.append("| task | Original (phi=E) | Upper | Lower | Gap [95% CI] | held-out gap [95% CI] | best phi | worst phi |")
        lines.append("|---|---|---|---|---|---|---|---|")
        fig, ax = plt.subplots(figsize=(7, 3.5))
        best = []
        for task, r in results["tasks"].items():
            lines.append(f"| {task} | {r['original']:.3f} | {r['upper']:.3f} | {r['lower']:.3f} | {r['gap']:.3f} "
                         f"[{r['boot_lo']:.3f}, {r['boot_hi']:.3f}] | {r['held_out_gap']:.3f} "
                         f"[{r['held_out_lo']:.3f}, {r['held_out_hi']:.3f}] | {r['best_phase']} | {r['worst_phase']} |")
            ax.plot(r["phases"], r["success_by_phase"], marker=".", label=task)
            best.append(r["best_phase"])
        ax.set_xlabel("phase phi (actions in the first chunk)")
        ax.set_ylabel("success rate")
        ax.set_title(f"phase sweep, fixed E={cfg.sweep.horizon}")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        atomic_write_bytes(os.path.join(cfg.out, "phase_sweep.png"), _png(fig))
        if len(best) >= 2:  # paper appendix: best phases against uniform over phase bins
            bins = 5
            counts = np.histogram(best, bins=bins, range=(0.5, cfg.sweep.horizon + 0.5))[0]
            chi2, p_value = scipy_stats.chisquare(counts)
            lines.append(f"\nBest phases {best} in {bins} bins {counts.tolist()}: chi2={chi2:.2f}, p={p_value:.3f} "
                         "(uniformity test, paper: chi2=5.00, p=0.287)")
    else:
        lines.append("| task | strategy | SR [95% CI] | calls | exec. steps | mean E | runtime (s, measured t_infer) | runtime (s, paper 938.10 ms) |")
        lines.append("|---|---|---|---|---|---|---|---|")
        fig, ax = plt.subplots(figsize=(6, 4))
        plotted_runtimes = []  # the points drawn, for the runtime axis
        for task, r in results["tasks"].items():
            for row in r["rows"]:
                if row.get("not_applicable"):
                    lines.append(f"| {task} | {row['strategy']} | n/a ({row['reason']}) | | | | | |")
                    continue
                lines.append(f"| {task} | {row['strategy']} | {row['success_rate']:.3f} [{row['ci_lo']:.3f}, {row['ci_hi']:.3f}] "
                             f"| {row['calls']:.2f} | {row['executed_steps']:.1f} | {row['mean_horizon']:.1f} "
                             f"| {row['runtime_s']:.2f} | {row['runtime_paper_s']:.2f} |")
                ax.errorbar(row["runtime_paper_s"], row["success_rate"],
                            yerr=[[row["success_rate"] - row["ci_lo"]], [row["ci_hi"] - row["success_rate"]]],
                            marker="o", capsize=3, label=f"{task}: {row['strategy']}")
                plotted_runtimes.append(row["runtime_paper_s"])
        paired = [(task, p) for task, r in results["tasks"].items() for p in r.get("paired", [])]
        if paired:
            lines.append("\nPaired test on the same instances (exact McNemar):\n")
            lines.append("| task | A | B | SR_A - SR_B | only A succeeds | only B succeeds | p |")
            lines.append("|---|---|---|---|---|---|---|")
            for task, p in paired:
                lines.append(f"| {task} | {p['a']} | {p['b']} | {p['difference']:+.3f} | {p['only_a']} | {p['only_b']} "
                             f"| {p['p_value']:.3g} |")
        log_x = set_runtime_axis(ax, plotted_runtimes)
        ax.set_xlabel("estimated runtime per episode (s, paper's t_infer" + (", log scale)" if log_x else ")"))
        ax.set_ylabel("success rate")
        ax.set_title("success vs runtime (paper Fig. 4)")
        ax.grid(True, alpha=0.3, which="both")
        ax.legend(fontsize=6)
        fig.tight_layout()
        atomic_write_bytes(os.path.join(cfg.out, "sr_vs_runtime.png"), _png(fig))
    table = "\n".join(lines) + "\n"
    atomic_write_bytes(os.path.join(cfg.out, "table.md"), table.encode())
    print(table)
    print(f"wrote {cfg.out}/results.json, table.md and plots" + (" and videos/" if cfg.render.episodes else ""))


if __name__ == "__main__":
    sys.exit(main())
