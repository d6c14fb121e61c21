"""Constant-curvature steady state under a constant RSS force.

Insert ``Θ0(ξ) = κξ + c`` and ``θ0 = Θ0 + ψ`` into the model. The chord means are
then ``⟨Θ⟩_(k) = Θ0 − κ(s̃_{k−1} + s̃_k)/2``, so the chord angles relative to the bit
are ``g_k = −κ(s̃_{k−1} + s̃_k)/2 − ψ``; the contact forces are constant and solve the
contact problem for those ``g``; and the bit law requires

``εηΠ κ = −R(ς) m0``  and  ``ηΠ ψ = R(ϖ) F0``.

Four unknowns (κ, ψ); the equations are piecewise smooth (through the contact
law), solved by Newton's method with the contact solve's implicit tangent. With a
tilt limit ψ* the bit law becomes ``ηΠ ψ = R(ϖ)(F0 − G)`` with the gauge force G
of `bpm_jax._step` (the tilt projected onto |ψ| ≤ ψ*), so the steady build rate
saturates: a larger RSS force then loads the gauge instead of steering. Gravity
uses a fixed inclination (the steady state is the limit at that inclination; it
drifts slowly as the hole inclines).
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._bha import bha_statics, contact_compliance
from ._bit import bit_rate, hole_direction, rotate
from ._compile import jit
from ._implicit import implicit_root
from ._options import _check_int
from ._params import Params
from ._step import _residual_walls, _solve_walls, gauge_radius, param_walls
from .contact import Circle, check_smoothing, isotropic_compliance
from .kinematics import Angles, as_kinematics

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._profile import ClearanceProfile
    from ._typing import ArrayLike


__all__ = ["SteadyState", "steady_state"]


class SteadyState(NamedTuple):
    """Steady constant-curvature drilling under a constant RSS force.

    - `curvature`: ``(2,)`` dΘ0/dξ in plane 2 (build) and plane 3 (turn), rad per ℓ1.
    - `bit_tilt`: ``(2,)`` ψ = θ0 − Θ0.
    - `contact_force`: ``(n-1, 2)`` constant wall forces; `stabilizer_offset` δ.
    - `bit_force`, `bit_moment`: ``(2,)``.
    - `residual`: max |bit-law residual| (scaled), `ncp_residual`: contact KKT residual.
    - `gauge_force`: ``(2,)`` the part of `bit_force` the bit gauge carries (zero
      unless the tilt is saturated, |ψ| = ψ*).
    """

    curvature: jax.Array
    bit_tilt: jax.Array
    contact_force: jax.Array
    stabilizer_offset: jax.Array
    bit_force: jax.Array
    bit_moment: jax.Array
    residual: jax.Array
    ncp_residual: jax.Array
    gauge_force: jax.Array


def steady_state(params: Params, rss_force: ArrayLike, inclination: ArrayLike = 0.0, *, iterations: int = 12,
                 ncp_sweeps: int = 2, ncp_polish: int = 10, contact_smoothing: ArrayLike | None = None,
                 clearance_profile: ClearanceProfile | None = None,
                 kinematics: str = "angles") -> SteadyState:
    """Steady curvature and contact state for a constant `rss_force` (2,).

    `inclination` (radians) sets the gravity factor sin⟨Θ⟩_(1). Jittable and
    vmappable; differentiable (the contact solve carries its implicit tangent, the
    Newton solve the implicit-function tangent of its root). Compiled once per
    BHA structure: new values do not recompile.

    The walls are `simulate`'s: circles, or ellipses where `params` has
    `clearance_minor`, and `contact_smoothing` μ (as for `simulate`, the bit gauge
    row included) gives the steady state of the smoothed law, the state a long
    `simulate(..., contact_smoothing=μ)` run settles to. Two of `simulate`'s options
    have no steady state and raise: a `clearance_profile` (the walls change with
    depth, so the contact forces cannot be constant: evaluate the profile at the
    depth of interest, ``params.replace(clearance=...)``), and
    ``kinematics="exact"`` (a constant-curvature arc is steady in the lateral model
    both kinematics share; the exact kinematics differs from it at third order in
    the BHA's angles, which the steady state does not resolve; use the default).
    """
    check_steady_options(clearance_profile, kinematics)
    check_smoothing(contact_smoothing)
    iterations = _check_int("iterations", iterations, 1)
    ncp_sweeps, ncp_polish = _check_int("ncp_sweeps", ncp_sweeps, 0), _check_int("ncp_polish", ncp_polish, 0)
    dtype = params.dtype
    f = jnp.asarray(rss_force, dtype=dtype)
    mu = None if contact_smoothing is None else jnp.asarray(contact_smoothing, dtype)
    return _steady_jit(params, f, jnp.asarray(inclination, dtype), int(iterations), int(ncp_sweeps), int(ncp_polish),
                       mu)


def check_steady_options(clearance_profile=None, kinematics="angles", what="a steady state"):
    """Refuse, with the reason, the `simulate` options that have no steady state."""
    if clearance_profile is not None:
        raise ValueError(f"{what} needs walls that do not change with depth: a clearance_profile changes them, so "
                         "no contact force is constant; set params' clearances to the profile at the depth of "
                         "interest (ClearanceProfile.at) instead")
    if isinstance(kinematics, str) and kinematics == "angles":
        return
    if not isinstance(as_kinematics(kinematics), Angles):
        raise ValueError(f"{what} is computed in the lateral model that both kinematics share (the exact one "
                         "differs from it only at third order in the BHA's angles): use kinematics='angles'")


@functools.partial(jit, static_argnums=(3, 4, 5))
def _steady_jit(params, f, inclination, iterations, ncp_sweeps, ncp_polish, mu=None):
    dtype = f.dtype
    walls = param_walls(params, dtype).smoothed(mu)
    load = jnp.stack([-params.weight * jnp.sin(inclination), jnp.zeros((), dtype)])
    args = (params, f, load, walls, mu)
    gauge = params.has_tilt_limit
    # Newton on constants: one loop body (one residual, one contact solve) to compile
    # and no tangents through the loop; `implicit_root` gives the root its derivative
    const = jax.tree_util.tree_map(jax.lax.stop_gradient, args)
    lim = gauge_radius(const[0].tilt_limit, dtype) if gauge else None

    def body(k, c):
        u = c[0]
        with_gauge = False
        if gauge:
            # `iterations` steps without the gauge, then from that unsaturated state
            # with its tilt pulled onto the disc (the kinked law sends Newton from a
            # cold start to the wrong side of the disc) `iterations` steps with it
            with_gauge = k >= iterations
            u = jnp.where(k == iterations, _onto_disc(u, lim), u)

        def value_and_jacobian(v):
            r = _residual(v, with_gauge, *const, ncp_sweeps, ncp_polish)[0]
            return r, r

        J, r = jax.jacfwd(value_and_jacobian, has_aux=True)(u)
        return u - jnp.linalg.solve(J, r), J

    steps = 2 * iterations if gauge else iterations
    u, J = jax.lax.fori_loop(0, steps, body, (jnp.zeros((4,), dtype), jnp.eye(4, dtype=dtype)))
    # J is from the last step (at the iterate before u, a converged step away)
    u = implicit_root(functools.partial(_root_residual, gauge, ncp_sweeps, ncp_polish), u, J, args)
    r, (F, free, resp, Fg) = _residual(u, gauge, *args, ncp_sweeps, ncp_polish)
    Cb = isotropic_compliance(jnp.asarray(contact_compliance(params.segments), dtype=dtype))
    ncp = _residual_walls(free.deflection, Cb, walls, F)
    return SteadyState(u[:2], u[2:], F, resp.deflection, resp.bit_force, resp.bit_moment,
                       jnp.max(jnp.abs(r)), ncp, -Fg)


def _onto_disc(u, lim):
    """``u = (κ, ψ)`` with the tilt ψ scaled onto the disc |ψ| ≤ `lim`."""
    psi = u[2:]
    r0 = jnp.sqrt(jnp.sum(psi * psi))
    scale = jnp.where(r0 > lim, lim / jnp.where(r0 > lim, r0, 1.0), 1.0)
    return jnp.concatenate([u[:2], psi * scale])


def _root_residual(with_gauge, ncp_sweeps, ncp_polish, args, u):
    return _residual(u, with_gauge, *args, ncp_sweeps, ncp_polish)[0]


def _residual(u, with_gauge, params, f, load, walls, mu, ncp_sweeps, ncp_polish):
    """Bit-law residual of the steady state ``u = (κ, ψ)`` (scaled by ηΠε and ηΠ)
    and the contact solution, statics and gauge force there."""
    dtype = u.dtype
    seg = np.asarray(params.segments)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    mids = jnp.asarray(0.5 * (s[:-1] + s[1:]), dtype=dtype)
    m = params.n_nonideal
    C = jnp.asarray(contact_compliance(params.segments), dtype=dtype)
    kappa, psi = u[:2], u[2:]
    g = -mids[:, None] * kappa[None, :] - psi[None, :]
    free = bha_statics(params.segments, g, f, params.rss_position, load, jnp.zeros((m, 2), dtype))
    F = _solve_walls(free.deflection, C, walls, None, ncp_sweeps, ncp_polish)
    resp = bha_statics(params.segments, g, f, params.rss_position, load, F)
    # Θ0 − θ0 = −ψ and dθ0/dξ = κ
    r_rate = kappa - bit_rate(resp.bit_moment, params.eta_pi, params.epsilon, params.flip)
    if with_gauge is not False:  # True, or a traced flag (`_steady_jit`'s two phases)
        # the cutters carry F0 + F_g (F_g = −G) with the tilt R(ϖ)(F0 + F_g)/ηΠ on |ψ| ≤ ψ*
        c = rotate(jnp.eye(2, dtype=dtype), params.walk).T / params.eta_pi  # (2, 2) matrix R(ϖ)/ηΠ
        # the gauge row: a circle of radius ψ*, smoothed with the stabilizers as in `simulate`
        mu_g = None if mu is None else (mu if mu.ndim == 0 else mu[-1])  # as `Smoothed.append`
        gauge = Circle(gauge_radius(params.tilt_limit, dtype)[None]).smoothed(mu_g)
        Fg = jnp.where(with_gauge, gauge.single(0, c @ resp.bit_force, c), 0.0)
    else:
        Fg = jnp.zeros((2,), dtype)
    r_dir = -psi - (hole_direction(jnp.zeros(2, dtype), resp.bit_force + Fg, params.eta_pi, params.walk))
    return jnp.concatenate([r_rate * params.eta_pi * params.epsilon, r_dir * params.eta_pi]), (F, free, resp, Fg)
