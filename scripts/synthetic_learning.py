"""Learning with a known answer: BCP's trainer on tests/synthetic_env.py against the closed-form optimum.

The synthetic task (a point whose goal jumps at a time the observation shows) has an optimal
horizon in closed form (`synthetic_env.optimal_horizon`). This script trains the continuation head
on it with `bcp_jax.trainer.make_train_step` (the config of tests/test_training.py: head width 32,
2 heads, 1 layer, H = 20, candidates 5/10/15/20, 16 instances x G = 8, one rollout epoch,
256-decision minibatches) at several learning rates and seeds (one compilation per rate), and
records per step what the trainer logs plus what explains the speed of learning:

  - the closed-form agreement of the step's own decisions (before the jump: chosen horizon inside
    the replanning window `<= delta + SLACK - 1`, and equal to the optimum);
  - advantage statistics (groups with any signal, decisions, optimizer updates per step);
  - the head on fixed probe observations (delta = -5..40): how far the horizon distribution moves
    per step (total variation), the probability of the closed-form horizon, the logits' spread;
  - parameter movement per step.

At the end each head is evaluated on fresh instances (sampled at the training temperature, and
greedy) against the optimum (closed-form horizons), the fixed-horizon reference (E = 20), always
E = 5 and the untrained head, and the gradient's signal-to-noise at init is measured over
independent rollouts. Writes `<out>/<name>.json` and `<out>/<name>.png`.

    python scripts/synthetic_learning.py                                      # 3 rates x 2 seeds x 150 steps
    python scripts/synthetic_learning.py --lrs 1e-4 --set grpo.batch_decisions=32 --name fix_lr1e-4_batch32
    python scripts/synthetic_learning.py --name comparison --compare docs/results/synthetic/learning.json ...

2 to 6 minutes on 2 shared CPU cores for the defaults (one compilation per learning rate). The
instrumented step is the trainer's `train_step` (same keys, rollout and update: identical
parameters) plus the diagnostics; the levels use the same 1024 evaluation instances for every head.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import bcp_jax  # noqa: E402
import synthetic_env as se  # noqa: E402
from bcp_jax.distribution import horizon_entropy, selected_log_prob  # noqa: E402
from bcp_jax.grpo import group_advantages, grpo_loss  # noqa: E402
from bcp_jax.policy import head_log_probs_fn, make_horizon_policy  # noqa: E402
from bcp_jax.reward import replanning_efficiency_reward, success_reward  # noqa: E402
from bcp_jax.rollout import block_size_for, chunked_rollout, num_decisions_needed  # noqa: E402
from bcp_jax.trainer import FEATURES, make_train_step  # noqa: E402

# The config of tests/test_training.py::test_training_reaches_the_closed_form_optimum.
SYNTHETIC = ["head.width=32", "head.num_heads=2", "head.num_layers=1", "horizons.prediction_horizon=20",
             "horizons.candidates=[5,10,15,20]", "grpo.rollout_epochs=1", "grpo.batch_decisions=256",
             "grpo.instances_per_step=16"]
PROBE_DELTAS = np.arange(-5, 41)  # t_jump - t of the probe observations (the env's t_jump is 8..40)
SUCCESS_TARGET = 0.9
EXACT_TARGET = 0.5  # share of pre-jump decisions on the closed form (untrained: 0.17, optimum: 1)
SMOOTH = 10  # steps of the running mean for steps-to-target and the plot
EVAL_INSTANCES = 1024
SNR_ROLLOUTS = 8
UNRECORDED = ("perf/", "guard/", "charts/learning_rate")  # constant or bookkeeping: not in the JSON
EVAL_SEED = 10_000  # evaluation instances: the same for every head and level


def closed_form_horizon(delta):
    """`se.optimal_horizon` for every decision. It counts delta = 0 as before the jump, but there the
    goal has already jumped (goal = step >= t_jump): the chunk aims at the new goal and, as after the
    jump, the longest horizon is best (with the helper as is, t_jump = 20 and 40 make one call more).
    The helper takes a scalar delta (its candidates do not broadcast against a batch): vectorised."""
    return jnp.where(delta > 0, jnp.vectorize(se.optimal_horizon)(delta), se.HORIZON)


def decision_delta(tokens):
    """t_jump - t at a decision, from the synthetic base's token (features[0] = delta / H)."""
    return jnp.round(tokens[..., 0, 0] * se.HORIZON).astype(jnp.int32)


def agreement(delta, chosen, made):
    """Closed-form agreement of a set of decisions (same shapes; `made` 1 for a real decision).

    within: before the jump (0 < delta < H, where a horizon can overshoot), chosen <= delta + SLACK - 1;
    exact: before the jump (delta > 0), chosen == the closed form; longest_after: after the jump
    (delta <= 0), chosen == H."""
    made = made.astype(jnp.float32)
    share = lambda ok, where: jnp.sum(ok * where * made) / jnp.maximum(jnp.sum(where * made), 1.0)
    before = (delta > 0).astype(jnp.float32)
    window = (before * (delta < se.HORIZON)).astype(jnp.float32)
    return {
        "within": share((chosen <= delta + se.SLACK - 1).astype(jnp.float32), window),
        "exact": share((chosen == closed_form_horizon(delta)).astype(jnp.float32), before),
        "longest_after": share((chosen == se.HORIZON).astype(jnp.float32), 1.0 - before),
    }


def probe_features(env):
    """Base-policy features at the observations `PROBE_DELTAS` steps before the jump."""
    t_jump = jnp.full(PROBE_DELTAS.shape, 40)
    step = t_jump - jnp.asarray(PROBE_DELTAS)
    obs = jax.vmap(env._obs)(step, t_jump)  # the env's own observation formula
    features = se.base_policy(None, obs, jax.random.key(0))
    return {name: features[name] for name in FEATURES}


def make_episodes(env, num_envs):
    """`episodes(horizon_fn, key) -> RolloutResult` on `num_envs` fresh instances (reset keys from
    `key`), with the synthetic base policy; horizon_fn as `chunked_rollout` takes it."""
    num_decisions = num_decisions_needed(env.episode_length, min(se.CANDIDATES))
    block = block_size_for(se.CANDIDATES)

    def plan_fn(states, key):
        features = se.base_policy(None, states.obs, key)
        return features["actions"], {name: features[name] for name in FEATURES}

    def episodes(horizon_fn, key):
        reset_key, rollout_key = jax.random.split(key)
        states = jax.vmap(env.reset)(jax.random.split(reset_key, num_envs))
        return chunked_rollout(jax.vmap(env.step), plan_fn, horizon_fn, states, rollout_key, num_decisions,
                               block_size=block, max_steps=env.episode_length)

    return episodes


def fixed_horizon_fn(steps):
    return lambda index, features, key: (jnp.full(index.shape, steps, jnp.int32), {"tokens": features["tokens"]})


def closed_form_horizon_fn(index, features, key):
    return closed_form_horizon(decision_delta(features["tokens"])), {"tokens": features["tokens"]}


def head_horizon_fn(decide, params):
    def horizon_fn(index, features, key):
        return decide(params, features, key).steps, {"tokens": features["tokens"]}

    return horizon_fn


def summarise(result, reference, cfg):
    """Success, calls, RER reward (against the reference on the same instances) and agreement."""
    reward = replanning_efficiency_reward(result.success, result.calls, reference.calls, cfg.reward.delta_plus,
                                          cfg.reward.delta_minus)
    delta = decision_delta(result.records["tokens"])
    return {"success": jnp.mean(result.success), "calls": jnp.mean(result.calls.astype(jnp.float32)),
            "reward": jnp.mean(reward),
            **agreement(delta, result.steps_chosen, result.decision_mask)}


def reference_levels(cfg, key):
    """The closed-form optimum, the reference (E = H), always E = 5 on the same fresh instances."""
    episodes = make_episodes(se.JumpingGoalEnv(), EVAL_INSTANCES)
    reference = episodes(fixed_horizon_fn(se.HORIZON), key)
    levels = {"optimum": summarise(episodes(closed_form_horizon_fn, key), reference, cfg),
              "reference": summarise(reference, reference, cfg),
              "always_5": summarise(episodes(fixed_horizon_fn(min(se.CANDIDATES)), key), reference, cfg)}
    # The helper as is (delta = 0 counted before the jump), to show what its off-by-one costs.
    as_is = lambda i, f, k: (jnp.vectorize(se.optimal_horizon)(decision_delta(f["tokens"])), {"tokens": f["tokens"]})
    levels["optimal_horizon_as_is"] = summarise(episodes(as_is, key), reference, cfg)
    return jax.tree_util.tree_map(float, levels)


def tree_norm(tree):
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in jax.tree_util.tree_leaves(tree)))


def group_scores(cfg, result, instances):
    """Rewards `(I, G-1)`, advantages `(I, G-1)` and valid groups `(I,)` of a training rollout, as
    the trainer's update sees them (its scoring is internal to `make_train_step`: recomputed here)."""
    by_group = lambda x: x.reshape((instances, cfg.grpo.group_size) + x.shape[1:])
    success, calls = by_group(result.success), by_group(result.calls)
    if cfg.reward.kind == "rer":
        rewards = replanning_efficiency_reward(success[:, :-1], calls[:, :-1], calls[:, -1:], cfg.reward.delta_plus,
                                               cfg.reward.delta_minus)
    else:
        rewards = success_reward(success[:, :-1])
    advantages, valid = group_advantages(rewards, success[:, -1])
    return rewards, advantages, valid


def make_instrumented_step(cfg, functions):
    """`train_step` of `make_train_step` (same key splits, same rollout and update) plus the
    diagnostics of this script, computed from its rollout and the parameters before and after."""
    env = se.JumpingGoalEnv()
    grpo = cfg.grpo
    group = grpo.group_size
    instances = grpo.rollout_epochs * grpo.instances_per_step
    log_probs_fn = head_log_probs_fn(functions.head, cfg.head.kind, grpo.temperature)
    probe = probe_features(env)
    probe_delta = jnp.asarray(PROBE_DELTAS)
    probe_best = (closed_form_horizon(probe_delta)[:, None] == jnp.asarray(se.CANDIDATES)).astype(jnp.float32)
    probe_before = (probe_delta > 0).astype(jnp.float32)

    def probe_stats(params):
        log_probs = log_probs_fn(params, probe)
        logits = functions.head.apply(params, probe["tokens"], probe["actions"], probe["velocity"])
        return jnp.exp(log_probs), logits

    def step(state):
        key, rollout_key, update_key = jax.random.split(state.key, 3)  # as trainer.train_step
        result = functions.rollout(state.params, rollout_key)
        new_state, metrics = functions.learn(state, result, update_key)
        new_state = new_state.replace(key=key)

        by_group = lambda x: x.reshape((instances, group) + x.shape[1:])
        success = by_group(result.success)
        _, advantages, valid = group_scores(cfg, result, instances)
        informative = valid & jnp.any(jnp.abs(advantages) > 1e-3, axis=-1)
        adaptive_made = by_group(result.decision_mask)[:, :-1]
        real = jnp.sum(adaptive_made & valid[:, None, None])
        batch = min(grpo.batch_decisions, instances * (group - 1) * functions.num_decisions)
        delta = by_group(decision_delta(result.records["tokens"]))[:, :-1]
        chosen = by_group(result.steps_chosen)[:, :-1]
        success_groups = jnp.all(success[:, :-1] > 0, axis=-1)

        old_probs, old_logits = probe_stats(state.params)
        new_probs, _ = probe_stats(new_state.params)
        extra = {
            **{f"agree/{k}": v for k, v in agreement(delta, chosen, adaptive_made).items()},
            "adv/informative_groups": jnp.mean(informative.astype(jnp.float32)),
            "adv/all_adaptive_succeed": jnp.mean(success_groups.astype(jnp.float32)),
            "adv/mean_abs": jnp.sum(jnp.abs(advantages) * valid[:, None])
            / jnp.maximum(jnp.sum(valid) * (group - 1), 1),
            "adv/decisions": real.astype(jnp.float32),
            "adv/updates": (grpo.update_epochs * -(-real // batch)).astype(jnp.float32),
            "probe/tv_change": jnp.mean(0.5 * jnp.sum(jnp.abs(new_probs - old_probs), -1)),
            "probe/p_closed_form": jnp.sum(jnp.sum(old_probs * probe_best, -1) * probe_before) / jnp.sum(probe_before),
            "probe/logit_spread": jnp.mean(jnp.std(old_logits, axis=0)),
            "probe/logit_abs": jnp.mean(jnp.abs(old_logits)),
            "params/step_norm": tree_norm(jax.tree_util.tree_map(jnp.subtract, new_state.params, state.params)),
            "params/norm": tree_norm(state.params),
        }
        return new_state, {**metrics, **extra}

    return step, probe_stats


def gradient_snr(cfg, functions, params, key):
    """Signal-to-noise of the GRPO gradient at `params` over independent training rollouts: the mean
    pairwise cosine of the policy-gradient terms, and the policy term's norm beside the entropy
    bonus's (both at ratio 1, i.e. the first minibatch of a step, over all its decisions)."""
    grpo = cfg.grpo
    group = grpo.group_size
    instances = grpo.rollout_epochs * grpo.instances_per_step
    log_probs_fn = head_log_probs_fn(functions.head, cfg.head.kind, grpo.temperature)

    def terms(params, key):
        result = functions.rollout(params, key)
        by_group = lambda x: x.reshape((instances, group) + x.shape[1:])
        _, advantages, valid = group_scores(cfg, result, instances)
        adaptive = lambda x: by_group(x)[:, :-1].reshape((-1,) + x.shape[2:])
        features = {name: adaptive(result.records[name]) for name in FEATURES}
        index = adaptive(result.records["index"])
        mask = (by_group(result.decision_mask)[:, :-1] & valid[:, None, None]).reshape(-1).astype(jnp.float32)
        advantage = jnp.broadcast_to(advantages[..., None], by_group(result.decision_mask)[:, :-1].shape).reshape(-1)

        def policy_term(params):
            log_probs = log_probs_fn(params, features)
            logp = selected_log_prob(log_probs, index)
            return grpo_loss(logp, jax.lax.stop_gradient(logp), advantage, mask, grpo.clip_low, grpo.clip_high)[0]

        def entropy_term(params):
            entropy = horizon_entropy(log_probs_fn(params, features))
            return -grpo.entropy_coef * jnp.sum(entropy * mask) / jnp.maximum(jnp.sum(mask), 1.0)

        flat = lambda g: jnp.concatenate([x.reshape(-1) for x in jax.tree_util.tree_leaves(g)])
        return flat(jax.grad(policy_term)(params)), flat(jax.grad(entropy_term)(params))

    # One rollout at a time (lax.map, not vmap): at 1024 envs and the paper's head width the
    # vmapped gradients do not fit an 80 GB card.
    policy, entropy = jax.device_get(jax.jit(lambda keys: jax.lax.map(lambda k: terms(params, k), keys))(
        jax.random.split(key, SNR_ROLLOUTS)))
    policy, entropy = np.asarray(policy, np.float64), np.asarray(entropy, np.float64)
    unit = policy / np.linalg.norm(policy, axis=-1, keepdims=True)
    pairs = (unit @ unit.T)[np.triu_indices(SNR_ROLLOUTS, 1)]
    return {"rollouts": SNR_ROLLOUTS, "policy_grad_cosine_mean": float(pairs.mean()),
            "policy_grad_norm": float(np.linalg.norm(policy, axis=-1).mean()),
            "policy_grad_mean_norm": float(np.linalg.norm(policy.mean(0))),
            "entropy_grad_norm": float(np.linalg.norm(entropy, axis=-1).mean())}


def steps_to(curve, target=SUCCESS_TARGET, window=SMOOTH):
    """First step (1-based) whose running mean over `window` steps reaches `target`, or None."""
    smooth = np.convolve(curve, np.ones(window) / window, mode="valid")
    hits = np.nonzero(smooth >= target)[0]
    return int(hits[0] + window) if hits.size else None


def make_evaluate(cfg, head):
    """`evaluate(params) -> {"sampled", "greedy"}` summaries of a head on `EVAL_INSTANCES` fresh
    instances (the same for every call), sampled at the training temperature and greedy."""
    candidates = cfg.horizons.candidates
    decide = make_horizon_policy(head, cfg.head.kind, candidates, cfg.grpo.temperature)
    greedy = make_horizon_policy(head, cfg.head.kind, candidates, greedy=True)
    episodes = make_episodes(se.JumpingGoalEnv(), EVAL_INSTANCES)
    eval_key = jax.random.key(EVAL_SEED)

    @jax.jit
    def evaluate(params):
        reference = episodes(fixed_horizon_fn(se.HORIZON), eval_key)
        return {"sampled": summarise(episodes(head_horizon_fn(decide, params), eval_key), reference, cfg),
                "greedy": summarise(episodes(head_horizon_fn(greedy, params), eval_key), reference, cfg)}

    return lambda params: jax.tree_util.tree_map(float, evaluate(params))


def train_one_rate(lr, args, evaluate):
    """`args.seeds` runs of `args.steps` training steps at learning rate `lr` (seeds vmapped)."""
    overrides = [*SYNTHETIC, f"optim.learning_rate={lr}", *args.set]
    cfg = bcp_jax.load_config(bcp_jax.BCPConfig, None, overrides)
    functions = make_train_step(cfg, se.JumpingGoalEnv(), se.base_policy, None)
    step, probe_stats = make_instrumented_step(cfg, functions)
    # Seeds one after the other through one compiled step, not vmapped: under vmap every lax.cond
    # becomes a select (the update's empty minibatches are no longer skipped), 4.6x the time of one
    # seed per step here instead of 2x.
    jstep = jax.jit(step)
    states = [functions.init(jax.random.key(args.seed + k)) for k in range(args.seeds)]
    tic = time.time()
    rows = []
    for _ in range(args.steps):
        metrics = []
        for k in range(args.seeds):
            states[k], m = jstep(states[k])
            metrics.append(m)
        rows.append(jax.device_get(metrics))
    seconds = time.time() - tic
    curves = {name: np.array([[row[k][name] for row in rows] for k in range(args.seeds)]) for name in rows[0][0]
              if not name.startswith(UNRECORDED)}
    final_probs = np.stack([np.asarray(probe_stats(s.params)[0]) for s in states])  # (seeds, probes, M)
    print(f"lr {lr:g}: {args.steps} steps x {args.seeds} seeds in {seconds:.0f} s (with compilation)", flush=True)
    return {
        "learning_rate": lr,
        "config": {"overrides": overrides, "num_envs": functions.num_envs, "decision_slots": functions.num_decisions},
        "train_seconds": seconds,
        "curves": {name: np.round(value, 4).tolist() for name, value in curves.items()},
        "steps_to_success": [steps_to(curves["charts/success_rate"][k]) for k in range(args.seeds)],
        "steps_to_exact": [steps_to(curves["agree/exact"][k], EXACT_TARGET) for k in range(args.seeds)],
        "final": [evaluate(s.params) for s in states],
        "final_probs": np.round(final_probs, 4).tolist(),
    }


def untrained_head(cfg, evaluate, seed):
    """The head at init (seed `seed`; the learning rate does not enter): evaluation, horizon
    distribution and logits on the probes, and the gradient's signal-to-noise."""
    functions = make_train_step(cfg, se.JumpingGoalEnv(), se.base_policy, None)
    params = functions.init(jax.random.key(seed)).params
    _, probe_stats = make_instrumented_step(cfg, functions)
    probs, logits = probe_stats(params)
    return {"eval": evaluate(params), "probs": np.round(np.asarray(probs), 4).tolist(),
            "logits": np.round(np.asarray(logits), 4).tolist(),
            "gradient_snr": gradient_snr(cfg, functions, params, jax.random.key(20_000 + seed))}


def plot(results, levels, untrained, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    smooth = lambda y: np.convolve(y, np.ones(SMOOTH) / SMOOTH, mode="valid")
    deltas = PROBE_DELTAS
    for i, r in enumerate(results):
        color = colors[i % len(colors)]
        label = r.get("label") or f"lr {r['learning_rate']:g}"
        for panel, name in ((0, "charts/success_rate"), (1, "charts/calls")):
            curves = np.asarray(r["curves"][name])
            steps = np.arange(SMOOTH, curves.shape[1] + 1)
            for k, curve in enumerate(curves):
                axes[panel].plot(np.arange(1, curve.size + 1), curve, color=color, alpha=0.15, lw=0.8)
                axes[panel].plot(steps, smooth(curve), color=color, lw=1.6, label=label if k == 0 else None)
        probs = np.asarray(r["final_probs"]).mean(0)
        axes[2].plot(deltas, probs @ np.asarray(se.CANDIDATES), color=color, marker=".", label=label)
    axes[0].axhline(levels["optimum"]["success"], color="k", ls="--", lw=1, label="closed-form optimum")
    axes[0].axhline(untrained["eval"]["sampled"]["success"], color="grey", ls=":", lw=1.2, label="untrained head")
    axes[0].axhline(levels["reference"]["success"], color="grey", ls="-.", lw=1, label="reference E=20")
    axes[0].set(xlabel="training step", ylabel="success rate (adaptive members)", ylim=(0.3, 1.03),
                title=f"success ({SMOOTH}-step mean; thin: per step, per seed)")
    axes[1].axhline(levels["optimum"]["calls"], color="k", ls="--", lw=1, label="closed-form optimum")
    axes[1].axhline(untrained["eval"]["sampled"]["calls"], color="grey", ls=":", lw=1.2, label="untrained head")
    axes[1].axhline(levels["reference"]["calls"], color="grey", ls="-.", lw=1, label="reference E=20")
    axes[1].axhline(levels["always_5"]["calls"], color="grey", ls="--", lw=0.8, label="always E=5")
    axes[1].set(xlabel="training step", ylabel="base-policy calls per episode", title="calls")
    axes[2].step(deltas, np.asarray(closed_form_horizon(jnp.asarray(deltas))), where="mid", color="k", ls="--",
                 lw=1, label="closed form")
    axes[2].plot(deltas, np.asarray(untrained["probs"]) @ np.asarray(se.CANDIDATES), color="grey", ls=":",
                 label="untrained head")
    axes[2].set(xlabel="delta = t_jump - t at the decision", ylabel="expected horizon (temperature 1)",
                title="head after training vs the closed form")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_comparison(paths, path):
    """Success and closed-form agreement (exact) vs step, seed means, for the runs of several JSON
    files of this script (one line per file and learning rate, labelled by the file's overrides)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.6))
    smooth = lambda y: np.convolve(y, np.ones(SMOOTH) / SMOOTH, mode="valid")
    for path_in in paths:
        with open(path_in) as f:
            summary = json.load(f)
        extra = " ".join(o.split("=", 1)[0].split(".")[-1] + "=" + o.split("=", 1)[1] for o in summary["overrides"])
        for r in summary["runs"]:
            label = f"lr {r['learning_rate']:g} {extra}".strip()
            for ax, name in zip(axes, ("charts/success_rate", "agree/exact")):
                curve = np.asarray(r["curves"][name]).mean(0)
                ax.plot(np.arange(SMOOTH, curve.size + 1), smooth(curve), lw=1.5, label=label)
    axes[0].axhline(SUCCESS_TARGET, color="grey", ls=":", lw=1)
    axes[1].axhline(EXACT_TARGET, color="grey", ls=":", lw=1)
    axes[0].set(xlabel="training step", ylabel="success rate", title=f"success ({SMOOTH}-step mean, mean of seeds)")
    axes[1].set(xlabel="training step", ylabel="share of pre-jump decisions = closed form",
                title="closed-form agreement of the step's decisions (optimum 1)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=150, help="training steps per run")
    p.add_argument("--lrs", default="1e-4,3e-4,1e-3", help="comma-separated learning rates")
    p.add_argument("--seeds", type=int, default=2, help="seeds per learning rate (vmapped); seed k uses --seed + k")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override for every run, e.g. grpo.update_epochs=8 (repeatable)")
    p.add_argument("--out", default=os.path.join(ROOT, "docs", "results", "synthetic"), help="output directory")
    p.add_argument("--name", default="learning", help="file stem of the JSON and PNG")
    p.add_argument("--compare", nargs="+", metavar="JSON", help="train nothing: plot these result files "
                   "together into <out>/<name>.png")
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    if args.compare:
        plot_comparison(args.compare, os.path.join(args.out, f"{args.name}.png"))
        return

    tic = time.time()
    base_cfg = bcp_jax.load_config(bcp_jax.BCPConfig, None, [*SYNTHETIC, *args.set])
    levels = reference_levels(base_cfg, jax.random.key(EVAL_SEED))
    functions = make_train_step(base_cfg, se.JumpingGoalEnv(), se.base_policy, None)
    evaluate = make_evaluate(base_cfg, functions.head)
    untrained = untrained_head(base_cfg, evaluate, args.seed)
    print(f"untrained head (seed {args.seed}): {untrained['eval']['sampled']}", flush=True)
    results = [train_one_rate(float(lr), args, evaluate) for lr in args.lrs.split(",") if lr]
    summary = {
        "command": "python scripts/synthetic_learning.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "steps": args.steps, "seeds": args.seeds, "overrides": args.set, "success_target": SUCCESS_TARGET,
        "exact_target": EXACT_TARGET,
        "smooth_steps": SMOOTH, "eval_instances": EVAL_INSTANCES, "levels": levels,
        "untrained": untrained, "probe_deltas": PROBE_DELTAS.tolist(), "candidates": list(se.CANDIDATES),
        "runs": results,
        "seconds": time.time() - tic, "device": jax.devices()[0].device_kind, "jax": jax.__version__,
    }
    with open(os.path.join(args.out, f"{args.name}.json"), "w") as f:
        json.dump(summary, f, separators=(",", ":"))
    plot(results, levels, untrained, os.path.join(args.out, f"{args.name}.png"))

    print(f"optimum: success {levels['optimum']['success']:.3f}  calls {levels['optimum']['calls']:.3f}  "
          f"reward {levels['optimum']['reward']:.3f} | reference: success {levels['reference']['success']:.3f} "
          f"calls {levels['reference']['calls']:.3f} | always 5: calls {levels['always_5']['calls']:.3f} "
          f"reward {levels['always_5']['reward']:.3f}")
    print(f"lr       steps to success {SUCCESS_TARGET} | exact {EXACT_TARGET}   final success   calls   within   exact"
          "   (sampled | greedy), per seed")
    for r in results:
        for k, f in enumerate(r["final"]):
            s = f"{r['steps_to_success'][k]} | {r['steps_to_exact'][k]}"
            c = r["curves"]
            last = lambda name: float(np.mean(np.asarray(c[name])[k, -20:]))
            print(f"{r['learning_rate']:<8g} {s:>20}   {f['sampled']['success']:.3f} | {f['greedy']['success']:.3f}"
                  f"   {f['sampled']['calls']:.2f} | {f['greedy']['calls']:.2f}   {f['sampled']['within']:.3f} |"
                  f" {f['greedy']['within']:.3f}   {f['sampled']['exact']:.3f} | {f['greedy']['exact']:.3f}   "
                  f"(train, last 20: success {last('charts/success_rate'):.3f}, updates/step "
                  f"{last('adv/updates'):.1f}, grad norm {last('losses/grad_norm'):.3f})")
    print(f"{time.time() - tic:.0f} s in all; wrote {args.out}/{args.name}.json and .png")


if __name__ == "__main__":
    main()
