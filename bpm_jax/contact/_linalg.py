"""Small dense helpers shared by the walls and the contact solver."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def isotropic_compliance(C):
    """Blocks ``C[i, j] · I₂`` of shape ``(m, m, 2, 2)`` from a scalar ``(m, m)`` compliance."""
    C = jnp.asarray(C)
    return C[:, :, None, None] * jnp.eye(2, dtype=C.dtype)


def sq(v):
    return jnp.sum(v * v, axis=-1)


def safe_norm(v):
    """``|v|`` over the last axis, 0 with a zero derivative at ``v = 0`` (double where)."""
    s = sq(v)
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1.0)), 0.0)


def unit(v):
    """``v/|v|`` over the last axis, 0 at ``v = 0``; also returns ``|v|``."""
    n = safe_norm(v)
    has = n > 0
    return jnp.where(has[..., None], v / jnp.where(has, n, 1.0)[..., None], 0.0), n


def complex_parts(block):
    """``(a, b)`` of a 2×2 block acting as ``a + bJ`` (J = rotation by +90°)."""
    a = 0.5 * (block[..., 0, 0] + block[..., 1, 1])
    b = 0.5 * (block[..., 1, 0] - block[..., 0, 1])
    return a, b


def matvec(Cb, F):
    """``(C F)_i = Σ_j C[i, j] F_j`` for blocks ``(m, m, 2, 2)`` and ``F`` ``(m, 2)``."""
    return jnp.einsum("ijab,jb->ia", Cb, F)


def inv2(B):
    """Inverses of 2×2 blocks ``(..., 2, 2)`` by the adjugate."""
    a, b, c, d = B[..., 0, 0], B[..., 0, 1], B[..., 1, 0], B[..., 1, 1]
    adj = jnp.stack([jnp.stack([d, -b], axis=-1), jnp.stack([-c, a], axis=-1)], axis=-2)
    return adj / (a * d - b * c)[..., None, None]


def solve_blocks(Jb, r):
    """``x`` ``(m, 2)`` with ``Σ_j Jb[i, j] x_j = r_i`` for blocks `Jb` ``(m, m, 2, 2)``:
    block Gaussian elimination without pivoting, unrolled over the static ``m``, each
    pivot block inverted in closed form.

    Valid, and backward stable, for the contact solver's systems. Each block row is
    an identity row (a free row), or a 2×2 row scaling ``N_i`` of a matrix ``S`` whose
    symmetric part is positive definite: ``N C + D = N (C + N⁻¹D)`` with ``N⁻¹D =
    ((1 − w)/w) P`` positive semi-definite (hard walls, ``0 < w ≤ 1`` on rows with a
    wall force, ``w = 1`` on pinned rows), or ``N = I`` and ``D = ∂v/∂F`` positive
    definite (smoothed walls), where ``C`` is the BHA compliance (symmetric positive
    definite) or the stage compliance (its symmetric part positive definite). Every
    pivot is then ``N_k`` times a Schur complement of ``S``, which keeps a positive-
    definite symmetric part, so no pivot block is singular. Plain jnp ops: fuses
    under jit, batches under vmap, and is linear in `r` (the JVP's tangent), so it
    transposes for reverse mode.
    """
    m = Jb.shape[0]
    T, rr = Jb, r
    upper = []
    for k in range(m):
        piv = inv2(T[0, 0])
        upper.append((piv, T[0, 1:], rr[0]))
        if k == m - 1:
            break
        L = jnp.einsum("iab,bc->iac", T[1:, 0], piv)
        T = T[1:, 1:] - jnp.einsum("iab,jbc->ijac", L, T[0, 1:])
        rr = rr[1:] - jnp.einsum("iab,b->ia", L, rr[0])
    xs: list = []
    for piv, U, rk in reversed(upper):
        if xs:
            rk = rk - jnp.einsum("jab,jb->a", U, jnp.stack(xs[::-1]))
        xs.append(jnp.einsum("ab,b->a", piv, rk))
    return jnp.stack(xs[::-1])


def tolerance(q):
    """Residual at which the iterations stop: a few rounding errors of the offsets."""
    q = jax.lax.stop_gradient(q)
    scale = jnp.max(safe_norm(q))
    return 16.0 * jnp.finfo(q.dtype).eps * jnp.maximum(scale, jnp.finfo(q.dtype).tiny)
