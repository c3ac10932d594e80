"""Training curves of every BCP run: success, calls and mean horizon against
the training step, next to the fixed-50 reference member of the same groups.

Reads each run's `metrics.jsonl` and `bcp_manifest.json` from a run directory, a run archive
(`train.py --archive`) or a folder of committed
runs (`docs/results/runs/<name>/`), and writes `<out>/<name>.png` per run, `<out>/curves.json`
and, with --results-md, a section `training_curves` of that file: one line per run with its last-20-step means.

    python experiments/curves.py docs/results/runs/* --out docs/results/curves
    python experiments/curves.py runs/main_hang_ring --keep docs/results/runs   # also copy metrics + manifest
    python experiments/curves.py docs/results/runs/run_a docs/results/runs/run_b --steps 85:104
                                           # only prints each run's means over steps 85-104 (both ends in)
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tarfile

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from bcp_jax.checkpoint import MANIFEST, METRICS  # noqa: E402
from experiments.report import rerun_command, write_json, write_section  # noqa: E402

WINDOW = 20  # the curves' moving average and the "last steps" of the summary
KEPT = (METRICS, MANIFEST)


def read_files(source: str) -> tuple[str, dict[str, str]]:
    """(name, {file: text}) of the KEPT files of a run directory or a run archive."""
    if os.path.isdir(source):
        name = os.path.basename(os.path.normpath(source))
        files = {k: open(os.path.join(source, k)).read() for k in KEPT if os.path.exists(os.path.join(source, k))}
    elif source.endswith(".tar.gz"):
        name = os.path.basename(source)[: -len(".tar.gz")]
        with tarfile.open(source, "r:gz") as tar:
            files = {k: tar.extractfile(k).read().decode() for k in KEPT if k in tar.getnames()}
    else:
        raise FileNotFoundError(f"{source}: neither a run directory nor a run archive (.tar.gz)")
    if METRICS not in files:
        raise FileNotFoundError(f"{source}: no {METRICS} (not a train.py run?)")
    return name, files


def parse_run(files: dict[str, str]) -> tuple[list[dict], dict]:
    """(metrics rows, manifest) from `read_files`' texts; a line torn by a kill mid-write is skipped."""
    rows = []
    for line in files[METRICS].splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows, json.loads(files.get(MANIFEST, "{}"))


def smooth(x: np.ndarray, window: int = WINDOW) -> np.ndarray:
    """Trailing moving average (shorter at the start)."""
    c = np.cumsum(np.insert(np.asarray(x, float), 0, 0.0))
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(0, idx - window)
    return (c[idx] - c[lo]) / (idx - lo)


# summary name -> metrics.jsonl key; the section's table needs all but the entropy
WINDOW_KEYS = {"success_rate": "charts/success_rate", "reference_success_rate": "charts/reference_success_rate",
               "calls": "charts/calls", "reference_calls": "charts/reference_calls",
               "mean_horizon": "charts/mean_horizon", "horizon_entropy": "losses/entropy"}
SUMMARY_KEYS = ("success_rate", "reference_success_rate", "calls", "reference_calls", "mean_horizon")


def summary(rows: list[dict]) -> dict:
    last = rows[-WINDOW:]
    return {"steps": int(rows[-1]["step"]), "window": len(last),
            **{name: float(np.mean([r[WINDOW_KEYS[name]] for r in last])) for name in SUMMARY_KEYS},
            "seconds_per_step": float(np.median([r["seconds"] for r in rows[1:] or rows]))}


def window_means(rows: list[dict], first: int, last: int) -> dict:
    """Means over the steps first..last (both in) of the WINDOW_KEYS a run records: runs of one
    seed compared at the same steps saw the same training instances."""
    inside = [r for r in rows if first <= r["step"] <= last]
    if not inside:
        raise ValueError(f"no step in {first}..{last} (the run has steps {rows[0]['step']}..{rows[-1]['step']})")
    means = {name: float(np.mean([r[key] for r in inside])) for name, key in WINDOW_KEYS.items() if key in inside[0]}
    return {"steps": len(inside), **means}


def parse_steps(text: str) -> tuple[int, int]:
    try:
        first, last = (int(part) for part in text.split(":"))
    except ValueError:
        raise ValueError(f"--steps {text!r}: expected FIRST:LAST, two step numbers (e.g. 85:104)") from None
    if first > last:
        raise ValueError(f"--steps {text!r}: FIRST must not exceed LAST")
    return first, last


def print_windows(sources: list[str], first: int, last: int) -> int:
    lines = [f"means over training steps {first}-{last} (training rollouts, not held-out)",
             "| run | steps | " + " | ".join(WINDOW_KEYS) + " |"]
    for source in sources:
        name, files = read_files(source)
        means = window_means(parse_run(files)[0], first, last)
        lines.append(f"| {name} | {means['steps']} | " + " | ".join(
            f"{means[k]:.3f}" if k in means else "-" for k in WINDOW_KEYS) + " |")
    print("\n".join(lines))
    return 0


def episodes_per_step(manifest: dict) -> str:
    """Training episodes per step (the paper's scale is 1024), "?" if unknown: the table shows it
    because runs at a smaller scale (a CPU's) are not the paper's runs. The manifest's `num_envs`
    is the whole step's env batch, rollout epochs x instances x G (bcp_jax.trainer), so it is
    not multiplied by the epochs again."""
    if "num_envs" not in manifest:
        return "?"
    return str(int(manifest["num_envs"]))


def plot(name: str, rows: list[dict], manifest: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    step = np.asarray([r["step"] for r in rows])
    get = lambda k: np.asarray([r[k] for r in rows], float)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    panels = (("success rate", "charts/success_rate", "charts/reference_success_rate"),
              ("base calls per episode", "charts/calls", "charts/reference_calls"),
              ("mean chosen horizon", "charts/mean_horizon", None))
    for ax, (label, key, ref) in zip(axes, panels):
        ax.plot(step, get(key), color="tab:blue", alpha=0.25)
        ax.plot(step, smooth(get(key)), color="tab:blue", label="BCP members")
        if ref:
            ax.plot(step, get(ref), color="tab:gray", alpha=0.25)
            ax.plot(step, smooth(get(ref)), color="tab:gray", label="fixed-50 reference")
        ax.set_xlabel("training step")
        ax.set_title(label, fontsize=9)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    cfg = manifest.get("config", {})
    fig.suptitle(f"{name}: {cfg.get('task', '?')}, base {cfg.get('base_policy', '?')}, "
                 f"{episodes_per_step(manifest)} episodes/step, head "
                 f"{cfg.get('head', {}).get('kind', '?')}, reward {cfg.get('reward', {}).get('kind', '?')} "
                 f"(lines: {WINDOW}-step moving average)", fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="run directories or run archives (.tar.gz)")
    ap.add_argument("--out", default="docs/results/curves")
    ap.add_argument("--keep", default="", help="also copy each run's metrics and manifest to <keep>/<name>/")
    ap.add_argument("--results-md", default="")
    ap.add_argument("--steps", default="", metavar="FIRST:LAST",
                    help="only print each run's means over these training steps (writes nothing)")
    args = ap.parse_args(argv)
    if args.steps:
        try:
            return print_windows(args.runs, *parse_steps(args.steps))
        except (ValueError, FileNotFoundError, tarfile.TarError) as error:
            print(f"curves.py: {error}", file=sys.stderr)
            return 1
    lines = ["### Training curves", "",
             f"Every run's curves against the fixed-50 reference member of its groups; numbers are the means of "
             f"the last {WINDOW} steps (training rollouts, the training instances: the tables above use held-out ones).", "",
             "| run | task | base | episodes / step | steps | SR | reference SR | calls | reference calls | mean E | s / step | curves |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    everything = {}
    for source in args.runs:
        try:
            name, files = read_files(source)
            rows, manifest = parse_run(files)
        except (FileNotFoundError, KeyError, tarfile.TarError) as error:
            print(f"curves.py: {error}", file=sys.stderr)
            return 1
        if not rows:
            print(f"curves.py: {source}: metrics.jsonl is empty", file=sys.stderr)
            return 1
        path = os.path.join(args.out, f"{name}.png")
        plot(name, rows, manifest, path)
        s = summary(rows)
        everything[name] = s
        cfg = manifest.get("config", {})
        rel = os.path.relpath(path, os.path.dirname(os.path.abspath(args.results_md)) if args.results_md else ".")
        lines.append(f"| {name} | {cfg.get('task', '?')} | {cfg.get('base_policy', '?')} | {episodes_per_step(manifest)} | {s['steps']} | "
                     f"{s['success_rate']:.3f} | {s['reference_success_rate']:.3f} | {s['calls']:.2f} | "
                     f"{s['reference_calls']:.2f} | {s['mean_horizon']:.1f} | {s['seconds_per_step']:.2f} | [png]({rel}) |")
        if args.keep:
            keep = os.path.join(args.keep, name)
            os.makedirs(keep, exist_ok=True)
            for k, text in files.items():
                with open(os.path.join(keep, k), "w") as f:
                    f.write(text)
    command = rerun_command("experiments/curves.py", args.runs, (
        ("--out", args.out, None), ("--keep", args.keep, ""), ("--results-md", args.results_md, "")))
    lines += ["", f"Made by `{command}`."]
    text = "\n".join(lines) + "\n"
    write_json(os.path.join(args.out, "curves.json"), everything)
    if args.results_md:
        write_section(args.results_md, "training_curves", text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
