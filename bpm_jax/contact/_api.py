"""Functional entry points of the contact solver (the names bpm_jax has always had)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from ._linalg import isotropic_compliance
from ._solver import residual, residual_jit, solve_jit
from ._walls import Circle, Ellipse

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from .._typing import ArrayLike


__all__ = ["solve_contact", "contact_residual", "solve_contact_ellipse", "ellipse_contact_residual",
           "project_ellipse", "check_smoothing", "check_ellipse_axes", "as_blocks"]


def as_blocks(compliance, dtype):
    """Compliance blocks ``(m, m, 2, 2)`` from blocks or a scalar ``(m, m)`` compliance."""
    Cb = jnp.asarray(compliance, dtype=dtype)
    return isotropic_compliance(Cb) if Cb.ndim == 2 else Cb


def check_smoothing(smoothing):
    """Validate a concrete contact smoothing ``μ`` (must be finite and > 0); tracers pass."""
    if smoothing is None or isinstance(smoothing, jax.core.Tracer):
        return smoothing
    if isinstance(smoothing, bool):
        raise ValueError("contact_smoothing must be None or a force scale μ > 0, got a bool")
    try:
        v = np.asarray(smoothing, dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"contact_smoothing must be None or a number > 0, got {smoothing!r}") from e
    if not (np.all(np.isfinite(v)) and np.all(v > 0)):
        raise ValueError(f"contact_smoothing μ = {v.tolist()!r} must be finite and > 0 (None turns it off)")
    return smoothing


def check_ellipse_axes(axes, angle=None):
    """Validate concrete semi-axes ``(..., 2)`` (finite, ``a ≥ b ≥ 0``) and angles (finite);
    tracers pass through. Returns the inputs."""
    for name, x in (("axes", axes), ("angle", angle)):
        if x is None or isinstance(x, jax.core.Tracer):
            continue
        try:
            v = np.asarray(x, dtype=float)
        except (TypeError, ValueError) as e:
            raise ValueError(f"ellipse {name} must be numbers, got {x!r}") from e
        if not np.all(np.isfinite(v)):
            raise ValueError(f"ellipse {name} = {v.tolist()!r} contains a non-finite value")
        if name == "axes":
            if v.shape[-1:] != (2,):
                raise ValueError(f"ellipse axes must have shape (..., 2) = (a, b), got {v.shape}")
            if np.any(v[..., 1] < 0):
                raise ValueError(f"minor semi-axis b must be ≥ 0, got axes {v.tolist()!r}")
            if np.any(v[..., 0] < v[..., 1]):
                raise ValueError(
                    f"semi-axes must satisfy a ≥ b (a lies along `angle`; swap them and add π/2 "
                    f"to the angle), got axes {v.tolist()!r}")
    return axes, angle


def _circle(R, m, dtype, smoothing):
    wall = Circle(jnp.broadcast_to(jnp.asarray(R, dtype=dtype), (m,)))
    if smoothing is not None:
        wall = wall.smoothed(jnp.broadcast_to(jnp.asarray(check_smoothing(smoothing), dtype=dtype), (m,)))
    return wall


def _ellipse(axes, angle, m, dtype):
    return Ellipse(jnp.broadcast_to(jnp.asarray(axes, dtype=dtype), (m, 2)),
                   jnp.broadcast_to(jnp.asarray(angle, dtype=dtype), (m,)))


def solve_contact(q: ArrayLike, compliance: ArrayLike, clearance: ArrayLike, init: ArrayLike | None = None, *,
                  sweeps: int = 2, polish: int = 10, smoothing: ArrayLike | None = None) -> jax.Array:
    """Wall forces on the non-ideal stabilizers in circular holes.

    **Arguments:**

    - `q`: ``(m, 2)`` stabilizer offsets from the hole centre without wall forces.
    - `compliance`: ``(m, m)`` scalar compliance (isotropic) or ``(m, m, 2, 2)`` blocks.
    - `clearance`: ``(m,)`` radial clearances ``R_i ≥ 0``.
    - `init`: optional ``(m, 2)`` warm start (no derivative flows through it).
    - `sweeps`, `polish`: static iteration counts (ignored for ``m = 1``, solved exactly).
    - `smoothing`: ``None`` (default: the exact Signorini law) or a force scale
      ``μ > 0`` (scalar or ``(m,)``, units of F*) of the smoothed law
      ``δ_i = −R_i F_i/(|F_i| + μ)`` (`bpm_jax.contact.Smoothed`); differentiable, may
      be traced.

    **Returns:** ``F`` of shape ``(m, 2)``. Check `contact_residual` (with the same
    `smoothing`) for convergence. The same solver as every other wall:
    ``bpm_jax.contact.solve(Circle(R), ...)``.
    """
    q = jnp.asarray(q)
    m = q.shape[0]
    F0 = jnp.zeros_like(q) if init is None else jnp.asarray(init, dtype=q.dtype)
    return solve_jit(_circle(clearance, m, q.dtype, smoothing), q, as_blocks(compliance, q.dtype), F0,
                     int(sweeps), int(polish))


def contact_residual(q: ArrayLike, Cb: ArrayLike, R: ArrayLike, F: ArrayLike, smoothing: ArrayLike | None = None) -> jax.Array:
    """KKT residual per stabilizer in circular holes, in scaled length units.

    ``max(penetration, |δ_i + R_i F_i/|F_i||)``: zero iff ``F`` solves the contact
    problem. With ``smoothing = μ`` it is the residual ``|δ_i + R_i F_i/(|F_i| + μ)|``
    of the smoothed law instead. Not differentiated.
    """
    q = jnp.asarray(q)
    return residual(_circle(R, q.shape[0], q.dtype, smoothing), q, as_blocks(Cb, q.dtype), jnp.asarray(F, q.dtype))


def solve_contact_ellipse(q: ArrayLike, compliance: ArrayLike, axes: ArrayLike, angle: ArrayLike = 0.0,
                          init: ArrayLike | None = None, *, sweeps: int = 2, polish: int = 10,
                          smoothing: ArrayLike | None = None) -> jax.Array:
    """Wall forces on the non-ideal stabilizers in elliptical holes.

    **Arguments:**

    - `q`: ``(m, 2)`` stabilizer offsets from the hole centre without wall forces.
    - `compliance`: ``(m, m)`` scalar compliance or ``(m, m, 2, 2)`` blocks ``αI + βJ``
      (symmetric part positive definite).
    - `axes`: ``(m, 2)`` semi-axes ``(a_i, b_i)``, ``a_i ≥ b_i ≥ 0`` (``(2,)`` broadcasts;
      ``b`` is clamped to ``≥ 1e-6 a``, ``a = b = 0`` pins the stabilizer).
    - `angle`: ``(m,)`` or scalar: direction of the ``a``-axis, radians from the high side
      (plane 2) toward plane 3.
    - `init`: optional ``(m, 2)`` warm start (no derivative flows through it).
    - `sweeps`, `polish`: static iteration counts (``m = 1`` is solved exactly in one block step).
    - `smoothing`: ``None`` (the exact law) or a force scale ``μ > 0``: the smoothed law
      ``δ_i = −M_i F_i/(h_i(F_i) + μ a_i)`` of `bpm_jax.contact.Smoothed` (for ``a = b = R``
      the circle's ``−R F/(|F| + μ)``).

    **Returns:** ``F`` ``(m, 2)``; check `ellipse_contact_residual` for convergence. With
    ``a = b = R`` it reproduces `bpm_jax.solve_contact` (values and tangents). Jittable,
    vmappable, differentiable in `q`, `compliance`, `axes` and `angle`.
    """
    q = jnp.asarray(q)
    if not jnp.issubdtype(q.dtype, jnp.floating):
        q = q.astype(jnp.result_type(float))
    m = q.shape[0]
    check_ellipse_axes(axes, angle)
    wall = _ellipse(axes, angle, m, q.dtype)
    if smoothing is not None:
        wall = wall.smoothed(jnp.broadcast_to(jnp.asarray(check_smoothing(smoothing), dtype=q.dtype), (m,)))
    F0 = jnp.zeros_like(q) if init is None else jnp.asarray(init, dtype=q.dtype)
    return solve_jit(wall, q, as_blocks(compliance, q.dtype), F0, int(sweeps), int(polish))


def ellipse_contact_residual(q: ArrayLike, compliance: ArrayLike, axes: ArrayLike, angle: ArrayLike, F: ArrayLike,
                             smoothing: ArrayLike | None = None) -> jax.Array:
    """KKT residual per stabilizer in elliptical holes (scaled length units), ``(m,)``.

    ``max(penetration, |δ_i + ∇h_i(F_i)|)`` (the second term only where ``F_i ≠ 0``),
    with the penetration measured along the ray from the centre,
    ``|δ| − ρ_ray(δ)``; zero iff ``F`` solves the contact problem. For ``a = b = R``
    it equals `bpm_jax.contact_residual`. Shapes as in `solve_contact_ellipse`
    (`compliance` scalar ``(m, m)`` or blocks). Not differentiated.
    """
    q = jnp.asarray(q)
    m = q.shape[0]
    wall = _ellipse(axes, angle, m, q.dtype)
    if smoothing is not None:
        wall = wall.smoothed(jnp.broadcast_to(jnp.asarray(check_smoothing(smoothing), dtype=q.dtype), (m,)))
    return residual_jit(wall, q, as_blocks(compliance, q.dtype), jnp.asarray(F, q.dtype))


def project_ellipse(p: ArrayLike, a: ArrayLike, b: ArrayLike, angle: ArrayLike = 0.0) -> jax.Array:
    """Euclidean projection of points onto filled ellipses.

    **Arguments:** `p` ``(..., 2)`` points (plane 2, plane 3); `a ≥ b ≥ 0` semi-axes and
    `angle` (rad, direction of the ``a``-axis from plane 2 toward plane 3), each
    broadcastable against ``p[..., 0]``.

    **Returns:** the nearest point of the ellipse, ``(..., 2)``: exactly `p` inside;
    ``a = b = 0`` gives the centre; ``b = 0`` the segment (up to the 1e-6·a clamp).
    It is the single-stabilizer contact with unit compliance (``δ = p + F``), so the
    derivative is the implicit one: finite everywhere, identity inside, the tangential
    slide ``(ρ_wall/(ρ_wall + dist)) P`` outside.
    """
    p = jnp.asarray(p)
    if not jnp.issubdtype(p.dtype, jnp.floating):
        p = p.astype(jnp.result_type(float))
    check_ellipse_axes(None if isinstance(a, jax.core.Tracer) or isinstance(b, jax.core.Tracer)
                       else np.stack(np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float)), -1),
                       angle)
    shape = jnp.broadcast_shapes(p.shape[:-1], jnp.shape(a), jnp.shape(b), jnp.shape(angle))
    pf = jnp.broadcast_to(p, shape + (2,)).reshape(-1, 2)
    ax = jnp.stack([jnp.broadcast_to(jnp.asarray(a, p.dtype), shape),
                    jnp.broadcast_to(jnp.asarray(b, p.dtype), shape)], axis=-1).reshape(-1, 2)
    an = jnp.broadcast_to(jnp.asarray(angle, p.dtype), shape).reshape(-1)
    eye = jnp.eye(2, dtype=p.dtype)[None, None]

    def one(x, axv, anv):
        return x + solve_jit(Ellipse(axv[None], anv[None]), x[None], eye, jnp.zeros((1, 2), p.dtype), 0, 0)[0]

    return jax.vmap(one)(pf, ax, an).reshape(shape + (2,))
