"""The continuation head: shapes, the context mask, parameter count, jit/vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcp_jax import ContinuationHead, continuation_log_probs, count_params

B, N, D_V, H, D_A = 3, 6, 16, 50, 5


def _inputs(key):
    k1, k2, k3 = jax.random.split(key, 3)
    return (
        jax.random.normal(k1, (B, N, D_V)),
        jax.random.normal(k2, (B, H, D_A)),
        jax.random.normal(k3, (B, H, D_A)),
    )


@pytest.fixture(scope="module")
def bernoulli_head():
    head = ContinuationHead(num_candidates=8, width=32, num_heads=8)
    params = head.init(jax.random.key(0), *_inputs(jax.random.key(1)))
    return head, params


@pytest.mark.parametrize("kind, expected", [("bernoulli", 7), ("softmax", 8)])
def test_output_shapes(kind, expected):
    head = ContinuationHead(num_candidates=8, kind=kind, width=32, num_heads=8, num_layers=1)
    inputs = _inputs(jax.random.key(2))
    params = head.init(jax.random.key(0), *inputs)
    logits = head.apply(params, *inputs)
    assert logits.shape == (B, expected) and logits.dtype == jnp.float32
    assert bool(jnp.all(jnp.isfinite(logits)))


def test_context_mask_hides_padded_tokens(bernoulli_head):
    head, params = bernoulli_head
    tokens, actions, velocity = _inputs(jax.random.key(3))
    mask = jnp.array([[True] * 4 + [False] * 2] * B)
    out = head.apply(params, tokens, actions, velocity, mask)
    changed = tokens.at[:, 4:].set(100.0)
    np.testing.assert_allclose(np.asarray(head.apply(params, changed, actions, velocity, mask)), np.asarray(out), rtol=1e-5, atol=1e-5)
    # Without the mask, those tokens do change the output.
    assert not np.allclose(np.asarray(head.apply(params, changed, actions, velocity)), np.asarray(out), atol=1e-4)


def test_actions_and_velocity_matter_and_order_matters(bernoulli_head):
    head, params = bernoulli_head
    tokens, actions, velocity = _inputs(jax.random.key(4))
    base = np.asarray(head.apply(params, tokens, actions, velocity))
    assert not np.allclose(np.asarray(head.apply(params, tokens, actions * 2, velocity)), base)
    assert not np.allclose(np.asarray(head.apply(params, tokens, actions, velocity * 2)), base)
    reversed_steps = np.asarray(head.apply(params, tokens, actions[:, ::-1], velocity[:, ::-1]))
    assert not np.allclose(reversed_steps, base)


def test_parameter_count_matches_architecture():
    width, layers, mlp = 32, 2, 4
    head = ContinuationHead(num_candidates=8, width=width, num_heads=8, num_layers=layers, mlp_ratio=mlp)
    params = head.init(jax.random.key(0), *_inputs(jax.random.key(1)))
    attention = 4 * (width * width + width)
    layer = 2 * (2 * width) + attention + (width * mlp * width + mlp * width) + (mlp * width * width + width)
    expected = (
        (D_V * width + width)  # proj_v
        + (2 * D_A * width + width)  # proj_a over [u; a]
        + H * width + 2 * width + width  # step positions, segments, CLS
        + layers * layer
        + 2 * width  # final norm
        + width * 7 + 7  # logits
    )
    assert count_params(params) == expected
    # Normal init: weights are not all zero and have roughly the configured std.
    kernel = np.asarray(params["params"]["proj_v"]["kernel"])
    assert 0.01 < kernel.std() < 0.03


def test_invalid_configuration_errors():
    with pytest.raises(ValueError, match="kind"):
        ContinuationHead(num_candidates=8, kind="ordinal")
    with pytest.raises(ValueError, match="divisible"):
        ContinuationHead(num_candidates=8, width=30, num_heads=8)
    with pytest.raises(ValueError, match="num_candidates"):
        ContinuationHead(num_candidates=1)


def test_jit_vmap_and_gradients(bernoulli_head):
    head, params = bernoulli_head
    tokens, actions, velocity = _inputs(jax.random.key(5))
    eager = head.apply(params, tokens, actions, velocity)
    jitted = jax.jit(head.apply)(params, tokens, actions, velocity)
    np.testing.assert_allclose(np.asarray(jitted), np.asarray(eager), rtol=1e-5, atol=1e-6)
    # vmap over a leading "seed" axis of inputs.
    stacked = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), (tokens, actions, velocity))
    vmapped = jax.vmap(lambda t, a, u: head.apply(params, t, a, u))(*stacked)
    np.testing.assert_allclose(np.asarray(vmapped[1]), np.asarray(eager), rtol=1e-5, atol=1e-6)

    def objective(p):
        return jnp.sum(continuation_log_probs(head.apply(p, tokens, actions, velocity))[:, -1])

    grads = jax.grad(objective)(params)
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree_util.tree_leaves(grads))
