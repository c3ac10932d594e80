"""bcp-jax training command line (`python train.py ...` or the `bcp-train` console script).

    python train.py [--config configs/default.toml] [key=value ...]
        the main job: train the BCP head with GRPO on a frozen base policy (same as `bcp`)

Sub-commands:
  python train.py bcp   --config configs/default.toml [key=value ...]
      train the continuation head on ``task`` with a fixed-horizon reference rollout; the base
      policy (``base_policy``: a shipped name or an export directory) is trained first when a
      shipped name has no artifact. Orbax checkpoints in ``<out_dir>/checkpoints`` (resumes),
      metrics in ``<out_dir>/metrics.jsonl``, curves in ``<out_dir>/training.png``. A resume must
      have the run's own config (only optim.train_steps, checkpoint_every, out_dir and --time-limit
      may change) and base policy; ``--fresh`` moves an earlier run to ``<out_dir>/previous_runs/``.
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
import os
import sys
import time
from typing import Sequence

from bcp_jax.xla_cpu import avoid_cpu_lapack_deadlock, deadlock_possible

START_TIME = time.time()  # --time-limit counts from the process start (imports and compiles included)
PROG = "train.py"  # how messages name the command (also what `bcp-train` runs)


def _plot_loss(history: list[dict], path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bcp_jax.io import atomic_write_bytes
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


class _StepBar:
    """A tqdm bar drawn from the first step a training loop reports (`show(step, **postfix)`).
    Created then, not before: a run refused before its first step leaves its one error line alone
    on the terminal, and the rate (and so the ETA) counts from the first reported step. From step 0,
    a resumed run's bar would spread this process's time over the resumed steps too and read low
    (2.11 s/step where the steps took 2.7 s), and a fresh run's would count the first compile."""

    def __init__(self, total: int, desc: str):
        self.total, self.desc, self.bar = total, desc, None

    def show(self, step: int, **postfix) -> None:
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, initial=step, desc=self.desc, unit="step", dynamic_ncols=True)
        self.bar.n = step
        self.bar.set_postfix(**postfix)  # refreshes the bar

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _step_bar(total: int, desc: str):
    """A `_StepBar` and its `show` callback."""
    bar = _StepBar(total, desc)
    return bar, bar.show


def _missing_demo_tasks(cfg, setting: str) -> list[str]:
    """The tasks of cfg.demos (`task_names()`) that ``<demos.dir>/<setting>`` has no demos of at
    cfg.model.horizon. Reads the manifest only, so it runs before the backend starts."""
    from bcp_jax.base import demos as demos_lib

    directory = cfg.demos.setting_dir(setting)
    man = demos_lib.read_manifest(directory)
    if man and man.get("config", {}).get("expert_reads", "true") != cfg.demos.expert_reads:
        raise ValueError(f"demos in {directory} have expert_reads="
                         f"{man['config'].get('expert_reads', 'true')!r}, config asks for {cfg.demos.expert_reads!r}: "
                         f"pick another demos.dir (or relabel: train.py demos --relabel-from)")
    have = set(man["tasks"]) if man and man.get("horizon") == cfg.model.horizon and man.get("setting") == setting else set()
    return [t for t in cfg.demos.task_names() if t not in have]


def _demos_may_deadlock(cfg) -> bool:
    """Whether collecting what `cfg.demos` lacks (`demos.batch_envs` expert episodes a batch, in each
    setting with a task missing) can hit XLA:CPU's deadlock (bcp_jax/xla_cpu.py). Demos already on
    disk need no rollout, so BC training on them keeps the whole XLA:CPU pool."""
    return any(deadlock_possible(setting, cfg.demos.batch_envs) and _missing_demo_tasks(cfg, setting)
               for setting in cfg.demos.settings)


def _ensure_demos(cfg, log):
    """Load demos for cfg.demos.tasks in every setting of cfg.demos.settings (one ``DemoSet``
    mixing them), collecting whatever is missing first."""
    import dataclasses

    from bcp_jax.base import demos as demos_lib

    for setting in cfg.demos.settings:
        missing = _missing_demo_tasks(cfg, setting)
        if missing:
            directory = cfg.demos.setting_dir(setting)
            log(f"collecting {setting} demos for {missing} into {directory}")
            sub = dataclasses.replace(cfg.demos, tasks=tuple(missing), settings=(setting,), setting_weights=())
            demos_lib.collect_demos(sub, cfg.model.horizon, progress=log)  # merges into the manifest
    return demos_lib.load_demo_mix(cfg.demos, cfg.demos.task_names(), horizon=cfg.model.horizon)


def cmd_demos(args) -> int:
    from bcp_jax.base.config import load_base_config

    cfg = load_base_config(args.config, args.overrides)
    avoid_cpu_lapack_deadlock(_demos_may_deadlock(cfg))  # before the first computation
    if args.relabel_from:
        from bcp_jax.base.demos import relabel_demos

        if cfg.demos.expert_reads != "noisy":
            raise ValueError(f"--relabel-from makes expert-chunker labels: set demos.expert_reads=noisy "
                             f"(got {cfg.demos.expert_reads!r})")
        for setting in cfg.demos.settings:  # <relabel_from>/<setting> -> <demos.dir>/<setting>
            relabel_demos(os.path.join(args.relabel_from, setting), cfg.demos.setting_dir(setting),
                          cfg.model.horizon, cfg.demos.tasks or None, progress=print)
    demos = _ensure_demos(cfg, print)
    print(f"{demos.actions.shape[0]} pairs {demos.pairs_per_setting()} from tasks {demos.manifest['loaded_tasks']} in {cfg.demos.dir}")
    return 0


def train_and_export_base(overrides: Sequence[str], config: str = "configs/base.toml", export: bool = True,
                          time_limit: float | None = None) -> dict | None:
    """`train.py base`: demos (collected if missing) -> BC training (resumes) -> loss curve -> export."""
    from tqdm import tqdm

    from bcp_jax.base.config import load_base_config
    from bcp_jax.base.trainer import export_trained, train_base

    cfg = load_base_config(config, overrides)  # validated before anything compiles
    avoid_cpu_lapack_deadlock(_demos_may_deadlock(cfg))
    t0 = time.time()
    demos = _ensure_demos(cfg, tqdm.write)
    tqdm.write(f"demos: {demos.actions.shape[0]} pairs {demos.pairs_per_setting()}, tasks {demos.manifest['loaded_tasks']}, "
               f"batch shares {dict(zip(cfg.demos.settings, cfg.demos.weights()))} ({time.time() - t0:.0f}s)")
    bar, show = _step_bar(cfg.optim.steps, f"BC {cfg.model.kind}")

    def progress(step, metrics):
        show(step, loss=f"{metrics['loss']:.4f}", gnorm=f"{metrics['grad_norm']:.2f}")

    deadline = None if time_limit is None else START_TIME + time_limit
    result = train_base(cfg, demos, progress, deadline=deadline)
    bar.close()
    if result.history and result.history[-1]["step"] < cfg.optim.steps:
        print(f"stopped at the time limit after step {result.history[-1]['step']} of {cfg.optim.steps} "
              f"(checkpoint in {cfg.resolved_out_dir()}/checkpoints); rerun the same command to resume")
        return None
    out_dir = cfg.resolved_out_dir()
    png = os.path.join(out_dir, "loss.png")
    _plot_loss(result.history, png, f"{cfg.model.kind} base policy: BC loss")
    print(f"loss curve: {png}; final loss {result.history[-1]['loss']:.4f} at step {result.history[-1]['step']}")
    man = None
    if export:
        man = export_trained(cfg, result, demos)
        print(f"exported to {cfg.resolved_export_dir()} (platforms {man['platforms']}, spec {man['spec']['kind']}, "
              f"H={man['spec']['horizon']}, N={man['spec']['num_tokens']}, d_v={man['spec']['token_dim']})")
    print(f"done in {time.time() - t0:.0f}s")
    return man


def cmd_base(args) -> int:
    if args.show_config:
        from bcp_jax.base.config import BaseTrainConfig
        from bcp_jax.config import describe_config

        print(describe_config(BaseTrainConfig))
        return 0
    _check_time_limit(args.time_limit)
    train_and_export_base(args.overrides, args.config, export=not args.no_export, time_limit=args.time_limit)
    return 0


def _ensure_base_policy(cfg, log):
    """The frozen base policy named by ``cfg.base_policy``; trains and exports it first if it is a
    shipped name ("flow", "act") whose artifact is missing."""
    import envs_mjx
    from bcp_jax.base import load_policy, resolve_policy_path
    from bcp_jax.checkpoint import RunError

    expect = {"horizon": cfg.horizons.prediction_horizon, "action_dim": envs_mjx.ACTION_DIM,
              "obs_shapes": envs_mjx.OBS_SPEC}
    name = cfg.base_policy
    try:
        resolve_policy_path(name)
    except FileNotFoundError:
        if name not in ("flow", "act"):
            raise RunError(f"base_policy={name!r}: no exported base policy there (give a shipped name, "
                           f"flow or act, or a directory written by `train.py base`)") from None
        trained = os.path.join("runs", "base", name, "export")
        if not os.path.isdir(trained):
            log(f"no exported '{name}' base policy found: training one first (train.py base model.kind={name})")
            train_and_export_base([f"model.kind={name}", f"export_dir={trained}",
                                   f"model.horizon={cfg.horizons.prediction_horizon}"])
        name = trained
    try:
        policy = load_policy(name, expect=expect)
    except (OSError, ValueError, KeyError, TypeError) as error:  # a broken manifest, changed bytes, another H
        raise RunError(f"base_policy={cfg.base_policy!r}: cannot load it: {_one_line(error)}") from None
    if cfg.task not in policy.spec.tasks:
        raise RunError(f"base policy '{cfg.base_policy}' was trained on tasks {list(policy.spec.tasks)}, "
                       f"not on task={cfg.task!r}")
    return policy, name


def _one_line(error: BaseException) -> str:
    """An exception as one line (its lines joined, the detail is often below the first), or for a
    KeyError the entry that is missing."""
    if isinstance(error, KeyError):
        return f"missing entry {error}"
    text = " ".join(line.strip() for line in str(error).strip().splitlines() if line.strip())
    return (text[:500] + " ...") if len(text) > 500 else (text or type(error).__name__)


def _check_time_limit(time_limit: float | None) -> None:
    from bcp_jax.config import check_finite_range

    if time_limit is not None:
        check_finite_range("--time-limit", time_limit, low=0.0, low_open=True)


def _start_distributed() -> None:
    """jax.distributed.initialize(), its failure (no cluster found) as a one-line RunError."""
    import jax

    from bcp_jax.checkpoint import RunError

    try:
        jax.distributed.initialize()
    except Exception as error:  # jax raises ValueError or RuntimeError, with a long text
        raise RunError(f"--distributed: jax.distributed.initialize() failed ({_one_line(error)}); it needs a "
                       "cluster that jax detects (SLURM, Open MPI, Cloud TPU) or JAX_COORDINATOR_ADDRESS, "
                       "JAX_NUM_PROCESSES and JAX_PROCESS_ID; on one host, leave --distributed out") from None


def has_accelerator() -> bool:
    import jax

    return jax.default_backend() != "cpu"


def _bcp_may_deadlock(cfg) -> bool:
    """Whether cfg's rollouts (one batch of episodes x seeds envs: seeds are vmapped) can hit
    XLA:CPU's deadlock (bcp_jax/xla_cpu.py)."""
    return deadlock_possible(cfg.setting, cfg.grpo.episodes_per_step() * cfg.seeds)


def _bcp_config(args):
    """The BCPConfig `train.py bcp` runs (validated before anything compiles), with XLA:CPU's
    one-thread workaround applied, when its rollouts need it, before the first computation.
    Without --config the file depends on the backend (configs/default.toml with an accelerator,
    else configs/cpu.toml), and asking for the backend starts it: so the workaround is decided for
    the CPU fallback first (with an accelerator it narrows only the host's XLA:CPU pool)."""
    from bcp_jax.config import BCPConfig, ConfigError, load_config

    if args.config is not None:
        cfg = load_config(BCPConfig, args.config, args.overrides)
        avoid_cpu_lapack_deadlock(_bcp_may_deadlock(cfg))
        return cfg
    try:
        avoid_cpu_lapack_deadlock(_bcp_may_deadlock(load_config(BCPConfig, "configs/cpu.toml", args.overrides)))
    except ConfigError:
        pass  # a bad override: the load below reports it, after saying which file runs
    if has_accelerator():  # its rollouts run there, not on XLA:CPU
        return load_config(BCPConfig, "configs/default.toml", args.overrides)
    # measured: 2 min 48 s wall, 216 s of CPU time, on a 2-core CPU (a ~70 s compile, then ~9 s a step)
    print("train.py: no accelerator found, so this runs configs/cpu.toml (16 envs, 10 steps, about 3 "
          "minutes on a 2-core CPU); for the paper's config anyway: python train.py --config "
          "configs/default.toml", flush=True)
    return load_config(BCPConfig, "configs/cpu.toml", args.overrides)


def cmd_bcp(args) -> int:
    """Train the BCP head with GRPO on a frozen base policy (resumes from <out_dir>/checkpoints)."""
    from bcp_jax.config import BCPConfig, ConfigError, describe_config

    if args.show_config:
        print(describe_config(BCPConfig))
        return 0
    _check_time_limit(args.time_limit)
    if args.distributed:  # multi-host: one process per host, coordinated by the cluster's environment
        _start_distributed()
    import jax

    cfg = _bcp_config(args)
    episodes = cfg.grpo.episodes_per_step()
    from tqdm import tqdm

    import envs_mjx  # after the first line: mujoco prints on import
    from bcp_jax import checkpoint
    from bcp_jax.base.export import read_policy_manifest
    from bcp_jax.run_loop import train

    if cfg.task not in envs_mjx.list_tasks():
        raise ConfigError(f"task={cfg.task!r} is not allowed; allowed: {', '.join(envs_mjx.list_tasks())}")
    checkpoint.check_writable(cfg.out_dir)  # before a base policy is trained or anything compiles
    if args.fresh:
        checkpoint.move_previous_run(cfg.out_dir, log=tqdm.write)
    if args.resume_from:
        checkpoint.extract_archive(args.resume_from, cfg.out_dir)
        tqdm.write(f"unpacked {args.resume_from} into {cfg.out_dir}")
    t0 = time.time()
    policy, base_path = _ensure_base_policy(cfg, tqdm.write)
    env = envs_mjx.make(cfg.task, cfg.setting, **({"episode_length": cfg.episode_length} if cfg.episode_length else {}))
    tqdm.write(f"BCP on {cfg.task} ({cfg.setting}): {cfg.grpo.rollout_epochs} rollout epochs x "
               f"{cfg.grpo.instances_per_step} instances x G={cfg.grpo.group_size} = {episodes} episodes per step, "
               f"candidates {list(cfg.horizons.candidates)}, head {cfg.head.kind}, {cfg.seeds} seed(s), "
               f"{len(jax.devices())} device(s); compiling the train step (rollout + update in one jit) ...")
    bar, show = _step_bar(cfg.optim.train_steps, "BCP")

    def progress(step, row):
        show(step, SR=f"{row['charts/success_rate']:.2f}", ref=f"{row['charts/reference_success_rate']:.2f}",
             calls=f"{row['charts/calls']:.1f}", E=f"{row['charts/mean_horizon']:.1f}", s=f"{row['seconds']:.1f}")

    try:
        result = train(cfg, env, policy, progress, log=tqdm.write, time_limit=args.time_limit, archive=args.archive,
                       base_manifest=read_policy_manifest(base_path), start_time=START_TIME)
    finally:
        bar.close()  # before any error line, so that it stands on a line of its own
    if result.history:
        last = result.history[-1]
        print(f"step {last['step']}: success {last['charts/success_rate']:.3f} (reference "
              f"{last['charts/reference_success_rate']:.3f}), calls {last['charts/calls']:.2f} (reference "
              f"{last['charts/reference_calls']:.2f}), mean horizon {last['charts/mean_horizon']:.1f}; "
              f"curves: {os.path.join(cfg.out_dir, 'training.png')}")
    state = "finished" if result.finished else "stopped before the time limit"
    print(f"{state} at step {result.step} of {cfg.optim.train_steps} in {time.time() - t0:.0f}s; "
          f"head checkpoints in {cfg.out_dir}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("base", help="train (and export) a base policy by behaviour cloning")
    p.add_argument("--config", default="configs/base.toml", help="TOML file of BaseTrainConfig")
    p.add_argument("--no-export", action="store_true", help="skip the jax.export artifact")
    p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="stop after the first jitted chunk past this many seconds since start (checkpoint saved, "
                        "no export); rerun the same command to resume")
    p.add_argument("--show-config", action="store_true", help="print every config key with type, default and doc")
    p.add_argument("overrides", nargs="*", help="section.key=value overrides")
    p.set_defaults(func=cmd_base)
    p = sub.add_parser("bcp", help="train the BCP head with GRPO on a frozen base policy")
    p.add_argument("--config", default=None, help="TOML file of BCPConfig (default: configs/default.toml with an "
                   "accelerator, configs/cpu.toml without)")
    p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="checkpoint and exit cleanly before this many seconds from the start; rerun to resume")
    p.add_argument("--archive", default=None, metavar="PATH.tar.gz",
                   help="rewrite the run (latest checkpoint, manifest, metrics, plots) as one file at every checkpoint")
    p.add_argument("--resume-from", default=None, metavar="PATH.tar.gz",
                   help="continue a run from an --archive file in out_dir (which must hold no run yet)")
    p.add_argument("--show-config", action="store_true", help="print every config key with type, default and doc")
    p.add_argument("--distributed", action="store_true",
                   help="multi-host: call jax.distributed.initialize() first (one process per host)")
    p.add_argument("--fresh", action="store_true",
                   help="move what out_dir holds (an earlier run) to <out_dir>/previous_runs/<UTC time>/ and start anew")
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
    from bcp_jax.checkpoint import RunError
    from bcp_jax.config import ConfigError
    from bcp_jax.run_loop import NonFiniteError

    try:
        return args.func(args)
    except ConfigError as error:  # a bad key or value: say which, without a traceback
        print(f"{PROG}: config error: {error}", file=sys.stderr)
        return 2
    except (RunError, NonFiniteError) as error:  # a damaged archive, a missing base policy, a diverged run
        print(f"{PROG}: {error}", file=sys.stderr)
        return 2
    except OSError as error:  # a file or directory the user named cannot be read or written
        print(f"{PROG}: {str(error.filename) + ': ' if error.filename else ''}{error.strerror or _one_line(error)}",
              file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
