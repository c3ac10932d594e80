"""bcp-jax training command line.

    python train.py [--config configs/default.toml] [key=value ...]
        the main job: train the BCP head with GRPO on a frozen base policy (same as `bcp`)

Sub-commands:
  python train.py bcp   --config configs/default.toml [key=value ...]
      train the continuation head on ``task`` with a fixed-horizon reference rollout; the base
      policy (``base_policy``: a shipped name or an export directory) is trained first when a
      shipped name has no artifact. Orbax checkpoints in ``<out_dir>/checkpoints`` (resumes),
      metrics in ``<out_dir>/metrics.jsonl``, curves in ``<out_dir>/training.png``.
  python train.py base  --config configs/base.toml [key=value ...]
      collect scripted-expert demos if ``demos.dir`` has none, train a base policy by behaviour
      cloning (``model.kind=flow`` or ``act``) with orbax checkpoints (resumes), save the loss curve
      (``<out_dir>/loss.png``) and export it with jax.export (``<out_dir>/export`` or ``export_dir``).
  python train.py demos --config configs/base.toml [key=value ...]
      only collect the demos.

Examples:
  python train.py base --config configs/base.toml model.kind=act
  python train.py base --config configs/base.toml optim.steps=500 demos.episodes_per_task=16
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Sequence

from bcp_jax.xla_cpu import avoid_cpu_lapack_deadlock


def _plot_loss(history: list[dict], path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bcp_jax.base.demos import atomic_write_bytes
    import io

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([h["step"] for h in history], [h["loss"] for h in history], marker=".")
    ax.set_xlabel("training step")
    ax.set_ylabel("loss (mean over chunk of steps)")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def _ensure_demos(cfg, log):
    """Load demos for cfg.demos.tasks, collecting whatever is missing first."""
    import envs_mjx
    from bcp_jax.base import demos as demos_lib

    tasks = tuple(cfg.demos.tasks) or tuple(envs_mjx.list_tasks())
    man = demos_lib.read_manifest(cfg.demos.dir)
    if man and man.get("config", {}).get("expert_reads", "true") != cfg.demos.expert_reads:
        raise ValueError(f"demos in {cfg.demos.dir} have expert_reads="
                         f"{man['config'].get('expert_reads', 'true')!r}, config asks for {cfg.demos.expert_reads!r}: "
                         f"pick another demos.dir (or relabel: train.py demos --relabel-from)")
    have = set(man["tasks"]) if man and man.get("horizon") == cfg.model.horizon else set()
    missing = [t for t in tasks if t not in have]
    if missing:
        import dataclasses

        log(f"collecting demos for {missing} into {cfg.demos.dir}")
        sub = dataclasses.replace(cfg.demos, tasks=tuple(missing))
        demos_lib.collect_demos(sub, cfg.model.horizon, progress=log)  # merges into the manifest
    return demos_lib.load_demos(cfg.demos.dir, tasks, horizon=cfg.model.horizon)


def cmd_demos(args) -> int:
    from bcp_jax.base.config import load_base_config

    cfg = load_base_config(args.config, args.overrides)
    avoid_cpu_lapack_deadlock(cfg.demos.setting == "randomized")  # before the first computation
    if args.relabel_from:
        from bcp_jax.base.demos import relabel_demos

        if cfg.demos.expert_reads != "noisy":
            raise ValueError(f"--relabel-from makes expert-chunker labels: set demos.expert_reads=noisy "
                             f"(got {cfg.demos.expert_reads!r})")
        relabel_demos(args.relabel_from, cfg.demos.dir, cfg.model.horizon, cfg.demos.tasks or None, progress=print)
    demos = _ensure_demos(cfg, print)
    print(f"{demos.actions.shape[0]} pairs from tasks {demos.manifest['loaded_tasks']} in {cfg.demos.dir}")
    return 0


def cmd_base(args) -> int:
    from tqdm import tqdm

    from bcp_jax.base.config import load_base_config
    from bcp_jax.base.trainer import export_trained, train_base

    cfg = load_base_config(args.config, args.overrides)  # validated before anything compiles
    avoid_cpu_lapack_deadlock(cfg.demos.setting == "randomized")
    t0 = time.time()
    demos = _ensure_demos(cfg, tqdm.write)
    tqdm.write(f"demos: {demos.actions.shape[0]} pairs, tasks {demos.manifest['loaded_tasks']} "
               f"({time.time() - t0:.0f}s)")
    bar = tqdm(total=cfg.optim.steps, desc=f"BC {cfg.model.kind}", unit="step", dynamic_ncols=True)

    def progress(step, metrics):
        bar.n = step
        bar.set_postfix(loss=f"{metrics['loss']:.4f}", gnorm=f"{metrics['grad_norm']:.2f}")
        bar.refresh()

    result = train_base(cfg, demos, progress)
    bar.close()
    out_dir = cfg.resolved_out_dir()
    png = os.path.join(out_dir, "loss.png")
    _plot_loss(result.history, png, f"{cfg.model.kind} base policy: BC loss")
    print(f"loss curve: {png}; final loss {result.history[-1]['loss']:.4f} at step {result.history[-1]['step']}")
    if not args.no_export:
        man = export_trained(cfg, result, demos)
        print(f"exported to {cfg.resolved_export_dir()} (platforms {man['platforms']}, spec {man['spec']['kind']}, "
              f"H={man['spec']['horizon']}, N={man['spec']['num_tokens']}, d_v={man['spec']['token_dim']})")
    print(f"done in {time.time() - t0:.0f}s")
    return 0


def _ensure_base_policy(cfg, log):
    """The frozen base policy named by ``cfg.base_policy``; trains and exports it first if it is a
    shipped name ("flow", "act") whose artifact is missing."""
    import envs_mjx
    from bcp_jax.base import load_policy, resolve_policy_path

    expect = {"horizon": cfg.horizons.prediction_horizon, "action_dim": envs_mjx.ACTION_DIM,
              "obs_shapes": envs_mjx.OBS_SPEC}
    name = cfg.base_policy
    try:
        resolve_policy_path(name)
    except FileNotFoundError:
        if name not in ("flow", "act"):
            raise
        trained = os.path.join("runs", "base", name, "export")
        if not os.path.isdir(trained):
            log(f"no exported '{name}' base policy found: training one first (train.py base model.kind={name})")
            if cmd_base(argparse.Namespace(config="configs/base.toml", no_export=False,
                                           overrides=[f"model.kind={name}", f"export_dir={trained}",
                                                      f"model.horizon={cfg.horizons.prediction_horizon}"])):
                raise RuntimeError("base-policy training failed")
        name = trained
    policy = load_policy(name, expect=expect)
    if cfg.task not in policy.spec.tasks:
        raise ValueError(f"base policy '{cfg.base_policy}' was trained on tasks {list(policy.spec.tasks)}, "
                         f"not on task={cfg.task!r}")
    return policy, name


def cmd_bcp(args) -> int:
    """Train the BCP head with GRPO on a frozen base policy (resumes from <out_dir>/checkpoints)."""
    import jax
    import numpy as np
    from tqdm import tqdm

    import envs_mjx
    from bcp_jax import checkpoint
    from bcp_jax.base.demos import atomic_write_bytes
    from bcp_jax.base.export import read_policy_manifest
    from bcp_jax.config import BCPConfig, ConfigError, load_config
    from bcp_jax.trainer import make_train_step

    cfg = load_config(BCPConfig, args.config, args.overrides)  # validated before anything compiles
    avoid_cpu_lapack_deadlock(cfg.setting == "randomized")
    if cfg.task not in envs_mjx.list_tasks():
        raise ConfigError(f"task={cfg.task!r} is not allowed; allowed: {', '.join(envs_mjx.list_tasks())}")
    t0 = time.time()
    policy, base_path = _ensure_base_policy(cfg, tqdm.write)
    env = envs_mjx.make(cfg.task, cfg.setting)
    init, train_step, head = make_train_step(cfg, env, policy.apply, policy.params, cfg.grpo.instances_per_step)

    os.makedirs(cfg.out_dir, exist_ok=True)
    manifest_path = os.path.join(cfg.out_dir, checkpoint.MANIFEST)
    if os.path.exists(manifest_path):
        checkpoint.check_manifest_matches(checkpoint.read_manifest(cfg.out_dir), cfg, cfg.out_dir)
    checkpoint.write_manifest(cfg.out_dir, cfg, read_policy_manifest(base_path),
                              num_envs=cfg.grpo.instances_per_step * cfg.grpo.group_size)
    checkpoints = checkpoint.manager(cfg.out_dir)
    state = init(jax.random.key(cfg.seed))
    restored = checkpoint.restore_latest(checkpoints, state)
    if restored is not None:
        state = restored
        tqdm.write(f"resuming {cfg.out_dir} from step {int(state.step)}")
    metrics_path = os.path.join(cfg.out_dir, "metrics.jsonl")
    history = []
    if os.path.exists(metrics_path):
        with open(metrics_path) as f:
            lines = f.read().splitlines()
        for line in lines:
            try:
                row = json.loads(line)
            except json.JSONDecodeError:  # a line torn by a kill mid-write
                continue
            if row.get("step", 0) <= int(state.step):
                history.append(row)
        # Keep the log consistent with the restored checkpoint: steps after it will be redone.
        atomic_write_bytes(metrics_path, "".join(json.dumps(row) + "\n" for row in history).encode())
    tqdm.write(f"BCP on {cfg.task} ({cfg.setting}): {cfg.grpo.instances_per_step} instances x G={cfg.grpo.group_size}, "
               f"candidates {list(cfg.horizons.candidates)}, head {cfg.head.kind}; compiling the train step "
               f"(rollout + update in one jit) ...")
    step_fn = jax.jit(train_step)
    bar = tqdm(total=cfg.optim.train_steps, initial=int(state.step), desc="BCP", unit="step", dynamic_ncols=True)
    while int(state.step) < cfg.optim.train_steps:
        tic = time.time()
        state, metrics = step_fn(state)
        row = {"step": int(state.step), "seconds": time.time() - tic,
               **{name: float(value) for name, value in metrics.items()}}
        history.append(row)
        with open(metrics_path, "a") as f:  # one line per step; a torn last line is skipped on resume
            f.write(json.dumps(row) + "\n")
        bar.update(1)
        bar.set_postfix(SR=f"{row['charts/success_rate']:.2f}", ref=f"{row['charts/reference_success_rate']:.2f}",
                        calls=f"{row['charts/calls']:.1f}", E=f"{row['charts/mean_horizon']:.1f}")
        if int(state.step) % cfg.checkpoint_every == 0 or int(state.step) == cfg.optim.train_steps:
            checkpoint.save_state(checkpoints, state)
    bar.close()
    checkpoints.wait_until_finished()
    if history:
        png = os.path.join(cfg.out_dir, "training.png")
        atomic_write_bytes(png, _training_plot(history, f"BCP on {cfg.task}"))
        last = history[-1]
        print(f"step {last['step']}: success {last['charts/success_rate']:.3f} (reference "
              f"{last['charts/reference_success_rate']:.3f}), calls {last['charts/calls']:.2f} (reference "
              f"{last['charts/reference_calls']:.2f}), mean horizon {last['charts/mean_horizon']:.1f}; curves: {png}")
    print(f"done in {time.time() - t0:.0f}s; head checkpoints in {cfg.out_dir}/checkpoints")
    return 0


def _training_plot(history: list[dict], title: str) -> bytes:
    import io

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
            ax.plot(steps, [row[name] for row in history], label=name.split("/")[-1])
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="train.py", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("base", help="train (and export) a base policy by behaviour cloning")
    p.add_argument("--config", default="configs/base.toml", help="TOML file of BaseTrainConfig")
    p.add_argument("--no-export", action="store_true", help="skip the jax.export artifact")
    p.add_argument("overrides", nargs="*", help="section.key=value overrides")
    p.set_defaults(func=cmd_base)
    p = sub.add_parser("bcp", help="train the BCP head with GRPO on a frozen base policy")
    p.add_argument("--config", default="configs/default.toml", help="TOML file of BCPConfig")
    p.add_argument("overrides", nargs="*", help="section.key=value overrides")
    p.set_defaults(func=cmd_bcp)
    p = sub.add_parser("demos", help="collect scripted-expert demos only")
    p.add_argument("--config", default="configs/base.toml")
    p.add_argument("--relabel-from", default="", help="demo dir (expert_reads=true) to relabel with the "
                   "expert chunker's noisy-observation plans into demos.dir (needs demos.expert_reads=noisy)")
    p.add_argument("overrides", nargs="*")
    p.set_defaults(func=cmd_demos)
    return parser


COMMANDS = ("bcp", "base", "demos")


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # `python train.py [--config F] [key=value ...]` is the main job: BCP (training the base
    # policy first when its artifact is missing).
    if not argv or argv[0] not in COMMANDS + ("-h", "--help"):
        argv = ["bcp", *argv]
    args = build_parser().parse_args(argv)
    from bcp_jax.config import ConfigError

    try:
        return args.func(args)
    except ConfigError as error:  # a bad key or value: say which, without a traceback
        print(f"train.py: config error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
