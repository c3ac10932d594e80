"""Group advantages and the clipped GRPO loss against plain-numpy versions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcp_jax import ADVANTAGE_EPS, group_advantages, grpo_loss


def numpy_advantages(rewards, ref_reward):
    group = np.concatenate([rewards, ref_reward[..., None]], axis=-1).astype(np.float64)
    mean = group.mean(-1, keepdims=True)
    std = group.std(-1, ddof=1, keepdims=True)
    valid = (group != 0).any(-1)
    adv = (rewards - mean) / (std + ADVANTAGE_EPS)
    return np.where(valid[..., None], adv, 0.0), valid


def numpy_loss(logp_new, logp_old, adv, mask, clip_low, clip_high, entropy=None, coef=0.0):
    ratio = np.exp(logp_new - logp_old)
    adv = np.broadcast_to(adv, logp_new.shape)
    surrogate = np.minimum(ratio * adv, np.clip(ratio, 1 - clip_low, 1 + clip_high) * adv)
    loss = -(surrogate * mask).sum() / mask.sum()
    if entropy is not None:
        loss -= coef * (entropy * mask).sum() / mask.sum()
    return loss


def test_advantages_match_numpy():
    rng = np.random.default_rng(0)
    rewards = (rng.random((16, 7)) < 0.6) * rng.uniform(0.7, 1.7, (16, 7))
    ref = (rng.random(16) < 0.5).astype(np.float64)
    rewards[3] = 0.0
    ref[3] = 0.0  # an all-zero group
    adv, valid = group_advantages(jnp.asarray(rewards, jnp.float32), jnp.asarray(ref, jnp.float32))
    expected_adv, expected_valid = numpy_advantages(rewards, ref)
    np.testing.assert_allclose(np.asarray(adv), expected_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(valid), expected_valid)
    assert not bool(valid[3]) and np.all(np.asarray(adv[3]) == 0.0)


def test_reference_is_inside_the_statistics():
    # All adaptive rollouts fail but the reference succeeds: each failure gets a negative signal.
    adv, valid = group_advantages(jnp.zeros((1, 7)), jnp.ones((1,)))
    assert bool(valid[0])
    group = np.array([0.0] * 7 + [1.0])
    expected = (0.0 - group.mean()) / (group.std(ddof=1) + ADVANTAGE_EPS)
    np.testing.assert_allclose(np.asarray(adv[0]), expected, rtol=1e-5)
    assert float(adv[0, 0]) < 0
    # Same adaptive rewards, different reference -> different advantages.
    rewards = jnp.array([[1.0, 1.4, 0.0]])
    a1, _ = group_advantages(rewards, jnp.array([0.0]))
    a2, _ = group_advantages(rewards, jnp.array([1.0]))
    assert not np.allclose(np.asarray(a1), np.asarray(a2))


def test_equal_rewards_give_zero_advantages_not_nan():
    adv, valid = group_advantages(jnp.ones((2, 7)), jnp.ones((2,)))
    assert bool(jnp.all(valid)) and bool(jnp.all(adv == 0.0))


def test_advantage_shape_errors():
    with pytest.raises(ValueError):
        group_advantages(jnp.zeros((4,)), jnp.zeros((4,)))


def _batch(seed=0, shape=(6, 9)):
    rng = np.random.default_rng(seed)
    logp_old = np.log(rng.uniform(0.05, 0.9, shape))
    logp_new = logp_old + rng.normal(0, 0.4, shape)  # ratios well outside [0.8, 1.28]
    adv = rng.normal(0, 1, (shape[0], 1))
    mask = (rng.random(shape) < 0.7).astype(np.float64)
    entropy = rng.uniform(0, 2, shape)
    return logp_new, logp_old, adv, mask, entropy


def test_loss_matches_numpy_with_mask_and_entropy():
    logp_new, logp_old, adv, mask, entropy = _batch()
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    loss, metrics = grpo_loss(f32(logp_new), f32(logp_old), f32(adv), f32(mask), 0.2, 0.28, f32(entropy), 0.05)
    expected = numpy_loss(logp_new, logp_old, adv, mask, 0.2, 0.28, entropy, 0.05)
    np.testing.assert_allclose(float(loss), expected, rtol=1e-5)
    np.testing.assert_allclose(float(metrics["entropy"]), (entropy * mask).sum() / mask.sum(), rtol=1e-5)
    np.testing.assert_allclose(
        float(metrics["policy_loss"]), numpy_loss(logp_new, logp_old, adv, mask, 0.2, 0.28), rtol=1e-5
    )
    ratio = np.exp(logp_new - logp_old)
    np.testing.assert_allclose(float(metrics["approx_kl"]), (((ratio - 1) - np.log(ratio)) * mask).sum() / mask.sum(), rtol=1e-4)
    assert float(metrics["num_decisions"]) == mask.sum()
    assert 0.0 < float(metrics["clip_fraction"]) < 1.0


def test_masked_decisions_do_not_matter():
    logp_new, logp_old, adv, mask, entropy = _batch(1)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    scrambled = np.where(mask > 0, logp_new, 123.0)
    a, _ = grpo_loss(f32(logp_new), f32(logp_old), f32(adv), f32(mask))
    b, _ = grpo_loss(f32(scrambled), f32(logp_old), f32(adv), f32(mask))
    np.testing.assert_allclose(float(a), float(b), rtol=1e-6)
    grads = jax.grad(lambda x: grpo_loss(x, f32(logp_old), f32(adv), f32(mask))[0])(f32(logp_new))
    assert np.all(np.asarray(grads)[mask == 0] == 0.0)


def test_clipping_on_both_sides():
    # Positive advantage: the ratio above 1 + clip_high is cut (no gradient); below 1 - clip_low is not.
    logp_old = jnp.zeros(4)
    logp_new = jnp.log(jnp.array([1.5, 1.1, 0.5, 0.9]))
    mask = jnp.ones(4)
    loss_pos, metrics = grpo_loss(logp_new, logp_old, jnp.ones(4), mask)
    np.testing.assert_allclose(float(loss_pos), -np.mean([1.28, 1.1, 0.5, 0.9]), rtol=1e-6)
    np.testing.assert_allclose(float(metrics["clip_fraction"]), 0.25)
    grad_pos = jax.grad(lambda x: grpo_loss(x, logp_old, jnp.ones(4), mask)[0])(logp_new)
    assert float(grad_pos[0]) == 0.0 and float(grad_pos[2]) != 0.0
    # Negative advantage: the ratio below 1 - clip_low is cut; above 1 + clip_high is not.
    loss_neg, metrics = grpo_loss(logp_new, logp_old, -jnp.ones(4), mask)
    np.testing.assert_allclose(float(loss_neg), np.mean([1.5, 1.1, 0.8, 0.9]), rtol=1e-6)
    np.testing.assert_allclose(float(metrics["clip_fraction"]), 0.25)
    grad_neg = jax.grad(lambda x: grpo_loss(x, logp_old, -jnp.ones(4), mask)[0])(logp_new)
    assert float(grad_neg[2]) == 0.0 and float(grad_neg[0]) != 0.0


def test_asymmetric_clip_is_used():
    logp_new = jnp.log(jnp.array([1.25]))
    loss_sym, _ = grpo_loss(logp_new, jnp.zeros(1), jnp.ones(1), jnp.ones(1), 0.2, 0.2)
    loss_asym, _ = grpo_loss(logp_new, jnp.zeros(1), jnp.ones(1), jnp.ones(1), 0.2, 0.28)
    np.testing.assert_allclose([float(loss_sym), float(loss_asym)], [-1.2, -1.25], rtol=1e-6)


def test_refuses_clip_high_below_clip_low():
    with pytest.raises(ValueError, match="clip_high"):
        grpo_loss(jnp.zeros(2), jnp.zeros(2), jnp.ones(2), jnp.ones(2), clip_low=0.3, clip_high=0.2)


def test_entropy_bonus_lowers_loss():
    x = jnp.zeros(3)
    base, _ = grpo_loss(x, x, jnp.ones(3), jnp.ones(3))
    bonus, _ = grpo_loss(x, x, jnp.ones(3), jnp.ones(3), entropy=jnp.full(3, 2.0), entropy_coef=0.05)
    np.testing.assert_allclose(float(base - bonus), 0.1, rtol=1e-6)


def test_jit_and_vmap():
    logp_new, logp_old, adv, mask, entropy = _batch(2, (3, 4, 5))
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    fn = lambda a, b, c, d, e: grpo_loss(a, b, c, d, entropy=e)[0]
    per_seed = jax.jit(jax.vmap(fn))(f32(logp_new), f32(logp_old), f32(adv), f32(mask), f32(entropy))
    for i in range(3):
        np.testing.assert_allclose(
            float(per_seed[i]),
            numpy_loss(logp_new[i], logp_old[i], adv[i], mask[i], 0.2, 0.28, entropy[i], 0.05),
            rtol=1e-5,
        )
    rewards = jnp.ones((3, 5, 7)) * jnp.arange(7)
    adv_v, valid_v = jax.jit(jax.vmap(group_advantages))(rewards, jnp.ones((3, 5)))
    adv_e, valid_e = group_advantages(rewards, jnp.ones((3, 5)))
    np.testing.assert_allclose(np.asarray(adv_v), np.asarray(adv_e), rtol=1e-6)
