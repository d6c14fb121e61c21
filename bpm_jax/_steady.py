"""Constant-curvature steady state under a constant RSS force.

Insert ``Θ0(ξ) = κξ + c`` and ``θ0 = Θ0 + ψ`` into the model. The chord means are
then ``⟨Θ⟩_(k) = Θ0 − κ(s̃_{k−1} + s̃_k)/2``, so the chord angles relative to the bit
are ``g_k = −κ(s̃_{k−1} + s̃_k)/2 − ψ``; the contact forces are constant and solve the
contact problem for those ``g``; and the bit law requires

``εηΠ κ = −R(ς) m0``  and  ``ηΠ ψ = R(ϖ) F0``.

Four unknowns (κ, ψ); the equations are piecewise smooth (through the contact
law), solved by Newton's method with the contact solve's implicit tangent. Gravity
uses a fixed inclination (the steady state is the limit at that inclination; it
drifts slowly as the hole inclines).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._bha import bha_statics, contact_compliance
from ._bit import bit_rate, hole_direction
from ._contact import contact_residual, isotropic_compliance, solve_contact
from ._params import Params

__all__ = ["SteadyState", "steady_state"]


class SteadyState(NamedTuple):
    """Steady constant-curvature drilling under a constant RSS force.

    - `curvature`: ``(2,)`` dΘ0/dξ in plane 2 (build) and plane 3 (turn), rad per ℓ1.
    - `bit_tilt`: ``(2,)`` ψ = θ0 − Θ0.
    - `contact_force`: ``(n-1, 2)`` constant wall forces; `stabilizer_offset` δ.
    - `bit_force`, `bit_moment`: ``(2,)``.
    - `residual`: max |bit-law residual| (scaled), `ncp_residual`: contact KKT residual.
    """

    curvature: jax.Array
    bit_tilt: jax.Array
    contact_force: jax.Array
    stabilizer_offset: jax.Array
    bit_force: jax.Array
    bit_moment: jax.Array
    residual: jax.Array
    ncp_residual: jax.Array


def steady_state(params: Params, rss_force, inclination=0.0, *, iterations: int = 12,
                 ncp_sweeps: int = 2, ncp_polish: int = 10) -> SteadyState:
    """Steady curvature and contact state for a constant `rss_force` (2,).

    `inclination` (radians) sets the gravity factor sin⟨Θ⟩_(1). Jittable and
    vmappable; differentiable (the contact solve carries its implicit tangent).
    """
    dtype = jnp.result_type(params.eta_pi, float)
    f = jnp.asarray(rss_force, dtype=dtype)
    seg = np.asarray(params.segments)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    mids = jnp.asarray(0.5 * (s[:-1] + s[1:]), dtype=dtype)
    m = params.n_nonideal
    C = jnp.asarray(contact_compliance(params.segments), dtype=dtype)
    Cb = isotropic_compliance(C)
    R = params.clearances().astype(dtype)
    load = jnp.stack([-params.weight * jnp.sin(jnp.asarray(inclination, dtype)), jnp.zeros((), dtype)])

    def solve(u):
        kappa, psi = u[:2], u[2:]
        g = -mids[:, None] * kappa[None, :] - psi[None, :]
        free = bha_statics(params.segments, g, f, params.rss_position, load, jnp.zeros((m, 2), dtype))
        F = solve_contact(free.deflection, C, R, sweeps=ncp_sweeps, polish=ncp_polish)
        resp = bha_statics(params.segments, g, f, params.rss_position, load, F)
        # Θ0 − θ0 = −ψ and dθ0/dξ = κ
        r_rate = kappa - bit_rate(resp.bit_moment, params.eta_pi, params.epsilon, params.flip)
        r_dir = -psi - (hole_direction(jnp.zeros(2, dtype), resp.bit_force, params.eta_pi, params.walk))
        return jnp.concatenate([r_rate * params.eta_pi * params.epsilon, r_dir * params.eta_pi]), (F, free, resp)

    u = jnp.zeros((4,), dtype)
    for _ in range(iterations):
        r, _ = solve(u)
        J = jax.jacfwd(lambda v: solve(v)[0])(u)
        u = u - jnp.linalg.solve(J, r)
    r, (F, free, resp) = solve(u)
    ncp = jnp.max(contact_residual(free.deflection, Cb, R, F), initial=0.0)
    return SteadyState(u[:2], u[2:], F, resp.deflection, resp.bit_force, resp.bit_moment,
                       jnp.max(jnp.abs(r)), ncp)
