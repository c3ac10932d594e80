"""Paper Table 1 on our suite: the phase-shift experiment of the learned flow base, per setting.

Reads the phase sweep of `scripts/base_quality.py` (fixed E = 50, the first chunk executes phi
actions, the same instances at every phi) and prints, per setting, the table of the paper
(Original = SR at phi = E, Upper / Lower = best / worst phase per task, Gap), averaged over the
tasks, with per-task rows, the held-out gap (phases picked on half the instances, measured on the
other half) and a chi-square test of homogeneity: are the success counts independent of phi?
(scipy.stats.chi2_contingency on the phases x {success, failure} table of each task; pooled
p-value by Fisher's method), and the paper's appendix test: a chi-square goodness-of-fit of the
tasks' best phases against a uniform distribution over 5 phase bins (paper: chi2 = 5.00,
p = 0.287 over 50 tasks; with our 6 tasks the test has little power).

    python experiments/phase_shift.py [--sweep docs/results/base_quality/base_quality.json] \
        [--json docs/results/phase_shift.json] [--md docs/results/phase_shift.md]
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np
from scipy import stats


def phase_shift_tables(sweep: dict) -> dict:
    """Per setting: mean Original / Upper / Lower / Gap over tasks, and per-task rows with the
    chi-square test of success against phase."""
    out = {}
    rows = sweep["phase_sweep"]
    for setting in dict.fromkeys(r["setting"] for r in rows):
        per_task = []
        for r in (r for r in rows if r["setting"] == setting):
            n = r["episodes"]
            k = np.round(np.asarray(r["sr"]) * n).astype(int)
            table = np.stack([k, n - k], 1)
            if (table.sum(0) == 0).any():  # all successes or all failures: no evidence either way
                chi2, p, dof = 0.0, 1.0, len(k) - 1
            else:
                chi2, p, dof, _ = stats.chi2_contingency(table)
            gs = r["gap_stats"]
            per_task.append({"task": r["task"], "original": r["original"], "upper": r["upper"], "lower": r["lower"],
                             "gap": r["gap"], "best_phase": r["best_phase"], "worst_phase": r["worst_phase"],
                             "held_out_gap": gs.get("held_out_gap"),
                             "held_out_ci95": [gs.get("held_out_lo"), gs.get("held_out_hi")],
                             "chi2": float(chi2), "dof": int(dof), "p_value": float(p), "episodes": n,
                             "phases": r["phases"]})
        pvals = [max(t["p_value"], 1e-300) for t in per_task]
        fisher = stats.combine_pvalues(pvals, method="fisher")
        mean = {k: float(np.mean([t[k] for t in per_task])) for k in ("original", "upper", "lower", "gap")}
        best = [t["best_phase"] for t in per_task]
        horizon = max(max(t["phases"]) for t in per_task)
        counts = np.histogram(best, bins=5, range=(0.5, horizon + 0.5))[0]
        uniform = stats.chisquare(counts)
        out[setting] = {"mean": mean, "tasks": per_task, "fisher_chi2": float(fisher.statistic),
                        "best_phases": best, "best_phase_bins": counts.tolist(),
                        "best_phase_uniformity_chi2": float(uniform.statistic),
                        "best_phase_uniformity_p": float(uniform.pvalue),
                        "fisher_p": float(fisher.pvalue),
                        "tasks_p_below_0.05": [t["task"] for t in per_task if t["p_value"] < 0.05]}
    return out


def render(tables: dict, sweep: dict, source: str) -> list[str]:
    a = sweep["args"]
    lines = []
    for setting, t in tables.items():
        m = t["mean"]
        n_tasks = len(t["tasks"])
        lines += [f"**{setting}** (flow base, E = {a['horizon']}, phi in {t['tasks'][0]['phases']}, "
                  f"{t['tasks'][0]['episodes']} paired instances per phase, {sweep.get('device_kind', '?')}):", "",
                  "| | Original | Upper Bound | Lower Bound | Gap |", "| --- | --- | --- | --- | --- |",
                  f"| SR, mean of {n_tasks} tasks | {m['original']:.1%} | {m['upper']:.1%} | {m['lower']:.1%} | "
                  f"**{m['gap']:.1%}** |", "",
                  "| task | Original | Upper | Lower | Gap | held-out gap [95% CI] | best / worst phi | chi-square (dof) | p |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for r in t["tasks"]:
            lo, hi = r["held_out_ci95"]
            lines.append(f"| {r['task']} | {r['original']:.2f} | {r['upper']:.2f} | {r['lower']:.2f} | {r['gap']:.2f} | "
                         f"{r['held_out_gap']:.2f} [{lo:.2f}, {hi:.2f}] | {r['best_phase']} / {r['worst_phase']} | "
                         f"{r['chi2']:.1f} ({r['dof']}) | {r['p_value']:.1e} |")
        lines += ["", f"Success depends on the phase (chi-square test of homogeneity, p < 0.05) on "
                  f"{len(t['tasks_p_below_0.05'])} of {n_tasks} tasks; pooled over tasks (Fisher) "
                  f"chi-square {t['fisher_chi2']:.1f}, p = {t['fisher_p']:.1e}. Best phases {t['best_phases']} in "
                  f"5 bins {t['best_phase_bins']}: goodness of fit to uniform chi-square "
                  f"{t['best_phase_uniformity_chi2']:.2f}, p = {t['best_phase_uniformity_p']:.3f} (paper: 5.00, "
                  f"p = 0.287 over 50 tasks).", ""]
    lines.append(f"Source: `{source}`.")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sweep", default="docs/results/base_quality/base_quality.json")
    ap.add_argument("--json", default="docs/results/phase_shift.json")
    ap.add_argument("--md", default="docs/results/phase_shift.md")
    ap.add_argument("--results-md", default="", help="also write the section phase_shift of this file")
    args = ap.parse_args(argv)
    with open(args.sweep) as f:
        sweep = json.load(f)
    if not sweep.get("phase_sweep"):
        print(f"{args.sweep} has no phase sweep (run scripts/base_quality.py with --phases)", file=sys.stderr)
        return 1
    tables = phase_shift_tables(sweep)
    lines = render(tables, sweep, args.sweep)
    for path, text in ((args.json, json.dumps(tables, indent=1)), (args.md, "\n".join(lines) + "\n")):
        if path:
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
            with open(path, "w") as f:
                f.write(text)
    if args.results_md:
        sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        from experiments.report import rerun_command, write_section

        command = rerun_command("experiments/phase_shift.py", options=(
            ("--sweep", args.sweep, None), ("--json", args.json, ap.get_default("json")),
            ("--md", args.md, ap.get_default("md")), ("--results-md", args.results_md, None)))
        write_section(args.results_md, "phase_shift", "\n".join(
            ["### Phase shift (paper Table 1, with the chi-square tests)", "", *lines, "", f"Made by `{command}`."]))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
