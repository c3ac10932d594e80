"""Evaluate execution-horizon strategies on a frozen base policy; phase sweeps; runtime tables.

    # strategies side by side (paper Fig. 4 / Table 6): success with a 95% interval, calls,
    # executed steps, estimated runtime with the measured and with the paper's inference time;
    # with fixed-50 and bcp both listed, McNemar's paired test of BCP against fixed-50
    python eval.py compare --tasks hang_ring --head flow/hang_ring --strategies fixed-50,bcp --episodes 200

    # a head of your own: the output directory of train.py
    python eval.py compare --tasks hang_ring --head runs/default --strategies fixed-50,bcp

    # ... and videos of the first 2 instances under every strategy, side by side (<out>/videos/)
    python eval.py compare --tasks hang_ring --strategies fixed-50,random --render 2

    # phase sweep of a fixed horizon (paper Table 1 / Fig. 1): phi = 1..E, paired instances
    python eval.py sweep --tasks hang_ring,place_pad --sweep-horizon 50 --episodes 200

    # every key of the config (EvalConfig), with type, default and doc
    python eval.py --show-config

Each sub-command reads an `EvalConfig` (bcp_jax/eval/config.py): the defaults, then `--config
FILE` (TOML), then the flags, then `key=value` overrides (`episodes=200`, `tasks=hang_ring,place_pad`,
`baselines.aac_alpha=2`); a bad key or value stops before anything compiles, naming what is
allowed (exit status 2). `python eval.py --tasks ...` without a sub-command is `compare`
(`--phase-sweep` there means `sweep`). Strategies (bcp_jax/eval/registry.py): fixed-E (any E in
1..50), random, action_trigger, uncertainty, aac, bcp (needs `--head`: a shipped head or a
`train.py` output directory, evaluated on its own base; BCP samples its horizon at the head's
training temperature `grpo.temperature`, as the paper's tables, unless `--greedy`). Writes
`results.json`, `table.md` and plots into `--out`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from bcp_jax.config import ConfigError, describe_config, field_docs, load_config
from bcp_jax.eval.config import EvalConfig, shell_overrides
from bcp_jax.eval.run import COMMANDS

# flag -> config key; every flag is a shorthand of `key=value` (the same checks and messages)
COMMON_FLAGS = {
    "--tasks": "tasks",
    "--setting": "setting",
    "--base": "base",
    "--head": "head",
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
HELPS = {"compare": "strategies side by side on the same instances (success, calls, runtime; "
                    "McNemar of bcp vs fixed-50; --render K videos)",
         "sweep": "phase sweep of one fixed horizon (gap with bootstrap and held-out intervals)"}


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


def build_parser(prog: str = "bcp-eval") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        p = sub.add_parser(command, help=HELPS[command], description=HELPS[command])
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


def parse_command(argv: Sequence[str], prog: str = "bcp-eval") -> tuple[str, argparse.Namespace]:
    """(sub-command, parsed arguments). Without a sub-command: `compare`, or `sweep` where the
    `--phase-sweep` flag is given."""
    argv = list(argv)
    if not argv or argv[0] not in COMMANDS + ("-h", "--help"):
        if "--phase-sweep" in argv:
            argv = ["sweep", *[a for a in argv if a != "--phase-sweep"]]
        else:
            argv = ["compare", *argv]
    args = build_parser(prog).parse_args(argv)
    return args.command, args


def config_from_args(args: argparse.Namespace) -> EvalConfig:
    """The EvalConfig of parsed arguments: defaults < --config FILE < flags < key=value."""
    flags = COMMON_FLAGS | COMPARE_FLAGS | SWEEP_FLAGS | {"--greedy": "greedy"}
    given = vars(args)
    from_flags = [f"{key}={given[key]}" for key in flags.values() if key in given]
    return load_config(EvalConfig, args.config, shell_overrides(EvalConfig, [*from_flags, *args.overrides]))


def main(argv: Sequence[str] | None = None, prog: str = "bcp-eval") -> int:
    """The command line: 0 on success, 2 with one line on stderr for a bad key, value or head."""
    command, args = parse_command(sys.argv[1:] if argv is None else argv, prog)
    if args.show_config:
        print(describe_config(EvalConfig))
        return 0
    from bcp_jax.checkpoint import RunError
    from bcp_jax.eval.run import evaluate

    try:
        cfg = config_from_args(args)  # validated before anything compiles
        evaluate(command, cfg)
    except ConfigError as error:  # a bad key or value: say which, without a traceback
        print(f"{prog}: config error: {error}", file=sys.stderr)
        return 2
    except RunError as error:  # a run directory without a readable checkpoint
        print(f"{prog}: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
