"""The contact solver: one loop and one implicit-function JVP rule for every wall.

Rows ``i = 1..m`` (non-ideal stabilizers, then the bit gauge) have offsets

``δ = q + C F``

(``q`` the offsets without row forces, ``C`` the compliance on stacked 2-vectors,
blocks ``C[i, j]`` of shape (2, 2)) and obey the law of their wall
(`bpm_jax.contact._walls`). For the symmetric positive-definite BHA compliance the
solution is the unique minimiser of a strictly convex problem; the implicit
integrator's stage compliance adds a small rotation-equivariant term that keeps
its symmetric part positive definite, so the problem stays strongly monotone.

**Loop.** A fixed number of block Gauss–Seidel sweeps (each row's exact solution
with the others held: exact block coordinate descent), then, while the residual
exceeds a few rounding errors of the offsets (16 ε max|q_i|), at most `polish`
rounds of a safeguarded Newton step on the KKT system plus a sweep. One row is
solved by its closed form in one block step. Iteration counts are static; the
residual is returned by `residual` so non-convergence is visible.

**KKT system.** Each wall gives the residual ``G_i = δ_i + v_i(F_i)`` (``v`` =
`wall.point`) on its active rows, and every Newton step and tangent solves

``N_i (C Ḟ)_i + D_i Ḟ_i = −N_i r_i``   (active rows),   ``Ḟ_i = 0``   (free rows).

- Smoothed walls: every row active, ``N = I``, ``D_i = ∂v_i/∂F_i``.
- Hard walls: rows with a wall force, or pinned; with ``n = F/|F|``, ``P = I − n nᵀ``
  and ``w = |F|/(|F| + ρ)`` (``ρ`` = `wall.curvature`), ``N = n nᵀ + w P`` and
  ``D = (1 − w) P``: the scaled form of ``∂v/∂F = (ρ/|F|) P``, finite as ``|F| → 0``.

It is solved by block elimination without pivoting (`solve_blocks`): each active
block row is ``N_i`` times a row of a matrix whose symmetric part is positive
definite, so no pivot block is singular. This costs a fraction of the operations
(and of the compile time) of a pivoted elimination on the ``2m × 2m`` matrix.

**Newton safeguard.** Candidates ``F + ½ΔF`` and ``F + ΔF``; for hard walls also the
step recomputed with the wall forces released that the full step would reverse (a
multiplier turning negative), and no kept wall force may flip side. The candidate
with the smallest residual (evaluated together, batched) is taken if it lowers the
residual.

**Derivatives.** `solve` is a `jax.custom_jvp`: the tangent solves the system above
with ``r̃ = q̇ + Ċ F + v̇`` (``v̇`` the tangent of `wall.point` at fixed ``F`` in the
wall's own leaves: clearances, axes, angles, ``μ``); no iteration is differentiated.
At a contact switch of a hard wall (zero force on the wall exactly) the derivative
is one-sided: the free branch.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.ad_checkpoint import checkpoint_name

from .._compile import jit
from ._linalg import matvec, safe_norm, solve_blocks, tolerance, unit

#: Name of the contact solution inside the solver's tangent rule (for `jax.checkpoint` policies).
CONTACT_NAME = "bpm_contact_force"

__all__ = ["solve", "residual", "CONTACT_NAME"]


def residual(wall, q, Cb, F):
    """KKT residual per row ``(m,)``, not differentiated: hard walls
    ``max(penetration, |δ_i + v_i|)`` (the second term where ``F_i ≠ 0``), smoothed
    walls ``|δ_i + v_i|``. Zero iff ``F`` solves the problem."""
    wall, q, Cb, F = jax.tree_util.tree_map(jax.lax.stop_gradient, (wall, q, Cb, F))
    delta = q + matvec(Cb, F)
    gap = safe_norm(delta + wall.point(F))
    if not wall.hard:
        return gap
    return jnp.maximum(wall.penetration(delta), jnp.where(safe_norm(F) > 0, gap, 0.0))


def _max_residual(wall, q, Cb, F):
    return jnp.max(residual(wall, q, Cb, F))


def _sweep(wall, q, Cb, F):
    for i in range(q.shape[0]):
        u = q[i] + jnp.einsum("jab,jb->a", Cb[i], F) - Cb[i, i] @ F[i]
        F = F.at[i].set(wall.single(i, u, Cb[i, i]))
    return F


def _kkt(wall, F):
    """Row scaling ``N`` ``(m, 2, 2)``, diagonal term ``D`` ``(m, 2, 2)`` and the active rows."""
    m = F.shape[0]
    eye = jnp.eye(2, dtype=F.dtype)
    if not wall.hard:
        blocks = jax.jacfwd(lambda f: wall.point(f))(F)  # (m, 2, m, 2); row i depends on F_i only
        idx = jnp.arange(m)
        D = blocks[idx, :, idx, :]
        return jnp.broadcast_to(eye, (m, 2, 2)), D, jnp.ones((m,), bool)
    n, nF = unit(F)
    rho = wall.curvature(F)
    w = jnp.where(rho > 0, nF / jnp.where(rho > 0, nF + rho, 1.0), 1.0)
    nn = n[:, :, None] * n[:, None, :]
    P = eye - nn
    return nn + w[:, None, None] * P, (1.0 - w)[:, None, None] * P, (nF > 0) | wall.pinned()


def _linear_solve(wall, Cb, F, r):
    """``ΔF`` of the KKT system with right-hand side ``r`` ``(m, 2)`` (module docstring)."""
    m = F.shape[0]
    N, D, active = _kkt(wall, F)
    eye = jnp.eye(2, dtype=F.dtype)
    rows = jnp.einsum("iab,ijbc->ijac", N, Cb)
    idx = jnp.arange(m)
    rows = rows.at[idx, idx].add(D)
    ident = jnp.zeros_like(rows).at[idx, idx].set(eye)
    rows = jnp.where(active[:, None, None, None], rows, ident)
    rhs = jnp.where(active[:, None], -jnp.einsum("iab,ib->ia", N, r), 0.0)
    dF = solve_blocks(rows, rhs)
    return jnp.where(active[:, None], dF, 0.0), active


def _newton(wall, q, Cb, F, res_F):
    """One safeguarded Newton step (module docstring) from `F`, whose residual is `res_F`."""
    r = q + matvec(Cb, F) + wall.point(F)
    dF, active = _linear_solve(wall, Cb, F, r)
    cands, acts = [F + 0.5 * dF, F + dF], [active, active]
    if wall.hard:
        pinned = wall.pinned()
        reverse = active & ~pinned & (jnp.sum((F + dF) * F, axis=-1) < 0)
        F_rel = jnp.where(reverse[:, None], 0.0, F)
        dF2, _ = _linear_solve(wall, Cb, F_rel, q + matvec(Cb, F_rel) + wall.point(F_rel))
        cands.append(F_rel + dF2)
        acts.append(active & ~reverse)
    # the candidates' residuals as one batched evaluation; the first with the smallest
    # residual is taken if it improves on F (the same choice as trying them in turn)
    cand, act = jnp.stack(cands), jnp.stack(acts)
    ok = jnp.all(jnp.isfinite(cand), axis=(1, 2))
    if wall.hard:  # a kept wall force must not flip to the other side
        ok &= jnp.all(jnp.where(act & ~pinned, jnp.sum(cand * F, axis=-1) >= 0, True), axis=1)
    res = jnp.where(ok, jax.vmap(lambda c: _max_residual(wall, q, Cb, c))(cand), jnp.inf)
    k = jnp.argmin(res)
    return jnp.where(res[k] < res_F, cand[k], F)


def _iterate(wall, q, Cb, F, sweeps, polish):
    m = q.shape[0]
    if m == 0:
        return F
    if m == 1:
        # one exact block step solves the single-row problem
        return _sweep(wall, q, Cb, jnp.zeros_like(F))
    # loops (not unrolled) keep compile times small; no derivative flows through them
    F = jax.lax.fori_loop(0, sweeps, lambda _, F: _sweep(wall, q, Cb, F), F)
    if polish == 0:
        return F
    # Newton rounds only while the sweeps have not converged (most solves, warm
    # started, need none; under vmap the loop runs while any case needs one)
    tol = tolerance(q)

    def cond(carry):
        k, _, res = carry
        return (k < polish) & (res > tol)

    def body(carry):
        k, F, res = carry
        F = _sweep(wall, q, Cb, _newton(wall, q, Cb, F, res))
        return k + 1, F, _max_residual(wall, q, Cb, F)

    res = _max_residual(wall, q, Cb, F)
    return jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), F, res))[1]


@functools.partial(jax.custom_jvp, nondiff_argnums=(4, 5))
def solve(wall, q, Cb, F_init, sweeps: int, polish: int):
    """Row forces ``F`` ``(m, 2)`` for the offsets `q` ``(m, 2)``, compliance blocks `Cb`
    ``(m, m, 2, 2)`` and `wall`, from the warm start `F_init`; `sweeps` and `polish`
    static. Check `residual` for convergence."""
    return _iterate(wall, q, Cb, F_init, sweeps, polish)


@solve.defjvp
def _solve_jvp(sweeps, polish, primals, tangents):
    wall, q, Cb, F_init = primals
    dwall, dq, dCb, _ = tangents
    # named so a checkpointed step can keep the solution instead of re-running the solver
    F = checkpoint_name(solve(wall, q, Cb, F_init, sweeps, polish), CONTACT_NAME)
    if F.shape[0] == 0:
        return F, jnp.zeros_like(F)
    _, dv = jax.jvp(lambda w: w.point(F), (wall,), (dwall,))
    dF, _ = _linear_solve(wall, Cb, F, dq + matvec(dCb, F) + dv)
    return F, dF


#: jitted entry for eager calls (compiles once per shape; inside other jits it inlines)
solve_jit = jit(solve, static_argnums=(4, 5))
residual_jit = jit(residual)
