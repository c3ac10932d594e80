"""The aggregate over the six flow tasks (and training seeds): interquartile mean, stratified
bootstrap and probability of improvement (Agarwal et al. 2021, "Deep RL at the edge of the
statistical precipice").

    python experiments/aggregate.py [--seed-root DIR ...]

writes docs/results/aggregate.json and docs/results/aggregate.png; `python experiments/report.py
--results-md docs/RESULTS.md` computes the same numbers for the "Aggregate" section of RESULTS and
rewrites both files.

What is compared, per setting, on test instances only:
- **BCP**, **fixed-50** and the **selected E**: the fixed horizon the results document picks per
  task on the clean seed-1000 instances (its selection set).
- clean: the test set is the second held-out set, eval seed 2000 (BCP, fixed-50 and the selected
  E in one evaluation per task).
- randomized: there is no second randomized set, so the test set is the randomized seed-1000
  instances of the main table; the selected E is still the clean seed-1000 pick, so no randomized
  outcome enters the selection.

The score: an episode's success is 0 or 1, so a run's score on a task is its success rate over
the test instances, and the IQM is taken over the (task, run) scores (6 tasks x the training
seeds). The 95 % intervals are percentile intervals of a bootstrap stratified by task: each
replicate redraws the instances within every task (the same instances for the strategies
compared, which ran on the same instances) and, where a task has several training seeds, the
runs within the task. P(BCP > other) is per task the share of (BCP run, other run) pairs where
BCP's success rate is higher (ties half), averaged over tasks.

Training seeds: each `--seed-root DIR` holds further BCP runs' evaluations, laid out as
`DIR/<task>/<setting>/results.json` on the same instances (eval seed and episodes checked); each
enters as one more run of its task. Fixed horizons have no training seed: one run each.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from bcp_jax.stats import (interquartile_mean, probability_of_improvement, run_scores,  # noqa: E402
                           stratified_bootstrap_ci)
from experiments import main_result as mr  # noqa: E402
from experiments import report  # noqa: E402
from experiments import results_doc as rd  # noqa: E402

RESULTS = "docs/results"
SEED_ROOTS: tuple[str, ...] = ()  # committed evaluations of further training seeds (none yet)
N_BOOT, SEED, LEVEL = 2000, 0, 0.95
STRATEGIES = ("bcp", "fixed-50", "selected")
LABELS = {"bcp": "BCP", "fixed-50": "fixed-50", "selected": "selected E"}
COMPARATORS = ("fixed-50", "selected")
TEST_SETS = {
    "clean": "eval seed 2000, clean (the second held-out set; E picked on clean seed 1000)",
    "randomized": "eval seed 1000, randomized (no second randomized set; E picked on clean seed 1000, so no "
                  "randomized outcome enters the pick)",
}
DEFINITION = ("score of a (task, run) = its success rate on the task's test instances; IQM over the 6 tasks x "
              "training seeds (scipy.stats.trim_mean 0.25); 95 % percentile intervals of a bootstrap stratified by "
              "task (instances redrawn within each task, paired across the strategies; training runs within a task "
              "when it has several); P(BCP > other) = per task the share of run pairs where BCP's score is higher, "
              "ties half, averaged over tasks")


def _successes(row: dict | None, what: str) -> np.ndarray:
    if row is None or row.get("not_applicable") or "successes" not in row:
        raise ValueError(f"{what}: no per-instance successes")
    return np.asarray(row["successes"], dtype=float)


def _test_entry(results: str, flow: dict, task: str, setting: str) -> tuple[dict, str]:
    """The evaluation holding the test instances of (task, setting), and its path."""
    if setting == "clean":
        path = rd.second_set_path(results, "flow", task, "clean")
        entry = rd.load_entry_or_none(path, task)
        if entry is None or entry["config"]["setting"] != "clean":
            raise ValueError(f"{path}: no clean seed-2000 evaluation of {task}")
        return entry, path
    entry = flow.get(setting, {}).get(task)
    if entry is None:
        raise ValueError(f"no {setting} evaluation of {task} under {results}/main")
    return entry, os.path.join(results, "main", task, setting, "results.json")


def load_outcomes(results: str = RESULTS, seed_roots=SEED_ROOTS) -> dict:
    """{setting: {task: {"pick", "eval_seed", "sources", "success": {strategy: (n_runs, n_instances)}}}}.

    The rows come through the results document's loading (`results_doc.load_flow`, and for the
    clean test set `results_doc.second_set_path`); the selected E is `results_doc.oracle_pick` of
    the clean seed-1000 rows, the pick the selected-E table reports."""
    flow = rd.load_flow(results)
    out: dict = {}
    for setting in rd.SETTINGS:
        tasks = {}
        for task in rd.FLOW_TASKS:
            selection = flow.get("clean", {}).get(task)
            if selection is None:
                raise ValueError(f"no clean seed-1000 evaluation of {task}: nothing to pick E on")
            pick = rd.oracle_pick(selection["rows"])
            entry, path = _test_entry(results, flow, task, setting)
            rows = entry["rows"]
            names = {"bcp": "bcp", "fixed-50": "fixed-50", "selected": pick}
            success = {s: _successes(rows.get(n), f"{path}: {n}")[None, :] for s, n in names.items()}
            sources = {s: rows[n].get("source", os.path.dirname(path)) for s, n in names.items()}
            bcp_sources = [sources["bcp"]]
            for root in seed_roots:
                other = os.path.join(root, task, setting, "results.json")
                if not os.path.exists(other):
                    continue
                e2 = mr.load_entry(other, task)[1]
                for key in ("seed", "episodes", "setting"):
                    if e2["config"].get(key) != entry["config"].get(key):
                        raise ValueError(f"{other}: {key}={e2['config'].get(key)!r}, the test set has "
                                         f"{key}={entry['config'].get(key)!r}: not the same instances")
                if e2.get("base_sha256") and entry.get("base_sha256") and e2["base_sha256"] != entry["base_sha256"]:
                    raise ValueError(f"{other}: not the same base policy as {path}")
                run = _successes(e2["rows"].get("bcp"), f"{other}: bcp")
                success["bcp"] = np.concatenate([success["bcp"], run[None, :]])
                bcp_sources.append(os.path.dirname(other))
            sources["bcp"] = bcp_sources
            tasks[task] = {"pick": pick, "eval_seed": entry["config"]["seed"], "sources": sources,
                           "success": success}
        out[setting] = tasks
    return out


def seeds_text(outcomes: dict) -> str:
    """'1 training seed per task', or '1-3 training seeds per task (hang_ring clean 3; the rest 1)'."""
    counts = {(t, st): v["success"]["bcp"].shape[0] for st, s in outcomes.items() for t, v in s.items()}
    lo, hi = min(counts.values()), max(counts.values())
    if lo == hi:
        return f"{lo} training seed{'s' if lo > 1 else ''} per task"
    more = ", ".join(f"{t} {st} {n}" for (t, st), n in counts.items() if n != lo)
    return f"{lo}-{hi} training seeds per task ({more}; the rest {lo})"


def _joint(per_task) -> np.ndarray:
    """From one replicate (a list over tasks of (bcp, fixed-50, selected) arrays): the IQM and the
    mean of each strategy, then the IQM difference BCP - each comparator."""
    scores = [run_scores([t[k] for t in per_task]) for k in range(len(STRATEGIES))]
    iqm = [interquartile_mean(x) for x in scores]
    diff = [iqm[0] - iqm[STRATEGIES.index(c)] for c in COMPARATORS]
    return np.asarray(iqm + [float(np.mean(x)) for x in scores] + diff)


def compute(outcomes: dict, n_boot: int = N_BOOT, seed: int = SEED, level: float = LEVEL) -> dict:
    """The aggregate numbers of each setting (fractions, not percent): per strategy the IQM and the
    mean with their intervals, and against each comparator the IQM difference and P(BCP > other).
    The IQMs, means and differences come from one stratified bootstrap (the three strategies'
    instances drawn together); each probability of improvement from its own, of the same seed."""
    out: dict = {}
    n = len(STRATEGIES)
    for setting, tasks in outcomes.items():
        per = {s: [v["success"][s] for v in tasks.values()] for s in STRATEGIES}
        joint = stratified_bootstrap_ci([tuple(v["success"][s] for s in STRATEGIES) for v in tasks.values()], _joint,
                                        n_boot=n_boot, seed=seed, level=level)
        part = lambda i: {"estimate": joint["estimate"][i], "lo": joint["lo"][i], "hi": joint["hi"][i]}  # noqa: E731
        out[setting] = {
            "test_set": TEST_SETS[setting],
            "tasks": {t: {"pick": v["pick"], "eval_seed": v["eval_seed"], "runs": int(v["success"]["bcp"].shape[0]),
                          "instances": int(v["success"]["bcp"].shape[1]),
                          "success_rate": {s: float(v["success"][s].mean()) for s in STRATEGIES},
                          "sources": v["sources"]} for t, v in tasks.items()},
            "iqm": {s: part(i) for i, s in enumerate(STRATEGIES)},
            "mean": {s: part(n + i) for i, s in enumerate(STRATEGIES)},
            "iqm_difference": {c: part(2 * n + i) for i, c in enumerate(COMPARATORS)},
            "probability_of_improvement": {c: probability_of_improvement(per["bcp"], per[c], n_boot=n_boot, seed=seed,
                                                                         level=level) for c in COMPARATORS},
        }
    return out


def run(results: str = RESULTS, seed_roots=SEED_ROOTS, n_boot: int = N_BOOT, seed: int = SEED,
        command: str | None = None) -> dict:
    """The whole aggregate.json: the command, the definitions and `compute` of the loaded outcomes."""
    outcomes = load_outcomes(results, seed_roots)
    if command is None:
        command = report.rerun_command("experiments/aggregate.py", (), (
            ("--results", results, RESULTS), ("--seed-root", list(seed_roots), list(SEED_ROOTS)),
            ("--n-boot", str(n_boot), str(N_BOOT)), ("--seed", str(seed), str(SEED))))
    return {"command": command, "also_written_by": "python experiments/report.py --results-md docs/RESULTS.md",
            "definition": DEFINITION, "training_seeds": seeds_text(outcomes), "strategies": LABELS,
            "n_boot": n_boot, "seed": seed, "level": LEVEL, "settings": compute(outcomes, n_boot, seed)}


def plot(summary: dict, path: str) -> str:
    """Three panels: the IQM success of each strategy, the IQM difference BCP - other, and
    P(BCP > other), each with its 95 % interval, clean and randomized side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    settings = list(summary["settings"])
    colors = {"clean": "tab:blue", "randomized": "tab:orange"}
    fig, axes = plt.subplots(1, 3, figsize=(11, 2.9))
    panels = (
        ("iqm", STRATEGIES, "IQM success %", 100, None),
        ("iqm_difference", COMPARATORS, "IQM difference, BCP - other (points)", 100, 0.0),
        ("probability_of_improvement", COMPARATORS, "P(BCP > other)", 1, 0.5),
    )
    for ax, (key, names, title, scale, ref) in zip(axes, panels):
        for k, setting in enumerate(settings):
            s = summary["settings"][setting][key]
            y = np.arange(len(names))[::-1] + (0.12 if k == 0 else -0.12)
            point = "probability" if key == "probability_of_improvement" else "estimate"
            est = np.asarray([s[n][point] for n in names])
            lo, hi = np.asarray([s[n]["lo"] for n in names]), np.asarray([s[n]["hi"] for n in names])
            ax.errorbar(scale * est, y, xerr=[scale * (est - lo), scale * (hi - est)], fmt="o", ms=4, capsize=3,
                        color=colors.get(setting), label=setting)
        labels = [LABELS[n] if key == "iqm" else f"vs {LABELS[n]}" for n in names]
        ax.set_yticks(np.arange(len(names))[::-1], labels, fontsize=8)
        ax.set_ylim(-0.6, len(names) - 0.4)
        if ref is not None:
            ax.axvline(scale * ref, color="grey", lw=0.8, ls="--")
        if key == "probability_of_improvement":
            ax.set_xlim(0, 1.02)
        ax.set_title(title, fontsize=9)
        ax.tick_params(axis="x", labelsize=8)
        ax.grid(True, axis="x", alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"flow base, six tasks, {summary['training_seeds']}, test instances; 95 % stratified-bootstrap "
                 f"intervals ({summary['n_boot']} replicates)", fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--results", default=RESULTS, help="the results folder (default docs/results)")
    ap.add_argument("--seed-root", action="append", default=None,
                    help="a folder of further BCP training seeds' evaluations, <task>/<setting>/results.json (repeat)")
    ap.add_argument("--n-boot", type=int, default=N_BOOT, help=f"bootstrap replicates (default {N_BOOT})")
    ap.add_argument("--seed", type=int, default=SEED, help=f"the bootstrap's seed (default {SEED})")
    ap.add_argument("--json", default="", help="output JSON (default <results>/aggregate.json)")
    ap.add_argument("--png", default="", help="output figure (default <results>/aggregate.png)")
    args = ap.parse_args(argv)
    seed_roots = tuple(args.seed_root) if args.seed_root is not None else SEED_ROOTS
    try:
        summary = run(args.results, seed_roots, args.n_boot, args.seed)
    except (FileNotFoundError, ValueError, KeyError) as error:
        print(f"aggregate.py: {error}", file=sys.stderr)
        return 1
    path = args.json or os.path.join(args.results, "aggregate.json")
    report.write_json(path, summary)
    png = plot(summary, args.png or os.path.join(args.results, "aggregate.png"))
    for setting, s in summary["settings"].items():
        print(f"{setting}: IQM " + ", ".join(f"{LABELS[n]} {100 * s['iqm'][n]['estimate']:.1f}" for n in STRATEGIES) +
              "; IQM difference " + ", ".join(f"vs {LABELS[c]} {100 * s['iqm_difference'][c]['estimate']:+.1f} "
                                              f"[{100 * s['iqm_difference'][c]['lo']:+.1f}, "
                                              f"{100 * s['iqm_difference'][c]['hi']:+.1f}]" for c in COMPARATORS) +
              "; " + ", ".join(f"P(BCP > {LABELS[c]}) {s['probability_of_improvement'][c]['probability']:.2f}"
                               for c in COMPARATORS))
    print(f"wrote {path} and {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
