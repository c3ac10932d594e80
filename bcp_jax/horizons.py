"""Candidate execution horizons E = (e_1 < ... < e_M), 1 <= e_1, e_M <= H (paper Eq. 1)."""

from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np


def validate_horizons(candidates: Sequence[int], prediction_horizon: int) -> tuple[int, ...]:
    """Checks a candidate-horizon set and returns it as a tuple of Python ints.

    Raises ValueError naming what is wrong and what is allowed: the candidates must be at least
    two strictly increasing integers in [1, prediction_horizon].
    """
    if isinstance(prediction_horizon, bool) or not isinstance(prediction_horizon, (int, np.integer)):
        raise ValueError(f"prediction_horizon must be a positive int, got {prediction_horizon!r}")
    if prediction_horizon < 1:
        raise ValueError(f"prediction_horizon must be >= 1, got {prediction_horizon}")
    if isinstance(candidates, (str, bytes)) or not isinstance(candidates, Sequence):
        raise ValueError(
            f"candidate horizons must be a sequence of ints, got {candidates!r}; "
            f"allowed: strictly increasing integers in [1, {prediction_horizon}]"
        )
    values = tuple(candidates)
    if len(values) < 2:
        raise ValueError(
            f"candidate horizons {list(values)} need at least 2 entries (M >= 2) for a "
            f"horizon choice; allowed: strictly increasing integers in [1, {prediction_horizon}]"
        )
    for value in values:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(
                f"candidate horizon {value!r} in {list(values)} is not an int; "
                f"allowed: strictly increasing integers in [1, {prediction_horizon}]"
            )
        if not 1 <= value <= prediction_horizon:
            raise ValueError(
                f"candidate horizon {value} in {list(values)} is outside [1, {prediction_horizon}] "
                f"(the prediction horizon H={prediction_horizon} bounds every prefix)"
            )
    for previous, current in zip(values, values[1:]):
        if current <= previous:
            raise ValueError(
                f"candidate horizons {list(values)} are not strictly increasing "
                f"({previous} then {current}); allowed: strictly increasing integers in "
                f"[1, {prediction_horizon}]"
            )
    return tuple(int(v) for v in values)


def horizon_steps(horizon_index: jnp.ndarray, candidates: Sequence[int]) -> jnp.ndarray:
    """Maps a horizon index `(...)` int32 to the number of actions executed `(...)` int32."""
    table = jnp.asarray(candidates, dtype=jnp.int32)
    return table[horizon_index]
