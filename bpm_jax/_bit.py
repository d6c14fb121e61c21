"""Bit/rock interface law in scaled form (seed §2.4.2, derived with its slips fixed).

Lateral vectors are 2-vectors (plane 2 = inclination, plane 3 = azimuthal arc).
Walk ϖ and flip ς act as rotations ``R(α) = [[cos α, −sin α], [sin α, cos α]]``:

- hole direction at the bit: ``Θ0 = θ0 − R(ϖ) F0 / ηΠ`` (bit tilt ``ψ = θ0 − Θ0``),
- bit orientation rate: ``dθ0/dξ = −R(ς) m0 / (ηΠ ε)``,

with ``F0`` the force of the rock on the BHA at the bit and ``m0`` the plane bending
moment at the bit (see `bpm_jax._bha`). A positive walk turns a build force to the
right (+plane 3).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._typing import ArrayLike


__all__ = ["rotate", "hole_direction", "bit_rate"]


def rotate(v: ArrayLike, angle: ArrayLike) -> jax.Array:
    """Rotate 2-vectors ``v[..., (2, 3)]`` by ``angle`` (radians, counter-clockwise)."""
    c = jnp.cos(angle)
    s = jnp.sin(angle)
    v2 = v[..., 0]
    v3 = v[..., 1]
    return jnp.stack([c * v2 - s * v3, s * v2 + c * v3], axis=-1)


def hole_direction(bit_direction: ArrayLike, bit_force: ArrayLike, eta_pi: ArrayLike, walk: ArrayLike) -> jax.Array:
    """Hole direction at the bit ``Θ0 = θ0 − R(ϖ) F0 / ηΠ``."""
    return bit_direction - rotate(bit_force, walk) / eta_pi


def bit_rate(bit_moment: ArrayLike, eta_pi: ArrayLike, epsilon: ArrayLike, flip: ArrayLike) -> jax.Array:
    """Bit orientation rate ``dθ0/dξ = −R(ς) m0 / (ηΠ ε)``."""
    return -rotate(bit_moment, flip) / (eta_pi * epsilon)
