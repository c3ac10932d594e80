"""docs/RESULTS.md, every line of it, from the committed evaluation JSON under docs/results/.

    python experiments/report.py --results-md docs/RESULTS.md

The sections: setup; the main table (six flow tasks, clean and randomized) with its paired tests;
a fixed horizon selected on one held-out set and tested on the other; the aggregate over tasks
(interquartile mean, stratified bootstrap, probability of improvement: experiments/aggregate.py,
which also writes docs/results/aggregate.json and aggregate.png); the ACT base; the ablations
(paper Tables 5 and 8) beside the paper's numbers; the phase shift (paper Table 1); the training
curves; the claims against the paper; provenance; how to reproduce. Every p-value is shown raw
and Holm-adjusted within its family (bcp_jax.stats.holm); each table names its family. The
numbers behind the document go to docs/results/results_summary.json.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from bcp_jax.stats import holm, mcnemar  # noqa: E402
from experiments import ablations as abl  # noqa: E402
from experiments import main_result as mr  # noqa: E402

RESULTS = "docs/results"
SETTINGS = ("clean", "randomized")
FLOW_TASKS = ("hang_ring", "peg_insert", "place_pad", "press_buttons", "put_in_basket", "stack_blocks")
ACT_TASKS = ("hang_ring", "press_buttons", "put_in_basket")
MAIN_COLUMNS = ("fixed-20", "fixed-30", "fixed-40", "fixed-50", "random", "action_trigger", "aac", "bcp")
SHOWN = {"action_trigger": "action trigger", "aac": "AAC", "bcp": "**BCP**"}
# the commit whose tree holds every full run archive (optimizer state included), for resuming a run
ARCHIVE_COMMIT = "3cad9f32cb980509002d98fbb294fd358db71c99"
# the paper's success rates (Hanging Mug, clean): Table 5 and the hyperparameter table (Table 8)
ABLATION_ROWS = (  # (label, ablation name or None for the default run, paper SR %)
    ("Bernoulli head + RER (default: 2 layers, {15..50}, T 1.0, constant LR)", None, 87),
    ("softmax head, success reward", "softmax_head", 78),
    ("Bernoulli head, success reward", "success_reward", 83),
    ("1 encoder layer", "layers_1", 82),
    ("4 encoder layers", "layers_4", 84),
    ("6 encoder layers", "layers_6", 83),
    ("candidates {20, 30, 40, 50}", "coarse_horizons", 78),
    ("rollout temperature 1.6", "temperature_1_6", 82),
    ("cosine learning rate", "cosine_lr", 82),
)
ALPHA = 0.05


# ---------------------------------------------------------------- small helpers

def p_text(p: float | None) -> str:
    if p is None:
        return "n/a"
    return f"{p:.2g}" if p >= 1e-3 else f"{p:.1e}"


def pts(d: float | None) -> str:
    return "n/a" if d is None else f"{100 * d:+.1f}"


def sr(row: dict | None) -> str:
    if row is None:
        return "not run"
    if row.get("not_applicable"):
        return "n/a"
    return f"{100 * row['success_rate']:.1f}"


def paired(a: dict | None, b: dict | None) -> dict | None:
    """Exact McNemar of row a against row b on their paired instances, or None."""
    if not a or not b or "successes" not in a or "successes" not in b or len(a["successes"]) != len(b["successes"]):
        return None
    return {"n": len(a["successes"]), **mcnemar(np.asarray(a["successes"]), np.asarray(b["successes"]))}


def pooled(pairs: list[tuple[dict | None, dict | None]]) -> dict | None:
    """McNemar over the instances of several (a, b) row pairs together."""
    if not pairs:
        return None
    sa, sb = [], []
    for a, b in pairs:
        if not a or not b or "successes" not in a or "successes" not in b:
            return None
        sa += a["successes"]
        sb += b["successes"]
    return {"n": len(sa), **mcnemar(np.asarray(sa), np.asarray(sb))}


class Family:
    """A family of tests whose p-values are Holm-adjusted together: `add` returns the test's
    record; `adjust` fills in each record's `p_holm`."""

    def __init__(self, name: str, description: str):
        self.name, self.description, self.tests = name, description, []

    def add(self, test: dict | None, label: str) -> dict | None:
        if test is not None:
            test = {**test, "label": label, "family": self.name}
            self.tests.append(test)
        return test

    def adjust(self) -> "Family":
        for t, adjusted in zip(self.tests, holm([t["p_value"] for t in self.tests])):
            t["p_holm"] = float(adjusted)
        return self

    def line(self) -> str:
        return f"Family **{self.name}** ({len(self.tests)} tests, Holm-adjusted together): {self.description}."

    def summary(self) -> dict:
        return {"description": self.description, "tests": self.tests}


def pcells(test: dict | None) -> str:
    """'diff | p | p Holm' cells of one test."""
    if test is None:
        return "n/a | | "
    return f"{pts(test['difference'])} | {p_text(test['p_value'])} | {p_text(test.get('p_holm'))}"


def rel(path: str, md_dir: str) -> str:
    return os.path.relpath(path, md_dir)


# ---------------------------------------------------------------- data

def load_flow(results: str = RESULTS) -> dict:
    """The main table's rows: the BCP evaluation (bcp, fixed-50) of each task, with the
    head-independent strategies merged from their evaluations on the same instances."""
    root = os.path.join(results, "main")
    out = mr.load_results(root)
    for name in ("baselines", "baselines_gpu_aac", "baselines_gpu"):  # the last for uncertainty (figure only)
        other = os.path.join(results, name)
        if os.path.isdir(other):
            with contextlib.redirect_stderr(io.StringIO()):  # its AAC half is unfinished: the row comes from the other
                loaded = mr.load_results(other)
            out = mr.merge_baselines(out, loaded, root, other)
    return out


def load_entry_or_none(path: str, task: str) -> dict | None:
    if not os.path.exists(path):
        return None
    return mr.load_entry(path, task)[1]


def oracle_pick(rows: dict) -> str | None:
    """The fixed horizon with the highest success on these instances (ties: the longer one)."""
    fixed = [n for n, r in rows.items() if n.startswith("fixed-") and not r.get("not_applicable") and "successes" in r]
    return max(fixed, key=lambda n: (rows[n]["success_rate"], int(n.split("-", 1)[1]))) if fixed else None


def second_set_path(results: str, base: str, task: str, setting: str) -> str:
    """Where the second held-out set (eval seed 2000) of a paper-config head lies."""
    if base == "flow":
        if task == "peg_insert":
            return os.path.join(results, "checks/peg_insert_one_device/seed2000/results.json")
        return os.path.join(results, "checks/main_seed2000", task, setting, "results.json")
    return os.path.join(results, f"checks/act_paper_{task}_seed2000", setting, "results.json")


# ---------------------------------------------------------------- sections

def main_tables(data: dict, base: str, tasks: tuple[str, ...], results: str, md_dir: str, fig_root: str,
                families: dict, anchor: str) -> tuple[list[str], dict]:
    """The success / calls table per setting, and the paired tests of BCP against fixed-50, the
    oracle fixed horizon and AAC (where AAC applies)."""
    key = base
    f50 = families.setdefault(f"{key}_vs_fixed50", Family(
        f"{key}: BCP vs fixed-50", f"exact McNemar of BCP against fixed-50, one test per task and setting "
        f"({len(tasks)} tasks x 2 settings), seed-1000 instances"))
    ora = families.setdefault(f"{key}_vs_oracle", Family(
        f"{key}: BCP vs oracle", "exact McNemar of BCP against the oracle fixed horizon (the E in {20, 30, 40, 50} "
        "with the highest success on the same instances), one test per task and setting"))
    aac = families.setdefault(f"{key}_vs_aac", Family(
        f"{key}: BCP vs AAC", "exact McNemar of BCP against AAC, one test per task and setting"))
    pool = families.setdefault(f"{key}_pooled", Family(
        f"{key}: pooled", "exact McNemar over all tasks' instances together, BCP against fixed-50, the "
        "oracle and AAC, per setting"))
    out: dict = {}
    for setting in SETTINGS:
        by_task = data.get(setting, {})
        per = {}
        for t in tasks:
            e = by_task.get(t)
            if e is None:
                continue
            rows = e["rows"]
            pick = oracle_pick(rows)
            per[t] = {"rows": rows, "oracle": pick,
                      "vs_fixed50": f50.add(paired(rows.get("bcp"), rows.get("fixed-50")), f"{t} {setting}"),
                      "vs_oracle": ora.add(paired(rows.get("bcp"), rows.get(pick)) if pick else None, f"{t} {setting}"),
                      "vs_aac": (None if rows.get("aac", {}).get("not_applicable") else
                                 aac.add(paired(rows.get("bcp"), rows.get("aac")), f"{t} {setting}")),
                      "entry": e}
        ts = list(per)
        out[setting] = {
            "tasks": per,
            "pooled_fixed50": pool.add(pooled([(per[t]["rows"].get("bcp"), per[t]["rows"].get("fixed-50")) for t in ts]),
                                       f"{setting} vs fixed-50"),
            "pooled_oracle": pool.add(pooled([(per[t]["rows"].get("bcp"), per[t]["rows"].get(per[t]["oracle"]))
                                              for t in ts]), f"{setting} vs oracle"),
            "pooled_aac": (None if any(per[t]["rows"].get("aac", {}).get("not_applicable") for t in ts) else
                           pool.add(pooled([(per[t]["rows"].get("bcp"), per[t]["rows"].get("aac")) for t in ts]),
                                    f"{setting} vs AAC")),
        }
    for fam in (f50, ora, aac, pool):
        fam.adjust()

    lines = []
    for setting in SETTINGS:
        s = out[setting]
        if not s["tasks"]:
            continue
        cols = [c for c in MAIN_COLUMNS if any(c in v["rows"] and not v["rows"][c].get("not_applicable")
                                               for v in s["tasks"].values())]
        lines += [f"**{setting}**: success % (calls per episode); 200 instances per cell, eval seed 1000.", "",
                  "| task | " + " | ".join(SHOWN.get(c, c) for c in cols) + " | oracle E |",
                  "| --- " * (len(cols) + 2) + "|"]
        for t, v in s["tasks"].items():
            cells = []
            for c in cols:
                r = v["rows"].get(c)
                cells.append(sr(r) if r is None or r.get("not_applicable") else f"{sr(r)} ({r['calls']:.2f})")
            lines.append(f"| {t} | " + " | ".join(cells) + f" | {v['oracle'] or 'n/a'} |")
        means = []
        for c in cols:
            rows = [v["rows"].get(c) for v in s["tasks"].values()]
            if any(r is None or r.get("not_applicable") for r in rows):
                means.append("n/a")
            else:
                means.append(f"{100 * np.mean([r['success_rate'] for r in rows]):.1f} "
                             f"({np.mean([r['calls'] for r in rows]):.2f})")
        oracle_mean = 100 * np.mean([v["rows"][v["oracle"]]["success_rate"] for v in s["tasks"].values()])
        lines.append(f"| **mean** | " + " | ".join(means) + f" | {oracle_mean:.1f} |")
        with_aac = "aac" in cols
        lines += ["", f"Paired tests, {setting} (BCP minus the other, points; p raw and Holm-adjusted):", "",
                  "| task | vs fixed-50 | p | p Holm | vs oracle | p | p Holm |" +
                  (" vs AAC | p | p Holm |" if with_aac else ""),
                  "| --- | --- | --- | --- | --- | --- | --- |" + (" --- | --- | --- |" if with_aac else "")]
        for t, v in s["tasks"].items():
            lines.append(f"| {t} | {pcells(v['vs_fixed50'])} | {pcells(v['vs_oracle'])} |" +
                         (f" {pcells(v['vs_aac'])} |" if with_aac else ""))
        n = s["pooled_fixed50"]["n"] if s["pooled_fixed50"] else 0
        lines.append(f"| **pooled** ({n} instances) | {pcells(s['pooled_fixed50'])} | {pcells(s['pooled_oracle'])} |" +
                     (f" {pcells(s['pooled_aac'])} |" if with_aac else ""))
        fig = os.path.join(fig_root, f"sr_vs_runtime_{setting}.png")
        if os.path.exists(fig):
            lines += ["", f"![success against runtime, {base}, {setting}]({rel(fig, md_dir)})"]
        lines.append("")
    lines += ["Families: " + "; ".join(f"*{f.name}* ({len(f.tests)} tests: {f.description})"
                                        for f in (f50, ora, aac, pool) if f.tests) +
              ". The oracle column is picked on the instances it is reported on, so its tests favour the fixed "
              "side; [the selected-E table](#selected-e) picks E on another set.", ""]
    return lines, out


def plot_headline(flow: dict, sel: dict, path: str) -> str:
    """Bars per flow task, clean: fixed-50, the oracle fixed E, AAC and BCP (95 % Wilson intervals),
    on the seed-1000 instances."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(flow["clean"]["tasks"])
    names = (("fixed-50", "fixed-50"), ("oracle", "oracle fixed E"), ("aac", "AAC"), ("bcp", "BCP"))
    fig, ax = plt.subplots(figsize=(9, 3.2))
    width = 0.2
    for k, (name, label) in enumerate(names):
        rows = [v["rows"][v["oracle"] if name == "oracle" else name] for v in flow["clean"]["tasks"].values()]
        x = np.arange(len(tasks)) + (k - 1.5) * width
        y = np.asarray([r["success_rate"] for r in rows])
        err = [y - [r["ci_lo"] for r in rows], np.asarray([r["ci_hi"] for r in rows]) - y]
        ax.bar(x, 100 * y, width, yerr=100 * np.asarray(err), capsize=2, label=label)
    ax.set_xticks(np.arange(len(tasks)), tasks, fontsize=8)
    ax.set_ylabel("success % (95 % CI)", fontsize=8)
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7, ncol=4, loc="upper left")
    ax.set_title("flow base, clean, 200 held-out instances per bar (eval seed 1000)", fontsize=9)
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def devices_line(out: dict) -> str:
    """Which device and batch size measured each strategy's rows (from the results JSON)."""
    seen: dict[str, set] = {}
    for setting in SETTINGS:
        for t, v in out[setting]["tasks"].items():
            e = v["entry"]
            for name, r in v["rows"].items():
                if name not in MAIN_COLUMNS:
                    continue
                device = r.get("device_kind") or e["device_kind"] or "not recorded"
                batch = r.get("batch_size", e["config"].get("batch_size"))
                seen.setdefault(name, set()).add(f"{device} (batch {batch})")
    text = "Rows measured on: " + "; ".join(f"{n}: {', '.join(sorted(v))}" for n, v in seen.items()) + "."
    if len(set().union(*seen.values())) > 1:
        text += (" Every row of a task is on the same instances, so the paired tests hold; but these evaluations "
                 "draw an episode's noise per batch, so rows from different devices or batch sizes do not share "
                 "random draws, and a cell can differ by a few points from a rerun at another batch size.")
    return text


def selected_e(flow: dict, act: dict, results: str, families: dict) -> tuple[list[str], dict]:
    """E picked on the seed-1000 instances (the main table's oracle pick), BCP against it on the
    seed-2000 instances, where that evaluation has the picked horizon."""
    fam = families.setdefault("selected_e", Family(
        "selected E", "exact McNemar of BCP against the fixed horizon picked on the seed-1000 set, on the "
        "seed-2000 set; one test per base, task and setting evaluated there"))
    f50 = families.setdefault("seed2000_vs_fixed50", Family(
        "seed 2000: BCP vs fixed-50", "exact McNemar of BCP against fixed-50 on the seed-2000 set, per base, "
        "task and setting evaluated there"))
    rows_out = []
    for base, out, tasks in (("flow", flow, FLOW_TASKS), ("act", act, ACT_TASKS)):
        for setting in SETTINGS:
            for t in tasks:
                v = out.get(setting, {}).get("tasks", {}).get(t)
                path = second_set_path(results, base, t, setting)
                e2 = load_entry_or_none(path, t)
                if v is None or e2 is None:
                    continue
                if e2["config"]["setting"] != setting:
                    continue
                pick = v["oracle"]
                r2 = e2["rows"]
                rec = {"base": base, "task": t, "setting": setting, "pick": pick, "source": path,
                       "device": e2["device_kind"], "batch": e2["config"].get("batch_size"),
                       "bcp": r2.get("bcp"), "fixed": r2.get(pick), "fixed50": r2.get("fixed-50"),
                       "test_pick_on_2000": oracle_pick(r2), "evaluated": sorted(n for n in r2 if n.startswith("fixed-"))}
                rec["vs_pick"] = fam.add(paired(r2.get("bcp"), r2.get(pick)), f"{base} {t} {setting}") if pick in r2 else None
                rec["vs_fixed50"] = f50.add(paired(r2.get("bcp"), r2.get("fixed-50")), f"{base} {t} {setting}")
                rows_out.append(rec)
    fam.adjust()
    f50.adjust()
    fpool = families.setdefault("selected_e_pooled", Family(
        "selected E: pooled", "exact McNemar of BCP against the selected fixed horizon over all tasks of a base "
        "and setting together, on the seed-2000 set"))
    pools = []
    for base in ("flow", "act"):
        for setting in SETTINGS:
            group = [r for r in rows_out if (r["base"], r["setting"]) == (base, setting) and r["fixed"] and r["bcp"]]
            if len(group) > 1:
                test = fpool.add(pooled([(r["bcp"], r["fixed"]) for r in group]), f"{base} {setting}")
                pools.append({"base": base, "setting": setting, "tasks": [r["task"] for r in group], "test": test,
                              "bcp_sr": float(np.mean([r["bcp"]["success_rate"] for r in group])),
                              "fixed_sr": float(np.mean([r["fixed"]["success_rate"] for r in group]))})
    fpool.adjust()
    lines = ["E is the main table's oracle pick on the seed-1000 instances (selection set); every number below is "
             "on the second held-out set, eval seed 2000 (test set), where BCP and the fixed horizons ran in one "
             "evaluation. \"not evaluated\": that horizon was not run on the test set.", "",
             "| base | task | setting | E (picked on seed 1000) | BCP % | fixed-E % | BCP - fixed-E | p | p Holm "
             "| fixed-50 % | BCP - fixed-50 | p | p Holm | device (batch) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows_out:
        fixed = sr(r["fixed"]) if r["fixed"] else "not evaluated"
        lines.append(f"| {r['base']} | {r['task']} | {r['setting']} | {r['pick']} | {sr(r['bcp'])} | {fixed} | "
                     f"{pcells(r['vs_pick'])} | {sr(r['fixed50'])} | {pcells(r['vs_fixed50'])} | "
                     f"{r['device']} ({r['batch']}) |")
    for x in pools:
        lines.append(f"| {x['base']} | **pooled** ({len(x['tasks'])} tasks) | {x['setting']} | selected | "
                     f"{100 * x['bcp_sr']:.1f} | {100 * x['fixed_sr']:.1f} | {pcells(x['test'])} | | | | | |")
    lines += ["", fam.line(), fpool.line(), f50.line(), ""]
    return lines, {"pooled": pools, "rows": [{k: v for k, v in r.items() if k not in ("bcp", "fixed", "fixed50")} |
                            {"bcp_sr": r["bcp"]["success_rate"] if r["bcp"] else None,
                             "fixed_sr": r["fixed"]["success_rate"] if r["fixed"] else None} for r in rows_out]}


def aggregate_lines(agg: dict, png: str, md_dir: str) -> list[str]:
    """The aggregate over the six flow tasks (experiments/aggregate.py): IQM success, the IQM
    difference and P(BCP > other), each with its 95 % stratified-bootstrap interval."""
    from experiments.aggregate import COMPARATORS, LABELS, STRATEGIES

    def ci(x: dict, key: str = "estimate", scale: float = 100, signed: bool = False) -> str:
        f = (lambda v: f"{scale * v:+.1f}") if signed else (lambda v: f"{scale * v:.1f}" if scale == 100 else f"{v:.2f}")
        return f"{f(x[key])} [{f(x['lo'])}, {f(x['hi'])}]"

    settings = agg["settings"]
    first = next(iter(settings.values()))
    n_tasks, n_inst = len(first["tasks"]), sorted({v["instances"] for v in first["tasks"].values()})
    lines = [f"Flow base, {n_tasks} tasks, {agg['training_seeds']}, test instances only: clean on eval seed 2000 "
             "(the second held-out set), randomized on eval seed 1000 (there is no second randomized set). Selected E: "
             "the fixed horizon picked per task on clean seed 1000, as in the [selected-E table](#selected-e) (never "
             "on a test set). Score of a (task, run): its success rate over the task's "
             f"{'/'.join(map(str, n_inst))} test instances (an episode is 0 or 1, so an IQM over episodes would be "
             f"degenerate); IQM: the mean of the middle half of the (task, run) scores (with {n_tasks} scores the "
             f"middle {n_tasks - 2 * int(0.25 * n_tasks)}). Intervals: 95 % percentile intervals of {agg['n_boot']} "
             "replicates of a bootstrap stratified by task (instances redrawn within each task, the same instances for "
             "every strategy; training runs redrawn within a task that has several). P(BCP > other): per task the share "
             "of (BCP run, other run) pairs where BCP's success rate is higher, ties half, averaged over tasks (with one "
             "seed: the share of tasks BCP wins).", "",
             "| setting | " + " | ".join(f"{LABELS[s]} IQM %" for s in STRATEGIES) + " | " +
             " | ".join(f"BCP - {LABELS[c]} (points)" for c in COMPARATORS) + " | " +
             " | ".join(f"P(BCP > {LABELS[c]})" for c in COMPARATORS) + " |",
             "| --- " * (1 + len(STRATEGIES) + 2 * len(COMPARATORS)) + "|"]
    for setting, a in settings.items():
        lines.append(f"| {setting} | " + " | ".join(ci(a["iqm"][s]) for s in STRATEGIES) + " | " +
                     " | ".join(ci(a["iqm_difference"][c], signed=True) for c in COMPARATORS) + " | " +
                     " | ".join(ci(a["probability_of_improvement"][c], "probability", 1) for c in COMPARATORS) + " |")
    verdict = []
    for c in COMPARATORS:
        excl = [st for st, a in settings.items() if a["iqm_difference"][c]["lo"] > 0]
        incl = [st for st in settings if st not in excl]
        verdict.append(f"against {LABELS[c]} the IQM difference's interval excludes zero in "
                       f"{' and '.join(excl) or 'no setting'}" + (f" and includes it in {' and '.join(incl)}" if incl else ""))
    text = "; ".join(verdict)
    lines += ["", text[:1].upper() + text[1:] + "."]
    if os.path.exists(png):
        lines += ["", f"![IQM success, IQM difference and probability of improvement]({rel(os.path.abspath(png), md_dir)})"]
    lines += ["", f"Made by `{agg['command']}` (report.py rewrites it too); per-task rates, picks, sources and the "
              "means in `docs/results/aggregate.json`.", ""]
    return lines


def ablation_tables(results: str, families: dict) -> tuple[list[str], dict]:
    """Tables 5 and 8 on flow hang_ring at the paper's scale: each row's head against the default
    head, clean pooled over both held-out sets (400 instances) and randomized (200)."""
    fam = families.setdefault("ablations", Family(
        "ablations", "exact McNemar of each ablation head against the default head on the same instances: "
        "clean pooled over eval seeds 1000 and 2000 (400 instances), randomized on seed 1000 (200); "
        "8 rows x 2 settings"))
    roots = {("clean", 1000): (os.path.join(results, "main"), os.path.join(results, "ablations")),
             ("clean", 2000): (os.path.join(results, "checks/table5_seed2000/main"),
                               os.path.join(results, "checks/table5_seed2000/ablations")),
             ("randomized", 1000): (os.path.join(results, "main"), os.path.join(results, "ablations"))}
    cache: dict = {}

    def row(name, setting, seed):
        main_root, abl_root = roots[(setting, seed)]
        root = abl.results_root(name, main_root, abl_root)
        if root not in cache:
            cache[root] = abl.load_root(root)
        return abl.load_row(cache[root], "hang_ring", setting, root)

    recs = []
    for label, name, paper in ABLATION_ROWS:
        r = {s: row(name, *s) for s in roots}
        d = {s: row(None, *s) for s in roots}
        rec = {"row": label, "ablation": name, "paper_sr": paper, "sr": {}, "calls": {}}
        for s, x in r.items():
            rec["sr"][f"{s[0]} seed {s[1]}"] = None if x is None else x["bcp"]["success_rate"]
            rec["calls"][f"{s[0]} seed {s[1]}"] = None if x is None else x["bcp"]["calls"]
        rec["sources"] = {f"{s[0]} seed {s[1]}": abl.results_root(name, *roots[s]) for s in roots}
        if name is not None:
            rec["clean_vs_default"] = fam.add(pooled([(r[("clean", k)] and r[("clean", k)]["bcp"],
                                                       d[("clean", k)] and d[("clean", k)]["bcp"]) for k in (1000, 2000)]),
                                              f"{name} clean")
            rec["randomized_vs_default"] = fam.add(
                paired(r[("randomized", 1000)] and r[("randomized", 1000)]["bcp"],
                       d[("randomized", 1000)] and d[("randomized", 1000)]["bcp"]), f"{name} randomized")
        recs.append(rec)
    fam.adjust()
    lines = ["Flow base, hang_ring, each row one head trained at the paper's config (300 steps of 1024 episodes) "
             "with one change. Success % on eval seed 1000 / seed 2000 (clean) and seed 1000 (randomized); "
             "the tests pair each head with the default head on the same instances.", "",
             "| row | paper SR % | clean SR % s1000 / s2000 | calls (s1000) | vs default (400) | p | p Holm "
             "| randomized SR % | vs default | p | p Holm |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]

    def f(x):
        return "n/a" if x is None else f"{100 * x:.1f}"

    for rec in recs:
        s = rec["sr"]
        calls = rec["calls"]["clean seed 1000"]
        if rec["ablation"] is None:
            tests = "(reference) | | | "
            tests_r = "(reference) | | "
        else:
            tests = pcells(rec["clean_vs_default"]) + " | "
            tests_r = pcells(rec["randomized_vs_default"])
        lines.append(f"| {rec['row']} | {rec['paper_sr']} | {f(s['clean seed 1000'])} / {f(s['clean seed 2000'])} | "
                     f"{'n/a' if calls is None else f'{calls:.2f}'} | {tests}{f(s['randomized seed 1000'])} | {tests_r} |")
    lines += ["", fam.line(), "The paper's numbers are on RoboTwin's Hanging Mug with LingBot-VLA; ours on "
              "hang_ring with the shipped flow base. One training seed per row.", ""]
    return lines, {"rows": recs}


def phase_table(results: str, families: dict) -> tuple[list[str], dict]:
    from experiments.phase_shift import phase_shift_tables

    path = os.path.join(results, "base_quality/base_quality.json")
    with open(path) as fh:
        sweep = json.load(fh)
    tables = phase_shift_tables(sweep)
    fam = families.setdefault("phase", Family(
        "phase", "chi-square test of homogeneity of success over the first chunk's phase phi, one per task "
        "and setting"))
    for setting, t in tables.items():
        for r in t["tasks"]:
            r["test"] = fam.add({"p_value": r["p_value"], "difference": r["gap"]}, f"{r['task']} {setting}")
    fam.adjust()
    a = sweep["args"]
    lines = [f"Flow base, fixed E = {a['horizon']}, the first chunk executes phi actions, phi in {a['phases']}; "
             f"{a['phase_episodes']} paired instances per phase; {sweep.get('device_kind', 'device not recorded')}. "
             "Original: phi = E; Upper / Lower: best / worst phi per task (oracles); held-out gap: phases picked "
             "on half the instances, measured on the other half.", "",
             "| setting | task | Original | Upper | Lower | Gap | held-out gap [95% CI] | best / worst phi | p | p Holm |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for setting, t in tables.items():
        for r in t["tasks"]:
            lo, hi = r["held_out_ci95"]
            lines.append(f"| {setting} | {r['task']} | {r['original']:.2f} | {r['upper']:.2f} | {r['lower']:.2f} | "
                         f"{r['gap']:.2f} | {r['held_out_gap']:.2f} [{lo:.2f}, {hi:.2f}] | {r['best_phase']} / "
                         f"{r['worst_phase']} | {p_text(r['p_value'])} | {p_text(r['test']['p_holm'])} |")
        m = t["mean"]
        lines.append(f"| {setting} | **mean** | {m['original']:.2f} | {m['upper']:.2f} | {m['lower']:.2f} | "
                     f"{m['gap']:.2f} | | | | |")
    lines += ["", fam.line() + " Paper Table 1 (LingBot-VLA, 50 RoboTwin tasks, mean): Original 0.885, Upper "
              "0.937, Lower 0.825, Gap 0.113. The best-phase uniformity test is in the JSON.", ""]
    return lines, {"tables": tables, "source": path}


def curves_table(results: str, md_dir: str) -> list[str]:
    path = os.path.join(results, "curves/curves.json")
    if not os.path.exists(path):
        return ["No training curves recorded.", ""]
    with open(path) as fh:
        curves = json.load(fh)
    names = [n for n in curves if n.startswith(("main_", "act_", "abl_"))]
    lines = [f"Means of the last {next(iter(curves.values())).get('window', 20)} training steps (training "
             "rollouts on training instances, against the fixed-50 reference member of each group); other runs "
             f"in [curves.json]({rel(os.path.abspath(path), md_dir)}).", "",
             "| run | steps | SR | reference SR | calls | reference calls | mean E | curves |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for n in names:
        c = curves[n]
        fig = os.path.join(results, "curves", f"{n}.png")
        link = f"[png]({rel(fig, md_dir)})" if os.path.exists(fig) else "no figure"
        lines.append(f"| {n} | {c['steps']} | {c['success_rate']:.3f} | {c['reference_success_rate']:.3f} | "
                     f"{c['calls']:.2f} | {c['reference_calls']:.2f} | {c['mean_horizon']:.1f} | {link} |")
    return lines + [""]


def provenance(results: str, md_dir: str) -> list[str]:
    """One row per results JSON the tables read (settings folded together), from what each file records."""
    groups: dict = {}
    files = []
    for dirpath, _, names in os.walk(results):
        if "results.json" in names:
            files.append(os.path.join(dirpath, "results.json"))
    used_prefixes = ("main/", "baselines/", "baselines_gpu_aac/", "baselines_gpu/", "act/", "ablations/",
                     "checks/main_seed2000/", "checks/peg_insert_one_device/seed2000", "checks/act_paper_",
                     "checks/table5_seed2000/")
    for path in sorted(files):
        relpath = os.path.relpath(path, results)
        if not relpath.startswith(used_prefixes):
            continue
        with open(path) as fh:
            d = json.load(fh)
        c = d.get("config", {})
        folder = os.path.dirname(relpath)
        if os.path.basename(folder) in SETTINGS:
            folder = os.path.dirname(folder)
        strategies = ", ".join(sorted({mr.canonical(r) for e in d.get("tasks", {}).values() for r in e["rows"]}))
        made = d.get("provenance", {})  # written by every evaluation since provenance became data
        key = (folder, made.get("device") or d.get("device_kind") or "not recorded", c.get("batch_size"),
               c.get("seed"), strategies, made["date"][:10] if "date" in made else "not recorded",
               made["commit"][:12] if "commit" in made else "not recorded", f"`{made['command']}`" if made.get("command")
               else "`eval.py compare` (config in the JSON)")
        groups.setdefault(key, []).append(c.get("setting"))
    lines = ["From each results JSON (settings folded into one row where all else agrees). The files record "
             "the device, the eval subcommand and its full config; files written before evaluations recorded "
             "their provenance say \"not recorded\" for the date, the commit and the command line.", "",
             "| results (under docs/results/) | settings | device | batch | eval seed | strategies | date | commit "
             "| command |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for (folder, device, batch, seed, strategies, date, commit, command), settings in groups.items():
        lines.append(f"| `{folder}` | {', '.join(s for s in SETTINGS if s in settings)} | {device} | {batch} | {seed} | "
                     f"{strategies} | {date} | {commit} | {command} |")
    sweep = os.path.join(results, "base_quality/base_quality.json")
    if os.path.exists(sweep):
        with open(sweep) as fh:
            s = json.load(fh)
        lines.append(f"| `base_quality/base_quality.json` | {', '.join(s['args']['phase_settings'])} | "
                     f"{s.get('device_kind') or 'not recorded'} | {s['args'].get('batch')} | {s['args'].get('seed')} | "
                     f"fixed-50 phase sweep | not recorded | not recorded | `scripts/base_quality.py` (args in the JSON) |")
    return lines + [""]


# ---------------------------------------------------------------- claims

def _sig(test: dict | None, sign: int, key: str) -> bool:
    return test is not None and sign * test["difference"] > 0 and test[key] < ALPHA


def _where(o: dict, test: str, sign: int, key: str, base: str = "") -> list[str]:
    return [f"{base}{t} {setting}" for setting in SETTINGS for t, v in o[setting]["tasks"].items()
            if _sig(v[test], sign, key)]


def claims(flow: dict, act: dict, sel: dict, abls: dict, phase: dict) -> tuple[list[str], list[dict]]:
    """The paper's claims, each with the test that decides it here: the verdict uses the
    Holm-adjusted p-values (`p_holm`); `raw` says what raw p-values would have said."""
    out = []
    total = sum(len(flow[s]["tasks"]) for s in SETTINGS)
    a_total = sum(len(act[s]["tasks"]) for s in SETTINGS)
    srows = [r for r in sel["rows"] if r["vs_pick"] is not None]
    ab = {r["ablation"]: r for r in abls["rows"]}
    t5 = [ab[n] for n in ("softmax_head", "success_reward")]
    t8 = [r for r in abls["rows"] if r["ablation"] not in (None, "softmax_head", "success_reward")]
    ph = phase["tables"]
    c = flow["clean"]["tasks"]
    mean = lambda k, col: float(np.mean([v["rows"][k][col] for v in c.values()]))  # noqa: E731

    def n_or(items):
        return ", ".join(items) or "none"

    def evaluate(key: str) -> list[tuple[str, str, str, str]]:
        """(claim, table, test, verdict) with p-values `key` ("p_holm" or "p_value")."""
        res = []
        above = _where(flow, "vs_fixed50", +1, key)
        pc, pr = flow["clean"]["pooled_fixed50"], flow["randomized"]["pooled_fixed50"]
        res.append((f"BCP is above the full chunk (fixed-50) on the flow base: on {len(above)} of {total} "
                    f"task-settings; pooled {pts(pc['difference'])} points clean (p {p_text(pc['p_value'])}, Holm {p_text(pc['p_holm'])}), "
                    f"{pts(pr['difference'])} randomized (p {p_text(pr['p_value'])}, Holm {p_text(pr['p_holm'])}); paper +4.06 over 50 tasks",
                    "main-table", "McNemar; families flow: BCP vs fixed-50, flow: pooled",
                    "holds" if len(above) == total else "partly" if above else "not reproduced"))
        ao, bo = _where(flow, "vs_oracle", +1, key), _where(flow, "vs_oracle", -1, key)
        po = flow["clean"]["pooled_oracle"]
        res.append((f"BCP against the best single fixed horizon picked in hindsight (oracle): above on {n_or(ao)}; "
                    f"below on {n_or(bo)}; level on the rest; pooled clean {pts(po['difference'])} (p "
                    f"{p_text(po['p_value'])}, Holm {p_text(po['p_holm'])})", "main-table", "McNemar; family flow: BCP vs oracle",
                    "holds" if not bo else "partly"))
        sa = [f"{r['base']} {r['task']} {r['setting']}" for r in srows if _sig(r["vs_pick"], +1, key)]
        sb = [f"{r['base']} {r['task']} {r['setting']}" for r in srows if _sig(r["vs_pick"], -1, key)]
        fp = next((x["test"] for x in sel.get("pooled", []) if (x["base"], x["setting"]) == ("flow", "clean")), None)
        fp_text = "" if fp is None else (f"; flow clean pooled {pts(fp['difference'])} points (p {p_text(fp['p_value'])}, "
                                         f"Holm {p_text(fp['p_holm'])})")
        res.append((f"Against a fixed horizon selected on seed 1000 and tested on seed 2000 ({len(srows)} "
                    f"comparisons, both bases): BCP above on {n_or(sa)}; below on {n_or(sb)}; level on the rest"
                    f"{fp_text}",
                    "selected-e", "McNemar; families selected E, selected E: pooled", "holds" if not sb else "partly"))
        aa = _where(flow, "vs_aac", +1, key)
        pa = flow["clean"]["pooled_aac"]
        res.append((f"BCP is above AAC, the strongest heuristic (paper Fig. 4): on {len(aa)} of {total} task-settings "
                    f"({n_or(aa)}); pooled clean {pts(pa['difference'])} (p {p_text(pa['p_value'])}, Holm {p_text(pa['p_holm'])})",
                    "main-table", "McNemar; families flow: BCP vs AAC, flow: pooled",
                    "holds" if len(aa) == total else "partly (pooled yes, per task mostly level)"))
        b_calls, f_calls = mean("bcp", "calls"), mean("fixed-50", "calls")
        b_rt, f_rt = mean("bcp", "runtime_paper_s"), mean("fixed-50", "runtime_paper_s")
        res.append((f"Cost (paper Table 4: 5.614 against 5.382 calls, runtime 10.24 against 10.43 s): BCP makes "
                    f"{b_calls:.2f} calls per episode against fixed-50's {f_calls:.2f} ({b_calls / f_calls:.2f}x, clean "
                    f"mean); runtime at 938.10 ms per call {b_rt:.1f} s against {f_rt:.1f} s", "main-table",
                    "descriptive, means over tasks (no test)",
                    "holds" if b_rt <= f_rt else "partly (few extra calls; runtime not lower)"))
        xa = _where(act, "vs_fixed50", +1, key)
        xo_b, xo_a = _where(act, "vs_oracle", -1, key), _where(act, "vs_oracle", +1, key)
        res.append((f"The gain carries to another base (ACT): above fixed-50 on {len(xa)} of {a_total} task-settings; "
                    f"against the oracle above on {n_or(xo_a)}, below on {n_or(xo_b)}", "act-base",
                    "McNemar; families act: BCP vs fixed-50, act: BCP vs oracle",
                    "holds" if len(xa) == a_total and not xo_b else "partly"))
        s5 = [f"{r['ablation']} {k.split('_')[0]}" for r in t5 for k in ("clean_vs_default", "randomized_vs_default")
              if r[k] is not None and r[k][key] < ALPHA]
        d, sr_ = ab[None], ab["success_reward"]
        res.append((f"Table 5 (softmax 78 < Bernoulli 83 < Bernoulli + RER 87 %): success heads differing from the "
                    f"default: {n_or(s5)}; RER's head makes fewer calls ({d['calls']['clean seed 1000']:.2f} "
                    f"against {sr_['calls']['clean seed 1000']:.2f}, clean), as in the paper", "ablations",
                    "McNemar; family ablations", "partly (calls yes, success order not reproduced)"
                    if not s5 else "partly"))
        below8 = [f"{r['ablation']} {k.split('_')[0]}" for r in t8 for k in ("clean_vs_default", "randomized_vs_default")
                  if _sig(r[k], -1, key)]
        above8 = [f"{r['ablation']} {k.split('_')[0]}" for r in t8 for k in ("clean_vs_default", "randomized_vs_default")
                  if _sig(r[k], +1, key)]
        res.append((f"Table 8 (each change from the default costs 3-9 points): rows below the default: {n_or(below8)}; "
                    f"above it: {n_or(above8)}", "ablations", "McNemar; family ablations",
                    "holds" if below8 else "not reproduced"))
        sig = {st: [r["task"] for r in t["tasks"] if r["test"][key] < ALPHA] for st, t in ph.items()}
        res.append((f"A fixed chunk's phase matters (paper Table 1, gap 11.3 points): success depends on phi on "
                    f"{len(sig['clean'])} of 6 tasks clean and {len(sig.get('randomized', []))} of 6 randomized; "
                    f"mean gap {100 * ph['clean']['mean']['gap']:.1f} points clean", "phase-shift",
                    "chi-square of homogeneity; family phase", "holds" if len(sig["clean"]) == 6 else "partly"))
        return res

    adjusted, raw = evaluate("p_holm"), evaluate("p_value")
    lines = []
    for i, ((text, table, test, verdict), (raw_text, _, _, raw_verdict)) in enumerate(zip(adjusted, raw), 1):
        changed = "" if raw_text == text else f" With raw p instead: {raw_text.split(': ', 1)[-1]}."
        lines.append(f"{i}. {text}. Test: {test} ([table](#{table})). **{verdict}**.{changed}")
        out.append({"claim": text, "table": table, "test": test, "verdict": verdict,
                    "with_raw_p": raw_text, "verdict_with_raw_p": raw_verdict})
    return lines + [""], out


# ---------------------------------------------------------------- the document

def setup_lines(flow_raw: dict) -> list[str]:
    e = flow_raw["clean"]["hang_ring"]
    cfg = e["bcp_run_config"]
    g, o, h, r = cfg["grpo"], cfg["optim"], cfg["head"], cfg["reward"]
    episodes_per_step = g["instances_per_step"] * g["group_size"] * g.get("rollout_epochs", 1)
    return [
        "- **Tasks**: six MJX manipulation tasks (" + ", ".join(FLOW_TASKS) + "), each in a clean and a "
        "randomized setting; heads are trained on clean only.",
        "- **Bases** (frozen, 50-step chunks): a flow-matching policy (all tables) and an ACT policy "
        "([ACT table](#act-base)); both shipped in `bcp_jax/assets/`.",
        f"- **Evaluation**: {e['config']['episodes']} held-out instances per row, every strategy of a row on the "
        "same instances (paired tests); eval seed 1000, and seed 2000 as a second held-out set.",
        f"- **BCP config (the paper's)**: Bernoulli head, {h['num_layers']} layers, width {h['width']}, "
        f"{h['num_heads']} heads; candidates {cfg['horizons']['candidates']}; GRPO group {g['group_size']}, "
        f"{episodes_per_step} episodes per step, {o['train_steps']} steps, temperature {g['temperature']}; "
        f"lr {o['learning_rate']:g} {o['schedule']}; RER delta+ {r['delta_plus']}, delta- {r['delta_minus']} "
        "(`configs/default.toml`).",
        "- **Tests**: exact McNemar on paired instances; Holm-adjusted within each table's named family "
        f"(`bcp_jax.stats.holm`); significant means adjusted p < {ALPHA}. Success intervals and every "
        "other column are in the JSON.",
        "- **Oracle**: the best fixed horizon picked on the instances it is reported on (an upper bound for any "
        "fixed E); the [selected-E table](#selected-e) picks on one set and reports on another.",
        f"- **Run archives**: the tree of commit `{ARCHIVE_COMMIT}` holds every full run archive "
        "(`docs/results/runs/*/run.tar.gz`, optimizer state included) for resuming a run.",
        "",
    ]


def build(results: str = RESULTS, md_path: str = "docs/RESULTS.md", figures: bool = True) -> tuple[str, dict]:
    md_dir = os.path.dirname(os.path.abspath(md_path)) or "."
    results_abs = os.path.abspath(results)
    families: dict = {}
    flow_raw = load_flow(results)
    act_raw = mr.load_results(os.path.join(results, "act"))
    if figures:
        for raw, root in ((flow_raw, "main"), (act_raw, "act")):
            mr.plot_strategies(mr.summarize(raw), os.path.join(results, root))
    flow_lines, flow = main_tables(flow_raw, "flow", FLOW_TASKS, results, md_dir,
                                   os.path.join(results_abs, "main"), families, "main-table")
    act_lines, act = main_tables(act_raw, "act", ACT_TASKS, results, md_dir,
                                 os.path.join(results_abs, "act"), families, "act-base")
    sel_lines, sel = selected_e(flow, act, results, families)
    from experiments import aggregate

    agg = aggregate.run(results)
    agg_png = os.path.join(results, "aggregate.png")
    if figures:
        aggregate.plot(agg, agg_png)
    headline_png = os.path.join(results, "main", "headline_clean.png")
    if figures:
        plot_headline(flow, sel, headline_png)
    if os.path.exists(headline_png):
        flow_lines = [f"![BCP against fixed-50, the oracle and AAC, clean]({rel(os.path.abspath(headline_png), md_dir)})",
                      "", *flow_lines]
    abl_lines, abls = ablation_tables(results, families)
    ph_lines, ph = phase_table(results, families)
    claim_lines, claim_list = claims(flow, act, sel, abls, ph)
    lines = ["# Results: BCP against fixed execution horizons", "",
             "Generated by `python experiments/report.py --results-md docs/RESULTS.md` from the JSON under "
             "`docs/results/`; do not edit by hand. Numbers behind it: `docs/results/results_summary.json`.", "",
             "## Setup", "", *setup_lines(flow_raw),
             '<a id="main-table"></a>', "## Main result: flow base, six tasks (paper Tables 2, 9; Fig. 4)", "",
             devices_line(flow), "", *flow_lines,
             '<a id="selected-e"></a>', "## A fixed horizon selected without the test set", "", *sel_lines,
             '<a id="aggregate"></a>', "## Aggregate over tasks (interquartile mean, Agarwal et al. 2021)", "",
             *aggregate_lines(agg, agg_png, md_dir),
             '<a id="act-base"></a>', "## Another base: ACT, three tasks", "", devices_line(act), "", *act_lines,
             '<a id="ablations"></a>', "## Ablations: paper Tables 5 and 8 (hang_ring)", "", *abl_lines,
             '<a id="phase-shift"></a>', "## Phase shift (paper Table 1)", "", *ph_lines,
             '<a id="curves"></a>', "## Training curves", "", *curves_table(results, md_dir),
             '<a id="claims"></a>', "## Claims against the paper", "",
             "Each claim states the test that decides it; p-values are Holm-adjusted within the family named.", "",
             *claim_lines,
             '<a id="provenance"></a>', "## Provenance", "", *provenance(results, md_dir),
             "## Reproduce", "",
             "`bash experiments/reproduce.sh` runs every training and evaluation behind these tables on one GPU, one "
             "plain `train.py` / `eval.py` line each; [experiments/README.md](../experiments/README.md) maps each "
             "paper table to its config, command, output and time. Then regenerate this file with "
             "`python experiments/report.py --results-md docs/RESULTS.md`."]
    text = "\n".join(lines).rstrip() + "\n"
    summary = {"families": {k: f.summary() for k, f in families.items()}, "claims": claim_list,
               "selected_e": sel, "ablations": abls, "archive_commit": ARCHIVE_COMMIT, "aggregate": agg}
    return text, summary


def headline(flow: dict, families: dict | None = None) -> str:
    c = flow["clean"]["tasks"]
    lines = ["| task | fixed-50 % | oracle best fixed % (E) | AAC % | BCP % | BCP calls / fixed-50 calls "
             "| p Holm, BCP vs fixed-50 |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for t, v in c.items():
        r = v["rows"]
        lines.append(f"| {t} | {sr(r['fixed-50'])} | {sr(r[v['oracle']])} ({v['oracle'].split('-')[1]}) | "
                     f"{sr(r.get('aac'))} | {sr(r['bcp'])} | {r['bcp']['calls'] / r['fixed-50']['calls']:.2f} | "
                     f"{p_text(v['vs_fixed50']['p_holm'])} |")
    m = lambda k: 100 * np.mean([v["rows"][k]["success_rate"] for v in c.values()])  # noqa: E731
    mo = 100 * np.mean([v["rows"][v["oracle"]]["success_rate"] for v in c.values()])
    ratio = np.mean([v["rows"]["bcp"]["calls"] for v in c.values()]) / np.mean(
        [v["rows"]["fixed-50"]["calls"] for v in c.values()])
    p = flow["clean"]["pooled_fixed50"]
    lines.append(f"| **mean** | {m('fixed-50'):.1f} | {mo:.1f} | {m('aac'):.1f} | {m('bcp'):.1f} | {ratio:.2f} | "
                 f"pooled {p_text(p['p_holm'])} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--results", default=RESULTS, help="the results folder (default docs/results)")
    ap.add_argument("--results-md", default="docs/RESULTS.md", help="the file to write")
    ap.add_argument("--summary", default="", help="the JSON of the numbers (default <results>/results_summary.json)")
    ap.add_argument("--headline", default="", help="also write the headline table (markdown) to this file")
    ap.add_argument("--no-figures", action="store_true", help="do not redraw the success-against-runtime figures")
    args = ap.parse_args(argv)
    try:
        text, summary = build(args.results, args.results_md, figures=not args.no_figures)
    except (FileNotFoundError, ValueError, KeyError) as error:
        print(f"report.py: {error}", file=sys.stderr)
        return 1
    os.makedirs(os.path.dirname(os.path.abspath(args.results_md)), exist_ok=True)
    with open(args.results_md, "w") as fh:
        fh.write(text)
    from experiments.report import write_json

    write_json(os.path.join(args.results, "aggregate.json"), summary.pop("aggregate"))
    with open(args.summary or os.path.join(args.results, "results_summary.json"), "w") as fh:
        json.dump(summary, fh, indent=1, default=str)
    if args.headline:
        families: dict = {}
        _, flow = main_tables(load_flow(args.results), "flow", FLOW_TASKS, args.results, ".", args.results,
                              families, "main-table")
        with open(args.headline, "w") as fh:
            fh.write(headline(flow))
    print(f"wrote {args.results_md} ({text.count(chr(10))} lines)")
    return 0
