"""Ring buffer holding the drilled hole behind the bit.

Row ``j`` (stored at ``j mod N``) holds, for grid step ``j`` (``ξ_j = j h``), the
partial integrals ``∫_{ξ_j}^{ξ_j + c h} Θ0 dξ`` of the hole direction at the
integrator's stage fractions ``c`` (the last one is ``c = 1``, the whole step).
Stabilizer positions are whole numbers of steps, so the chord means
``⟨Θ⟩_(k)(ξ) = (1/λ_(k)) ∫_{ξ−s̃_k}^{ξ−s̃_{k−1}} Θ0`` are updated exactly from these
rows at every stage, with no interpolation of the (kinked) history.

Reads and writes are single-row dynamic slices indexed by the unbatched step
counter, so under ``vmap`` they stay slices and the cost per step does not depend
on the buffer length.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["constant_history", "read_rows", "write_row"]


def constant_history(length: int, fractions, h, direction):
    """Buffer for a straight hole of constant ``direction`` (2,) before ``ξ = 0``."""
    fr = jnp.asarray(fractions, dtype=jnp.result_type(direction))
    row = fr[:, None] * h * direction[None, :]
    return jnp.broadcast_to(row, (length,) + row.shape)


def read_rows(buffer, index, delays):
    """Rows for the steps ``index − d`` for each static delay ``d`` (in steps)."""
    size = buffer.shape[0]
    rows = [
        jax.lax.dynamic_index_in_dim(buffer, (index - d) % size, axis=0, keepdims=False)
        for d in delays
    ]
    # The barrier keeps XLA from fusing these reads into work scheduled after the
    # step's in-place row write, which made it copy the whole buffer twice per step
    # (8.3 vs 18.3 µs per step at 3200 rows; the cost is now flat in the length).
    return jax.lax.optimization_barrier(jnp.stack(rows, axis=0))


def write_row(buffer, index, row):
    """Store ``row`` for step ``index`` (overwrites the oldest entry)."""
    size = buffer.shape[0]
    return jax.lax.dynamic_update_index_in_dim(buffer, row.astype(buffer.dtype), index % size, axis=0)
