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


def _gauss_solve(J, b):
    """Dense solve by Gaussian elimination with partial pivoting, unrolled for the
    small static sizes here (2m ≤ 8). Plain jnp ops: fuses under jit, batches under
    vmap, and differentiates/transposes like any other expression."""
    # J and b are kept apart so the map stays linear in b (the JVP's tangent)
    n = J.shape[0]
    A = J
    rows = jnp.arange(n)
    for k in range(n):
        col = jnp.where(rows >= k, jnp.abs(A[:, k]), -1.0)
        p = jnp.argmax(col)
        is_k = rows == k
        is_p = rows == p
        A = jnp.where(is_k[:, None], A[p][None, :], jnp.where(is_p[:, None], A[k][None, :], A))
        b = jnp.where(is_k, b[p], jnp.where(is_p, b[k], b))
        factors = jnp.where(rows > k, A[:, k] / A[k, k], 0.0)
        A = A - factors[:, None] * A[k][None, :]
        b = b - factors * b[k]
    x = [None] * n
    for k in reversed(range(n)):
        acc = b[k]
        for j in range(k + 1, n):
            acc = acc - A[k, j] * x[j]
        x[k] = acc / A[k, k]
    return jnp.stack(x)


def solve_small(J, b):
    """``J⁻¹ b`` for a small dense ``J``: Cramer for 2×2, unrolled elimination to 8×8."""
    if J.shape[0] == 2:
        det = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
        x0 = (J[1, 1] * b[0] - J[0, 1] * b[1]) / det
        x1 = (J[0, 0] * b[1] - J[1, 0] * b[0]) / det
        return jnp.stack([x0, x1])
    if J.shape[0] <= 8:
        return _gauss_solve(J, b)
    return jnp.linalg.solve(J, b)


def tolerance(q):
    """Residual at which the iterations stop: a few rounding errors of the offsets."""
    q = jax.lax.stop_gradient(q)
    scale = jnp.max(safe_norm(q))
    return 16.0 * jnp.finfo(q.dtype).eps * jnp.maximum(scale, jnp.finfo(q.dtype).tiny)
