"""Evaluate execution strategies on a frozen base policy: `python eval.py compare|sweep ...`.

The same command as the `bcp-eval` console script; `python eval.py --help` lists every option.
The command line is `bcp_jax/cli/evaluate.py`, the evaluation itself `bcp_jax/eval/`.
"""

import sys

from bcp_jax.cli import evaluate


def main(argv=None) -> int:
    return evaluate.main(argv, prog="eval.py")


if __name__ == "__main__":
    sys.exit(main())
