"""Unilateral contact of non-ideal stabilizers in elliptical holes.

**Geometry.** Stabilizer ``i`` may move inside the filled ellipse

``E_i = {x : xᵀ D_i x ≤ 1}``,   ``D_i = M_i⁻¹``,   ``M_i = Rot(ψ_i) diag(a_i², b_i²) Rot(ψ_i)ᵀ``,

with semi-axes ``a_i ≥ b_i ≥ 0`` and the ``a``-axis at angle ``ψ_i`` (radians, from
plane 2 = high side toward plane 3 = right). ``a = b = R`` is the circular hole of
`bpm_jax._contact`; ``a = b = 0`` is an ideal (pinned) stabilizer.

**Law.** With ``δ = q + C F`` as in `solve_contact`:

``δ_i ∈ E_i``,   ``F_i ∈ −N_{E_i}(δ_i)``

(the wall pushes inward along the outward normal, and only where the stabilizer
touches it; ``N_E`` is the normal cone, ``{0}`` inside). Equivalently
``δ_i = −∇h_i(F_i)`` for ``F_i ≠ 0`` and ``δ_i ∈ E_i`` for ``F_i = 0``, with the support
function of the (centrally symmetric) ellipse

``h_i(F) = max_{x ∈ E_i} xᵀF = sqrt(Fᵀ M_i F)``,   ``∇h_i(F) = M_i F / sqrt(Fᵀ M_i F)``

(the contact point whose outward normal is ``F/|F|``; ``R|F|`` and ``R F/|F|`` for a circle).

**Convexity.** The law is the optimality condition of

``min_F  ½ Fᵀ C F + qᵀ F + Σ_i h_i(F_i)``,

strictly convex for symmetric positive definite ``C`` (each ``h_i`` is convex, being a
support function), so the solution is unique; it is the projection of ``q`` onto
``E_1 × … × E_m`` in the ``C⁻¹`` metric. For the stage compliance (blocks ``αI + βJ``,
slightly non-symmetric) the problem is a strongly monotone variational inequality
(symmetric part of ``C`` positive definite), which again has a unique solution.

**Single block.** For one block ``c = α(I + γJ)`` (``α > 0``) and ``q`` outside ``E``,
``F = −(t/α) D δ`` with ``t > 0``, hence ``δ = M (M + t c̃)⁻¹ q``, ``c̃ = I + γJ``, and ``t``
is the root of the boundary condition ``δᵀDδ = 1``. In the ellipse frame (``M`` diagonal),

``ψ(t) = det(M + t c̃) / sqrt(a² n₁² + b² n₂²) − 1 = 0``,   ``n = adj(M + t c̃) q``.

``ψ`` is strictly increasing (``|D^{1/2} δ(t)|`` decreases because the symmetric part of
``D^{1/2} c D^{1/2}`` is positive definite), ``ψ(0) < 0`` outside, and
``ψ(a|q| − b²) ≥ 0``, so the root is bracketed. It is found by Newton's method on ``ψ``
(nearly linear in ``t``: exactly so for a circle with ``γ = 0``) safeguarded by bisection,
with a fixed number of steps (`_ROOT_ITERS`; ≤ 12 suffice for 1e-13 relative accuracy on
aspect ratios down to 1e-6). For ``γ = 0`` this is the Euclidean projection onto the
ellipse: `project_ellipse` is the single-block solve with ``c = I``.

**Several stabilizers.** Block Gauss–Seidel (exact block coordinate descent on the convex
problem above), then rounds of a safeguarded active-set Newton step on the KKT residual
``G_i(F) = δ_i + ∇h_i(F_i)`` plus a sweep, exactly as `bpm_jax._contact` does for circles.
The Hessian of ``h_i`` is ``(ρ_i/|F_i|) P_i``, with ``P_i = I − n nᵀ``, ``n = F_i/|F_i|`` and
``ρ_i = a²b² / (nᵀ M_i n)^{3/2}`` the wall's radius of curvature at the contact point, so
the active-set Jacobian is the circular one with ``R_i`` replaced by ``ρ_i``.

**Derivatives.** `solve_contact_ellipse` is a `jax.custom_jvp`: the tangent is the implicit
function theorem on ``G`` on the active set (a dense solve of size 2m), with
``∂_{a,b,ψ} ∇h_i(F_i)`` for the geometry tangents; no iteration is differentiated. At a
switch (zero force on the wall) the free branch is returned.

**Degenerate ellipses.** The smaller semi-axis is clamped to ``≥ κ a`` inside the solver
(``κ = 1e-6`` in float64, ``1e-3`` in float32): a segment (``b = 0``) is treated as an
ellipse of aspect ratio κ, which moves the solution by at most ~κ·a and keeps the normal
(and every derivative) defined. The wall's side is then nearly flat (curvature radius
``a/κ``), so the attainable KKT residual there is ~``eps·a/κ`` (2e-10·a in float64). The
derivative with respect to ``b`` is zero below the clamp. ``a = b = 0`` is handled
exactly (``δ_i = 0``).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.ad_checkpoint import checkpoint_name

from ._contact import CONTACT_NAME, _complex_parts, _matvec, _safe_norm, _solve_small, _tolerance, isotropic_compliance

__all__ = [
    "project_ellipse",
    "solve_contact_ellipse",
    "ellipse_contact_residual",
    "ellipse_single_contact",
    "ellipse_support",
    "check_ellipse_axes",
]

#: Smallest aspect ratio b/a used by the solver (b is clamped up to it), float64 / float32.
_MIN_RATIO = 1e-6
_MIN_RATIO_32 = 1e-3
#: Safeguarded Newton steps for the single-block multiplier.
_ROOT_ITERS = 16


def _clamped_axes(a, b):
    """Semi-axes with the smaller one clamped to ≥ `_MIN_RATIO` × the larger (gradient of
    the clamped one w.r.t. itself is 1 above the clamp, 0 below)."""
    big = jnp.where(a >= b, a, b)
    lo = (_MIN_RATIO if jnp.finfo(big.dtype).bits > 32 else _MIN_RATIO_32) * big
    return jnp.where(a >= lo, a, lo), jnp.where(b >= lo, b, lo)


def _to_local(v, c, s):
    # components along the a-axis (angle ψ from plane 2) and the b-axis
    return jnp.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], axis=-1)


def _from_local(u, c, s):
    return jnp.stack([c * u[..., 0] - s * u[..., 1], s * u[..., 0] + c * u[..., 1]], axis=-1)


def _single_local(u, alpha, gamma, a, b):
    """Single-block solution in the ellipse frame: ``δ = u + α(I + γJ) F``, ``δ ∈ E``,
    ``F ∈ −N_E(δ)``; ``a, b`` already clamped (both > 0 unless both are 0)."""
    big = jnp.where(a >= b, a, b)
    point = big <= 0
    sc = jnp.where(point, 1.0, big)
    A = jnp.where(point, 1.0, a / sc)
    B = jnp.where(point, 1.0, b / sc)
    U1 = u[..., 0] / sc
    U2 = u[..., 1] / sc
    A2, B2 = A * A, B * B
    outside = B2 * U1 * U1 + A2 * U2 * U2 > A2 * B2
    nU = jnp.sqrt(U1 * U1 + U2 * U2)
    hi0 = jnp.where(outside, jnp.maximum(A, B) * nU - jnp.minimum(A2, B2), 1.0)
    hi0 = jnp.maximum(hi0, 0.0)
    g2 = gamma * gamma
    dn1 = U1 + gamma * U2
    dn2 = U2 - gamma * U1

    def parts(t):
        n1 = (B2 + t) * U1 + t * gamma * U2
        n2 = (A2 + t) * U2 - t * gamma * U1
        det = (A2 + t) * (B2 + t) + g2 * t * t
        return n1, n2, det

    def psi(t):
        n1, n2, det = parts(t)
        S = A2 * n1 * n1 + B2 * n2 * n2
        S = jnp.where(S > 0, S, 1.0)
        rS = jnp.sqrt(S)
        val = det / rS - 1.0
        ddet = A2 + B2 + 2.0 * t * (1.0 + g2)
        dS = 2.0 * (A2 * n1 * dn1 + B2 * n2 * dn2)
        der = ddet / rS - 0.5 * det * dS / (S * rS)
        return val, der

    # start at the γ = 0 lower bound (the root is ≥ it for γ = 0), clipped into the bracket
    t0 = jnp.clip(jnp.maximum(A * jnp.abs(U1) - A2, B * jnp.abs(U2) - B2), 0.0, hi0)

    def body(_, carry):
        t, lo, hi = carry
        val, der = psi(t)
        lo = jnp.where(val < 0, jnp.maximum(lo, t), lo)
        hi = jnp.where(val >= 0, jnp.minimum(hi, t), hi)
        step = t - val / jnp.where(der > 0, der, 1.0)
        ok = (der > 0) & (step >= lo) & (step <= hi) & jnp.isfinite(step)
        t = jnp.where(ok, step, 0.5 * (lo + hi))
        return t, lo, hi

    t, _, _ = jax.lax.fori_loop(0, _ROOT_ITERS, body, (t0, jnp.zeros_like(t0), hi0))
    n1, n2, det = parts(t)
    k = -(sc * t / alpha) / det
    F_wall = jnp.stack([k * n1, k * n2], axis=-1)
    # a point (a = b = 0): δ = 0, F = −c⁻¹ u
    kp = -1.0 / (alpha * (1.0 + g2))
    F_point = jnp.stack([kp * (u[..., 0] + gamma * u[..., 1]), kp * (u[..., 1] - gamma * u[..., 0])], axis=-1)
    F = jnp.where(outside[..., None], F_wall, 0.0)
    return jnp.where(point[..., None], F_point, F)


def ellipse_single_contact(q, block, axes, angle):
    """Exact single-stabilizer solution in an ellipse (module docstring, "Single block").

    **Arguments:** `q` ``(..., 2)`` free offset; `block` ``(..., 2, 2)`` compliance of the
    form ``αI + βJ`` with ``α > 0``; `axes` ``(..., 2)`` semi-axes ``(a, b)``; `angle` ``(...)``
    orientation of the ``a``-axis from the high side (rad).

    **Returns:** the wall force ``F`` ``(..., 2)`` (zero when ``q ∈ E``). Not meant to be
    differentiated directly (use `solve_contact_ellipse`).
    """
    alpha, beta = _complex_parts(block)
    a, b = _clamped_axes(axes[..., 0], axes[..., 1])
    c, s = jnp.cos(angle), jnp.sin(angle)
    u = _to_local(q, c, s)
    F = _single_local(u, alpha, beta / alpha, a, b)
    return _from_local(F, c, s)


def _support(F, axes, angle):
    """``∇h(F) = M F / sqrt(Fᵀ M F)`` (the contact point with outward normal ``F/|F|``) and
    the wall's radius of curvature ``ρ`` there; ``(m, 2)`` and ``(m,)``. Zero for ``F = 0``.
    Differentiable in `axes` and `angle` (also at ``a = b = 0``: ``d∇h = (da n₁, db n₂)`` in
    the ellipse frame)."""
    a, b = _clamped_axes(axes[..., 0], axes[..., 1])
    c, s = jnp.cos(angle), jnp.sin(angle)
    f = _to_local(F, c, s)
    big = jnp.where(a >= b, a, b)
    pos = big > 0
    sc = jnp.where(pos, big, 1.0)
    A = jnp.where(pos, a / sc, 1.0)
    B = jnp.where(pos, b / sc, 1.0)
    g = jnp.stack([A * f[..., 0], B * f[..., 1]], axis=-1)
    gn = _safe_norm(g)
    has = gn > 0
    ghat = jnp.where(has[..., None], g / jnp.where(has, gn, 1.0)[..., None], 0.0)
    v = _from_local(jnp.stack([a * ghat[..., 0], b * ghat[..., 1]], axis=-1), c, s)
    nf = _safe_norm(f)
    gn_unit = jnp.where(has, gn / jnp.where(nf > 0, nf, 1.0), 1.0)  # |diag(A, B) n|
    rho = jnp.where(pos, big * (A * B) ** 2 / gn_unit**3, 0.0)
    return v, rho


def ellipse_support(F, axes, angle):
    """The contact point ``∇h_E(F) = M F/sqrt(Fᵀ M F)`` of an ellipse whose outward normal
    is ``F/|F|`` (zero for ``F = 0``), and the support function ``h_E(F) = Fᵀ∇h_E(F)``.

    Shapes: `F` ``(..., 2)``, `axes` ``(..., 2)``, `angle` ``(...)``; returns ``(..., 2)``,
    ``(...)``. For ``a = b = R``: ``R F/|F|`` and ``R|F|``.
    """
    F = jnp.asarray(F)
    v, _ = _support(F, jnp.asarray(axes, F.dtype), jnp.asarray(angle, F.dtype))
    return v, jnp.sum(v * F, axis=-1)


def ellipse_contact_residual(q, compliance, axes, angle, F):
    """KKT residual per stabilizer (scaled length units), ``(m,)``.

    ``max(penetration, |δ_i + ∇h_i(F_i)|)`` (the second term only where ``F_i ≠ 0``),
    with the penetration measured along the ray from the centre,
    ``|δ| − ρ_ray(δ)``; zero iff ``F`` solves the contact problem. For ``a = b = R``
    it equals `bpm_jax._contact.contact_residual`. Shapes as in `solve_contact_ellipse`
    (`compliance` scalar ``(m, m)`` or blocks). Not differentiated.
    """
    q = jnp.asarray(q)
    m = q.shape[0]
    Cb = jnp.asarray(compliance, q.dtype)
    if Cb.ndim == 2:
        Cb = isotropic_compliance(Cb)
    axes = jnp.broadcast_to(jnp.asarray(axes, q.dtype), (m, 2))
    angle = jnp.broadcast_to(jnp.asarray(angle, q.dtype), (m,))
    return _residual_jit(q, Cb, axes, angle, jnp.asarray(F, q.dtype))


def _residual(q, Cb, axes, angle, F):
    q, Cb, axes, angle, F = (jax.lax.stop_gradient(x) for x in (q, Cb, axes, angle, F))
    delta = q + _matvec(Cb, F)
    a, b = _clamped_axes(axes[..., 0], axes[..., 1])
    c, s = jnp.cos(angle), jnp.sin(angle)
    d = _to_local(delta, c, s)
    nd = _safe_norm(d)
    # distance from the centre to the wall along δ: ab / sqrt(b² d̂₁² + a² d̂₂²)
    den = jnp.sqrt((b * d[..., 0]) ** 2 + (a * d[..., 1]) ** 2)
    ray = jnp.where(den > 0, a * b * nd / jnp.where(den > 0, den, 1.0), 0.0)
    pen = jnp.maximum(nd - ray, 0.0)
    v, _ = _support(F, axes, angle)
    nF = _safe_norm(F)
    wall = jnp.where(nF > 0, _safe_norm(delta + v), 0.0)
    return jnp.maximum(pen, wall)


def _gs_sweep(q, Cb, axes, angle, F):
    for i in range(q.shape[0]):
        q_eff = q[i] + jnp.einsum("jab,jb->a", Cb[i], F) - Cb[i, i] @ F[i]
        F = F.at[i].set(ellipse_single_contact(q_eff, Cb[i, i], axes[i], angle[i]))
    return F


def _active_system(F, Cb, axes, angle):
    """Scaled KKT Jacobian on the active set (rows ``N_i (C Ḟ)_i + (1 − a_i) P_i Ḟ_i``,
    ``a_i = |F_i|/(|F_i| + ρ_i)``, ``N_i = n nᵀ + a_i P_i``; identity rows for free
    stabilizers): `bpm_jax._contact._active_system` with ``R_i → ρ_i``."""
    m = F.shape[0]
    nF = _safe_norm(F)
    has = nF > 0
    n = jnp.where(has[:, None], F / jnp.where(has, nF, 1.0)[:, None], 0.0)
    v, rho = _support(F, axes, angle)
    point = jnp.maximum(axes[:, 0], axes[:, 1]) <= 0
    active = has | point
    w = jnp.where(rho > 0, nF / jnp.where(rho > 0, nF + rho, 1.0), 1.0)
    eye = jnp.eye(2, dtype=F.dtype)
    nn = n[:, :, None] * n[:, None, :]
    P = eye - nn
    N = nn + w[:, None, None] * P
    rows = jnp.einsum("iab,ijbc->ijac", N, Cb)
    idx = jnp.arange(m)
    rows = rows.at[idx, idx].add((1.0 - w)[:, None, None] * P)
    ident = jnp.zeros_like(rows).at[idx, idx].set(eye)
    rows = jnp.where(active[:, None, None, None], rows, ident)
    J = rows.transpose(0, 2, 1, 3).reshape(2 * m, 2 * m)
    return J, N, v, active


def _newton_direction(q, Cb, axes, angle, F):
    m = F.shape[0]
    J, N, v, active = _active_system(F, Cb, axes, angle)
    r = q + _matvec(Cb, F) + v
    rhs = jnp.where(active[:, None], -jnp.einsum("iab,ib->ia", N, r), 0.0)
    dF = _solve_small(J, rhs.reshape(2 * m)).reshape(m, 2)
    return jnp.where(active[:, None], dF, 0.0), active


def _newton(q, Cb, axes, angle, F):
    """One safeguarded active-set Newton step (as `bpm_jax._contact._newton`): a wall
    force the full step would reverse is released, and a candidate is kept only if it
    lowers the KKT residual."""
    res = lambda f: jnp.max(_residual(q, Cb, axes, angle, f))
    point = jnp.maximum(axes[:, 0], axes[:, 1]) <= 0
    dF, active = _newton_direction(q, Cb, axes, angle, F)
    full = F + dF
    reverse = active & ~point & (jnp.sum(full * F, axis=-1) < 0)
    F_rel = jnp.where(reverse[:, None], 0.0, F)
    dF2, _ = _newton_direction(q, Cb, axes, angle, F_rel)
    best, best_res = F, res(F)
    candidates = [(F + t * dF, active) for t in (0.5, 1.0)] + [(F_rel + dF2, active & ~reverse)]
    for cand, act in candidates:
        ok = jnp.all(jnp.where(act & ~point, jnp.sum(cand * F, axis=-1) >= 0, True))
        ok &= jnp.all(jnp.isfinite(cand))
        r = res(cand)
        take = ok & (r < best_res)
        best = jnp.where(take, cand, best)
        best_res = jnp.where(take, r, best_res)
    return best


def _iterate(q, Cb, axes, angle, F, sweeps, polish):
    m = q.shape[0]
    if m == 0:
        return F
    if m == 1:
        return _gs_sweep(q, Cb, axes, angle, jnp.zeros_like(F))
    F = jax.lax.fori_loop(0, sweeps, lambda _, F: _gs_sweep(q, Cb, axes, angle, F), F)
    if polish == 0:
        return F
    # as in `bpm_jax._contact`: Newton rounds only while the sweeps have not converged
    tol = _tolerance(q)

    def cond(carry):
        k, _, res = carry
        return (k < polish) & (res > tol)

    def body(carry):
        k, F, _ = carry
        F = _gs_sweep(q, Cb, axes, angle, _newton(q, Cb, axes, angle, F))
        return k + 1, F, jnp.max(_residual(q, Cb, axes, angle, F))

    res = jnp.max(_residual(q, Cb, axes, angle, F))
    return jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), F, res))[1]


@functools.partial(jax.custom_jvp, nondiff_argnums=(5, 6))
def _solve(q, Cb, axes, angle, F_init, sweeps, polish):
    return _iterate(q, Cb, axes, angle, F_init, sweeps, polish)


@_solve.defjvp
def _solve_jvp(sweeps, polish, primals, tangents):
    q, Cb, axes, angle, F_init = primals
    dq, dCb, daxes, dangle, _ = tangents
    F = checkpoint_name(_solve(q, Cb, axes, angle, F_init, sweeps, polish), CONTACT_NAME)
    m = F.shape[0]
    if m == 0:
        return F, jnp.zeros_like(F)
    J, N, _, active = _active_system(F, Cb, axes, angle)
    # geometry tangent of the contact point at fixed force
    _, dv = jax.jvp(lambda ax, an: _support(F, ax, an)[0], (axes, angle), (daxes, dangle))
    rhs = dq + _matvec(dCb, F) + dv
    rhs = jnp.where(active[:, None], -jnp.einsum("iab,ib->ia", N, rhs), 0.0)
    dF = _solve_small(J, rhs.reshape(2 * m)).reshape(m, 2)
    return F, dF


_solve_jit = jax.jit(_solve, static_argnums=(5, 6))
_residual_jit = jax.jit(_residual)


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


def solve_contact_ellipse(q, compliance, axes, angle=0.0, init=None, *, sweeps: int = 2, polish: int = 10):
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

    **Returns:** ``F`` ``(m, 2)``; check `ellipse_contact_residual` for convergence. With
    ``a = b = R`` it reproduces `bpm_jax.solve_contact` (values and tangents). Jittable,
    vmappable, differentiable in `q`, `compliance`, `axes` and `angle`.
    """
    q = jnp.asarray(q)
    if not jnp.issubdtype(q.dtype, jnp.floating):
        q = q.astype(jnp.result_type(float))
    m = q.shape[0]
    check_ellipse_axes(axes, angle)
    Cb = jnp.asarray(compliance, dtype=q.dtype)
    if Cb.ndim == 2:
        Cb = isotropic_compliance(Cb)
    ax = jnp.broadcast_to(jnp.asarray(axes, dtype=q.dtype), (m, 2))
    an = jnp.broadcast_to(jnp.asarray(angle, dtype=q.dtype), (m,))
    F0 = jnp.zeros_like(q) if init is None else jnp.asarray(init, dtype=q.dtype)
    return _solve_jit(q, Cb, ax, an, F0, int(sweeps), int(polish))


def project_ellipse(p, a, b, angle=0.0):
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
    one = lambda x, axv, anv: x + _solve_jit(x[None], eye, axv[None], anv[None], jnp.zeros((1, 2), p.dtype), 0, 0)[0]
    return jax.vmap(one)(pf, ax, an).reshape(shape + (2,))
