"""bcp-jax training command line: `python train.py --help` (the same as the `bcp-train` script).

The command lives in `bcp_jax/cli/train.py`; this file only runs it from a checkout.
"""
from bcp_jax.cli.train import (  # noqa: F401 - the helpers are read as `train.X` by tests and scripts
    START_TIME,
    _bcp_config,
    _demos_may_deadlock,
    _missing_demo_tasks,
    build_parser,
    has_accelerator,
    main,
)

if __name__ == "__main__":
    raise SystemExit(main())
