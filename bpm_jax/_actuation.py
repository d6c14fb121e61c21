"""RSS actuation: piecewise-constant force schedules along the borehole length."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from ._params import _as_leaf, _values, register_validated_pytree

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._typing import ArrayLike, DTypeLike, RssLike


__all__ = ["RssSchedule", "rss_step", "rss_piecewise", "rss_constant", "per_step_forces"]


@dataclasses.dataclass(frozen=True)
class RssSchedule:
    """Piecewise-constant RSS pad force on the BHA, in scaled units (F / F*).

    ``forces[k]`` (plane 2, plane 3) acts for ``breaks[k-1] ≤ ξ < breaks[k]``
    (``forces[0]`` from ``ξ = 0``, the last one to the end). Both fields are array
    leaves, so a schedule can be vmapped and differentiated with respect to its
    forces. Positive plane-2 force pushes the BHA toward the high side (builds).
    """

    breaks: Any
    forces: Any

    def __post_init__(self):
        object.__setattr__(self, "breaks", _as_leaf(self.breaks))
        object.__setattr__(self, "forces", _as_leaf(self.forces))
        b = _values(self.breaks)
        f = _values(self.forces)
        if b is not None:
            if b.ndim != 1:
                raise ValueError(f"breaks must be one-dimensional, got shape {b.shape}")
            if not np.all(np.isfinite(b)):
                raise ValueError("breaks must be finite")
            if np.any(np.diff(b) <= 0):
                raise ValueError(f"breaks must be strictly increasing, got {b.tolist()}")
        if f is not None:
            if f.ndim != 2 or f.shape[1] != 2:
                raise ValueError(f"forces must have shape (len(breaks) + 1, 2), got {f.shape}")
            if not np.all(np.isfinite(f)):
                raise ValueError("forces must be finite")
        if b is not None and f is not None and f.shape[0] != b.shape[0] + 1:
            raise ValueError(
                f"{b.shape[0]} breaks need {b.shape[0] + 1} force pairs, got {f.shape[0]}"
            )

    def __call__(self, xi):
        """Force at borehole length(s) ``xi`` (right-continuous)."""
        k = jnp.searchsorted(self.breaks, jnp.asarray(xi), side="right")
        return jnp.asarray(self.forces)[k]


register_validated_pytree(RssSchedule, ("breaks", "forces"))


def rss_step(at: float = 1.0, force: ArrayLike = (2e-2, 0.0)) -> RssSchedule:
    """Zero force before ``ξ = at``, ``force`` (plane 2, plane 3) from then on."""
    f = jnp.asarray(force, dtype=jnp.result_type(float))
    return RssSchedule(breaks=jnp.asarray([at], dtype=f.dtype), forces=jnp.stack([jnp.zeros_like(f), f]))


def rss_piecewise(breaks: ArrayLike, forces: ArrayLike) -> RssSchedule:
    """``forces[0]`` until ``breaks[0]``, ``forces[k]`` on ``[breaks[k-1], breaks[k])``, …"""
    return RssSchedule(breaks=breaks, forces=forces)


def rss_constant(force: ArrayLike) -> RssSchedule:
    """The same force over the whole hole."""
    f = jnp.asarray(force, dtype=jnp.result_type(float))
    return RssSchedule(breaks=jnp.zeros((0,), dtype=f.dtype), forces=f[None, :])


def per_step_forces(rss: RssLike, n_steps: int, h: float, dtype: DTypeLike | None) -> jax.Array:
    """Force per grid step ``[ξ_j, ξ_j + h)``, shape ``(n_steps, 2)``.

    A schedule is averaged exactly over each step (so a break between grid points
    is smeared over the step that holds it; breaks on grid points are exact). An
    array is taken as the per-step forces (shape ``(n_steps, 2)``) or as one
    constant force (shape ``(2,)``).
    """
    if isinstance(rss, RssSchedule):
        breaks = jnp.asarray(rss.breaks, dtype=dtype)
        forces = jnp.asarray(rss.forces, dtype=dtype)
        inf = jnp.asarray([jnp.inf], dtype=dtype)
        lo = jnp.concatenate([-inf, breaks])
        hi = jnp.concatenate([breaks, inf])
        a = jnp.arange(n_steps, dtype=dtype) * h
        b = a + h
        overlap = jnp.clip(jnp.minimum(b[:, None], hi[None, :]) - jnp.maximum(a[:, None], lo[None, :]), 0.0)
        return (overlap / h) @ forces
    arr = jnp.asarray(rss, dtype=dtype)
    if arr.shape == (2,):
        return jnp.broadcast_to(arr, (n_steps, 2))
    if arr.shape == (n_steps, 2):
        return arr
    raise ValueError(
        f"rss must be an RssSchedule, a (2,) force or a ({n_steps}, 2) per-step array; got shape {arr.shape}"
    )
