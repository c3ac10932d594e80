"""The docs/RESULTS.md writers (experiments/report.py, experiments/main_result.py) on eval.py
compare outputs written here by hand in eval.py's results.json layout (no simulator involved:
these scripts only aggregate what eval.py measured)."""
from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from bcp_jax.stats import mcnemar, wilson  # noqa: E402
from experiments import main_result, report  # noqa: E402


def test_write_section_replaces_only_its_own_block(tmp_path):
    path = str(tmp_path / "RESULTS.md")
    report.write_section(path, "one", "first body")
    report.write_section(path, "two", "second body")
    with open(path, "a") as f:
        f.write("\nhand-written text\n")
    report.write_section(path, "one", "new body\nline 2")
    text = open(path).read()
    assert report.read_section(path, "one") == "new body\nline 2"
    assert report.read_section(path, "two") == "second body"
    assert "first body" not in text and "hand-written text" in text
    assert text.index("section: one") < text.index("section: two")  # replaced in place
    with pytest.raises(ValueError, match="section name"):
        report.write_section(path, "Bad Name", "x")


def test_rerun_command_names_only_what_differs_and_pastes_into_a_shell():
    import shlex

    title = "the paper's runs; \"$HOME\""
    command = report.rerun_command("experiments/x.py", ["runs/a b"], (
        ("--root", "docs/results/main", None), ("--section", "main_result", "main_result"),
        ("--baselines-root", ["b1", "b2"], []), ("--title", title, ""), ("--note", "it's", "")))
    assert command.startswith("python experiments/x.py \"runs/a b\" --root docs/results/main --baselines-root b1")
    assert "--section" not in command and '--note "it\'s"' in command  # default left out; apostrophe in "..."
    assert shlex.split(command) == ["python", "experiments/x.py", "runs/a b", "--root", "docs/results/main",
                                    "--baselines-root", "b1", "--baselines-root", "b2", "--title", title,
                                    "--note", "it's"]


def _row(name, kind, successes, calls, steps=180.0, horizon=40.0, t_infer=0.01):
    successes = [int(s) for s in successes]
    n, k = len(successes), sum(successes)
    lo, hi = wilson(k, n)
    return {"strategy": name, "kind": kind, "success_rate": k / n, "ci_lo": lo, "ci_hi": hi, "calls": calls,
            "executed_steps": steps, "mean_horizon": horizon, "runtime_s": steps * 0.02 + calls * t_infer,
            "runtime_paper_s": steps * 0.02 + calls * 0.93810, "samples_per_call": 1, "successes": successes,
            "horizons_by_time": {"time_edges": [0, 25, 50], "horizon_edges": [0.5, 10.5, 20.5, 30.5, 40.5, 50.5],
                                 "counts": [[0, 1, 0, 0, 3], [0, 0, 2, 0, 0]], "mean_horizon": [42.0, 20.0]}}


def _write(root, task, setting, rows, seed=1000, t_infer=0.01, batch_size=None, base="flow"):
    from bcp_jax.stats import mcnemar as exact

    by = {r["strategy"]: r for r in rows}
    paired = [{"a": r["strategy"], "b": "fixed-50", "n": len(r["successes"]),
               **exact(np.asarray(r["successes"], np.float32), np.asarray(by["fixed-50"]["successes"], np.float32))}
              for r in rows if r["kind"] == "bcp"]
    results = {"command": "compare", "base": base, "config": {"setting": setting, "episodes": len(rows[0]["successes"]),
                                                                  "seed": seed, "batch_size": batch_size},
               "tasks": {task: {"inference_seconds": t_infer, "episode_length": 50, "critical_stages": [[10, 15], [30, 40]],
                                "rows": rows, "paired": paired}}}
    d = os.path.join(root, task, setting)
    os.makedirs(d)
    with open(os.path.join(d, "results.json"), "w") as f:
        json.dump(results, f)


def _suite(root):
    rng = np.random.default_rng(0)
    n = 40
    # task a: BCP clearly better than fixed-50 (low-success task); task b: both near-perfect
    fixed_a = (rng.random(n) < 0.3).astype(int)
    bcp_a = np.maximum(fixed_a, rng.random(n) < 0.6).astype(int)
    rows_a = [_row("fixed-50", "fixed", fixed_a, 4.0), _row("random", "random", rng.random(n) < 0.3, 6.0),
              {"strategy": "aac", "kind": "aac", "not_applicable": True, "reason": "deterministic"},
              _row("bcp (step 300)", "bcp", bcp_a, 4.5)]
    rows_b = [_row("fixed-50", "fixed", np.ones(n), 4.0), _row("random", "random", np.ones(n), 6.0),
              _row("aac", "aac", np.ones(n), 9.0), _row("bcp (step 280)", "bcp", np.ones(n), 4.2)]
    _write(root, "a", "clean", rows_a)
    _write(root, "b", "clean", rows_b)
    _write(root, "a", "randomized", [_row("fixed-50", "fixed", fixed_a, 4.0), _row("bcp (step 300)", "bcp", fixed_a, 4.0)])
    return fixed_a, bcp_a


def test_main_result_tables_averages_tests_and_targets(tmp_path):
    root = str(tmp_path / "main")
    fixed_a, bcp_a = _suite(root)
    summary = main_result.summarize(main_result.load_results(root))
    clean = summary["clean"]
    assert clean["tasks"] == ["a", "b"] and clean["strategies"] == ["fixed-50", "random", "aac", "bcp"]
    assert clean["low_success_tasks"] == ["a"]  # fixed-50 below 90 %
    assert clean["critical_stages"]["a"] == [[10, 15], [30, 40]]
    avg = clean["average"]
    assert avg["bcp"]["success_rate"] == pytest.approx((bcp_a.mean() + 1.0) / 2)
    assert avg["bcp"]["calls"] == pytest.approx((4.5 + 4.2) / 2)
    assert avg["aac"] is None  # n/a on one task: no average
    assert clean["average_low_success"]["bcp"]["success_rate"] == pytest.approx(bcp_a.mean())
    # the pooled paired test concatenates the instances of both tasks
    pooled = mcnemar(np.concatenate([bcp_a, np.ones(40)]).astype(np.float32),
                     np.concatenate([fixed_a, np.ones(40)]).astype(np.float32))
    assert clean["pooled_paired"]["n"] == 80 and clean["pooled_paired"]["p_value"] == pytest.approx(pooled["p_value"])
    assert len(summary["targets"]) == 6
    met = {t["target"]: t["met"] for t in summary["targets"]}
    # count targets are out of six tasks: undecided with two of them evaluated
    assert met["clean: BCP's success >= fixed-50's on at least 5 of 6 tasks"] is None
    assert met["clean: BCP above fixed-50 by >= 5 points, McNemar p < 0.05, on at least 2 tasks"] is None
    assert met["clean: BCP's calls per episode at most 1.3x fixed-50's (mean over tasks)"] is True
    assert met["randomized (never trained on): BCP's mean success not below fixed-50's"] is True  # equal
    assert clean["paired"]["a"]["p_value"] < 0.05 and clean["paired"]["a"]["difference"] > 0.05
    # the only fixed horizon here is fixed-50, so the best-fixed test repeats the fixed-50 one
    best = clean["paired_best_fixed"]["a"]
    assert best["fixed"] == "fixed-50" and best["p_value"] == pytest.approx(clean["paired"]["a"]["p_value"])


def test_best_fixed_horizon_is_the_most_successful_and_the_longer_on_a_tie():
    bcp = np.array([1, 1, 1, 0, 1, 0, 1, 1])
    rows = {"bcp": _row("bcp (step 300)", "bcp", bcp, 4.5),
            "fixed-20": _row("fixed-20", "fixed", [1, 1, 1, 1, 1, 1, 0, 0], 9.0),
            "fixed-40": _row("fixed-40", "fixed", [1, 1, 1, 1, 0, 1, 1, 0], 5.0),
            "fixed-50": _row("fixed-50", "fixed", [0, 0, 1, 0, 0, 0, 1, 0], 4.0),
            "random": _row("random", "random", np.ones(8), 6.0)}  # not a fixed horizon: never the bar
    best = main_result.best_fixed_paired(rows)
    assert best["fixed"] == "fixed-40" and best["n"] == 8  # 6 of 8, tied with fixed-20: the longer E
    assert (best["only_a"], best["only_b"]) == (2, 2) and best["difference"] == pytest.approx(0.0)
    assert main_result.best_fixed_paired({"fixed-50": rows["fixed-50"]}) is None  # no BCP row


def test_sampling_heuristics_do_not_leave_the_heuristics_target_open_on_the_act_base(tmp_path):
    # ACT ignores its key: uncertainty and AAC are n/a there, so the target is decided by the others
    rng = np.random.default_rng(1)
    fixed = (rng.random(40) < 0.2).astype(int)
    bcp = np.maximum(fixed, rng.random(40) < 0.7).astype(int)
    rows = [_row("fixed-50", "fixed", fixed, 4.0), _row("random", "random", fixed, 6.0),
            _row("action_trigger", "action_trigger", fixed, 5.0), _row("bcp (step 134)", "bcp", bcp, 4.5)]
    for base in ("act", "flow"):
        root = str(tmp_path / base)
        _write(root, "a", "clean", rows, base=base)
        target = [t for t in main_result.summarize(main_result.load_results(root))["targets"]
                  if t["target"].startswith("clean: BCP's mean success above every heuristic")][0]
        if base == "act":
            assert target["met"] is True and "uncertainty, aac n/a (deterministic base)" in target["value"]
        else:  # on a sampling base they are simply missing: undecided
            assert target["met"] is None and "no average for uncertainty, aac" in target["value"]


def test_an_unfinished_evaluation_is_loaded_with_a_warning(tmp_path, capsys):
    root = str(tmp_path / "main")
    _suite(root)
    path = os.path.join(root, "b", "clean", "results.json")
    with open(path) as f:
        results = json.load(f)
    results["complete"] = False  # what eval.py saves after each strategy, until the last one
    results["tasks"]["b"]["rows"] = results["tasks"]["b"]["rows"][:2]
    with open(path, "w") as f:
        json.dump(results, f)
    loaded = main_result.load_results(root)
    assert loaded["clean"]["b"]["complete"] is False and list(loaded["clean"]["b"]["rows"]) == ["fixed-50", "random"]
    assert loaded["clean"]["a"]["complete"] is True  # files without the key: finished
    assert "b/clean/results.json is an unfinished evaluation (strategies so far: fixed-50, random)" in capsys.readouterr().err
    # the report still builds: task b, without a bcp row yet, decides no target
    md = str(tmp_path / "RESULTS.md")
    assert main_result.main(["--root", root, "--results-md", md]) == 0
    body = report.read_section(md, "main_result")
    assert "| clean: BCP's success >= fixed-50's on at least 5 of 6 tasks | 1 of 1 (a) |" in body
    # a strategy missing from a task's evaluation reads "not run", never "n/a" (not applicable)
    assert "| b | bcp | not run |" in body and "| all | bcp | not run on every task |" in body


def test_main_result_writes_section_figures_and_summary(tmp_path):
    root = str(tmp_path / "main")
    _suite(root)
    md = str(tmp_path / "RESULTS.md")
    assert main_result.main(["--root", root, "--results-md", md]) == 0
    body = report.read_section(md, "main_result")
    assert "| a | bcp |" in body and "| all | bcp |" in body and "| low-success | bcp |" in body
    assert "n/a (deterministic base)" in body and "Targets" in body
    assert f"Made by `python experiments/main_result.py --root {root} --results-md {md}` from" in body
    for stem in ("sr_vs_runtime_clean", "sr_vs_runtime_randomized", "horizons_by_time_clean"):
        assert os.path.getsize(os.path.join(root, f"{stem}.png")) > 5000
    with open(os.path.join(root, "summary.json")) as f:
        assert set(json.load(f)) == {"clean", "randomized", "targets"}
    assert main_result.main(["--root", str(tmp_path / "none")]) == 1  # missing results: an error, not a table


def _metrics_run(run_dir, steps=30):
    os.makedirs(run_dir)
    with open(os.path.join(run_dir, "metrics.jsonl"), "w") as f:
        for s in range(1, steps + 1):
            f.write(json.dumps({"step": s, "seconds": 3.0, "charts/success_rate": s / steps,
                                "charts/reference_success_rate": 0.5, "charts/calls": 8.0 - s / 10,
                                "charts/reference_calls": 6.0, "charts/mean_horizon": 20 + s / 2}) + "\n")
        f.write('{"step": 31, "seco')  # torn by a kill mid-write: skipped
    with open(os.path.join(run_dir, "bcp_manifest.json"), "w") as f:  # bcp_jax.checkpoint.MANIFEST
        json.dump({"num_envs": 128, "rollout_epochs": 2,
                   "config": {"task": "hang_ring", "base_policy": "flow", "head": {"kind": "bernoulli"},
                              "reward": {"kind": "rer"}}}, f)


def test_curves_from_a_run_dir_and_an_archive(tmp_path):
    import tarfile

    from experiments import curves

    _metrics_run(str(tmp_path / "run_a"))
    _metrics_run(str(tmp_path / "staging"))
    with tarfile.open(tmp_path / "run_b.tar.gz", "w:gz") as tar:
        for k in ("metrics.jsonl", "bcp_manifest.json"):
            tar.add(tmp_path / "staging" / k, arcname=k)
    out, md, keep = tmp_path / "curves", tmp_path / "RESULTS.md", tmp_path / "kept"
    assert curves.main([str(tmp_path / "run_a"), str(tmp_path / "run_b.tar.gz"), "--out", str(out),
                        "--results-md", str(md), "--keep", str(keep)]) == 0
    assert (out / "run_a.png").stat().st_size > 5000 and (out / "run_b.png").stat().st_size > 5000
    summary = json.loads((out / "curves.json").read_text())
    assert summary["run_b"]["steps"] == 30 and summary["run_b"]["window"] == 20
    assert summary["run_a"]["success_rate"] == pytest.approx(np.mean(np.arange(11, 31) / 30))
    assert (keep / "run_b" / "metrics.jsonl").exists() and (keep / "run_a" / "bcp_manifest.json").exists()
    # the scale (the step's env batch, rollout epochs included) is a column: a smaller run is not the paper's
    assert "| run_a | hang_ring | flow | 128 | 30 |" in report.read_section(str(md), "training_curves")
    np.testing.assert_allclose(curves.smooth(np.array([1.0, 3.0, 5.0]), window=2), [1.0, 2.0, 4.0])
    assert curves.main([str(tmp_path / "nothing"), "--out", str(out)]) == 1


def test_curves_window_means_over_chosen_steps(tmp_path, capsys):
    from experiments import curves

    _metrics_run(str(tmp_path / "run_a"))
    rows, _ = curves.parse_run(curves.read_files(str(tmp_path / "run_a"))[1])
    means = curves.window_means(rows, 5, 14)
    assert means["steps"] == 10 and "horizon_entropy" not in means  # not recorded by this run
    assert means["success_rate"] == pytest.approx(np.mean(np.arange(5, 15) / 30))
    assert means["mean_horizon"] == pytest.approx(20 + np.mean(np.arange(5, 15)) / 2)
    out = tmp_path / "untouched"
    assert curves.main([str(tmp_path / "run_a"), "--steps", "5:14", "--out", str(out)]) == 0
    assert "| run_a | 10 | 0.317 |" in capsys.readouterr().out and not out.exists()  # prints only
    for bad in ("14:5", "5-14", "40:50"):  # reversed, malformed, outside the run
        assert curves.main([str(tmp_path / "run_a"), "--steps", bad]) == 1
        assert "curves.py: " in capsys.readouterr().err


def test_ablations_table_marks_missing_runs(tmp_path):
    from experiments import ablations

    main_root, abl_root = str(tmp_path / "main"), str(tmp_path / "abl")
    n = 20
    rows = [_row("fixed-50", "fixed", np.arange(n) % 2, 4.0), _row("bcp (step 300)", "bcp", np.arange(n) % 4 > 0, 4.4)]
    rows[1]["trainable_params"] = 12345
    _write(main_root, "hang_ring", "clean", rows)
    # eval.py writes the checkpoint's step as trained_step; older rows have it in their label only
    softmax_rows = [rows[0], {**rows[1], "trained_step": 250}]
    _write(os.path.join(abl_root, "softmax_head"), "hang_ring", "clean", softmax_rows)
    # a row that wins exactly where the default row fails: the paired test against the default row
    _write(os.path.join(abl_root, "success_reward"), "hang_ring", "clean",
           [rows[0], _row("bcp (step 300)", "bcp", np.ones(n), 5.0)])
    md = str(tmp_path / "RESULTS.md")
    assert ablations.main(["--main-root", main_root, "--ablation-root", abl_root, "--results-md", md]) == 0
    body = report.read_section(md, "ablations")
    assert "| success reward | ? | 300 | 100.0 [" in body.replace("RL (Bernoulli head), ", "")
    assert "| +25.0 (0.0625) |" in body  # only it succeeds on the 5 instances the default fails: p = 2 / 2**5
    assert "| +0.0 (1) |" in body and body.count("| (this row) |") == 5
    assert body.count("| 12,345 | 300 | 75.0 [") == 5  # the default row (step from its label) in all 5 tables
    assert body.count("| 12,345 | 250 | 75.0 [") == 1  # the softmax row (its trained_step)
    assert "| 1 layer | not run |" in body and "| cosine | not run |" in body
    saved = json.loads(open(os.path.join(abl_root, "ablations_clean.json")).read())
    assert len(saved) == len(ablations.ROWS) and saved[0]["fixed-50"]["success_rate"] == 0.5
    assert saved[1]["vs_default"]["only_a"] == 5 and saved[1]["vs_default"]["only_b"] == 0
    # every table has a default row, so choosing tables (--groups) always keeps the row they are read against
    assert all(any(g == group and name is None for _, g, _, name in ablations.ROWS) for group in ablations.GROUPS)
    # --groups head: Table 5 only (another instance set, e.g. a second eval seed, needs no Table 8)
    argv = ["--main-root", main_root, "--ablation-root", abl_root, "--results-md", md, "--section", "head_only"]
    assert ablations.main(argv + ["--groups", "head"]) == 0
    head_only = report.read_section(md, "head_only")
    assert "**Table 5 / 7: head and reward**" in head_only and "Table 8" not in head_only
    assert "--groups head" in head_only and "| +25.0 (0.0625) |" in head_only
    assert ablations.main(argv + ["--groups", "head,layer"]) == 1  # a typo names what is allowed


def test_baseline_rows_from_a_separate_evaluation_are_merged_only_on_the_same_instances(tmp_path):
    root, baselines = str(tmp_path / "main"), str(tmp_path / "baselines")
    n = 20
    fixed = np.arange(n) % 2
    _write(root, "a", "clean", [_row("fixed-50", "fixed", fixed, 4.0), _row("bcp (step 300)", "bcp", fixed, 4.1)])
    _write(baselines, "a", "clean", [_row("fixed-50", "fixed", fixed, 4.0), _row("random", "random", fixed, 6.0)])
    merged = main_result.merge_baselines(main_result.load_results(root), main_result.load_results(baselines),
                                         root, baselines)
    rows = merged["clean"]["a"]["rows"]
    assert list(rows) == ["fixed-50", "bcp", "random"]
    assert "source" not in rows["fixed-50"] and rows["random"]["source"] == f"{baselines}/a/clean"
    md = str(tmp_path / "RESULTS.md")
    assert main_result.main(["--root", root, "--baselines-root", baselines, "--results-md", md]) == 0
    assert "| a | random |" in report.read_section(md, "main_result")
    # other instances (another eval seed): refused, naming the key
    other = str(tmp_path / "other")
    _write(other, "a", "clean", [_row("random", "random", fixed, 6.0)], seed=7)
    with pytest.raises(ValueError, match="seed=7"):
        main_result.merge_baselines(main_result.load_results(root), main_result.load_results(other), root, other)
    assert main_result.main(["--root", root, "--baselines-root", other]) == 1
    # another base artifact: refused
    other_base = str(tmp_path / "other_base")
    _write(other_base, "a", "clean", [_row("random", "random", fixed, 6.0)])
    path = os.path.join(other_base, "a", "clean", "results.json")
    data = json.load(open(path))
    data["base_sha256"] = "ffff" * 16
    json.dump(data, open(path, "w"))
    with pytest.raises(ValueError, match="not the same base policy"):
        main_result.merge_baselines(main_result.load_results(root), main_result.load_results(other_base), root, other_base)


def test_merged_baseline_runtimes_use_the_bcp_evaluations_t_infer(tmp_path):
    """Baselines evaluated on another device (the CPU: a slower t_infer) keep their calls and steps;
    their measured-t_infer runtime is recomputed at the BCP evaluation's t_infer."""
    root, baselines = str(tmp_path / "main"), str(tmp_path / "baselines")
    fixed = np.arange(20) % 2
    _write(root, "a", "clean", [_row("fixed-50", "fixed", fixed, 4.0), _row("bcp (step 300)", "bcp", fixed, 4.1)])
    uncertainty = {**_row("uncertainty", "uncertainty", fixed, 6.0, t_infer=0.5 * 5), "samples_per_call": 5}
    _write(baselines, "a", "clean", [_row("fixed-50", "fixed", fixed, 4.0, t_infer=0.5), uncertainty], t_infer=0.5)
    rows = main_result.merge_baselines(main_result.load_results(root), main_result.load_results(baselines),
                                       root, baselines)["clean"]["a"]["rows"]
    # 6 calls x 5 samples at 0.01 s, as if measured on the BCP evaluation's device
    assert rows["uncertainty"]["runtime_s"] == pytest.approx(180.0 * 0.02 + 6.0 * 5 * 0.01)
    assert rows["uncertainty"]["runtime_paper_s"] == uncertainty["runtime_paper_s"]
    assert rows["uncertainty"]["runtime_rescaled_from_t_infer"] == 0.5
    assert rows["fixed-50"]["runtime_s"] == pytest.approx(180.0 * 0.02 + 4.0 * 0.01)  # the BCP file's own row
    md = str(tmp_path / "RESULTS.md")
    assert main_result.main(["--root", root, "--baselines-root", baselines, "--results-md", md]) == 0
    section = report.read_section(md, "main_result")
    assert "recomputed at their task's t_infer above" in section
    assert "measured t_infer 10.0 ms per call" in section  # one task: its own call time


def test_tasks_with_different_t_infer_are_each_named_above_the_table(tmp_path):
    """Each task's rows use the t_infer its own evaluation measured: the text above the table names
    each, not a mean over tasks that no row was computed with."""
    root = str(tmp_path / "main")
    fixed = np.arange(20) % 2
    for task, t_infer in (("a", 0.01), ("b", 0.04)):
        _write(root, task, "clean", [_row("fixed-50", "fixed", fixed, 4.0, t_infer=t_infer),
                                     _row("bcp (step 300)", "bcp", fixed, 4.1, t_infer=t_infer)], t_infer=t_infer)
    md = str(tmp_path / "RESULTS.md")
    assert main_result.main(["--root", root, "--results-md", md]) == 0
    section = report.read_section(md, "main_result")
    assert "(each task's rows use their own): a 10.0 ms, b 40.0 ms" in section
    assert "25.0 ms" not in section


def test_merged_baselines_of_another_batch_size_are_named_next_to_the_table(tmp_path):
    """Another batch size runs the same instances through other compiled shapes: merged, and said."""
    root, baselines = str(tmp_path / "main"), str(tmp_path / "baselines")
    fixed = np.arange(20) % 2
    _write(root, "a", "clean", [_row("fixed-50", "fixed", fixed, 4.0), _row("bcp (step 300)", "bcp", fixed, 4.1)],
           batch_size=200)
    _write(baselines, "a", "clean", [_row("fixed-50", "fixed", fixed, 4.0), _row("random", "random", fixed, 6.0)],
           batch_size=50)
    rows = main_result.merge_baselines(main_result.load_results(root), main_result.load_results(baselines),
                                       root, baselines)["clean"]["a"]["rows"]
    assert rows["random"]["batch_size"] == 50 and "batch_size" not in rows["fixed-50"]
    md = str(tmp_path / "RESULTS.md")
    assert main_result.main(["--root", root, "--baselines-root", baselines, "--results-md", md]) == 0
    assert f"`{baselines}/a/clean` at 50 episodes per batch" in report.read_section(md, "main_result")
    # the same batch size: nothing to say
    same = str(tmp_path / "same")
    _write(same, "a", "clean", [_row("random", "random", fixed, 6.0)], batch_size=200)
    assert main_result.main(["--root", root, "--baselines-root", same, "--results-md", md]) == 0
    assert "another batch size" not in report.read_section(md, "main_result")
    # several roots: a strategy's row comes from the first that has it (random from `same`, uncertainty from the other)
    _write(str(tmp_path / "sampling"), "a", "clean", [_row("random", "random", fixed, 9.0),
                                                     _row("uncertainty", "uncertainty", fixed, 7.0)], batch_size=200)
    assert main_result.main(["--root", root, "--baselines-root", same, "--baselines-root", str(tmp_path / "sampling"),
                             "--results-md", md]) == 0
    body = report.read_section(md, "main_result")
    assert "| a | random | 50.0 [" in body and "| 6.00 |" in body and "| a | uncertainty |" in body
    assert f"--baselines-root {same} --baselines-root {tmp_path / 'sampling'}" in body


def test_ablations_refuse_rows_from_another_base_or_scale(tmp_path, capsys):
    """A row is read against the default row: one evaluated on another base (or instances) must
    stop the table, not sit in it; a stand-in at another scale gets its own section and says so."""
    from experiments import ablations

    main_root, abl_root = str(tmp_path / "main"), str(tmp_path / "abl")
    n = 20
    rows = [_row("fixed-50", "fixed", np.arange(n) % 2, 4.0), _row("bcp (step 130)", "bcp", np.arange(n) % 4 > 0, 4.4)]
    _write(main_root, "hang_ring", "clean", rows, base="act")
    _write(os.path.join(abl_root, "success_reward"), "hang_ring", "clean", rows, base="flow")
    md = str(tmp_path / "RESULTS.md")
    argv = ["--main-root", main_root, "--ablation-root", abl_root, "--results-md", md,
            "--section", "ablations_cpu", "--title", "CPU stand-in"]
    assert ablations.main(argv) == 1
    assert "base differs" in capsys.readouterr().err and not os.path.exists(md)

    os.remove(os.path.join(abl_root, "success_reward", "hang_ring", "clean", "results.json"))
    _write(os.path.join(abl_root, "softmax_head"), "hang_ring", "clean", rows, base="act", seed=2000)
    assert ablations.main(argv) == 1
    assert "eval seed differs" in capsys.readouterr().err

    os.remove(os.path.join(abl_root, "softmax_head", "hang_ring", "clean", "results.json"))
    partial = _row("bcp (step 40)", "bcp", np.arange(n) % 3 > 0, 5.0)  # a row of a run not finished
    _write(os.path.join(abl_root, "cosine_lr"), "hang_ring", "clean", rows[:1] + [partial], base="act")
    assert ablations.main(argv) == 0
    body = report.read_section(md, "ablations_cpu")
    assert body.startswith("### CPU stand-in") and report.read_section(md, "ablations") is None
    assert "| cosine | ? | 40 |" in body and "| constant (default) | ? | 130 |" in body
    assert f"--section ablations_cpu --title \"CPU stand-in\" --results-md {md}" in body


def test_runtime_axis_goes_log_only_past_the_span():
    """eval.py's and main_result.py's success-vs-runtime plots share one rule: log x past 3x."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bcp_jax.figures import LOG_SPAN, set_runtime_axis

    fig, (narrow, wide, empty) = plt.subplots(1, 3)
    assert not set_runtime_axis(narrow, [10.0, 10.0 * LOG_SPAN])
    assert narrow.get_xscale() == "linear"
    assert set_runtime_axis(wide, [10.5, 46.0, 92.4])  # fixed-E, uncertainty, AAC
    assert wide.get_xscale() == "log"
    assert not set_runtime_axis(empty, []) and empty.get_xscale() == "linear"
    plt.close(fig)


def test_pooled_paired_test_concatenates_the_sets_and_refuses_other_instances(tmp_path, capsys):
    from experiments import pooled_paired

    rng = np.random.default_rng(3)
    sets = []
    for seed in (1000, 2000):
        a, b = (rng.random(30) < 0.7).astype(int), (rng.random(30) < 0.4).astype(int)
        root = str(tmp_path / f"seed{seed}")
        _write(root, "a", "clean", [_row("fixed-50", "fixed", b, 4.0), _row("bcp (step 130)", "bcp", a, 4.5)], seed=seed)
        sets.append((os.path.join(root, "a", "clean"), a, b))
    result = pooled_paired.pool([f"{d}:bcp" for d, _, _ in sets], [f"{d}:fixed-50" for d, _, _ in sets])
    expected = mcnemar(np.concatenate([s[1] for s in sets]).astype(np.float32),
                       np.concatenate([s[2] for s in sets]).astype(np.float32))
    assert result["n"] == 60 and result["p_value"] == pytest.approx(expected["p_value"])
    assert (result["only_a"], result["only_b"]) == (expected["only_a"], expected["only_b"])
    # the i-th --a is paired with the i-th --b: seed 1000 against seed 2000 is not the same instances
    with pytest.raises(ValueError, match="not the same instances"):
        pooled_paired.pool([f"{sets[0][0]}:bcp"], [f"{sets[1][0]}:fixed-50"])
    with pytest.raises(ValueError, match="no row 'fixed-40'; it has fixed-50, bcp"):
        pooled_paired.load_row(f"{sets[0][0]}:fixed-40")
    assert pooled_paired.main(["--a", f"{sets[0][0]}:bcp", "--b", f"{sets[0][0]}:fixed-50"]) == 0
    assert "pooled over 30 paired instances" in capsys.readouterr().out
    assert pooled_paired.main(["--a", f"{sets[0][0]}:bcp", f"{sets[1][0]}:bcp", "--b", f"{sets[0][0]}:fixed-50"]) == 1
    assert "give each --a its --b" in capsys.readouterr().err


# ---------------------------------------------------------------- multiplicity and the generated RESULTS


def test_holm_matches_a_hand_computed_example():
    from bcp_jax.stats import holm

    # m = 4; sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1 = 0.02, 0.03, 0.06, 0.04; running max
    # keeps the order: 0.02, 0.03, 0.06, 0.06; back in the input's order:
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([0.5, 0.6]) == pytest.approx([1.0, 1.0])  # 0.5 * 2 capped at 1, then the max
    assert holm([0.2]) == pytest.approx([0.2])  # a family of one is not adjusted
    assert holm([0.01, 0.01]) == pytest.approx([0.02, 0.02])  # ties
    assert len(holm([])) == 0
    with pytest.raises(ValueError, match="p-values"):
        holm([0.1, 1.5])


def test_main_tables_name_the_oracle_and_holm_adjust_each_family(tmp_path):
    from bcp_jax.stats import holm
    from experiments import results_doc

    root = str(tmp_path / "main")
    rng = np.random.default_rng(1)
    n = 60
    for task in ("a", "b"):
        f50 = (rng.random(n) < 0.3).astype(int)
        f40 = (rng.random(n) < 0.5).astype(int)
        bcp = np.maximum(f50, rng.random(n) < 0.5).astype(int)
        _write(root, task, "clean", [_row("fixed-40", "fixed", f40, 5.0), _row("fixed-50", "fixed", f50, 4.0),
                                     _row("bcp (step 300)", "bcp", bcp, 4.4)])
    families: dict = {}
    lines, out = results_doc.main_tables(main_result.load_results(root), "flow", ("a", "b"), str(tmp_path),
                                         str(tmp_path), root, families, "main-table")
    text = "\n".join(lines)
    assert "| oracle E |" in text and "best fixed" not in text
    assert out["clean"]["tasks"]["a"]["oracle"] in ("fixed-40", "fixed-50")
    fam = families["flow_vs_fixed50"]
    raw = [t["p_value"] for t in fam.tests]
    assert len(raw) == 2 and [t["p_holm"] for t in fam.tests] == pytest.approx(list(holm(raw)))
    # every paired test shows its raw and its adjusted p side by side
    assert "| vs fixed-50 | p | p Holm | vs oracle | p | p Holm |" in text
    row_a = next(line for line in lines if line.startswith("| a | +"))
    cells = [c.strip() for c in row_a.split("|")[1:-1]]
    assert cells[2] == results_doc.p_text(fam.tests[0]["p_value"])
    assert cells[3] == results_doc.p_text(fam.tests[0]["p_holm"])


def test_results_md_is_generated_whole_from_the_committed_results():
    """docs/RESULTS.md is what report.py writes from docs/results/ (rerun it after changing either)."""
    from experiments import results_doc

    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        text, summary = results_doc.build("docs/results", "docs/RESULTS.md", figures=False)
    finally:
        os.chdir(cwd)
    with open(os.path.join(ROOT, "docs", "RESULTS.md")) as f:
        assert f.read() == text, "docs/RESULTS.md is stale: python experiments/report.py --results-md docs/RESULTS.md"
    lines = text.splitlines()
    assert len(lines) <= 400
    for heading in ("## Setup", "## Main result", "## A fixed horizon selected", "## Another base: ACT",
                    "## Ablations", "## Phase shift", "## Training curves", "## Claims against the paper",
                    "## Provenance", "## Reproduce"):
        assert any(line.startswith(heading) for line in lines), heading
    assert results_doc.ARCHIVE_COMMIT in text and "experiments/reproduce.sh" in text
    assert 8 <= len(summary["claims"]) <= 10
    assert all(t["p_holm"] >= t["p_value"] for f in summary["families"].values() for t in f["tests"])
    # the selected-E comparator is picked on seed 1000 and reported on seed 2000
    hang = next(r for r in summary["selected_e"]["rows"] if (r["base"], r["task"], r["setting"]) == ("flow", "hang_ring", "clean"))
    assert hang["pick"] == "fixed-40" and "seed2000" in hang["source"]
    from test_repo_words import hits_in  # the one list of words the repository does not use
    assert not hits_in(text)
