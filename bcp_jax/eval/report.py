"""What an evaluation writes: the paired test of BCP against fixed-50, the markdown tables, the
plots, and `results.json` / `table.md` / `*.png` in the output directory.

The table and plot builders are pure (results dict in, lines or PNG bytes out); `write_outputs`
is the one function that touches the disk.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence

import numpy as np

from bcp_jax.figures import set_runtime_axis

PAIRED_REFERENCE = "fixed-50"
"""The row every head-driven strategy is tested against, on the same instances."""


def paired_tests(rows: Sequence[dict], successes: dict[str, np.ndarray]) -> list[dict]:
    """McNemar's exact test of every head-driven row (a registry kind with `needs_head`) against
    the fixed-50 row of one task.

    rows: the task's result rows (`strategy`, `kind`, `not_applicable`); successes: per-instance
    success `(n,)` by strategy name, on the same instances. Returns one entry per such row
    ({"a": its name, "b": "fixed-50", "n", "only_a", "only_b", "p_value", "difference" = SR_a - SR_b}),
    none without a fixed-50 row.
    """
    from bcp_jax.eval.registry import STRATEGIES
    from bcp_jax.stats import mcnemar

    ran = [r for r in rows if not r.get("not_applicable")]
    if not any(r["strategy"] == PAIRED_REFERENCE for r in ran):
        return []
    reference = successes[PAIRED_REFERENCE]
    headed = [r for r in ran if r.get("kind") in STRATEGIES and STRATEGIES[r["kind"]].needs_head]
    return [{"a": r["strategy"], "b": PAIRED_REFERENCE, "n": int(len(reference)),
             **mcnemar(successes[r["strategy"]], reference)} for r in headed]


# ----------------------------------------------------------------------------- tables


def compare_table(results: dict) -> list[str]:
    """Markdown lines of a compare: one row per (task, strategy), then the paired tests."""
    lines = ["| task | strategy | SR [95% CI] | calls | exec. steps | mean E | runtime (s, measured t_infer) "
             "| runtime (s, paper 938.10 ms) |",
             "|---|---|---|---|---|---|---|---|"]
    for task, r in results["tasks"].items():
        for row in r["rows"]:
            if row.get("not_applicable"):
                lines.append(f"| {task} | {row['strategy']} | n/a ({row['reason']}) | | | | | |")
                continue
            lines.append(f"| {task} | {row['strategy']} | {row['success_rate']:.3f} [{row['ci_lo']:.3f}, "
                         f"{row['ci_hi']:.3f}] | {row['calls']:.2f} | {row['executed_steps']:.1f} "
                         f"| {row['mean_horizon']:.1f} | {row['runtime_s']:.2f} | {row['runtime_paper_s']:.2f} |")
    paired = [(task, p) for task, r in results["tasks"].items() for p in r.get("paired", [])]
    if paired:
        lines.append("\nPaired test on the same instances (exact McNemar):\n")
        lines.append("| task | A | B | SR_A - SR_B | only A succeeds | only B succeeds | p |")
        lines.append("|---|---|---|---|---|---|---|")
        for task, p in paired:
            lines.append(f"| {task} | {p['a']} | {p['b']} | {p['difference']:+.3f} | {p['only_a']} | {p['only_b']} "
                         f"| {p['p_value']:.3g} |")
    return lines


PHASE_BINS = 5


def sweep_table(results: dict, horizon: int) -> list[str]:
    """Markdown lines of a phase sweep of fixed `horizon`: one row per task, and with two tasks or
    more the uniformity test of their best phases (paper appendix)."""
    from scipy import stats as scipy_stats

    lines = ["| task | Original (phi=E) | Upper | Lower | Gap [95% CI] | held-out gap [95% CI] | best phi | worst phi |",
             "|---|---|---|---|---|---|---|---|"]
    for task, r in results["tasks"].items():
        lines.append(f"| {task} | {r['original']:.3f} | {r['upper']:.3f} | {r['lower']:.3f} | {r['gap']:.3f} "
                     f"[{r['boot_lo']:.3f}, {r['boot_hi']:.3f}] | {r['held_out_gap']:.3f} "
                     f"[{r['held_out_lo']:.3f}, {r['held_out_hi']:.3f}] | {r['best_phase']} | {r['worst_phase']} |")
    best = [r["best_phase"] for r in results["tasks"].values()]
    if len(best) >= 2:  # best phases against uniform over phase bins
        counts = np.histogram(best, bins=PHASE_BINS, range=(0.5, horizon + 0.5))[0]
        chi2, p_value = scipy_stats.chisquare(counts)
        lines.append(f"\nBest phases {best} in {PHASE_BINS} bins {counts.tolist()}: chi2={chi2:.2f}, p={p_value:.3f} "
                     "(uniformity test, paper: chi2=5.00, p=0.287)")
    return lines


# ----------------------------------------------------------------------------- plots


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only: never a window
    import matplotlib.pyplot as plt

    return plt


def sr_vs_runtime_png(results: dict) -> bytes:
    """Success against estimated runtime (paper's t_infer), one point per (task, strategy)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    runtimes = []  # the points drawn, for the runtime axis
    for task, r in results["tasks"].items():
        for row in r["rows"]:
            if row.get("not_applicable"):
                continue
            ax.errorbar(row["runtime_paper_s"], row["success_rate"],
                        yerr=[[row["success_rate"] - row["ci_lo"]], [row["ci_hi"] - row["success_rate"]]],
                        marker="o", capsize=3, label=f"{task}: {row['strategy']}")
            runtimes.append(row["runtime_paper_s"])
    log_x = set_runtime_axis(ax, runtimes)
    ax.set_xlabel("estimated runtime per episode (s, paper's t_infer" + (", log scale)" if log_x else ")"))
    ax.set_ylabel("success rate")
    ax.set_title("success vs runtime (paper Fig. 4)")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize=6)
    fig.tight_layout()
    return _png(fig)


def phase_sweep_png(results: dict, horizon: int) -> bytes:
    """Success against the phase phi, one line per task."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for task, r in results["tasks"].items():
        ax.plot(r["phases"], r["success_by_phase"], marker=".", label=task)
    ax.set_xlabel("phase phi (actions in the first chunk)")
    ax.set_ylabel("success rate")
    ax.set_title(f"phase sweep, fixed E={horizon}")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _png(fig)


# ----------------------------------------------------------------------------- files


def write_outputs(results: dict, command: str, cfg) -> str:
    """Writes `results.json`, `table.md` and the command's plot into `cfg.out` (atomically, each
    file whole or not at all); returns the table's text."""
    from bcp_jax import io as bcp_io  # by module: tests watch what is written

    bcp_io.atomic_write_json(os.path.join(cfg.out, "results.json"), results)
    if command == "sweep":
        lines = sweep_table(results, cfg.sweep.horizon)
        bcp_io.atomic_write_bytes(os.path.join(cfg.out, "phase_sweep.png"), phase_sweep_png(results, cfg.sweep.horizon))
    else:
        lines = compare_table(results)
        bcp_io.atomic_write_bytes(os.path.join(cfg.out, "sr_vs_runtime.png"), sr_vs_runtime_png(results))
    table = "\n".join(lines) + "\n"
    bcp_io.atomic_write_bytes(os.path.join(cfg.out, "table.md"), table.encode())
    return table
