"""Shared figure conventions (matplotlib): the runtime axis of the success-vs-runtime plots.

Used by `eval.py compare` (its own `sr_vs_runtime.png`) and `experiments/main_result.py`
(Figure 4), so both draw the same axis for the same numbers.
"""

from __future__ import annotations

from collections.abc import Sequence

LOG_SPAN = 3.0
"""Runtimes spanning more than this factor go on a log axis."""


def set_runtime_axis(ax, runtimes_s: Sequence[float]) -> bool:
    """Put `ax`'s x-axis on a log scale when `runtimes_s` (the points' runtimes per episode, s)
    span more than `LOG_SPAN`x; return whether it did.

    Why: the sampling heuristics (uncertainty, AAC) cost 5-10x the other strategies per episode,
    and on a linear axis they squeeze every other strategy into one corner.
    """
    from matplotlib import ticker

    runtimes = [float(r) for r in runtimes_s]
    log_x = bool(runtimes) and min(runtimes) > 0 and max(runtimes) > LOG_SPAN * min(runtimes)
    if log_x:
        ax.set_xscale("log")
        ax.xaxis.set_major_locator(ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.xaxis.set_major_formatter(ticker.ScalarFormatter())
        ax.xaxis.set_minor_formatter(ticker.NullFormatter())
    return log_x
