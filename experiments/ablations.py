"""Paper Tables 5, 7 and 8 on hang_ring: each ablation is a full BCP training run, evaluated like
the main result (eval.py compare, fixed-50 and bcp on the same held-out instances).

The default configuration's row (Bernoulli head + RER, 2 encoder layers, candidates {15..50},
temperature 1.0, constant learning rate) is the main result's hang_ring run
(`docs/results/main/hang_ring/<setting>/`); every other row is `docs/results/ablations/<name>/
hang_ring/<setting>/`, a head trained with `configs/ablations/<name>.toml` (experiments/reproduce.sh).
Rows whose results are missing are listed
as not run. Writes the section `ablations` (or --section) of --results-md and
`<ablation-root>/ablations_<setting>.json`.

Every row is compared with the default row, so all must come from heads trained at the same
scale (episodes per step, rollout epochs, train steps) on the same base, and be evaluated on the
same held-out instances (main_result.SAME: eval seed, episodes, episode length, setting): rows
that are not refuse the table, naming the differences. Each row also gets an exact McNemar test
against the default row on those instances (the paper orders Table 5's rows; this says whether a
difference is more than noise). `--groups head` writes Table 5 only. A stand-in at another scale
takes its own roots and section, e.g. the heads at 128 episodes per step on ACT:

    python experiments/ablations.py
    python experiments/ablations.py --main-root docs/results/cpu_scale_act \
      --ablation-root docs/results/ablations_cpu_act --section ablations_cpu_act --groups head \
      --title "Table 5 at CPU scale on ACT hang_ring (128 episodes/step, clean)"
"""
from __future__ import annotations

import argparse
import os
import re
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from bcp_jax.stats import mcnemar  # noqa: E402
from experiments.main_result import SAME, load_results, paired_of  # noqa: E402
from experiments.report import rerun_command, sr_ci, write_json, write_section  # noqa: E402

DEFAULT = None  # the main result's run
# (table, group, row label, ablation name or DEFAULT)
ROWS = (
    ("Table 5 / 7: head and reward", "head", "RL (Softmax Head), success reward", "softmax_head"),
    ("Table 5 / 7: head and reward", "head", "RL (Bernoulli head), success reward", "success_reward"),
    ("Table 5 / 7: head and reward", "head", "RL (Bernoulli head) + RER (default)", DEFAULT),
    ("Table 8: encoder layers", "layers", "1 layer", "layers_1"),
    ("Table 8: encoder layers", "layers", "2 layers (default)", DEFAULT),
    ("Table 8: encoder layers", "layers", "4 layers", "layers_4"),
    ("Table 8: encoder layers", "layers", "6 layers", "layers_6"),
    ("Table 8: candidate horizons", "candidates", "{15, 20, ..., 50} (default)", DEFAULT),
    ("Table 8: candidate horizons", "candidates", "{20, 30, 40, 50}", "coarse_horizons"),
    ("Table 8: rollout temperature", "temperature", "1.0 (default)", DEFAULT),
    ("Table 8: rollout temperature", "temperature", "1.6", "temperature_1_6"),
    ("Table 8: learning-rate schedule", "lr", "constant (default)", DEFAULT),
    ("Table 8: learning-rate schedule", "lr", "cosine", "cosine_lr"),
)
GROUPS = tuple(dict.fromkeys(group for _, group, _, _ in ROWS))  # the tables, in order: head, layers, ...
# what must match between a row and the default row for the comparison to mean anything, besides
# the instances and the base (main_result.SAME and base_sha256, as for merged baselines): the
# heads' training scale, which no ablation changes
SAME_SCALE = (("grpo", "instances_per_step"), ("grpo", "group_size"), ("grpo", "rollout_epochs"),
              ("optim", "train_steps"), ("base_policy",), ("task",))


def results_root(name: str | None, main_root: str, ablation_root: str) -> str:
    """Where a row's evaluation lies: the main result's for the default row, else the ablation's."""
    return main_root if name is None else os.path.join(ablation_root, name)


def load_row(results: dict, task: str, setting: str, root: str) -> dict | None:
    """The bcp and fixed-50 rows of `root`'s evaluation of `task` in `setting` (`results` =
    `load_results(root)`, {} when it has none), or None if that evaluation is not there."""
    entry = results.get(setting, {}).get(task)
    if entry is None:
        return None
    if "bcp" not in entry["rows"]:
        raise ValueError(f"{root}/{task}/{setting}/results.json: no bcp row (evaluate with --strategies fixed-50,bcp)")
    bcp = entry["rows"]["bcp"]
    # evaluations before trained_step was written carry the step in their label only ("bcp (step 57)")
    step = bcp.get("trained_step")
    if step is None:
        label_step = re.search(r"step (\d+)", bcp.get("strategy", ""))
        step = int(label_step.group(1)) if label_step else None
    return {"bcp": bcp, "fixed-50": entry["rows"].get("fixed-50"), "paired": paired_of(entry),
            "episodes": entry["config"]["episodes"], "instances": {key: entry["config"].get(key) for key in SAME},
            "run": entry["config"].get("bcp_run"), "base": entry.get("base"), "base_sha256": entry.get("base_sha256"),
            "run_config": entry.get("bcp_run_config"), "step": step}


def _config_value(config: dict | None, path: tuple[str, ...]):
    for key in path:
        if not isinstance(config, dict) or key not in config:
            return None
        config = config[key]
    return config


def mismatches(rows: dict[str, dict]) -> list[str]:
    """What differs between the evaluated rows ({label: load_row(...)}) that makes them not
    comparable: the base, the held-out instances, the heads' training scale. Values a results.json
    does not record (older files) are not compared."""
    problems = []
    fields = [("base", lambda r: r["base"]), ("base sha256", lambda r: r["base_sha256"])] + [
        (f"eval {key}", lambda r, key=key: r["instances"][key]) for key in SAME] + [
        (".".join(path), lambda r, path=path: _config_value(r["run_config"], path)) for path in SAME_SCALE]
    for name, value in fields:
        seen = {label: v for label, v in ((label, value(r)) for label, r in rows.items()) if v not in (None, "")}
        if len(set(map(repr, seen.values()))) > 1:
            problems.append(f"{name} differs: " + ", ".join(f"{label!r}: {v!r}" for label, v in seen.items()))
    return problems


def vs_default(bcp: dict, default_bcp: dict | None) -> dict | None:
    """Exact McNemar test of an ablation's BCP row against the default row's, paired on their
    per-instance successes (bcp_jax.stats.mcnemar: difference = SR_row - SR_default), or None
    where either has no per-instance record."""
    if default_bcp is None or "successes" not in bcp or "successes" not in default_bcp:
        return None
    if len(bcp["successes"]) != len(default_bcp["successes"]):
        return None  # other instances: mismatches() refuses the table
    return mcnemar(np.asarray(bcp["successes"]), np.asarray(default_bcp["successes"]))


def load_root(root: str) -> dict:
    """`load_results(root)`, or {} where nothing was evaluated yet."""
    try:
        return load_results(root)
    except FileNotFoundError:
        return {}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="hang_ring")
    ap.add_argument("--setting", default="clean")
    ap.add_argument("--main-root", default="docs/results/main")
    ap.add_argument("--ablation-root", default="docs/results/ablations")
    ap.add_argument("--results-md", default="")
    ap.add_argument("--section", default="ablations", help="the section of --results-md to write")
    ap.add_argument("--title", default="", help="the section's heading (default: Ablations on TASK ...)")
    ap.add_argument("--groups", default=",".join(GROUPS),
                    help=f"comma-separated tables to write (default: all): {', '.join(GROUPS)}")
    args = ap.parse_args(argv)
    groups = [g.strip() for g in args.groups.split(",") if g.strip()]
    unknown = sorted(set(groups) - set(GROUPS))
    if unknown or not groups:
        print(f"ablations.py: --groups {args.groups!r}: unknown {unknown or 'empty'}; allowed: {', '.join(GROUPS)}",
              file=sys.stderr)
        return 1
    heading = args.title or f"Ablations on {args.task} ({args.setting}; paper Tables 5, 7, 8)"
    out, lines, table = [], [f"### {heading}", ""], None
    header = ("| row | trainable params | steps trained | SR % [95% CI] | fixed-50 SR % (same instances) "
              "| McNemar p vs fixed-50 | vs default row: SR pts (McNemar p) "
              "| calls | exec. steps | mean E | runtime s (938.10 ms) |\n"
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    # read every row first: each is also compared with the default row, which comes last in Table 5
    # (every table has a default row, so choosing tables always keeps it)
    missing, loaded, rows = [], {}, []
    for title, group, label, name in (row for row in ROWS if row[1] in groups):
        root = results_root(name, args.main_root, args.ablation_root)
        path = os.path.join(root, args.task, args.setting, "results.json")
        try:
            if root not in loaded:  # the default row's (main) evaluation serves five tables: read it once
                loaded[root] = load_root(root)
            rows.append((title, group, label, name, path, load_row(loaded[root], args.task, args.setting, root)))
        except (ValueError, KeyError) as error:
            print(f"ablations.py: {error}", file=sys.stderr)
            return 1
    default = next(r for _, _, _, name, _, r in rows if name is DEFAULT)
    evaluated = {label: r for _, _, label, _, _, r in rows if r is not None}
    for title, group, label, name, path, r in rows:
        if title != table:
            lines += (["", f"**{title}**", "", header] if table else [f"**{title}**", "", header])
            table = title
        if r is None:
            lines.append(f"| {label} | not run | | | | | | | | | |")
            missing.append(label)
            out.append({"table": title, "group": group, "row": label, "ablation": name, "run": None})
            continue
        b, f, p = r["bcp"], r["fixed-50"], r["paired"]
        params = b.get("trainable_params")
        fixed = "" if f is None else f"{100 * f['success_rate']:.1f}"
        p_value = "" if p is None else f"{p['p_value']:.3g}"
        # the same held-out instances (mismatches() below refuses the table otherwise): a paired test
        if name is DEFAULT:
            versus, versus_cell = None, "(this row)"
        else:
            versus = vs_default(b, None if default is None else default["bcp"])
            versus_cell = "" if versus is None else f"{100 * versus['difference']:+.1f} ({versus['p_value']:.3g})"
        lines.append(f"| {label} | {'?' if params is None else f'{params:,}'} | {r['step'] or '?'} | {sr_ci(b)} | "
                     f"{fixed} | {p_value} | {versus_cell} | "
                     f"{b['calls']:.2f} | {b['executed_steps']:.1f} | {b['mean_horizon']:.1f} | {b['runtime_paper_s']:.1f} |")
        out.append({"table": title, "group": group, "row": label, "ablation": name, "source": path,
                    **r, "vs_default": versus})
    problems = mismatches(evaluated)
    if problems:
        print("ablations.py: these rows are not comparable with each other:\n  " + "\n  ".join(problems),
              file=sys.stderr)
        return 1
    # --task and --setting always, so the line says which table it is; the rest where not default
    command = rerun_command("experiments/ablations.py", options=(
        ("--task", args.task, None), ("--setting", args.setting, None),
        *((flag, getattr(args, dest), ap.get_default(dest)) for flag, dest in (
            ("--main-root", "main_root"), ("--ablation-root", "ablation_root"), ("--section", "section"),
            ("--title", "title"))),
        ("--groups", ",".join(groups), ",".join(GROUPS)), ("--results-md", args.results_md, "")))
    lines += ["", "Trainable parameters are the head's (the base is frozen)."
              + (" Rows marked *not run* have no evaluation yet: see experiments/README.md for the command of each."
                 if missing else ""),
              "", f"Made by `{command}`."]
    text = "\n".join(lines) + "\n"
    write_json(os.path.join(args.ablation_root, f"ablations_{args.setting}.json"), out)
    if args.results_md:
        write_section(args.results_md, args.section, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
