"""Walls: what each kind of hole wall supplies to the one contact solver.

A wall is a frozen pytree dataclass whose leaves are the geometry of its ``m``
rows (one per contact row: a non-ideal stabilizer, or the bit gauge). The solver
(`bpm_jax.contact._solver`) needs from it:

- `single(i, u, block)`: the exact solution of row ``i`` alone, ``δ = u + c F``
  (``c`` = `block`, of the form ``αI + βJ`` with ``α > 0``), with every other row
  held: the block step of the Gauss–Seidel sweep.
- `point(F)`: ``(m, 2)``, the offset ``−δ_i`` the law puts row ``i`` at for force
  ``F_i``. Hard walls: the contact point ``∇h_i(F_i)`` with outward normal
  ``F_i/|F_i|`` (zero for ``F_i = 0``); smoothed walls: the soft law's offset.
- hard walls also: `curvature(F)`, the wall's radius of curvature ``ρ_i`` at that
  point (the tangential stiffness of sliding along it), `pinned()` (rows with no
  clearance at all, where ``δ_i = 0``) and `penetration(δ)` (how far outside).
- `append(radius)`: the same wall with one more circular row (the bit gauge).

**Hard walls** (`Circle`, `Ellipse`) impose the Signorini law ``δ_i ∈ E_i``,
``F_i ∈ −N_{E_i}(δ_i)``: with the support function ``h_i(F) = max_{x ∈ E_i} xᵀF``
it reads ``δ_i = −∇h_i(F_i)`` where ``F_i ≠ 0``, the optimality condition of the
convex ``min ½ Fᵀ C F + qᵀ F + Σ h_i(F_i)``.

**Smoothed walls** (`Smoothed(wall, μ)`) replace ``h_i`` by the smooth convex
``h − ρ_μ log(1 + h/ρ_μ)``, ``ρ_μ = μ a_i`` (``a_i`` the major semi-axis, the radius
of a circle), whose gradient gives the law

``δ_i = −M_i F_i / (h_i(F_i) + μ a_i)``,   ``M_i = Rot(ψ_i) diag(a_i², b_i²) Rot(ψ_i)ᵀ``.

For a circle of radius ``R`` this is ``δ_i = −R F_i/(|F_i| + μ)``: pressed with
``|F| = μ`` a stabilizer sits half-way to the wall, nearly on it for ``|F| ≫ μ``.
For an ellipse it is ``−∇h_i · h_i/(h_i + μ a_i)``: along the major axis the same
fraction of the way to the wall as the circle of radius ``a``; along the minor
axis the fraction ``|F|/(|F| + μ a/b)`` (softer, the flat sides of a slot-like
hole stay soft). The law is smooth in ``F`` everywhere (``∇`` at ``F = 0`` is
``M/(μ a)``), strictly monotone, and tends to the hard wall as ``μ → 0``.
A pinned row (``a = b = 0``) stays pinned.

**Convexity and uniqueness.** Each ``h_i`` is convex (a support function), so for
the symmetric positive-definite BHA compliance the solution is the unique minimiser
(the projection of ``q`` onto ``E_1 × … × E_m`` in the ``C⁻¹`` metric); for the stage
compliance (blocks ``αI + βJ``, slightly non-symmetric) the problem is a strongly
monotone variational inequality with a unique solution. The same holds for the
smoothed ``h``.

**Single rows.** Circle: the closed form of `single_contact` (smoothed: the
hyperbolic root of `smooth_single_contact`, with two Newton steps for ``β ≠ 0``).
Ellipse: ``F = −(t/α) D δ``, ``δ = M (M + t c̃)⁻¹ q`` with ``t`` the root of the boundary
condition ``δᵀDδ = 1`` (`_single_local`), and for the smoothed law the root of a
scalar equation in ``t = h(F)`` (`_soft_single_local`); both by Newton's method
safeguarded by bisection, `ROOT_ITERS` steps (≤ 12 suffice for 1e-13 relative
accuracy on aspect ratios down to 1e-6). For ``γ = 0`` the hard ellipse row is the
Euclidean projection onto the ellipse (`project_ellipse`).

**Curvature.** The Hessian of ``h_i`` is ``(ρ_i/|F_i|) P_i`` with ``P_i = I − n nᵀ``,
``n = F_i/|F_i|`` and ``ρ_i = a²b²/(nᵀ M_i n)^{3/2}`` the wall's radius of curvature at
the contact point (``R`` for a circle): the tangential stiffness the solver's KKT
system uses.

**Degenerate ellipses.** The smaller semi-axis is clamped to ``≥ κ a`` (``κ = 1e-6``
in float64, ``1e-3`` in float32): a segment (``b = 0``) is treated as an ellipse of
aspect ratio κ, which moves the solution by at most ~κ·a and keeps the normal (and
every derivative) defined. The wall's side is then nearly flat (curvature radius
``a/κ``), so the attainable KKT residual there is ~``eps·a/κ`` (2e-10·a in float64).
The derivative with respect to ``b`` is zero below the clamp. ``a = b = 0`` is
handled exactly (``δ_i = 0``).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, ClassVar

import jax
import jax.numpy as jnp

from ._linalg import complex_parts, safe_norm, unit

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from .._typing import ArrayLike


__all__ = ["Wall", "Circle", "Ellipse", "Smoothed", "single_contact", "smooth_single_contact",
           "ellipse_single_contact", "ellipse_support"]

#: Smallest aspect ratio b/a used by the solver (b is clamped up to it), float64 / float32.
MIN_RATIO = 1e-6
MIN_RATIO_32 = 1e-3
#: Safeguarded Newton steps of the ellipse's single-row multiplier (and its smoothed law).
ROOT_ITERS = 16


def _pytree(cls):
    fields = [f.name for f in dataclasses.fields(cls)]
    return jax.tree_util.register_dataclass(cls, data_fields=fields, meta_fields=[])


class Wall:
    """Base of the wall strategies (see the module docstring for the interface)."""

    hard: ClassVar[bool] = True

    def single(self, i: int, u, block):  # pragma: no cover - interface
        raise NotImplementedError

    def point(self, F):  # pragma: no cover - interface
        raise NotImplementedError

    def append(self, radius) -> Wall:  # pragma: no cover - interface
        raise NotImplementedError

    def pinned(self):  # pragma: no cover - interface
        """``(m,)`` rows with no clearance (held at the centre)."""
        raise NotImplementedError

    def major(self):  # pragma: no cover - interface
        """``(m,)`` the largest distance from the centre to the wall (a circle's radius)."""
        raise NotImplementedError

    def smoothed(self, mu) -> Wall:
        """This wall with the smoothed law of force scale `mu` (``None``: unchanged)."""
        return self if mu is None else Smoothed(self, mu)


# -- circles ---------------------------------------------------------------------------------
def single_contact(q: ArrayLike, block: ArrayLike, R: ArrayLike) -> jax.Array:
    """Closed-form solution for one stabilizer: ``δ = q + c F`` with ``c = a + bJ``, ``a > 0``.

    Free (``F = 0``) when ``|q| ≤ R``; otherwise ``δ = R e`` on the wall and
    ``F = −Λ e`` with ``|R + cΛ| = |q|``, i.e.
    ``Λ = d / (aR + sqrt(a²R² + |c|² d))``, ``d = |q|² − R²``, ``e = q/(R + cΛ)``.
    """
    a, b = complex_parts(block)
    q2 = q[..., 0]
    q3 = q[..., 1]
    d = q2 * q2 + q3 * q3 - R * R
    on = d > 0
    d_safe = jnp.where(on, d, 1.0)
    c2 = a * a + b * b
    root = jnp.sqrt(a * a * R * R + c2 * d_safe)
    lam = d_safe / (a * R + root)
    wr = R + a * lam
    wi = b * lam
    w2 = wr * wr + wi * wi
    e2 = (q2 * wr + q3 * wi) / w2
    e3 = (q3 * wr - q2 * wi) / w2
    F = -lam[..., None] * jnp.stack([e2, e3], axis=-1)
    return jnp.where(on[..., None], F, 0.0)


def smooth_single_contact(q: ArrayLike, block: ArrayLike, R: ArrayLike, mu: ArrayLike, newton: int = 2) -> jax.Array:
    """Smoothed single-stabilizer solution of ``q + c F + R F/(|F| + μ) = 0``.

    For ``c = a + bJ`` (``a > 0``): ``F = −q/(c + s)`` with ``s = R/(|F| + μ)`` and
    ``t = |F|`` the root of ``t |c + R/(t + μ)| = |q|`` (monotone). For ``b = 0`` the
    root is the closed form ``t = 2μ|q|/(B + sqrt(B² + 4aμ|q|))``, ``B = aμ + R − |q|``;
    `newton` Newton steps from it take ``b ≠ 0`` (the stage compliances, |b| ≪ a) into
    account. Smooth in all arguments for ``μ > 0``.
    """
    a, b = complex_parts(block)
    r = safe_norm(q)
    B = a * mu + R - r
    D = jnp.sqrt(B * B + 4.0 * a * r * mu)
    # two forms of the same root, each free of cancellation on its side (B + D > 0 always)
    t = jnp.where(B > 0, 2.0 * mu * r / jnp.where(B > 0, B + D, 1.0), (D - B) / (2.0 * a))
    for _ in range(newton):
        s = R / (t + mu)
        ws = a + s
        w = jnp.sqrt(ws * ws + b * b)
        dphi = w - t * ws * R / ((t + mu) ** 2 * w)  # > 0: the root is unique
        t = t - (t * w - r) / dphi
    s = R / (t + mu)
    wr = a + s
    wi = b
    w2 = wr * wr + wi * wi
    q2 = q[..., 0]
    q3 = q[..., 1]
    return -jnp.stack([(q2 * wr + q3 * wi) / w2, (q3 * wr - q2 * wi) / w2], axis=-1)


@_pytree
@dataclasses.dataclass(frozen=True)
class Circle(Wall):
    """Circular clearances: row ``i`` moves in the disc ``|δ_i| ≤ radius_i`` (``(m,)``;
    0 pins it, as an ideal stabilizer)."""

    radius: Any

    def single(self, i, u, block):
        return single_contact(u, block, self.radius[i])

    def point(self, F):
        n, _ = unit(F)
        return self.radius[:, None] * n

    def curvature(self, F):
        return self.radius

    def pinned(self):
        return self.radius == 0

    def penetration(self, delta):
        return jnp.maximum(safe_norm(delta) - self.radius, 0.0)

    def append(self, radius):
        return Circle(jnp.concatenate([self.radius, jnp.reshape(radius, (1,)).astype(self.radius.dtype)]))

    def major(self):
        return self.radius

    def soft_single(self, i, u, block, mu):
        return smooth_single_contact(u, block, self.radius[i], mu)

    def soft_point(self, F, mu):
        return (self.radius / (safe_norm(F) + mu))[:, None] * F


# -- ellipses --------------------------------------------------------------------------------
def clamped_axes(a, b):
    """Semi-axes with the smaller one clamped to ≥ `MIN_RATIO` × the larger (gradient of
    the clamped one w.r.t. itself is 1 above the clamp, 0 below)."""
    big = jnp.where(a >= b, a, b)
    lo = (MIN_RATIO if jnp.finfo(big.dtype).bits > 32 else MIN_RATIO_32) * big
    return jnp.where(a >= lo, a, lo), jnp.where(b >= lo, b, lo)


def to_local(v, c, s):
    # components along the a-axis (angle ψ from plane 2) and the b-axis
    return jnp.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], axis=-1)


def from_local(u, c, s):
    return jnp.stack([c * u[..., 0] - s * u[..., 1], s * u[..., 0] + c * u[..., 1]], axis=-1)


def _single_local(u, alpha, gamma, a, b):
    """Single-block solution in the ellipse frame: ``δ = u + α(I + γJ) F``, ``δ ∈ E``,
    ``F ∈ −N_E(δ)``; ``a, b`` already clamped (both > 0 unless both are 0).

    ``F = −(t/α) D δ`` with ``t > 0``, so ``δ = M (M + t c̃)⁻¹ u`` and ``t`` is the root of
    ``ψ(t) = det(M + t c̃)/sqrt(a² n₁² + b² n₂²) − 1``, ``n = adj(M + t c̃) u``: strictly
    increasing, ``ψ(0) < 0`` outside, ``ψ(a|u| − b²) ≥ 0``. Newton safeguarded by bisection.
    """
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
    t = _bracketed_root(psi, t0, jnp.zeros_like(t0), hi0)
    n1, n2, det = parts(t)
    k = -(sc * t / alpha) / det
    F_wall = jnp.stack([k * n1, k * n2], axis=-1)
    # a point (a = b = 0): δ = 0, F = −c⁻¹ u
    kp = -1.0 / (alpha * (1.0 + g2))
    F_point = jnp.stack([kp * (u[..., 0] + gamma * u[..., 1]), kp * (u[..., 1] - gamma * u[..., 0])], axis=-1)
    F = jnp.where(outside[..., None], F_wall, 0.0)
    return jnp.where(point[..., None], F_point, F)


def _bracketed_root(fun, t0, lo, hi):
    """Root of the increasing ``fun`` (returning value and derivative) in ``[lo, hi]``:
    `ROOT_ITERS` Newton steps, each replaced by bisection when it leaves the bracket."""

    def body(_, carry):
        t, lo, hi = carry
        val, der = fun(t)
        lo = jnp.where(val < 0, jnp.maximum(lo, t), lo)
        hi = jnp.where(val >= 0, jnp.minimum(hi, t), hi)
        step = t - val / jnp.where(der > 0, der, 1.0)
        ok = (der > 0) & (step >= lo) & (step <= hi) & jnp.isfinite(step)
        t = jnp.where(ok, step, 0.5 * (lo + hi))
        return t, lo, hi

    return jax.lax.fori_loop(0, ROOT_ITERS, body, (t0, lo, hi))[0]


def ellipse_single_contact(q, block, axes, angle):
    """Exact single-stabilizer solution in an ellipse.

    **Arguments:** `q` ``(..., 2)`` free offset; `block` ``(..., 2, 2)`` compliance of the
    form ``αI + βJ`` with ``α > 0``; `axes` ``(..., 2)`` semi-axes ``(a, b)``; `angle` ``(...)``
    orientation of the ``a``-axis from the high side (rad).

    **Returns:** the wall force ``F`` ``(..., 2)`` (zero when ``q ∈ E``). Not meant to be
    differentiated directly (use `solve_contact_ellipse`).
    """
    alpha, beta = complex_parts(block)
    a, b = clamped_axes(axes[..., 0], axes[..., 1])
    c, s = jnp.cos(angle), jnp.sin(angle)
    u = to_local(q, c, s)
    F = _single_local(u, alpha, beta / alpha, a, b)
    return from_local(F, c, s)


def support(F, axes, angle):
    """``∇h(F) = M F / sqrt(Fᵀ M F)`` (the contact point with outward normal ``F/|F|``) and
    the wall's radius of curvature ``ρ = a²b²/(nᵀMn)^{3/2}`` there; ``(m, 2)`` and ``(m,)``.
    Zero for ``F = 0``. Differentiable in `axes` and `angle` (also at ``a = b = 0``:
    ``d∇h = (da n₁, db n₂)`` in the ellipse frame)."""
    a, b = clamped_axes(axes[..., 0], axes[..., 1])
    c, s = jnp.cos(angle), jnp.sin(angle)
    f = to_local(F, c, s)
    big = jnp.where(a >= b, a, b)
    pos = big > 0
    sc = jnp.where(pos, big, 1.0)
    A = jnp.where(pos, a / sc, 1.0)
    B = jnp.where(pos, b / sc, 1.0)
    g = jnp.stack([A * f[..., 0], B * f[..., 1]], axis=-1)
    ghat, gn = unit(g)
    has = gn > 0
    v = from_local(jnp.stack([a * ghat[..., 0], b * ghat[..., 1]], axis=-1), c, s)
    nf = safe_norm(f)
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
    v, _ = support(F, jnp.asarray(axes, F.dtype), jnp.asarray(angle, F.dtype))
    return v, jnp.sum(v * F, axis=-1)


def _soft_local(f, a, b, rho):
    """``M f/(h + ρ)`` in the ellipse frame (``M = diag(a², b²)``, ``h = |diag(a, b) f|``)."""
    h = safe_norm(jnp.stack([a * f[..., 0], b * f[..., 1]], axis=-1))
    den = h + rho
    den = jnp.where(den > 0, den, 1.0)
    return jnp.stack([a * a * f[..., 0], b * b * f[..., 1]], axis=-1) / den[..., None]


def _soft_single_local(u, alpha, gamma, a, b, rho):
    """Row ``i`` of the smoothed ellipse law alone, in the ellipse frame:
    ``u + α(I + γJ) F + M F/(h(F) + ρ) = 0``.

    With ``t = h(F)`` fixed the equation is linear, ``F(t) = −K(t)⁻¹ u``,
    ``K = α(I + γJ) + M/(t + ρ)``, and ``t`` solves ``h(F(t)) = t``, i.e. the root of

    ``Φ(t) = t det K / h(adj(K) u) − 1``,

    ``−1`` at ``t = 0`` and increasing (``t K(t)`` increases; for ``γ = 0`` in the ellipse
    frame each component of ``(tK)⁻¹u`` shrinks). The root is unique (the row problem
    is strongly monotone) and ``≤ a|u|/α`` (from ``α|F|² ≤ −Fᵀu``), where ``Φ ≥ 0``.
    Newton from that bound, safeguarded by bisection (for a circle with ``γ = 0``, ``Φ``
    is concave and Newton converges from below after the first step).
    """
    A2, B2 = a * a, b * b

    def parts(t):
        k = 1.0 / (t + rho)
        k11 = alpha + A2 * k
        k22 = alpha + B2 * k
        k12 = -alpha * gamma  # K = [[k11, k12], [−k12, k22]]
        det = k11 * k22 + k12 * k12
        n1 = k22 * u[..., 0] - k12 * u[..., 1]  # adj(K) u
        n2 = k11 * u[..., 1] + k12 * u[..., 0]
        return n1, n2, det

    def value(t):
        n1, n2, det = parts(t)
        S = A2 * n1 * n1 + B2 * n2 * n2
        rS = jnp.sqrt(jnp.where(S > 0, S, 1.0))
        return t * det / rS - 1.0

    def phi(t):
        return jax.jvp(value, (t,), (jnp.ones_like(t),))

    hi = a * safe_norm(u) / alpha
    t = _bracketed_root(phi, hi, jnp.zeros_like(hi), hi)
    n1, n2, det = parts(t)
    return -jnp.stack([n1, n2], axis=-1) / det[..., None]


@_pytree
@dataclasses.dataclass(frozen=True)
class Ellipse(Wall):
    """Elliptical clearances: row ``i`` moves in ``{x : xᵀ M_i⁻¹ x ≤ 1}``, ``M_i =
    Rot(angle_i) diag(a_i², b_i²) Rot(angle_i)ᵀ``, `axes` ``(m, 2)`` = ``(a, b)`` with
    ``a ≥ b ≥ 0`` (``b`` clamped to ``≥ 1e-6 a`` inside; ``a = b = 0`` pins the row) and
    `angle` ``(m,)`` the ``a``-axis direction from the high side (rad)."""

    axes: Any
    angle: Any

    def single(self, i, u, block):
        return ellipse_single_contact(u, block, self.axes[i], self.angle[i])

    def point(self, F):
        return support(F, self.axes, self.angle)[0]

    def curvature(self, F):
        return support(F, self.axes, self.angle)[1]

    def pinned(self):
        return jnp.maximum(self.axes[:, 0], self.axes[:, 1]) <= 0

    def penetration(self, delta):
        a, b = clamped_axes(self.axes[..., 0], self.axes[..., 1])
        d = to_local(delta, jnp.cos(self.angle), jnp.sin(self.angle))
        nd = safe_norm(d)
        # distance from the centre to the wall along δ: ab / sqrt(b² d̂₁² + a² d̂₂²)
        den = jnp.sqrt((b * d[..., 0]) ** 2 + (a * d[..., 1]) ** 2)
        ray = jnp.where(den > 0, a * b * nd / jnp.where(den > 0, den, 1.0), 0.0)
        return jnp.maximum(nd - ray, 0.0)

    def append(self, radius):
        r = jnp.reshape(radius, ()).astype(self.axes.dtype)
        return Ellipse(jnp.concatenate([self.axes, jnp.stack([r, r])[None, :]], axis=0),
                       jnp.concatenate([self.angle, jnp.zeros((1,), self.angle.dtype)]))

    def major(self):
        return jnp.maximum(self.axes[:, 0], self.axes[:, 1])

    def soft_single(self, i, u, block, mu):
        alpha, beta = complex_parts(block)
        a, b = clamped_axes(self.axes[i, 0], self.axes[i, 1])
        c, s = jnp.cos(self.angle[i]), jnp.sin(self.angle[i])
        big = jnp.maximum(a, b)
        pinned = big <= 0  # no clearance: δ = 0, as for the hard wall
        F = _soft_single_local(to_local(u, c, s), alpha, beta / alpha, a, b, jnp.where(pinned, 1.0, mu * big))
        return jnp.where(pinned, ellipse_single_contact(u, block, self.axes[i], self.angle[i]), from_local(F, c, s))

    def soft_point(self, F, mu):
        a, b = clamped_axes(self.axes[:, 0], self.axes[:, 1])
        c, s = jnp.cos(self.angle), jnp.sin(self.angle)
        v = _soft_local(to_local(F, c, s), a, b, mu * jnp.maximum(a, b))
        return from_local(v, c, s)


# -- smoothing -------------------------------------------------------------------------------
@_pytree
@dataclasses.dataclass(frozen=True)
class Smoothed(Wall):
    """`wall` with the smoothed law of force scale `mu` (scalar or ``(m,)``, units of F*;
    module docstring). Works for every wall that supplies `soft_single` and `soft_point`
    (`Circle`, `Ellipse`)."""

    wall: Any
    mu: Any

    hard: ClassVar[bool] = False

    def _mu(self):
        m = self.major().shape[0]
        return jnp.broadcast_to(jnp.asarray(self.mu, self.major().dtype), (m,))

    def major(self):
        return self.wall.major()

    def single(self, i, u, block):
        return self.wall.soft_single(i, u, block, self._mu()[i])

    def point(self, F):
        return self.wall.soft_point(F, self._mu())

    def pinned(self):
        return self.wall.pinned()

    def append(self, radius):
        mu = jnp.asarray(self.mu)
        if mu.ndim:
            mu = jnp.concatenate([mu, mu[-1:]])
        return Smoothed(self.wall.append(radius), mu)

    def smoothed(self, mu):
        return self if mu is None else Smoothed(self.wall, mu)
