"""Baseline horizon strategies on constructed chunks, and the strategy registry."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcp_jax.base import BasePolicy, PolicySpec, action_scale, is_stochastic, read_policy_manifest
from bcp_jax.config import ConfigError, load_config
from bcp_jax.eval import registry
from bcp_jax.eval.config import EvalConfig
from bcp_jax.eval.registry import STRATEGIES, Strategy, StrategyKind, needs_stochastic_base, parse_strategy_name
from bcp_jax.eval.strategies import (
    aac_horizon,
    action_trigger_horizon,
    fixed_horizon,
    random_horizon,
    snap_to_candidates,
    uncertainty_horizon,
)

CANDIDATES = (15, 20, 25, 30, 35, 40, 45, 50)


def test_snap_and_fixed_and_random():
    np.testing.assert_array_equal(np.asarray(snap_to_candidates(jnp.array([3, 15, 19, 20, 49, 50, 80]), CANDIDATES)),
                                  [15, 15, 15, 20, 45, 50, 50])
    np.testing.assert_array_equal(np.asarray(fixed_horizon(3, 30)), [30, 30, 30])
    draws = np.asarray(random_horizon(jax.random.key(0), 8000, CANDIDATES))
    assert set(draws.tolist()) == set(CANDIDATES)
    counts = np.array([np.sum(draws == c) for c in CANDIDATES])
    assert counts.min() > 800  # ~1000 each


def _chunk_with_jump(jump_at):
    actions = np.zeros((50, 5), np.float32)
    actions[:, 0] = np.linspace(0, 0.1, 50)  # smooth motion, deltas ~2 mm
    actions[jump_at + 1 :, 2] += 0.05  # a 5 cm jump between a_jump_at and a_{jump_at + 1}
    return actions


def test_action_trigger_cuts_before_the_jump():
    actions = jnp.asarray(np.stack([_chunk_with_jump(22), _chunk_with_jump(5), np.zeros((50, 5), np.float32)]))
    got = np.asarray(action_trigger_horizon(actions, threshold=0.02, candidates=CANDIDATES))
    # jump after a_22 -> 23 actions -> snapped down to 20; early jump -> clamped to e_1; none -> 50.
    np.testing.assert_array_equal(got, [20, 15, 50])


def test_uncertainty_cuts_where_samples_spread():
    rng = np.random.default_rng(0)
    samples = np.zeros((2, 8, 50, 5), np.float32)
    samples[0, :, 33:] += rng.normal(0, 0.1, (8, 17, 5))  # samples disagree from step 33 on
    got = np.asarray(uncertainty_horizon(jnp.asarray(samples), threshold=0.02, candidates=CANDIDATES))
    np.testing.assert_array_equal(got, [30, 50])


def test_aac_entropy_jump_and_movement_floor():
    rng = np.random.default_rng(1)
    samples = np.zeros((3, 20, 50, 5), np.float32)
    samples[..., :4] = rng.normal(0, 1e-3, (3, 20, 50, 4))
    samples[0, 1:, 30:, :4] += rng.normal(0, 0.2, (19, 20, 4))  # entropy jumps at step 30
    samples[1, 1:, 5:, :4] += rng.normal(0, 0.2, (19, 45, 4))  # entropy jumps at step 5
    # Sample 0 (the one executed) of chunks 0 and 1 moves 0.19 per step: the cumulative
    # displacement exceeds alpha = 3 after 16 deltas, a movement floor of 17 actions.
    samples[:2, :, :, 0] += 0.19 * np.arange(50)  # every sample: no extra spread
    # Chunk 2: entropy jump at 30 but sample 0 barely moves: the floor is the whole chunk.
    samples[2, 1:, 30:, :4] += rng.normal(0, 0.2, (19, 20, 4))
    ones = np.ones(5, np.float32)  # the raw-unit floor: the behaviour before action_scale
    got = np.asarray(aac_horizon(jnp.asarray(samples), alpha=3.0, action_scale=ones))
    assert 29 <= got[0] <= 31, got  # max(h_e ~ 30, h_m = 17)
    assert got[1] == 17, got  # max(h_e ~ 5, h_m = 17)
    assert got[2] == 50, got  # min(H, max(h_e, no floor reached))
    jitted = jax.jit(lambda x, s: aac_horizon(x, action_scale=s))(jnp.asarray(samples), jnp.asarray(ones))
    np.testing.assert_array_equal(np.asarray(jitted), got)


# The shipped bases' demo action std: x, y, z (m), yaw (rad), finger command.
SCALE = np.array([0.1, 0.05, 0.04, 0.8, 0.47], np.float32)


def _slow_chunks():
    """Two chunks whose sample 0 moves x by 5 mm and yaw by 0.04 rad per step (0.05 std each).

    Per step the normalised displacement is sqrt(0.05^2 + 0.05^2) = 0.0707: alpha = 3 is crossed
    after 43 deltas (0.0707 * 42 = 2.97, * 43 = 3.04), a floor of 44 actions. Chunk 1 also closes
    the gripper at step 10, which adds 1: crossed after 29 deltas (1 + 2.05 = 3.05 > 3; 28: 2.98),
    a floor of 30. In raw units each step is sqrt(0.005^2 + 0.04^2) = 0.0403 (1.97 over the whole
    chunk, 2.97 with the switch), so the raw floor never fires. The samples spread from step 3 on:
    h_e = 3.
    """
    rng = np.random.default_rng(2)
    samples = np.zeros((2, 20, 50, 5), np.float32)
    samples[:, :, :, 0] = 0.005 * np.arange(50)
    samples[:, :, :, 3] = 0.04 * np.arange(50)
    samples[:, 1:, :, :4] += rng.normal(0, 1e-3, (2, 19, 50, 4))  # sample 0 (the executed one) exact
    samples[:, 1:, 3:, :4] += rng.normal(0, 0.2, (2, 19, 47, 4))
    samples[1, :, 10:, 4] = 1.0  # every sample closes the gripper at step 10
    return jnp.asarray(samples)


def test_aac_movement_floor_is_in_stds_of_the_demo_actions():
    samples = _slow_chunks()
    np.testing.assert_array_equal(np.asarray(aac_horizon(samples, alpha=3.0, action_scale=SCALE)), [44, 30])
    # scale 1 (metres and radians): the floor is never reached, AAC executes the whole chunk
    np.testing.assert_array_equal(np.asarray(aac_horizon(samples, alpha=3.0, action_scale=np.ones(5))), [50, 50])
    jitted = jax.jit(lambda x: aac_horizon(x, action_scale=SCALE))(samples)
    np.testing.assert_array_equal(np.asarray(jitted), [44, 30])


def test_aac_refuses_a_bad_scale():
    samples = _slow_chunks()
    with pytest.raises(ValueError, match=r"action_scale has shape \(4,\), expected \(5,\)"):
        aac_horizon(samples, action_scale=SCALE[:4])
    with pytest.raises(ValueError, match="must be positive"):
        aac_horizon(samples, action_scale=np.zeros(5))
    with pytest.raises(TypeError, match="action_scale"):
        aac_horizon(samples, 3.0)  # no silent default: the raw-unit floor was the bug


def test_action_scale_reads_the_base_stats():
    flow = read_policy_manifest("flow")
    np.testing.assert_allclose(action_scale("flow"), flow["stats"]["action_std"], rtol=1e-6)
    assert action_scale("act").shape == (5,) and action_scale("act").dtype == np.float32
    spec = PolicySpec.from_dict(flow["spec"])
    in_memory = BasePolicy(None, {"net": {}, "stats": {"action_std": SCALE}}, spec)
    np.testing.assert_array_equal(action_scale(in_memory), SCALE)
    with pytest.raises(ValueError, match="pass the artifact's name or directory"):
        action_scale(BasePolicy(None, {}, spec))  # what load_policy returns
    with pytest.raises(ValueError, match="has no 'action_std'"):
        action_scale(BasePolicy(None, {"stats": {"action_mean": SCALE}}, spec))


def test_sampling_strategies_need_a_stochastic_base():
    assert [name for name, kind in STRATEGIES.items() if kind.needs_stochastic_base] == ["uncertainty", "aac"]
    assert [needs_stochastic_base(k) for k in ("fixed", "random", "action_trigger", "uncertainty", "aac", "bcp")] == [
        False, False, False, True, True, False]
    kinds = {name: PolicySpec.from_dict(read_policy_manifest(name)["spec"]) for name in ("flow", "act")}
    assert is_stochastic(kinds["flow"]) and not is_stochastic(kinds["act"])
    assert is_stochastic(PolicySpec(50, 5, 5, 6, 128, {}, kind="custom"))


# ----------------------------------------------------------------------------- the registry


def test_registry_names_parse_and_label():
    assert registry.allowed_names() == "fixed-E, random, action_trigger, uncertainty, aac, bcp"
    kind, horizon = parse_strategy_name("strategies[0]", "fixed-30")
    assert (kind.name, horizon) == ("fixed", 30)
    assert kind.build(horizon, EvalConfig(), "flow", None).name == "fixed-30"
    assert parse_strategy_name("s", "aac")[0].name == "aac"
    for bad, words in {"fixed-0": "1..50", "fixed-x": "integer E", "fixed": "not allowed", "aac-3": "not allowed"}.items():
        with pytest.raises(ConfigError, match=words):
            parse_strategy_name("s", bad)
    assert Strategy("bcp", settings={"trained_step": 3, "greedy": True}).name == "bcp-greedy (step 3)"
    with pytest.raises(ValueError, match="unknown strategy kind 'nope'"):
        Strategy("nope").name


def test_every_entry_builds_and_its_rule_runs_on_a_chunk():
    # each rule on the same base features, as the rollout calls it: (B,) int32 within its horizons
    cfg = EvalConfig()
    key = jax.random.key(0)
    actions = jnp.asarray(np.stack([_chunk_with_jump(20)] * 2))  # (2, 50, 5)
    for name, kind in STRATEGIES.items():
        if kind.needs_head:
            continue  # bcp: a trained head (tests/test_cli_train.py runs it end to end)
        strategy = kind.build(30 if kind.takes_horizon else 0, cfg, "flow", None)
        samples = jnp.stack([actions] * strategy.samples, axis=1) + 0.01 * jax.random.normal(key, (2, strategy.samples, 50, 5))
        features = {"actions": actions, "samples": samples}
        steps = np.asarray(kind.steps(strategy, features, CANDIDATES, key))
        assert steps.shape == (2,) and steps.dtype == np.int32, name
        assert set(steps.tolist()) <= set(kind.horizons(strategy, CANDIDATES)), name
        assert registry.first_chunk(strategy) in (30, 50), name


def test_a_new_strategy_is_one_registry_entry(monkeypatch):
    # what a newcomer adds: one StrategyKind; the config, the builder and the rollout read it
    always_20 = StrategyKind(
        "always_20", "the candidate 20 every time",
        build=lambda horizon, cfg, base, head: Strategy("always_20"),
        steps=lambda s, features, candidates, key: jnp.full((features["actions"].shape[0],), 20, jnp.int32),
        horizons=lambda s, candidates: (20,))
    monkeypatch.setitem(STRATEGIES, "always_20", always_20)
    cfg = load_config(EvalConfig, None, ['strategies=["fixed-50", "always_20"]'])
    from bcp_jax.eval.loading import make_strategies

    built = make_strategies(cfg, "flow")
    assert [s.name for s in built] == ["fixed-50", "always_20"]
    assert not needs_stochastic_base("always_20")
