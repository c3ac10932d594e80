"""The aggregate statistics of bcp_jax.stats (interquartile mean, stratified bootstrap, probability
of improvement) on small cases computed by hand, and experiments/aggregate.py's numbers on
synthetic outcomes (no simulator: numpy only)."""
from __future__ import annotations

import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from bcp_jax.stats import (interquartile_mean, probability_of_improvement, run_scores,  # noqa: E402
                           stratified_bootstrap_ci, wilson)


def test_interquartile_mean_by_hand_and_as_scipy():
    from scipy import stats as scipy_stats

    assert interquartile_mean([4, 1, 3, 2]) == pytest.approx(2.5)  # n = 4: the middle two, 2 and 3
    assert interquartile_mean([0, 1, 2, 3, 4, 100]) == pytest.approx(2.5)  # n = 6: drop one each end
    assert interquartile_mean([10, 1, 2, 3, 4, 5, 6, -100]) == pytest.approx(3.5)  # n = 8: 2, 3, 4, 5
    assert interquartile_mean([1, 2, 9]) == pytest.approx(4.0)  # n < 4: nothing dropped
    assert interquartile_mean(np.full((3, 5), 0.3)) == pytest.approx(0.3)  # a constant, any shape
    rng = np.random.default_rng(0)
    for n in (1, 5, 6, 7, 18, 33):
        x = rng.random(n)
        assert interquartile_mean(x) == pytest.approx(scipy_stats.trim_mean(x, 0.25))
    with pytest.raises(ValueError):
        interquartile_mean([])
    with pytest.raises(ValueError):
        interquartile_mean([0.1, np.nan])


def test_run_scores_are_each_runs_mean_over_its_episodes():
    task_a = np.array([[1, 0, 1, 0]])  # one run, four episodes
    task_b = np.array([[1, 1], [0, 0]])  # two runs, two episodes
    assert run_scores([task_a, task_b]) == pytest.approx([0.5, 1.0, 0.0])


def test_bootstrap_of_two_episodes_by_hand():
    """One task, one run, episodes [0, 1]: a replicate's mean is 0, 1/2 or 1 with probabilities
    1/4, 1/2, 1/4. The 2.5 / 97.5 percentiles are 0 and 1; the 30 / 70 percentiles are both 1/2."""
    data = [np.array([[0.0, 1.0]])]
    mean = lambda s: float(np.mean(run_scores(s)))  # noqa: E731
    wide = stratified_bootstrap_ci(data, mean, n_boot=4000, seed=1)
    assert (wide["estimate"], wide["lo"], wide["hi"]) == (0.5, 0.0, 1.0)
    narrow = stratified_bootstrap_ci(data, mean, n_boot=4000, seed=1, level=0.4)
    assert (narrow["lo"], narrow["hi"]) == (0.5, 0.5)


def test_bootstrap_keeps_every_task_pairs_strategies_and_resamples_runs():
    ones, zeros = np.ones((1, 50)), np.zeros((1, 50))
    mean = lambda s: float(np.mean(run_scores(s)))  # noqa: E731
    # stratified: task A always succeeds, task B never; every replicate keeps both tasks -> exactly 1/2
    strat = stratified_bootstrap_ci([ones, zeros], mean, n_boot=300, seed=0)
    assert strat["lo"] == strat["hi"] == strat["estimate"] == 0.5
    # paired: a strategy against itself on the same episodes differs by exactly 0 in every replicate
    rng = np.random.default_rng(2)
    x = [(rng.random((1, 40)) < 0.5).astype(float) for _ in range(3)]
    def diff(s):
        return float(np.mean(run_scores([a for a, _ in s])) - np.mean(run_scores([b for _, b in s])))

    same = stratified_bootstrap_ci([(t, t.copy()) for t in x], diff, n_boot=300, seed=0)
    assert same["lo"] == same["hi"] == 0.0
    # runs: two runs of a task, one always succeeding and one never; episodes change nothing, the
    # run draw gives 0, 1/2 or 1
    runs = stratified_bootstrap_ci([np.concatenate([ones, zeros])], mean, n_boot=2000, seed=0)
    assert (runs["estimate"], runs["lo"], runs["hi"]) == (0.5, 0.0, 1.0)
    # the same seed, the same interval; a vector statistic gives one interval per entry
    again = stratified_bootstrap_ci(x, mean, n_boot=300, seed=7)
    assert again == stratified_bootstrap_ci(x, mean, n_boot=300, seed=7)
    vec = stratified_bootstrap_ci(x, lambda s: np.array([mean(s), 2 * mean(s)]), n_boot=300, seed=7)
    assert vec["estimate"][1] == pytest.approx(2 * vec["estimate"][0])
    assert vec["lo"][0] == pytest.approx(again["lo"]) and vec["hi"][1] == pytest.approx(2 * again["hi"])


def test_bootstrap_interval_of_a_success_rate_is_near_wilson():
    rng = np.random.default_rng(3)
    s = (rng.random(400) < 0.3).astype(float)
    ci = stratified_bootstrap_ci([s[None, :]], lambda d: float(run_scores(d).mean()), n_boot=2000, seed=0)
    lo, hi = wilson(s.sum(), len(s))
    assert ci["lo"] == pytest.approx(lo, abs=0.015) and ci["hi"] == pytest.approx(hi, abs=0.015)
    assert ci["lo"] < ci["estimate"] < ci["hi"]


def test_bootstrap_refuses_bad_shapes():
    f = lambda s: 0.0  # noqa: E731
    with pytest.raises(ValueError, match="n_runs, n_episodes"):
        stratified_bootstrap_ci([np.ones(5)], f, n_boot=2)
    with pytest.raises(ValueError, match="share their episodes"):
        stratified_bootstrap_ci([(np.ones((1, 5)), np.ones((1, 4)))], f, n_boot=2)
    with pytest.raises(ValueError, match="no tasks"):
        stratified_bootstrap_ci([], f, n_boot=2)
    with pytest.raises(ValueError, match="level"):
        stratified_bootstrap_ci([np.ones((1, 5))], f, n_boot=2, level=1.0)


def test_probability_of_improvement_by_hand():
    """Task 1: X runs score 1 and 1/2, Y's one run 1/2 -> X above in one pair, level in one.
    Task 2: X's one run 0, Y runs 1 and 0 -> X below in one, level in one. Averaged over the
    two tasks: P(X > Y) = 1/4, P(X < Y) = 1/4, ties 1/2, probability 1/4 + 1/2 / 2 = 1/2."""
    x = [np.array([[1, 1], [1, 0]]), np.array([[0, 0]])]
    y = [np.array([[1, 0]]), np.array([[1, 1], [0, 0]])]
    p = probability_of_improvement(x, y, n_boot=200, seed=0)
    assert (p["p_greater"], p["p_less"], p["p_tie"], p["probability"]) == pytest.approx((0.25, 0.25, 0.5, 0.5))
    # one run per task: the share of tasks where X's success rate is higher (ties half)
    a = [np.array([[1, 1, 0]]), np.array([[0, 0, 0]]), np.array([[1, 0, 1]])]
    b = [np.array([[1, 0, 0]]), np.array([[1, 0, 0]]), np.array([[0, 1, 1]])]
    assert probability_of_improvement(a, b, n_boot=50)["probability"] == pytest.approx((1 + 0 + 0.5) / 3)


def test_probability_of_improvement_is_symmetric_and_bounded():
    rng = np.random.default_rng(4)
    x = [(rng.random((3, 30)) < q).astype(float) for q in (0.2, 0.5, 0.8)]
    y = [(rng.random((2, 30)) < q).astype(float) for q in (0.3, 0.5, 0.6)]
    xy, yx = probability_of_improvement(x, y, n_boot=300, seed=1), probability_of_improvement(y, x, n_boot=300, seed=1)
    assert xy["p_greater"] + xy["p_less"] + xy["p_tie"] == pytest.approx(1.0)
    assert xy["p_greater"] == pytest.approx(yx["p_less"]) and xy["p_tie"] == pytest.approx(yx["p_tie"])
    assert xy["probability"] + yx["probability"] == pytest.approx(1.0)
    assert 0.0 <= xy["lo"] <= xy["probability"] <= xy["hi"] <= 1.0
    one_run = [t[:1] for t in x]  # one run each: X against a copy of itself is level on every task
    same = probability_of_improvement(one_run, [t.copy() for t in one_run], n_boot=100)
    assert (same["p_tie"], same["probability"], same["lo"], same["hi"]) == (1.0, 0.5, 0.5, 0.5)
    ones, zeros = [np.ones((1, 10))] * 2, [np.zeros((1, 10))] * 2
    dom = probability_of_improvement(ones, zeros, n_boot=100)
    assert (dom["probability"], dom["lo"], dom["hi"]) == (1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="tasks"):
        probability_of_improvement(x, y[:2])


def test_aggregate_takes_several_training_seeds_as_runs():
    """experiments/aggregate.compute on synthetic outcomes: three BCP seeds per task enter as runs
    (18 (task, run) scores in BCP's IQM), the fixed horizons as one run each."""
    from experiments import aggregate

    rng = np.random.default_rng(5)
    tasks = {}
    for k, t in enumerate(("a", "b", "c", "d", "e", "f")):
        f50 = (rng.random(60) < 0.2 + 0.05 * k).astype(float)
        sel = (rng.random(60) < 0.4 + 0.05 * k).astype(float)
        bcp = (rng.random((3, 60)) < 0.6 + 0.05 * k).astype(float)
        tasks[t] = {"pick": "fixed-40", "eval_seed": 2000, "sources": {},
                    "success": {"bcp": bcp, "fixed-50": f50[None], "selected": sel[None]}}
    outcomes = {"clean": tasks}
    assert aggregate.seeds_text(outcomes) == "3 training seeds per task"
    out = aggregate.compute(outcomes, n_boot=200, seed=0)["clean"]
    bcp_scores = np.concatenate([v["success"]["bcp"].mean(1) for v in tasks.values()])
    assert out["iqm"]["bcp"]["estimate"] == pytest.approx(interquartile_mean(bcp_scores))
    f50_iqm = interquartile_mean([v["success"]["fixed-50"].mean() for v in tasks.values()])
    assert out["iqm_difference"]["fixed-50"]["estimate"] == pytest.approx(interquartile_mean(bcp_scores) - f50_iqm)
    for c in ("fixed-50", "selected"):
        d, p = out["iqm_difference"][c], out["probability_of_improvement"][c]
        assert d["lo"] <= d["estimate"] <= d["hi"] and p["lo"] <= p["probability"] <= p["hi"]
    assert out["tasks"]["a"]["runs"] == 3 and out["tasks"]["a"]["instances"] == 60
    one = {"clean": {t: {**v, "success": {**v["success"], "bcp": v["success"]["bcp"][:1]}} for t, v in tasks.items()}}
    assert aggregate.seeds_text(one) == "1 training seed per task"


def test_a_seed_root_adds_runs_on_the_same_instances_only(tmp_path):
    """A further training seed's evaluation (`--seed-root`) enters as one more BCP run of its task;
    one on other instances (another eval seed) is refused."""
    import json

    from experiments import aggregate

    results = os.path.join(ROOT, "docs", "results")
    src = os.path.join(results, "checks", "main_seed2000", "hang_ring", "clean", "results.json")
    data = json.load(open(src))
    for row in data["tasks"]["hang_ring"]["rows"]:
        if row["strategy"].startswith("bcp"):
            row["successes"] = [1 - s for s in row["successes"]]  # another seed's outcomes
    folder = tmp_path / "seed1" / "hang_ring" / "clean"
    folder.mkdir(parents=True)
    (folder / "results.json").write_text(json.dumps(data))
    out = aggregate.load_outcomes(results, (str(tmp_path / "seed1"),))
    bcp = out["clean"]["hang_ring"]["success"]["bcp"]
    assert bcp.shape == (2, 200) and np.all(bcp[1] == 1 - bcp[0])
    assert out["clean"]["place_pad"]["success"]["bcp"].shape[0] == 1
    assert aggregate.seeds_text(out) == "1-2 training seeds per task (hang_ring clean 2; the rest 1)"
    data["config"]["seed"] = 1000
    (folder / "results.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="not the same instances"):
        aggregate.load_outcomes(results, (str(tmp_path / "seed1"),))
