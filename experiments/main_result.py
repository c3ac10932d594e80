"""Paper Tables 2 / 9 and Figure 4 on our suite: BCP against every baseline, per task and setting.

Reads the `eval.py compare` outputs laid out as `<root>/<task>/<setting>/results.json` (one BCP
head per task, every strategy on the same instances; experiments/reproduce.sh writes them) and
writes, for each setting:
  - the table: success with its 95 % Wilson interval, calls, executed steps, mean horizon,
    estimated runtime with the measured t_infer and with the paper's 938.10 ms;
  - averages over all tasks and over the low-success tasks (fixed-50 below 90 % in that setting);
  - McNemar's exact test of BCP against fixed-50 on the paired instances, per task and pooled,
    and against each task's best fixed horizon (an oracle's pick on the same instances);
  - the paper's targets, each with the number that decides it (computed here, never typed in);
  - `<root>/sr_vs_runtime_<setting>.png` (Figure 4: one panel per task and the average) and
    `<root>/horizons_by_time_<setting>.png` (where BCP's chosen horizons fall in the episode);
and `<root>/summary.json`; the long markdown table is printed, or with --results-md FILE written
into that file's section `--section` (docs/RESULTS.md itself is written whole by
experiments/report.py, which reuses this module's loading and merging).

    python experiments/main_result.py --root docs/results/main --baselines-root docs/results/baselines \\
        --baselines-root docs/results/baselines_gpu_aac
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from bcp_jax.base.export import read_policy_manifest  # noqa: E402
from bcp_jax.base.protocol import PolicySpec, is_stochastic  # noqa: E402
from bcp_jax.figures import set_runtime_axis  # noqa: E402

from bcp_jax.eval.registry import needs_stochastic_base  # noqa: E402
from bcp_jax.eval.runtime import estimated_runtime  # noqa: E402
from bcp_jax.stats import mcnemar  # noqa: E402
from experiments.report import pct, rerun_command, sr_ci, write_json, write_section  # noqa: E402

HEURISTICS = ("random", "action_trigger", "uncertainty", "aac")
ALL_TASKS = 6  # the suite's tasks (envs_mjx.list_tasks()): the count targets are out of six
LOW_SUCCESS = 0.9  # "low-success tasks": the base below 90 % at fixed-50 (the paper's split)
# what must agree before rows of two evaluations share a table: the same instances (and base)
SAME = ("seed", "episodes", "episode_length", "setting")
COLUMNS = ("success_rate", "calls", "executed_steps", "mean_horizon", "runtime_s", "runtime_paper_s")


def canonical(row: dict) -> str:
    """A strategy's name across tasks: BCP rows carry their checkpoint step ("bcp (step 300)")."""
    if row.get("kind") == "bcp":
        return "bcp-greedy" if row["strategy"].startswith("bcp-greedy") else "bcp"
    return row["strategy"]


def load_entry(path: str, task: str | None = None) -> tuple[str, dict]:
    """(task, entry) of one eval.py results.json: the task's entry, its "rows" keyed by canonical
    name, with the file's base, device and configs beside them. `task=None`: the file must hold
    exactly one task (pooled_paired.py names folders, not tasks)."""
    with open(path) as f:
        results = json.load(f)
    if task is None:
        if len(results["tasks"]) != 1:
            raise ValueError(f"{path} holds tasks {sorted(results['tasks'])}: name a folder of one task's evaluation")
        (task,) = results["tasks"]
    elif task not in results["tasks"]:
        raise ValueError(f"{path} has tasks {list(results['tasks'])}, not {task!r}")
    entry = dict(results["tasks"][task])
    entry["rows"] = {canonical(r): r for r in entry["rows"]}
    entry["base"] = results["base"]
    entry["base_sha256"] = results.get("base_sha256")
    entry["device_kind"] = results.get("device_kind")
    entry["config"] = results["config"]  # the EvalConfig: seed, episodes, bcp_run, ...
    entry["bcp_run_config"] = results.get("bcp_run_config")  # the evaluated head's training config
    # eval.py saves results.json after every strategy; an evaluation stopped midway has
    # complete=False and only the strategies it finished (older files have no key)
    entry["complete"] = results.get("complete", True)
    return task, entry


def load_results(root: str) -> dict:
    """{setting: {task: results.json's task entry (load_entry)}}."""
    out: dict = {}
    if not os.path.isdir(root):
        raise FileNotFoundError(f"{root}: no such directory (expected {root}/<task>/<setting>/results.json)")
    for task in sorted(os.listdir(root)):
        for setting in ("clean", "randomized"):
            path = os.path.join(root, task, setting, "results.json")
            if not os.path.exists(path):
                continue
            _, entry = load_entry(path, task)
            if entry["config"]["setting"] != setting:
                raise ValueError(f"{path} was evaluated in setting {entry['config']['setting']!r}, not {setting!r}")
            if not entry["complete"]:
                print(f"warning: {path} is an unfinished evaluation (strategies so far: "
                      f"{', '.join(entry['rows'])})", file=sys.stderr)
            out.setdefault(setting, {})[task] = entry
    if not out:
        raise FileNotFoundError(f"no {root}/<task>/<setting>/results.json found")
    return out


def merge_baselines(results: dict, baselines: dict, root: str, baselines_root: str) -> dict:
    """Adds the baseline rows of a separate evaluation (every heuristic
    once per task, the head-independent rows) to each task's BCP evaluation, for the strategies
    the BCP evaluation lacks; its own rows (fixed-50 beside bcp, the paired test) stay. Refuses
    evaluations on other instances or another base artifact."""
    for setting, by_task in results.items():
        for task, entry in by_task.items():
            other = baselines.get(setting, {}).get(task)
            if other is None:
                continue
            for key in SAME:
                mine, theirs = entry["config"].get(key), other["config"].get(key)
                if mine != theirs:
                    raise ValueError(f"{baselines_root}/{task}/{setting}: {key}={theirs!r}, but "
                                     f"{root}/{task}/{setting} has {key}={mine!r}: not the same instances")
            if entry["base_sha256"] != other["base_sha256"]:
                raise ValueError(f"{baselines_root}/{task}/{setting} was evaluated on base {other['base']} (sha256 "
                                 f"{str(other['base_sha256'])[:12]}), {root}/{task}/{setting} on {entry['base']} "
                                 f"({str(entry['base_sha256'])[:12]}): not the same base policy")
            # another batch size runs the same instances through other compiled shapes (another
            # floating-point order in the contact solver): said next to the table, not refused
            their_batch, our_batch = other["config"].get("batch_size"), entry["config"].get("batch_size")
            other_batch = ({"batch_size": their_batch}
                           if None not in (their_batch, our_batch) and their_batch != our_batch else {})
            for name, row in other["rows"].items():
                if name not in entry["rows"]:
                    entry["rows"][name] = {**rescale_runtime(row, other["inference_seconds"], entry["inference_seconds"]),
                                           "source": f"{baselines_root}/{task}/{setting}",
                                           "device_kind": other["device_kind"], **other_batch}
    return results


def rescale_runtime(row: dict, measured_seconds: float, target_seconds: float) -> dict:
    """`row` with its measured-t_infer runtime recomputed at `target_seconds` per call: a baseline
    evaluation on another device (e.g. the CPU) measured another t_infer, and a table's measured
    runtimes must share one. The estimate is linear in the calls and steps, so it holds for the
    episode means; the call time covers the sampling strategies' extra samples, as in eval.py."""
    if row.get("not_applicable") or measured_seconds == target_seconds:
        return row
    seconds_per_call = target_seconds * max(1, row.get("samples_per_call", 1))
    return {**row, "runtime_s": float(estimated_runtime(row["calls"], row["executed_steps"], seconds_per_call)),
            "runtime_rescaled_from_t_infer": measured_seconds}


def strategies_of(by_task: dict) -> list[str]:
    """Strategy names in the order of the first task, then any others."""
    names: list[str] = []
    for entry in by_task.values():
        names += [n for n in entry["rows"] if n not in names]
    return names


def averages(by_task: dict, tasks: list[str], names: list[str]) -> dict:
    """Mean of each column over `tasks`, per strategy; None where some task lacks it or it is n/a."""
    out = {}
    for name in names:
        rows = [by_task[t]["rows"].get(name) for t in tasks]
        if not tasks or any(r is None or r.get("not_applicable") for r in rows):
            out[name] = None
            continue
        out[name] = {c: float(np.mean([r[c] for r in rows])) for c in COLUMNS}
    return out


def pooled_mcnemar(by_task: dict, tasks: list[str], a: str = "bcp", b: str = "fixed-50") -> dict | None:
    """McNemar over the instances of all `tasks` together (each instance paired with itself)."""
    sa, sb = [], []
    for t in tasks:
        ra, rb = by_task[t]["rows"].get(a), by_task[t]["rows"].get(b)
        if not ra or not rb or "successes" not in ra or "successes" not in rb:
            return None
        sa += ra["successes"]
        sb += rb["successes"]
    return {"n": len(sa), **mcnemar(np.asarray(sa, np.float32), np.asarray(sb, np.float32))}


def best_fixed_paired(rows: dict) -> dict | None:
    """BCP against the fixed horizon with the highest success on this task's instances (ties: the
    longer horizon, fewer calls), McNemar on the paired instances. The horizon is picked after
    seeing these instances, so the bar is an oracle's and favours the fixed side: fixed-50 is the
    reference, this says whether BCP also matches the best single E per task."""
    bcp = rows.get("bcp")
    fixed = [n for n, r in rows.items() if n.startswith("fixed-") and not r.get("not_applicable") and "successes" in r]
    if not bcp or "successes" not in bcp or not fixed:
        return None
    best = max(fixed, key=lambda n: (rows[n]["success_rate"], int(n.split("-", 1)[1])))
    result = mcnemar(np.asarray(bcp["successes"], np.float32), np.asarray(rows[best]["successes"], np.float32))
    return {"fixed": best, "n": len(bcp["successes"]), **result}


def paired_of(entry: dict) -> dict | None:
    for p in entry.get("paired", []):
        if p["a"].startswith("bcp") and not p["a"].startswith("bcp-greedy") and p["b"] == "fixed-50":
            return p
    return None


def count_target(hits: int, evaluated: int, needed: int) -> bool | None:
    """A target "on at least `needed` of the six tasks": met once `needed` tasks hit, missed once
    more tasks missed than six allow (or all six are in), undecided (None) until then."""
    if hits >= needed:
        return True
    if evaluated - hits > ALL_TASKS - needed or evaluated >= ALL_TASKS:
        return False
    return None


def deterministic_bases(bases: list[str]) -> bool:
    """Whether no base named samples (ACT), by the rule eval.py applies (`is_stochastic`): the
    sampling heuristics (uncertainty, AAC) have nothing to measure there. False when a manifest
    is unreadable (the heuristics then count as missing, as before)."""
    try:
        return bool(bases) and not any(is_stochastic(PolicySpec.from_dict(read_policy_manifest(b)["spec"]))
                                       for b in bases)
    except (OSError, KeyError, TypeError, ValueError):
        return False


def targets(summary: dict) -> list[dict]:
    """The targets (the paper's directions), each with the numbers that decide it."""
    out = []
    clean = summary.get("clean")
    if clean and "bcp" in clean["strategies"] and "fixed-50" in clean["strategies"]:
        per = clean["per_task"]
        # a task whose evaluation stopped before bcp (or fixed-50) ran decides nothing yet
        tasks = [t for t in per if "bcp" in per[t] and "fixed-50" in per[t]]
        at_least = [t for t in tasks if per[t]["bcp"]["success_rate"] >= per[t]["fixed-50"]["success_rate"]]
        out.append({"target": "clean: BCP's success >= fixed-50's on at least 5 of 6 tasks",
                    "value": f"{len(at_least)} of {len(tasks)} ({', '.join(at_least) or 'none'})",
                    "met": count_target(len(at_least), len(tasks), needed=5)})
        better = [t for t in tasks if (p := clean["paired"].get(t)) and p["difference"] >= 0.05 and p["p_value"] < 0.05]
        out.append({"target": "clean: BCP above fixed-50 by >= 5 points, McNemar p < 0.05, on at least 2 tasks",
                    "value": f"{len(better)} of {len(tasks)} ({', '.join(better) or 'none'})",
                    "met": count_target(len(better), len(tasks), needed=2)})
        avg = clean["average"]
        b, f = avg.get("bcp"), avg.get("fixed-50")
        if b and f:
            ratio = b["calls"] / f["calls"]
            out.append({"target": "clean: BCP's calls per episode at most 1.3x fixed-50's (mean over tasks)",
                        "value": f"{b['calls']:.2f} vs {f['calls']:.2f} ({ratio:.2f}x)", "met": ratio <= 1.3})
            out.append({"target": "clean: BCP's runtime with t_infer = 938.10 ms at most fixed-50's (mean over tasks)",
                        "value": f"{b['runtime_paper_s']:.1f} s vs {f['runtime_paper_s']:.1f} s",
                        "met": b["runtime_paper_s"] <= f["runtime_paper_s"]})
            beaten, lost, absent = [], [], []
            # on a deterministic base the sampling heuristics do not apply (eval.py marks them n/a):
            # the target is decided by the others rather than left open for want of them
            inapplicable = [h for h in HEURISTICS if needs_stochastic_base(h)] if deterministic_bases(clean["bases"]) else []
            for h in HEURISTICS:
                if h in inapplicable:
                    continue
                if avg.get(h) is None:  # not run, or n/a on some task (a deterministic base)
                    absent.append(h)
                    continue
                (beaten if b["success_rate"] > avg[h]["success_rate"] else lost).append(h)
            parts = [f"above {', '.join(beaten) or 'none'}"]
            if lost:
                parts.append(f"not above {', '.join(lost)}")
            if absent:
                parts.append(f"no average for {', '.join(absent)}")
            if inapplicable:
                parts.append(f"{', '.join(inapplicable)} n/a (deterministic base)")
            value = "; ".join(parts)
            out.append({"target": "clean: BCP's mean success above every heuristic's (random, action trigger, uncertainty, AAC)",
                        "value": value, "met": False if lost else (None if absent else True)})
    rand = summary.get("randomized")
    if rand and rand["average"].get("bcp") and rand["average"].get("fixed-50"):
        b, f = rand["average"]["bcp"], rand["average"]["fixed-50"]
        out.append({"target": "randomized (never trained on): BCP's mean success not below fixed-50's",
                    "value": f"{pct(b['success_rate'])} vs {pct(f['success_rate'])} %",
                    "met": b["success_rate"] >= f["success_rate"]})
    return out


def summarize(results: dict) -> dict:
    summary = {}
    for setting, by_task in results.items():
        tasks = list(by_task)
        names = strategies_of(by_task)
        low = [t for t in tasks if (f := by_task[t]["rows"].get("fixed-50")) and not f.get("not_applicable")
               and f["success_rate"] < LOW_SUCCESS]
        summary[setting] = {
            "tasks": tasks, "strategies": names, "low_success_tasks": low,
            "per_task": {t: {n: by_task[t]["rows"][n] for n in names if n in by_task[t]["rows"]} for t in tasks},
            "critical_stages": {t: by_task[t].get("critical_stages", []) for t in tasks},
            "average": averages(by_task, tasks, names),
            "average_low_success": averages(by_task, low, names),
            "paired": {t: p for t in tasks if (p := paired_of(by_task[t]))},
            "pooled_paired": pooled_mcnemar(by_task, tasks),
            "paired_best_fixed": {t: p for t in tasks if (p := best_fixed_paired(by_task[t]["rows"]))},
            "episodes": sorted({by_task[t]["config"]["episodes"] for t in tasks}),
            "seeds": sorted({by_task[t]["config"]["seed"] for t in tasks}),
            "bases": sorted({by_task[t]["base"] for t in tasks}),
            "inference_seconds": {t: by_task[t]["inference_seconds"] for t in tasks},
        }
    summary["targets"] = targets(summary)
    return summary


def _t_infer_text(inference_seconds: dict) -> str:
    """The measured t_infer each task's rows use: each task's BCP evaluation measures its own (one
    number when they agree to 0.1 ms), so a single mean over tasks would name a call time that no
    row was computed with."""
    ms = {t: f"{1000 * s:.1f}" for t, s in inference_seconds.items()}
    if len(set(ms.values())) == 1:
        return f"measured t_infer {next(iter(ms.values()))} ms per call"
    return "measured t_infer per call (each task's rows use their own): " + ", ".join(
        f"{t} {v} ms" for t, v in ms.items())


def _row_cells(row: dict | None) -> str:
    if row is None:  # missing from this task's evaluation (e.g. one stopped midway): not the same as n/a
        return "not run | | | | | "
    if row.get("not_applicable"):
        return "n/a (deterministic base) | | | | | "
    return (f"{sr_ci(row)} | {row['calls']:.2f} | {row['executed_steps']:.1f} | {row['mean_horizon']:.1f} | "
            f"{row['runtime_s']:.2f} | {row['runtime_paper_s']:.1f}")


def _avg_cells(avg: dict | None, rows: list[dict | None]) -> str:
    """An average's cells; `rows` are the strategy's rows on the averaged tasks, which say why
    there is no average: n/a on some task (a deterministic base), or not run on every task."""
    if avg is None:
        if any(r is not None and r.get("not_applicable") for r in rows):
            return "n/a (deterministic base) | | | | | "
        return "not run on every task | | | | | "
    return (f"{pct(avg['success_rate'])} | {avg['calls']:.2f} | {avg['executed_steps']:.1f} | "
            f"{avg['mean_horizon']:.1f} | {avg['runtime_s']:.2f} | {avg['runtime_paper_s']:.1f}")


HEADER = ("| {first} | strategy | SR % [95% CI] | calls | exec. steps | mean E | runtime s (measured t_infer) "
          "| runtime s (938.10 ms) |\n| --- | --- | --- | --- | --- | --- | --- | --- |")


def render(summary: dict, title: str, root: str, md_dir: str = "docs") -> str:
    """The section's markdown; figure links are relative to `md_dir`, the folder of the file it goes into."""
    lines = [f"### {title}", ""]
    for setting in ("clean", "randomized"):
        s = summary.get(setting)
        if not s:
            continue
        lines += [f"#### {setting}", "",
                  f"Base {', '.join(s['bases'])}; {', '.join(map(str, s['episodes']))} episodes per row, the same "
                  f"instances for every strategy (eval seed {', '.join(map(str, s['seeds']))}); "
                  f"{_t_infer_text(s['inference_seconds'])}.", "", HEADER.format(first="task")]
        for t in s["tasks"]:
            for n in s["strategies"]:
                lines.append(f"| {t} | {n} | {_row_cells(s['per_task'][t].get(n))} |")
        merged = sorted({r["source"] for t in s["tasks"] for r in s["per_task"][t].values() if "source" in r})
        if merged:
            lines += ["", f"Rows of the strategies missing from a task's BCP evaluation come from the separate "
                      f"evaluation of the head-independent strategies on the same instances and base: "
                      f"{', '.join(f'`{m}`' for m in merged)}."]
            rescaled = sorted({f"{r.get('device_kind')} ({1000 * r['runtime_rescaled_from_t_infer']:.1f} ms)"
                               for t in s["tasks"] for r in s["per_task"][t].values()
                               if "runtime_rescaled_from_t_infer" in r})
            if rescaled:
                lines[-1] += (f" Some were evaluated on another device ({', '.join(rescaled)} per call there): their "
                              f"measured-t_infer runtime is recomputed at their task's t_infer above from their calls and "
                              f"steps (the estimate is linear in t_infer); success, calls and steps are as measured.")
            batches = sorted({f"`{r['source']}` at {r['batch_size']}" for t in s["tasks"]
                              for r in s["per_task"][t].values() if "batch_size" in r})
            if batches:
                lines[-1] += (f" Some ran with another batch size than the BCP evaluation ({', '.join(batches)} "
                              f"episodes per batch): the same instances through other compiled shapes, whose "
                              f"floating-point order a contact-rich rollout amplifies (experiments/README.md).")
        lines += ["", f"Averages over tasks (low-success: fixed-50 below {LOW_SUCCESS:.0%} in this setting: "
                  f"{', '.join(s['low_success_tasks']) or 'none'}):", "", HEADER.format(first="tasks")]
        for label, key, tasks in (("all", "average", s["tasks"]),
                                  ("low-success", "average_low_success", s["low_success_tasks"])):
            if not tasks:
                continue
            for n in s["strategies"]:
                rows = [s["per_task"][t].get(n) for t in tasks]
                lines.append(f"| {label} | {n} | {_avg_cells(s[key].get(n), rows)} |")
        if s["paired"]:
            lines += ["", "BCP against fixed-50 on the paired instances (exact McNemar):", "",
                      "| task | SR_BCP - SR_fixed-50 | only BCP succeeds | only fixed-50 succeeds | p |",
                      "| --- | --- | --- | --- | --- |"]
            for t, p in s["paired"].items():
                lines.append(f"| {t} | {100 * p['difference']:+.1f} pts | {p['only_a']} | {p['only_b']} | {p['p_value']:.3g} |")
            if s["pooled_paired"]:
                p = s["pooled_paired"]
                lines.append(f"| all ({p['n']} instances) | {100 * p['difference']:+.1f} pts | {p['only_a']} | "
                             f"{p['only_b']} | {p['p_value']:.3g} |")
        if s["paired_best_fixed"]:
            lines += ["", "BCP against each task's oracle fixed horizon (the E with the highest success on these same "
                      "instances, picked after seeing them; exact McNemar):", "",
                      "| task | oracle E | SR_BCP - SR_oracle | only BCP succeeds | only the fixed succeeds | p |",
                      "| --- | --- | --- | --- | --- | --- |"]
            for t, p in s["paired_best_fixed"].items():
                lines.append(f"| {t} | {p['fixed']} | {100 * p['difference']:+.1f} pts | {p['only_a']} | "
                             f"{p['only_b']} | {p['p_value']:.3g} |")
        lines += ["", f"![success against runtime, {setting}]({os.path.relpath(_fig(root, 'sr_vs_runtime', setting), md_dir)})"]
        if any("bcp" in s["per_task"][t] for t in s["tasks"]):
            lines += [f"![BCP's horizons by episode time, {setting}]"
                      f"({os.path.relpath(_fig(root, 'horizons_by_time', setting), md_dir)})"]
        lines.append("")
    if summary["targets"]:
        lines += ["Targets (the paper's directions):", "", "| target | here | met |", "| --- | --- | --- |"]
        verdict = {True: "yes", False: "**no**", None: "undecided (tasks or strategies missing)"}
        lines += [f"| {t['target']} | {t['value']} | {verdict[t['met']]} |" for t in summary["targets"]]
        lines.append("")
    return "\n".join(lines)


def _fig(root: str, stem: str, setting: str) -> str:
    return os.path.join(root, f"{stem}_{setting}.png")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _panels(plt, count: int, cols: int, width: float, height: float):
    """A figure of `count` panels, `cols` a row."""
    cols = min(cols, count)
    rows = -(-count // cols)
    return plt.subplots(rows, cols, figsize=(width * cols, height * rows), squeeze=False)


def _finish(plt, fig, axes, used: int, title: str, path: str, ncol: int) -> None:
    """Blank the unused panels, one legend below (every label of every panel, once), title, save."""
    for ax in list(axes.flat)[used:]:
        ax.axis("off")
    by_label = {}  # a strategy missing from the first panel (not run on that task) still gets its entry
    for ax in list(axes.flat)[:used]:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            by_label.setdefault(label, handle)
    handles, labels = list(by_label.values()), list(by_label)
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), ncol) or 1, fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 0.95))
    fig.savefig(path, dpi=110, bbox_inches="tight")  # a legend wider than one panel stays whole
    plt.close(fig)


def plot_strategies(summary: dict, root: str) -> list[str]:
    """Figure 4: success (95 % CI) against estimated runtime (paper's t_infer), one point per
    strategy, one panel per task and one for the average."""
    plt = _pyplot()
    written = []
    for setting in ("clean", "randomized"):
        s = summary.get(setting)
        if not s:
            continue
        panels = [*s["tasks"], "average"]
        fig, axes = _panels(plt, len(panels), 4, 3.6, 3.0)
        colors = {n: plt.cm.tab10(i % 10) for i, n in enumerate(s["strategies"])}
        for ax, panel in zip(axes.flat, panels):
            runtimes = []
            for n in s["strategies"]:
                if panel == "average":
                    r = s["average"].get(n)
                    if r is None:
                        continue
                    ax.plot(r["runtime_paper_s"], r["success_rate"], "o", color=colors[n], label=n)
                else:
                    r = s["per_task"][panel].get(n)
                    if r is None or r.get("not_applicable"):
                        continue
                    ax.errorbar(r["runtime_paper_s"], r["success_rate"],
                                yerr=[[r["success_rate"] - r["ci_lo"]], [r["ci_hi"] - r["success_rate"]]],
                                fmt="o", color=colors[n], capsize=2, label=n)
                runtimes.append(r["runtime_paper_s"])
            log_x = set_runtime_axis(ax, runtimes)
            ax.set_title(panel, fontsize=9)
            ax.grid(True, alpha=0.3, which="both")
            ax.set_xlabel("runtime per episode (s, t_infer 938.10 ms" + (", log scale)" if log_x else ")"), fontsize=7)
            ax.set_ylabel("success rate", fontsize=7)
        path = _fig(root, "sr_vs_runtime", setting)
        _finish(plt, fig, axes, len(panels), f"success against estimated runtime ({setting}; paper Fig. 4)", path, 9)
        written.append(path)
    return written


def plot_horizons(summary: dict, root: str) -> list[str]:
    """Where BCP's horizons fall: per task, the share of decisions in each horizon bin by episode
    time (stacked bars), the mean chosen horizon (line) and the task's two precision-critical
    stages (shaded; `critical_stages` of eval.py's results, docs/ENVS.md)."""
    plt = _pyplot()
    written = []
    for setting in ("clean", "randomized"):
        s = summary.get(setting)
        if not s:
            continue
        tasks = [t for t in s["tasks"] if "horizons_by_time" in s["per_task"][t].get("bcp", {})]
        if not tasks:
            continue
        fig, axes = _panels(plt, len(tasks), 3, 4.2, 3.0)
        for ax, t in zip(axes.flat, tasks):
            h = s["per_task"][t]["bcp"]["horizons_by_time"]
            counts = np.asarray(h["counts"], float)  # (T, K)
            edges = np.asarray(h["time_edges"])
            share = counts / np.maximum(counts.sum(1, keepdims=True), 1)
            bottom = np.zeros(len(share))
            width = np.diff(edges)
            hedges = h["horizon_edges"]
            for k in range(share.shape[1]):
                label = f"E {int(hedges[k] + 0.5)}-{int(hedges[k + 1] - 0.5)}"
                ax.bar(edges[:-1], share[:, k], width=width, bottom=bottom, align="edge",
                       color=plt.cm.viridis(k / max(1, share.shape[1] - 1)), label=label, alpha=0.8)
                bottom += share[:, k]
            for k, (first, last) in enumerate(s["critical_stages"].get(t, [])):
                ax.axvspan(first, last, facecolor="none", edgecolor="red", hatch="//", lw=1.2, zorder=3,
                           label="critical stage" if k == 0 else None)
            twin = ax.twinx()
            mean = np.asarray([np.nan if m is None else m for m in h["mean_horizon"]], float)
            twin.plot(edges[:-1] + width / 2, mean, "k.-", label="mean E")
            twin.set_ylim(0, 52)
            twin.set_ylabel("mean chosen E", fontsize=7)
            ax.set_title(t, fontsize=9)
            ax.set_xlabel("episode step of the decision", fontsize=7)
            ax.set_ylabel("share of decisions", fontsize=7)
        path = _fig(root, "horizons_by_time", setting)
        _finish(plt, fig, axes, len(tasks), f"BCP's chosen horizons by episode time ({setting})", path, 9)
        written.append(path)
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", default="docs/results/main", help="<root>/<task>/<setting>/results.json")
    ap.add_argument("--baselines-root", action="append", default=[],
                    help="rows of the head-independent strategies from a separate evaluation; "
                         "repeatable: a strategy's row comes from the first root that has it")
    ap.add_argument("--title", default="Main result: BCP on the shipped flow base (paper Tables 2, 9; Fig. 4)")
    ap.add_argument("--section", default="main_result", help="section name in --results-md")
    ap.add_argument("--results-md", default="", help="write the section into this file (docs/RESULTS.md is written whole by report.py)")
    args = ap.parse_args(argv)
    try:
        results = load_results(args.root)
        for baselines_root in args.baselines_root:
            results = merge_baselines(results, load_results(baselines_root), args.root, baselines_root)
    except (FileNotFoundError, ValueError) as error:
        print(f"main_result.py: {error}", file=sys.stderr)
        return 1
    summary = summarize(results)
    plot_strategies(summary, args.root)
    plot_horizons(summary, args.root)
    write_json(os.path.join(args.root, "summary.json"), summary)
    text = render(summary, args.title, args.root, os.path.dirname(args.results_md) if args.results_md else "docs")
    command = rerun_command("experiments/main_result.py", options=(
        ("--root", args.root, None), ("--baselines-root", args.baselines_root, []),
        ("--section", args.section, ap.get_default("section")), ("--results-md", args.results_md, ""),
        ("--title", args.title, ap.get_default("title"))))
    text = f"{text}\nMade by `{command}` from `{args.root}/*/*/results.json`.\n"
    if args.results_md:
        write_section(args.results_md, args.section, text)
        print(f"wrote section {args.section!r} of {args.results_md}, {args.root}/summary.json and figures")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
