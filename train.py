"""bcp-jax training command line.

Sub-commands:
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
    have = set(man["tasks"]) if man and man.get("horizon") == cfg.model.horizon else set()
    missing = [t for t in tasks if t not in have]
    if missing:
        import dataclasses

        log(f"collecting demos for {missing} into {cfg.demos.dir}")
        sub = dataclasses.replace(cfg.demos, tasks=tuple(missing))
        new = demos_lib.collect_demos(sub, cfg.model.horizon, progress=log)
        if man and have:  # merge with the tasks already there
            new["tasks"] = {**man["tasks"], **new["tasks"]}
            demos_lib.atomic_write_json(os.path.join(cfg.demos.dir, demos_lib.MANIFEST), new)
    return demos_lib.load_demos(cfg.demos.dir, tasks, horizon=cfg.model.horizon)


def cmd_demos(args) -> int:
    from bcp_jax.base.config import load_base_config

    cfg = load_base_config(args.config, args.overrides)
    demos = _ensure_demos(cfg, print)
    print(f"{demos.actions.shape[0]} pairs from tasks {demos.manifest['loaded_tasks']} in {cfg.demos.dir}")
    return 0


def cmd_base(args) -> int:
    from tqdm import tqdm

    from bcp_jax.base.config import load_base_config
    from bcp_jax.base.trainer import export_trained, train_base

    cfg = load_base_config(args.config, args.overrides)  # validated before anything compiles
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="train.py", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("base", help="train (and export) a base policy by behaviour cloning")
    p.add_argument("--config", default="configs/base.toml", help="TOML file of BaseTrainConfig")
    p.add_argument("--no-export", action="store_true", help="skip the jax.export artifact")
    p.add_argument("overrides", nargs="*", help="section.key=value overrides")
    p.set_defaults(func=cmd_base)
    p = sub.add_parser("demos", help="collect scripted-expert demos only")
    p.add_argument("--config", default="configs/base.toml")
    p.add_argument("overrides", nargs="*")
    p.set_defaults(func=cmd_demos)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
