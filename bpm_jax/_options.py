"""Validation of the options every front end shares (before anything is traced).

`simulate`, `sweep`, `plan_rss`, `fit_params`, the stability functions and the CLI
check their common keywords here, so each is checked once, the same way.
"""

from __future__ import annotations

import math

import jax
import numpy as np

from ._actuation import RssSchedule
from ._params import _values
from ._step import _as_direction

__all__ = ["DEFAULT_STEPS_PER_UNIT", "_n_steps", "_check_int", "_check_inputs", "_check_walls", "_chunk_size"]

#: Default grid: 50 steps per unit length ℓ1 (h = 0.02).
DEFAULT_STEPS_PER_UNIT = 50


def _n_steps(length, steps_per_unit) -> int:
    if isinstance(length, jax.core.Tracer):
        raise ValueError("length must be a static Python number (it fixes the number of steps)")
    length = float(length)
    if not (math.isfinite(length) and length > 0):
        raise ValueError(f"length must be a finite number > 0, got {length!r}")
    n = length * steps_per_unit
    N = int(round(n))
    if abs(n - N) > 1e-6 * max(1.0, n) or N < 1:
        raise ValueError(
            f"length = {length!r} is not a whole number of steps of h = 1/{steps_per_unit}"
        )
    return N


def _check_int(name, v, least):
    """`v` as an int, or a ValueError unless it is an integer (not a bool) ≥ `least`."""
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < least:
        raise ValueError(f"{name} must be an integer ≥ {least}, got {v!r}")
    return int(v)


def _check_inputs(rss, initial_inclination, initial_bit_inclination, dtype):
    """Concrete-value checks of the forces and initial directions (before tracing);
    returns the ``init`` pair."""
    if not isinstance(rss, RssSchedule):
        v = _values(rss)
        if v is not None and not np.all(np.isfinite(v)):
            raise ValueError("rss forces contain a non-finite value")
    for v in (initial_inclination, initial_bit_inclination):
        if v is not None:
            _as_direction(v, dtype)  # validates concrete values (finite, scalar or (2,))
    return (initial_inclination, initial_bit_inclination)


def _check_walls(params, profile, smoothing):
    """Validate a clearance profile against the BHA."""
    if profile is not None:
        from ._profile import ClearanceProfile

        if not isinstance(profile, ClearanceProfile):
            raise ValueError(f"clearance_profile must be a bpm_jax.ClearanceProfile, got {type(profile).__name__}")
        m = params.n_nonideal
        if m == 0:
            raise ValueError("clearance_profile given, but the BHA has no non-ideal stabilizer")
        if profile.num_columns not in (1, m):
            raise ValueError(f"clearance_profile has {profile.num_columns} stabilizer columns; "
                             f"the BHA has n - 1 = {m} non-ideal stabilizers (give 1 or {m})")


def _chunk_size(checkpoint, N: int) -> int | None:
    if checkpoint is None or checkpoint is False:
        return None
    if checkpoint is True:
        # a divisor of N near sqrt(N) avoids a remainder chunk (a second copy of the body)
        r = math.sqrt(N)
        divisors = [d for d in range(max(1, int(r / 2)), int(2 * r) + 1) if N % d == 0]
        return min(divisors, key=lambda d: abs(math.log(d / r))) if divisors else max(1, int(round(r)))
    if isinstance(checkpoint, (int, np.integer)) and checkpoint >= 1:
        return int(checkpoint)
    raise ValueError(f"checkpoint must be None, True or a number of steps ≥ 1 per chunk, got {checkpoint!r}")
