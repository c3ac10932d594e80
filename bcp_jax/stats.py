"""Batched runs and the interval statistics shared by eval.py and the scripts.

`run_batched` runs a compiled episode function over fixed-size batches (one compile); `wilson`
is the success rate's 95 % interval; `gap_statistics` the phase sweep's gap with bootstrap and
held-out intervals; `mcnemar` the paired test of two strategies on the same instances; `holm`
the step-down adjustment of a family of p-values; `interquartile_mean`, `stratified_bootstrap_ci` and
`probability_of_improvement` the aggregate over tasks and training seeds (Agarwal et al. 2021).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np


def run_batched(fn, *arrays, batch_size: int):
    """Runs `fn(*batch_arrays)` over all episodes in fixed-size batches (one compile).

    The last batch is padded by repeating its last episode (and the padding dropped), so every
    call has the same shapes. `fn` returns any pytree of `(batch, ...)` arrays; the result is the
    same pytree of numpy arrays over all episodes.
    """
    n = len(arrays[0])
    outputs = []
    for i in range(0, n, batch_size):
        j = min(i + batch_size, n)
        pad = batch_size - (j - i)
        sl = lambda a: np.concatenate([a[i:j], np.repeat(a[j - 1 : j], pad, 0)]) if pad else a[i:j]
        result = fn(*(jnp.asarray(sl(np.asarray(a))) for a in arrays))
        outputs.append(jax.tree.map(lambda r: np.asarray(r)[: j - i], result))
    return jax.tree.map(lambda *parts: np.concatenate(parts), *outputs)


def instance_keys(seed: int, n: int) -> np.ndarray:
    return np.asarray(jax.random.split(jax.random.PRNGKey(seed), n))


def wilson(k: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for k successes out of n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, c - h), min(1.0, c + h))


def gap_statistics(success: np.ndarray, seed: int = 0, n_boot: int = 2000) -> dict:
    """Best-minus-worst phase gap with intervals; success is (n_phases, n_instances), paired.

    - `gap`: max - min of the per-phase success rates;
    - `boot_lo/hi`: 95 % percentile bootstrap interval of the gap (instances resampled);
    - `held_out_gap` and its paired 95 % interval: best and worst phase chosen on the even
      instances, their difference measured on the odd ones (free of the max-min selection bias).
    """
    sr = success.mean(1)
    best, worst = int(np.argmax(sr)), int(np.argmin(sr))
    rng = np.random.default_rng(seed)
    n = success.shape[1]
    boots = []
    for _ in range(n_boot):
        idx = rng.integers(0, n, n)
        s = success[:, idx].mean(1)
        boots.append(s.max() - s.min())
    a, b = success[:, 0::2], success[:, 1::2]
    sa = a.mean(1)
    hb, hw = int(np.argmax(sa)), int(np.argmin(sa))
    d = b[hb] - b[hw]
    se = d.std(ddof=1) / math.sqrt(len(d)) if len(d) > 1 else 0.0
    return {
        "best_index": best,
        "worst_index": worst,
        "upper": float(sr[best]),
        "lower": float(sr[worst]),
        "gap": float(sr[best] - sr[worst]),
        "boot_lo": float(np.percentile(boots, 2.5)),
        "boot_hi": float(np.percentile(boots, 97.5)),
        "held_out_gap": float(d.mean()),
        "held_out_lo": float(d.mean() - 1.96 * se),
        "held_out_hi": float(d.mean() + 1.96 * se),
    }


def mcnemar(success_a: np.ndarray, success_b: np.ndarray) -> dict:
    """Exact McNemar test of two strategies on the same (paired) instances.

    b = instances where only A succeeded, c = only B; p = two-sided binomial test of b against
    b + c at 1/2. Returns {"only_a", "only_b", "p_value", "difference"} (difference = SR_A - SR_B).
    """
    from scipy import stats as scipy_stats

    a, b = np.asarray(success_a) > 0.5, np.asarray(success_b) > 0.5
    only_a, only_b = int(np.sum(a & ~b)), int(np.sum(~a & b))
    n = only_a + only_b
    p_value = 1.0 if n == 0 else float(scipy_stats.binomtest(only_a, n, 0.5).pvalue)
    return {"only_a": only_a, "only_b": only_b, "p_value": p_value, "difference": float(a.mean() - b.mean())}


def holm(p_values) -> np.ndarray:
    """Holm's step-down adjustment of a family of p-values (controls the family-wise error rate).

    Sort the m p-values ascending, multiply the i-th smallest (i = 0, 1, ...) by m - i, take the
    running maximum so that the adjusted values keep the raw order, and cap at 1. Returns the
    adjusted p-values in the input's order; a test is rejected at level alpha when its adjusted
    p-value is at most alpha. An empty family gives an empty array.
    """
    p = np.asarray(p_values, dtype=float).reshape(-1)
    if np.any(np.isnan(p)) or np.any((p < 0) | (p > 1)):
        raise ValueError(f"holm: p-values must lie in [0, 1], got {p.tolist()}")
    m = len(p)
    order = np.argsort(p, kind="stable")
    scaled = np.minimum(1.0, np.maximum.accumulate(p[order] * (m - np.arange(m))))
    adjusted = np.empty(m)
    adjusted[order] = scaled
    return adjusted


# ---------------------------------------------------------------- aggregates over tasks (Agarwal et al. 2021)


def interquartile_mean(scores) -> float:
    """The interquartile mean (IQM) of all `scores` (any shape, flattened).

    The mean of the middle half, as `scipy.stats.trim_mean(scores, 0.25)` (the IQM of Agarwal et
    al. 2021): sort the n scores and drop `floor(0.25 * n)` at each end (n = 4: the middle 2;
    n = 6: the middle 4; n = 8: the middle 4; n < 4: nothing dropped, the plain mean). Raises
    ValueError on no scores or a NaN.
    """
    x = np.sort(np.asarray(scores, dtype=float).reshape(-1))
    if x.size == 0 or np.isnan(x[-1]):
        raise ValueError(f"interquartile_mean: need finite scores, got {x.tolist()}")
    k = int(0.25 * x.size)
    return float(x[k : x.size - k].mean())


def run_scores(per_task_scores) -> np.ndarray:
    """One score per (task, run): each run's mean over its episodes, concatenated over tasks.

    `per_task_scores` is a list over tasks of `(n_runs, n_episodes)` arrays (n_runs may differ
    between tasks); the result has shape `(sum of n_runs,)`.
    """
    arrays = [np.asarray(t, dtype=float) for t in per_task_scores]
    return np.concatenate([a.sum(axis=-1) / a.shape[-1] for a in arrays])


def _as_groups(per_task_scores) -> tuple[list[tuple[np.ndarray, ...]], bool]:
    groups, single = [], None
    for t in per_task_scores:
        one = not isinstance(t, tuple)
        if single is None:
            single = one
        elif single != one:
            raise ValueError("stratified_bootstrap_ci: give every task an array, or every task a tuple of arrays")
        arrays = tuple(np.asarray(a, dtype=float) for a in ((t,) if one else t))
        for a in arrays:
            if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] == 0:
                raise ValueError(f"stratified_bootstrap_ci: each array must be (n_runs, n_episodes), got {a.shape}")
        if len({a.shape[1] for a in arrays}) != 1:
            raise ValueError("stratified_bootstrap_ci: the arrays of one task must share their episodes "
                             f"(the same n_episodes), got {[a.shape for a in arrays]}")
        groups.append(arrays)
    if not groups:
        raise ValueError("stratified_bootstrap_ci: no tasks")
    return groups, bool(single)


def stratified_bootstrap_ci(per_task_scores, statistic, n_boot: int = 2000, seed: int = 0,
                            level: float = 0.95) -> dict:
    """Percentile interval of `statistic` under a bootstrap stratified by task.

    `per_task_scores`: a list over tasks; each item is either an `(n_runs, n_episodes)` array of
    per-episode scores (one strategy) or a tuple of such arrays (several strategies on the same
    episodes of that task: equal n_episodes, any n_runs). Each replicate, independently per task,
    draws n_episodes episode indices with replacement (the same indices for every array of the
    task's tuple, so paired strategies stay paired) and, where an array has more than one run,
    n_runs run indices with replacement (separately for each array: runs are independent trainings).
    Tasks are never resampled: every replicate keeps every task (stratification).

    `statistic(resampled)` gets the list over tasks in the input's form (arrays, or tuples of arrays)
    and returns a float or a 1-D array (several statistics from the same replicates). Returns
    {"estimate": statistic on the data, "lo", "hi": the (1 - level) / 2 and (1 + level) / 2
    percentiles of the replicates (floats, or lists for an array statistic), "level", "n_boot",
    "seed"}. The same `seed` gives the same interval.
    """
    if not 0 < level < 1:
        raise ValueError(f"stratified_bootstrap_ci: level must lie in (0, 1), got {level}")
    if n_boot < 1:
        raise ValueError(f"stratified_bootstrap_ci: n_boot must be at least 1, got {n_boot}")
    groups, single = _as_groups(per_task_scores)
    wrap = (lambda g: g[0]) if single else tuple
    rng = np.random.default_rng(seed)
    # every index drawn up front, task by task: (n_boot, n_episodes) and per array (n_boot, n_runs)
    draws = []
    for arrays in groups:
        n_ep = arrays[0].shape[1]
        draws.append((rng.integers(0, n_ep, (n_boot, n_ep)),
                      [rng.integers(0, a.shape[0], (n_boot, a.shape[0])) if a.shape[0] > 1 else None for a in arrays]))
    reps = []
    for b in range(n_boot):
        sample = []
        for arrays, (ep, runs) in zip(groups, draws):
            sample.append(wrap([(a if r is None else a[r[b]])[:, ep[b]] for a, r in zip(arrays, runs)]))
        reps.append(np.asarray(statistic(sample), dtype=float))
    reps = np.stack(reps)
    q = 100 * (1 - level) / 2
    lo, hi = np.percentile(reps, q, axis=0), np.percentile(reps, 100 - q, axis=0)
    estimate = np.asarray(statistic([wrap(list(g)) for g in groups]), dtype=float)
    as_out = (lambda v: float(v)) if estimate.ndim == 0 else (lambda v: [float(x) for x in v])
    return {"estimate": as_out(estimate), "lo": as_out(lo), "hi": as_out(hi), "level": level, "n_boot": n_boot,
            "seed": seed}


def _improvement(pairs) -> dict:
    gt = lt = tie = 0.0
    for x, y in pairs:
        a, b = x.sum(axis=1)[:, None] / x.shape[1], y.sum(axis=1)[None, :] / y.shape[1]
        n = a.size * b.size
        gt += np.count_nonzero(a > b) / n
        lt += np.count_nonzero(a < b) / n
        tie += np.count_nonzero(a == b) / n
    gt, lt, tie = gt / len(pairs), lt / len(pairs), tie / len(pairs)
    return {"p_greater": float(gt), "p_less": float(lt), "p_tie": float(tie), "probability": float(gt + 0.5 * tie)}


def probability_of_improvement(x_per_task, y_per_task, n_boot: int = 2000, seed: int = 0,
                               level: float = 0.95) -> dict:
    """P(X > Y): the probability that strategy X scores above strategy Y on a task drawn at random.

    `x_per_task`, `y_per_task`: lists over the same tasks of `(n_runs, n_episodes)` arrays of
    per-episode scores, X and Y on the same episodes of each task (equal n_episodes; n_runs may
    differ). A run's score on a task is its mean over the episodes. Per task, every run of X is
    compared with every run of Y (the Mann-Whitney U statistic over n_runs_x * n_runs_y pairs):
    P(X > Y), P(X < Y) and P(tie) are the shares of pairs with X above, below and level; each is
    averaged over tasks (every task weighs the same), so p_greater + p_less + p_tie = 1.
    `probability` = p_greater + p_tie / 2 (Agarwal et al. 2021: ties count half).

    The interval ("lo", "hi") of `probability` is `stratified_bootstrap_ci` over the paired
    (x, y) episodes of each task and the runs of each. With one run per task, the per-task
    comparison is 1, 1/2 or 0, and `probability` is the share of tasks where X's score is higher
    (ties counting half); the interval then comes from resampling the episodes.
    """
    if len(x_per_task) != len(y_per_task):
        raise ValueError(f"probability_of_improvement: {len(x_per_task)} tasks for X, {len(y_per_task)} for Y")
    pairs = [(np.asarray(x, dtype=float), np.asarray(y, dtype=float)) for x, y in zip(x_per_task, y_per_task)]
    ci = stratified_bootstrap_ci(pairs, lambda s: _improvement(s)["probability"], n_boot=n_boot, seed=seed,
                                 level=level)
    return {**_improvement(pairs), "lo": ci["lo"], "hi": ci["hi"], "level": level, "n_boot": n_boot, "seed": seed}
