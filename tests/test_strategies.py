"""Baseline horizon strategies on constructed chunks."""

import jax
import jax.numpy as jnp
import numpy as np

from bcp_jax.strategies import (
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
    got = np.asarray(aac_horizon(jnp.asarray(samples), alpha=3.0))
    assert 29 <= got[0] <= 31, got  # max(h_e ~ 30, h_m = 17)
    assert got[1] == 17, got  # max(h_e ~ 5, h_m = 17)
    assert got[2] == 50, got  # min(H, max(h_e, no floor reached))
    jitted = jax.jit(aac_horizon)(jnp.asarray(samples))
    np.testing.assert_array_equal(np.asarray(jitted), got)
