"""McNemar's exact test of two rows pooled over several instance sets.

One evaluation of 200 instances often cannot tell a 5-point difference from noise; evaluating the
same two heads on a second held-out set (another eval seed) and pooling the paired instances
can. Each argument names one evaluation's row as `DIR:STRATEGY` (DIR holds eval.py's
results.json; STRATEGY as main_result.py names rows: `bcp`, `fixed-50`, ...). The i-th `--a` is
paired with the i-th `--b`, which must be the same instances (the task and main_result.SAME:
eval seed, episodes, episode length, setting).

    python experiments/pooled_paired.py \\
        --a docs/results/ablations_cpu_act/coarse_horizons/hang_ring/clean:bcp \\
            docs/results/checks/ablations_cpu_act_seed2000/coarse_horizons/hang_ring/clean:bcp \\
        --b docs/results/cpu_scale_act/hang_ring/clean:bcp \\
            docs/results/checks/cpu_scale_act_seed2000/hang_ring/clean:bcp
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from bcp_jax.stats import mcnemar  # noqa: E402
from experiments.main_result import SAME, load_entry  # noqa: E402


def load_row(spec: str) -> tuple[dict, dict]:
    """(row, instances) of `DIR:STRATEGY`; instances = the task and the evaluation's SAME config keys."""
    directory, sep, strategy = spec.rpartition(":")
    if not sep or not directory or not strategy:
        raise ValueError(f"{spec!r}: expected DIR:STRATEGY (e.g. docs/results/main/hang_ring/clean:bcp)")
    path = os.path.join(directory, "results.json")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no results.json (eval.py compare --out {directory})")
    task, entry = load_entry(path)
    rows = entry["rows"]
    if strategy not in rows:
        raise ValueError(f"{path} has no row {strategy!r}; it has {', '.join(rows)}")
    row = rows[strategy]
    if row.get("not_applicable") or "successes" not in row:
        raise ValueError(f"{spec}: the row has no per-instance successes to pair")
    return row, {"task": task, **{k: entry["config"].get(k) for k in SAME}}


def pool(a_specs: list[str], b_specs: list[str]) -> dict:
    """The pooled test of the `a` rows against the `b` rows, set by set paired."""
    if len(a_specs) != len(b_specs) or not a_specs:
        raise ValueError(f"--a names {len(a_specs)} evaluations and --b {len(b_specs)}: give each --a its --b")
    a_all, b_all, sets = [], [], []
    for a_spec, b_spec in zip(a_specs, b_specs):
        (a_row, a_inst), (b_row, b_inst) = load_row(a_spec), load_row(b_spec)
        if a_inst != b_inst:
            raise ValueError(f"{a_spec} and {b_spec} are not the same instances: {a_inst} against {b_inst}")
        a_all += a_row["successes"]
        b_all += b_row["successes"]
        sets.append({"a": a_spec, "b": b_spec, **a_inst,
                     "a_success_rate": float(np.mean(a_row["successes"])),
                     "b_success_rate": float(np.mean(b_row["successes"]))})
    test = mcnemar(np.asarray(a_all, np.float32), np.asarray(b_all, np.float32))
    return {"n": len(a_all), "a_success_rate": float(np.mean(a_all)), "b_success_rate": float(np.mean(b_all)),
            "sets": sets, **test}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", nargs="+", required=True, help="DIR:STRATEGY, one per instance set")
    ap.add_argument("--b", nargs="+", required=True, help="DIR:STRATEGY, the same instance sets in the same order")
    args = ap.parse_args(argv)
    try:
        result = pool(args.a, args.b)
    except (ValueError, FileNotFoundError, KeyError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    for s in result["sets"]:
        print(f"{s['task']} {s['setting']} seed {s['seed']} ({s['episodes']} instances): "
              f"A {100 * s['a_success_rate']:.1f} %, B {100 * s['b_success_rate']:.1f} %")
    print(f"pooled over {result['n']} paired instances: A {100 * result['a_success_rate']:.1f} %, "
          f"B {100 * result['b_success_rate']:.1f} %, A - B {100 * result['difference']:+.1f} points, "
          f"only A {result['only_a']}, only B {result['only_b']}, exact McNemar p = {result['p_value']:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
