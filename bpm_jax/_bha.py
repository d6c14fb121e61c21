"""BHA statics: Euler–Bernoulli beam from the bit to the last (ideal) stabilizer.

Scaled beam (lengths / ℓ1, forces / F*, F* = 3EI/ℓ1²): ``u'''' = 3 q`` with a jump
``[u'''] = 3 f`` at a lateral point force ``f``. ``u(s)`` is the lateral deflection
(one 2-vector component per plane) relative to the first chord ``C_(1)``, ``s``
the distance from the bit. Boundary conditions:

- bit centred, ``u(0) = 0``, and oriented, ``u'(0) = ⟨Θ⟩_(1) − θ0``;
- last stabilizer ideal, ``u(λ) =`` hole centre offset, zero moment ``u''(λ) = 0``.

With ``g_k = ⟨Θ⟩_(k) − θ0`` (2-vectors) the solution is

``u(s) = g_1 s + S (s³ − 3λs²)/(2λ³) + Σ_j G(s, a_j) f_j + W(s) q``,
``S = Σ_k λ_(k) g_k``,

with ``G`` the Green's function of the propped cantilever (clamped at the bit,
pinned at ``λ``) and ``W(s) = ∫_0^λ G(s, a) da`` its response to a unit uniform
load. The bit force (exerted by the rock on the BHA) is ``F0 = u'''(0)/3`` and the
plane bending moment at the bit ``m0 = u''(0)/3``; in the seed's components
``m0 = (M_{0,3}, −M_{0,2})``. Hole centre at stabilizer ``i`` relative to ``C_(1)``:
``c_i = Σ_{k=2..i} λ_(k) (g_1 − g_k)``; stabilizer offset from the hole centre
``δ_i = u(s_i) − c_i``.

Everything here is isotropic (the same scalar coefficients act on both planes),
so it does not care how hole directions are represented.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._typing import ArrayLike


__all__ = [
    "BhaResponse",
    "green",
    "prop_reaction",
    "uniform_load_deflection",
    "contact_compliance",
    "bha_statics",
]


def prop_reaction(a, lam):
    """Fraction of a unit force at ``a`` carried by the pin at ``λ`` of a propped cantilever."""
    return a**2 * (3.0 * lam - a) / (2.0 * lam**3)


def green(s: ArrayLike, a: ArrayLike, lam: ArrayLike) -> jax.Array:
    """Scaled deflection at ``s`` due to a unit lateral force at ``a`` (propped cantilever).

    Symmetric in ``(s, a)`` (Maxwell–Betti). Works elementwise on arrays.
    """
    lo = jnp.minimum(s, a)
    hi = jnp.maximum(s, a)
    cantilever = 0.5 * lo**2 * (3.0 * hi - lo)
    return cantilever - prop_reaction(a, lam) * 0.5 * s**2 * (3.0 * lam - s)


def uniform_load_deflection(s, lam):
    """Scaled deflection at ``s`` due to a unit uniform lateral load over ``[0, λ]``."""
    return s**2 * (3.0 * lam**2 - 5.0 * lam * s + 2.0 * s**2) / 16.0


def contact_compliance(segments: Sequence[float]) -> np.ndarray:
    """Compliance ``C`` (shape ``(n-1, n-1)``) of the non-ideal stabilizers: ``δ = q + C F``.

    Static (NumPy) for a tuple of segment lengths: it depends only on them.
    Symmetric positive definite. Acts identically on both planes. A JAX array of
    segment lengths gives a traced (differentiable) result.
    """
    xp = _xp(segments)
    s = xp.cumsum(xp.asarray(segments, dtype=float) if xp is np else jnp.asarray(segments))
    lam = s[-1]
    si = s[:-1]
    lo = xp.minimum(si[:, None], si[None, :])
    hi = xp.maximum(si[:, None], si[None, :])
    reac = si[None, :] ** 2 * (3 * lam - si[None, :]) / (2 * lam**3)
    return 0.5 * lo**2 * (3 * hi - lo) - reac * 0.5 * si[:, None] ** 2 * (3 * lam - si[:, None])


def _xp(segments):
    """NumPy for static segment tuples (constants folded at trace time), jnp for arrays."""
    return np if isinstance(segments, (tuple, list, np.ndarray)) else jnp


class BhaResponse(NamedTuple):
    """Outputs of the BHA statics (all lateral 2-vectors, last axis = plane 2, plane 3)."""

    bit_force: jnp.ndarray  # (2,)  F0, force of the rock on the BHA at the bit
    bit_moment: jnp.ndarray  # (2,)  m0 = (M_{0,3}, -M_{0,2})
    ideal_force: jnp.ndarray  # (2,)  F_n, wall force on the last (ideal) stabilizer
    deflection: jnp.ndarray  # (n-1, 2)  δ_i, stabilizer offsets from the hole centre


def bha_statics(segments: Sequence[float], g: ArrayLike, rss_force: ArrayLike, rss_position: ArrayLike,
                distributed_load: ArrayLike, contact_force: ArrayLike) -> BhaResponse:
    """Affine BHA statics.

    **Arguments:**

    - `segments`: static tuple of segment lengths λ_(k) (or a JAX array of them, for
      the linear analysis's derivatives and vmaps over λ values).
    - `g`: ``(n, 2)`` chord angles relative to the bit, ``g_k = ⟨Θ⟩_(k) − θ0``.
    - `rss_force`: ``(2,)`` RSS pad force on the BHA at ``s = Δ``.
    - `rss_position`: Δ.
    - `distributed_load`: ``(2,)`` uniform lateral load per unit length (gravity:
      ``(−w̃ sin⟨Θ⟩_(1), 0)``).
    - `contact_force`: ``(n-1, 2)`` wall forces on the non-ideal stabilizers.

    **Returns:** a `BhaResponse`.
    """
    xp = _xp(segments)
    g = jnp.asarray(g)
    # static segment tuples fold to NumPy constants, computed in float64 and cast to
    # the data's dtype (a float32 rollout stays float32 when x64 is on)
    K = (lambda a: jnp.asarray(a, dtype=g.dtype)) if xp is np else (lambda a: a)
    seg = np.asarray(segments, dtype=float) if xp is np else jnp.asarray(segments)
    s = xp.cumsum(seg)
    lam = float(s[-1]) if xp is np else s[-1]
    si = s[:-1]
    m = len(si)
    S = jnp.einsum("k,kp->p", K(seg), g)
    delta = rss_position
    f_rss = jnp.asarray(rss_force)
    q = jnp.asarray(distributed_load)
    fc = jnp.asarray(contact_force).reshape(m, 2)

    r_rss = prop_reaction(delta, lam)
    r_c = K(prop_reaction(si, lam))  # (m,)
    # Bit force F0 = u'''(0)/3 and moment m0 = u''(0)/3.
    bit_force = (
        S / lam**3
        + (r_rss - 1.0) * f_rss
        + jnp.einsum("j,jp->p", r_c - 1.0, fc)
        - (5.0 * lam / 8.0) * q
    )
    bit_moment = (
        -S / lam**2
        + (delta - lam * r_rss) * f_rss
        + jnp.einsum("j,jp->p", K(si) - lam * r_c, fc)
        + (lam**2 / 8.0) * q
    )
    # Global force balance gives the ideal-stabilizer reaction.
    ideal_force = -bit_force - f_rss - jnp.sum(fc, axis=0) - lam * q
    if m:
        # Σ_{k≤i} λ_k g_k  (i = 1..m)
        lower = xp.tril(xp.ones((m, len(seg))), k=0) * seg[None, :]
        base = jnp.einsum("ik,kp->ip", K(lower), g)
        shape = K((si**3 - 3.0 * lam * si**2) / (2.0 * lam**3))
        q_def = (
            base
            + shape[:, None] * S[None, :]
            + green(K(si), delta, lam)[:, None] * f_rss[None, :]
            + K(uniform_load_deflection(si, lam))[:, None] * q[None, :]
        )
        C = K(contact_compliance(segments))
        deflection = q_def + jnp.einsum("ij,jp->ip", C, fc)
    else:
        deflection = jnp.zeros((0, 2), dtype=S.dtype)
    return BhaResponse(bit_force, bit_moment, ideal_force, deflection)
