"""The horizon distributions against the paper's product formula, computed naively."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from bcp_jax import (
    categorical_log_probs,
    continuation_log_probs,
    horizon_entropy,
    horizon_log_probs,
    sample_horizon,
    selected_log_prob,
    validate_horizons,
)


def naive_continuation_probs(logits: np.ndarray) -> np.ndarray:
    """P(E=e_k) = prod_{i<k} p_i (1 - p_k), P(E=e_M) = prod_{i<M} p_i, in float64 with loops."""
    p = 1.0 / (1.0 + np.exp(-logits.astype(np.float64)))
    m = logits.shape[-1] + 1
    out = np.zeros(logits.shape[:-1] + (m,))
    for k in range(m):
        reach = np.prod(p[..., :k], axis=-1)
        out[..., k] = reach * (1.0 - p[..., k]) if k < m - 1 else reach
    return out


@pytest.mark.parametrize("shape", [(7,), (4, 7), (3, 2, 5), (2, 1)])
def test_continuation_matches_product_formula(shape):
    logits = np.random.default_rng(0).normal(0, 2.0, size=shape).astype(np.float32)
    got = np.exp(np.asarray(continuation_log_probs(jnp.asarray(logits)), np.float64))
    np.testing.assert_allclose(got, naive_continuation_probs(logits), rtol=1e-5, atol=1e-7)
    assert got.shape == shape[:-1] + (shape[-1] + 1,)


def test_continuation_sums_to_one():
    logits = jax.random.normal(jax.random.key(1), (1000, 7)) * 5.0
    total = jnp.exp(continuation_log_probs(logits)).sum(-1)
    np.testing.assert_allclose(np.asarray(total), 1.0, atol=2e-6)


def test_extreme_logits_finite_and_correct():
    big = 1e4
    logits = jnp.array(
        [[big, big, big], [-big, -big, -big], [big, -big, big], [-big, big, 0.0], [big, big, -big]],
        jnp.float32,
    )
    log_probs = continuation_log_probs(logits)
    assert bool(jnp.all(jnp.isfinite(log_probs)))
    probs = np.asarray(jnp.exp(log_probs))
    expected = np.array(
        [[0, 0, 0, 1], [1, 0, 0, 0], [0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0]], np.float64
    )
    np.testing.assert_allclose(probs, expected, atol=1e-6)
    # Stopping at the first candidate with z_1 = -1e4: log P(e_1) = 0, P(e_2) = e^-1e4 in log space.
    np.testing.assert_allclose(np.asarray(log_probs[1]), [0.0, -1e4, -2e4, -3e4], rtol=1e-4)
    np.testing.assert_allclose(np.asarray(jnp.exp(log_probs).sum(-1)), 1.0, atol=1e-6)


def test_gradients_finite_at_extremes():
    def objective(logits):
        log_probs = continuation_log_probs(logits)
        return jnp.sum(log_probs[..., 2]) + jnp.sum(horizon_entropy(log_probs))

    for scale in (1.0, 100.0, 1e4):
        logits = jax.random.normal(jax.random.key(2), (8, 5)) * scale
        grads = jax.grad(objective)(logits)
        assert bool(jnp.all(jnp.isfinite(grads))), scale


def test_gradient_matches_finite_difference():
    logits = jnp.array([0.3, -1.2, 2.0], jnp.float64 if jax.config.x64_enabled else jnp.float32)
    f = lambda z: continuation_log_probs(z)[1]
    analytic = jax.grad(f)(logits)
    # d/dz log[p1 (1-p2)] = (1 - p1, -p2, 0)
    p = jax.nn.sigmoid(logits)
    np.testing.assert_allclose(np.asarray(analytic), [1 - p[0], -p[1], 0.0], rtol=1e-5, atol=1e-6)


def test_categorical_is_log_softmax():
    logits = np.random.default_rng(3).normal(size=(6, 8)).astype(np.float32)
    expected = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    np.testing.assert_allclose(np.exp(np.asarray(categorical_log_probs(jnp.asarray(logits)))), expected, rtol=1e-5)
    assert bool(jnp.all(jnp.isfinite(categorical_log_probs(jnp.array([1e4, -1e4, 0.0])))))


@pytest.mark.parametrize("kind", ["bernoulli", "softmax"])
def test_sampling_frequencies_match_probabilities(kind):
    m = 6
    num_logits = m - 1 if kind == "bernoulli" else m
    logits = jnp.array([0.8, -0.4, 1.5, 0.0, -1.0, 0.5][:num_logits])
    log_probs = horizon_log_probs(logits, kind)
    num_samples = 200_000
    samples = sample_horizon(jax.random.key(4), jnp.broadcast_to(log_probs, (num_samples, m)))
    assert samples.dtype == jnp.int32 and samples.shape == (num_samples,)
    counts = np.bincount(np.asarray(samples), minlength=m)
    expected = np.exp(np.asarray(log_probs, np.float64)) * num_samples
    _, p_value = stats.chisquare(counts, expected * counts.sum() / expected.sum())
    assert p_value > 1e-3, (counts, expected)


@pytest.mark.parametrize("kind", ["bernoulli", "softmax"])
def test_temperature_divides_logits_before_distribution(kind):
    logits = jnp.array([1.0, -2.0, 0.5, 3.0])
    expected_fn = continuation_log_probs if kind == "bernoulli" else categorical_log_probs
    for temperature in (0.5, 1.0, 1.6):
        np.testing.assert_allclose(
            np.asarray(horizon_log_probs(logits, kind, temperature)),
            np.asarray(expected_fn(logits / temperature)),
            rtol=1e-6,
        )
    # Higher temperature -> flatter distribution -> higher entropy.
    entropies = [float(horizon_entropy(horizon_log_probs(logits, kind, t))) for t in (0.5, 1.0, 1.6, 5.0)]
    assert entropies == sorted(entropies)
    with pytest.raises(ValueError, match="temperature"):
        horizon_log_probs(logits, kind, 0.0)
    with pytest.raises(ValueError, match="kind"):
        horizon_log_probs(logits, "gaussian")


def test_entropy_values():
    uniform = jnp.log(jnp.full((5,), 0.2))
    np.testing.assert_allclose(float(horizon_entropy(uniform)), np.log(5.0), rtol=1e-6)
    one_hot = continuation_log_probs(jnp.array([-1e4, 0.0, 0.0]))
    np.testing.assert_allclose(float(horizon_entropy(one_hot)), 0.0, atol=1e-6)
    assert bool(jnp.isfinite(horizon_entropy(jnp.array([0.0, -jnp.inf]))))


def test_selected_log_prob():
    log_probs = jnp.log(jnp.array([[0.1, 0.2, 0.7], [0.5, 0.25, 0.25]]))
    got = selected_log_prob(log_probs, jnp.array([2, 0]))
    np.testing.assert_allclose(np.asarray(got), np.log([0.7, 0.5]), rtol=1e-6)


def test_jit_and_vmap_agree():
    logits = jax.random.normal(jax.random.key(5), (3, 4, 7))
    eager = continuation_log_probs(logits)
    np.testing.assert_allclose(np.asarray(jax.jit(continuation_log_probs)(logits)), np.asarray(eager), rtol=1e-6)
    vmapped = jax.vmap(jax.vmap(continuation_log_probs))(logits)
    np.testing.assert_allclose(np.asarray(vmapped), np.asarray(eager), rtol=1e-6)
    keys = jax.random.split(jax.random.key(6), 3)
    batched = jax.jit(jax.vmap(sample_horizon))(keys, eager)
    assert batched.shape == (3, 4)
    jitted_temp = jax.jit(lambda z: horizon_log_probs(z, "softmax", 1.6))(logits)
    np.testing.assert_allclose(np.asarray(jitted_temp), np.asarray(categorical_log_probs(logits / 1.6)), rtol=1e-6)


@pytest.mark.parametrize(
    "candidates, horizon, message",
    [
        ((15, 20, 20, 50), 50, "strictly increasing"),
        ((30, 20), 50, "strictly increasing"),
        ((0, 10), 50, r"outside \[1, 50\]"),
        ((15, 60), 50, r"outside \[1, 50\]"),
        ((15,), 50, "at least 2"),
        ((15, 20.5), 50, "not an int"),
        ("15,20", 50, "sequence of ints"),
    ],
)
def test_candidate_validation_errors(candidates, horizon, message):
    with pytest.raises(ValueError, match=message):
        validate_horizons(candidates, horizon)


def test_candidate_validation_accepts_paper_sets():
    assert validate_horizons(range(15, 51, 5), 50) == (15, 20, 25, 30, 35, 40, 45, 50)
    assert validate_horizons([2, 4, 5, 6, 8, 10], 10) == (2, 4, 5, 6, 8, 10)
