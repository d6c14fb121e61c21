"""Unilateral (Signorini) contact of non-ideal stabilizers in a circular hole.

Each non-ideal stabilizer ``i`` sits at offset ``δ_i`` from the hole centre,

``δ = q + C F``,   ``|δ_i| ≤ R_i``,   ``F_i = −Λ_i δ_i/|δ_i|``,   ``Λ_i ≥ 0``,
``Λ_i (R_i − |δ_i|) = 0``,

with ``q`` the offsets the BHA would have without wall forces and ``C`` a
compliance acting on stacked 2-vectors (blocks ``C[i, j]`` of shape (2, 2)). For
the plain BHA, ``C = C_s ⊗ I`` is symmetric positive definite (Maxwell–Betti) and
the solution is the unique minimiser of the strictly convex

``½ Fᵀ C F + qᵀ F + Σ_i R_i |F_i|``

(the projection of ``q`` onto the product of discs in the ``C⁻¹`` metric). The
implicit integrator adds to ``C`` a small rotation-equivariant term (each block of
the form ``a I + b J``), which keeps it positive definite for |flip| < π/2.

**Solver.** Block Gauss–Seidel proximal fixed point: for each stabilizer in turn,
``F_i ← prox(F_i − r_i δ_i)`` with the exact block step ``r_i = C[i, i]⁻¹``. Each
block update is then the closed-form single-stabilizer solution, so for one
non-ideal stabilizer one sweep is exact; for several it is exact block coordinate
descent on the convex objective above, which converges (linearly) for the symmetric
static compliance (the stage compliance is ~1% non-symmetric; its symmetric part
stays positive definite). A fixed number of sweeps is followed, while the KKT
residual exceeds a few rounding errors of the offsets (16 ε max|q_i|), by at most
``polish`` rounds of an active-set Newton step (releasing wall forces whose
multiplier would turn negative; each step kept only if it lowers the residual) and
a sweep. Iteration limits are static; the KKT residual is returned so
non-convergence is visible.

**Derivatives.** `solve_contact` is a `jax.custom_jvp`: the tangent is the implicit
function theorem applied to the KKT conditions on the active set (a dense solve of
size 2(n−1)), never a derivative of the iterations. On the wall the tangent slides
along it (the wall curvature adds a tangential stiffness ``R_i/|F_i|``); a free
stabilizer has zero force tangent. At a contact switch (zero force on the wall
exactly) the derivative is one-sided: the free branch is returned.

**Smoothed contact** (optional, ``smoothing = μ > 0``, a force scale in units of
F*). The hard wall is replaced by the soft, compliance-independent law

``δ_i = −R_i F_i / (|F_i| + μ)``

(a stabilizer pressed with force ``|F|`` sits at ``R|F|/(|F| + μ)`` from the
centre: at half its clearance for ``|F| = μ``, nearly on the wall for ``|F| ≫ μ``).
It is the optimality condition of the same problem with ``R_i|F_i|`` replaced by the
smooth convex ``R_i (|F_i| − μ log(1 + |F_i|/μ))``, so the solution is unique and the
same Gauss–Seidel sweeps solve it; for one isotropic stabilizer (``c`` scalar)

``c|F| = ½ [(p − cμ) + sqrt((p − cμ)² + 4cμ|q|)]``,  ``p = |q| − R``,

a hyperbolic softplus of ``max(|q| − R, 0)`` of width ≈ sqrt(cμR). The forces are
continuously differentiable in ``q, C, R, μ`` everywhere (no switch), and converge to
the exact law as ``μ → 0`` (error O(μ) away from switches, O(sqrt(μR/c)) at one). An
ideal stabilizer (``R = 0``) is unaffected. The tangent is the implicit function
theorem on the smooth residual ``G(F) = q + C F + R F/(|F| + μ)``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.ad_checkpoint import checkpoint_name

#: Name of the contact solution inside the solver's tangent rule (for `jax.checkpoint` policies).
CONTACT_NAME = "bpm_contact_force"

__all__ = ["solve_contact", "contact_residual", "single_contact", "smooth_single_contact", "isotropic_compliance"]


def isotropic_compliance(C):
    """Blocks ``C[i, j] · I₂`` of shape ``(m, m, 2, 2)`` from a scalar ``(m, m)`` compliance."""
    C = jnp.asarray(C)
    return C[:, :, None, None] * jnp.eye(2, dtype=C.dtype)


def _sq(v):
    return jnp.sum(v * v, axis=-1)


def _safe_norm(v):
    sq = _sq(v)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def _complex_parts(block):
    # block acts as a + b J (J = rotation by +90°)
    a = 0.5 * (block[..., 0, 0] + block[..., 1, 1])
    b = 0.5 * (block[..., 1, 0] - block[..., 0, 1])
    return a, b


def single_contact(q, block, R):
    """Closed-form solution for one stabilizer: ``δ = q + c F`` with ``c = a + bJ``, ``a > 0``.

    Free (``F = 0``) when ``|q| ≤ R``; otherwise ``δ = R e`` on the wall and
    ``F = −Λ e`` with ``|R + cΛ| = |q|``, i.e.
    ``Λ = d / (aR + sqrt(a²R² + |c|² d))``, ``d = |q|² − R²``, ``e = q/(R + cΛ)``.
    """
    a, b = _complex_parts(block)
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


def smooth_single_contact(q, block, R, mu, newton: int = 2):
    """Smoothed single-stabilizer solution of ``q + c F + R F/(|F| + μ) = 0``.

    For ``c = a + bJ`` (``a > 0``): ``F =
    −q/(c + s)`` with ``s = R/(|F| + μ)`` and ``t = |F|`` the root of
    ``t |c + R/(t + μ)| = |q|`` (monotone). For ``b = 0`` the root is the closed
    form ``t = 2μ|q|/(B + sqrt(B² + 4aμ|q|))``, ``B = aμ + R − |q|``; `newton`
    Newton steps from it take ``b ≠ 0`` (the stage compliances, |b| ≪ a) into
    account. Smooth in all arguments for ``μ > 0``.
    """
    a, b = _complex_parts(block)
    r = _safe_norm(q)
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


def _matvec(Cb, F):
    return jnp.einsum("ijab,jb->ia", Cb, F)


def contact_residual(q, Cb, R, F, smoothing=None):
    """KKT residual per stabilizer, in scaled length units.

    ``max(penetration, |δ_i + R_i F_i/|F_i||)``: zero iff ``F`` solves the contact
    problem. With ``smoothing = μ`` it is the residual ``|δ_i + R_i F_i/(|F_i| + μ)|``
    of the smoothed law instead. Not differentiated.
    """
    q, Cb, R, F = (jax.lax.stop_gradient(x) for x in (q, Cb, R, F))
    if smoothing is not None:
        mu = jax.lax.stop_gradient(jnp.broadcast_to(jnp.asarray(smoothing, dtype=q.dtype), R.shape))
        return _safe_norm(_smooth_g(q, Cb, R, mu, F))
    delta = q + _matvec(Cb, F)
    pen = jnp.maximum(_safe_norm(delta) - R, 0.0)
    nF = _safe_norm(F)
    n = jnp.where((nF > 0)[:, None], F / jnp.where(nF > 0, nF, 1.0)[:, None], 0.0)
    wall = jnp.where(nF > 0, _safe_norm(delta + R[:, None] * n), 0.0)
    return jnp.maximum(pen, wall)


def _gs_sweep(q, Cb, R, F):
    m = q.shape[0]
    for i in range(m):
        q_eff = q[i] + jnp.einsum("jab,jb->a", Cb[i], F) - Cb[i, i] @ F[i]
        F = F.at[i].set(single_contact(q_eff, Cb[i, i], R[i]))
    return F


def _active_system(F, Cb, R):
    """Scaled KKT Jacobian on the active set, shared by Newton polishing and the JVP.

    Active rows (force on the wall, or ideal ``R = 0``) read
    ``N_i (C Ḟ)_i + (1 − a_i) P_i Ḟ_i``, with ``n_i = F_i/|F_i|``, ``P_i = I − n nᵀ``,
    ``a_i = |F_i|/(|F_i| + R_i)`` and ``N_i = n nᵀ + a_i P_i``; inactive rows are
    ``Ḟ_i``. This is ``N (C + diag(R/|F| P))`` with the wall-curvature term kept
    finite as ``|F| → 0``.
    """
    m = F.shape[0]
    nF = _safe_norm(F)
    has = nF > 0
    n = jnp.where(has[:, None], F / jnp.where(has, nF, 1.0)[:, None], 0.0)
    active = has | (R == 0)
    a = jnp.where(R > 0, nF / jnp.where(R > 0, nF + R, 1.0), 1.0)
    eye = jnp.eye(2, dtype=F.dtype)
    nn = n[:, :, None] * n[:, None, :]
    P = eye - nn
    N = nn + a[:, None, None] * P
    rows = jnp.einsum("iab,ijbc->ijac", N, Cb)
    diag_extra = (1.0 - a)[:, None, None] * P
    idx = jnp.arange(m)
    rows = rows.at[idx, idx].add(diag_extra)
    ident = jnp.zeros_like(rows).at[idx, idx].set(eye)
    rows = jnp.where(active[:, None, None, None], rows, ident)
    J = rows.transpose(0, 2, 1, 3).reshape(2 * m, 2 * m)
    return J, N, n, active


def _gauss_solve(J, b):
    """Dense solve by Gaussian elimination with partial pivoting, unrolled for the
    small static sizes here (2(n−1) ≤ ~8). Plain jnp ops: fuses under jit, batches
    under vmap, and differentiates/transposes like any other expression."""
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


def _solve_small(J, b):
    if J.shape[0] == 2:
        det = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
        x0 = (J[1, 1] * b[0] - J[0, 1] * b[1]) / det
        x1 = (J[0, 0] * b[1] - J[1, 0] * b[0]) / det
        return jnp.stack([x0, x1])
    if J.shape[0] <= 8:
        return _gauss_solve(J, b)
    return jnp.linalg.solve(J, b)


def _newton_direction(q, Cb, R, F):
    m = F.shape[0]
    J, N, n, active = _active_system(F, Cb, R)
    delta = q + _matvec(Cb, F)
    r = delta + R[:, None] * n
    rhs = -jnp.einsum("iab,ib->ia", N, r)
    rhs = jnp.where(active[:, None], rhs, 0.0)
    dF = _solve_small(J, rhs.reshape(2 * m)).reshape(m, 2)
    return jnp.where(active[:, None], dF, 0.0), active


def _newton(q, Cb, R, F):
    """One safeguarded active-set Newton step on the KKT system.

    A wall force that the full step would reverse (its multiplier would turn
    negative) is released and the step recomputed without it; stabilizers that
    penetrate are picked up by the Gauss–Seidel sweep that follows. The best
    candidate is kept only if it lowers the KKT residual.
    """
    dF, active = _newton_direction(q, Cb, R, F)
    full = F + dF
    reverse = active & (R > 0) & (jnp.sum(full * F, axis=-1) < 0)
    F_rel = jnp.where(reverse[:, None], 0.0, F)
    dF2, _ = _newton_direction(q, Cb, R, F_rel)
    best = F
    best_res = jnp.max(contact_residual(q, Cb, R, F))
    candidates = [(F + t * dF, active) for t in (0.5, 1.0)] + [(F_rel + dF2, active & ~reverse)]
    for cand, act in candidates:
        # a kept wall force must not flip to the other side
        ok = jnp.all(jnp.where(act, jnp.sum(cand * F, axis=-1) >= 0, True))
        ok &= jnp.all(jnp.isfinite(cand))
        res = jnp.max(contact_residual(q, Cb, R, cand))
        take = ok & (res < best_res)
        best = jnp.where(take, cand, best)
        best_res = jnp.where(take, res, best_res)
    return best


def _iterate(q, Cb, R, F, sweeps, polish):
    m = q.shape[0]
    if m == 0:
        return F
    if m == 1:
        # one exact block step solves the single-stabilizer problem
        return _gs_sweep(q, Cb, R, jnp.zeros_like(F))
    # loops (not unrolled) keep compile times small. No derivative flows through them
    # (custom_jvp), so reverse mode is unaffected.
    F = jax.lax.fori_loop(0, sweeps, lambda _, F: _gs_sweep(q, Cb, R, F), F)
    if polish == 0:
        return F
    # Newton rounds only while the sweeps have not converged (most solves, warm
    # started, need none; under vmap the loop runs while any case needs one)
    tol = _tolerance(q)

    def cond(carry):
        k, _, res = carry
        return (k < polish) & (res > tol)

    def body(carry):
        k, F, _ = carry
        F = _gs_sweep(q, Cb, R, _newton(q, Cb, R, F))
        return k + 1, F, jnp.max(contact_residual(q, Cb, R, F))

    res = jnp.max(contact_residual(q, Cb, R, F))
    return jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), F, res))[1]


def _tolerance(q):
    """Residual at which the iterations stop: a few rounding errors of the offsets."""
    q = jax.lax.stop_gradient(q)
    scale = jnp.max(_safe_norm(q))
    return 16.0 * jnp.finfo(q.dtype).eps * jnp.maximum(scale, jnp.finfo(q.dtype).tiny)


@functools.partial(jax.custom_jvp, nondiff_argnums=(4, 5))
def _solve(q, Cb, R, F_init, sweeps, polish):
    return _iterate(q, Cb, R, F_init, sweeps, polish)


@_solve.defjvp
def _solve_jvp(sweeps, polish, primals, tangents):
    q, Cb, R, F_init = primals
    dq, dCb, dR, _ = tangents
    # named so a checkpointed step can keep the solution instead of re-running the solver
    F = checkpoint_name(_solve(q, Cb, R, F_init, sweeps, polish), CONTACT_NAME)
    m = F.shape[0]
    if m == 0:
        return F, jnp.zeros_like(F)
    J, N, n, active = _active_system(F, Cb, R)
    rhs = dq + _matvec(dCb, F) + dR[:, None] * n
    rhs = -jnp.einsum("iab,ib->ia", N, rhs)
    rhs = jnp.where(active[:, None], rhs, 0.0)
    dF = _solve_small(J, rhs.reshape(2 * m)).reshape(m, 2)
    return F, dF


# -- smoothed contact -----------------------------------------------------------------------
def _smooth_g(q, Cb, R, mu, F):
    """Residual ``δ + R F/(|F| + μ)`` of the smoothed law, ``(m, 2)``."""
    return q + _matvec(Cb, F) + (R / (_safe_norm(F) + mu))[:, None] * F


def _smooth_jacobian(q, Cb, R, mu, F):
    m = F.shape[0]
    return jax.jacfwd(lambda f: _smooth_g(q, Cb, R, mu, f.reshape(m, 2)).reshape(2 * m))(F.reshape(2 * m))


def _smooth_gs_sweep(q, Cb, R, mu, F):
    for i in range(q.shape[0]):
        q_eff = q[i] + jnp.einsum("jab,jb->a", Cb[i], F) - Cb[i, i] @ F[i]
        F = F.at[i].set(smooth_single_contact(q_eff, Cb[i, i], R[i], mu[i]))
    return F


def _smooth_newton(q, Cb, R, mu, F):
    """Safeguarded Newton step on the smooth residual (kept only if it lowers it)."""
    m = F.shape[0]
    res = lambda f: jnp.max(_safe_norm(_smooth_g(q, Cb, R, mu, f)))
    J = _smooth_jacobian(q, Cb, R, mu, F)
    dF = _solve_small(J, -_smooth_g(q, Cb, R, mu, F).reshape(2 * m)).reshape(m, 2)
    best, best_res = F, res(F)
    for t in (0.5, 1.0):
        cand = F + t * dF
        r = res(cand)
        take = jnp.all(jnp.isfinite(cand)) & (r < best_res)
        best = jnp.where(take, cand, best)
        best_res = jnp.where(take, r, best_res)
    return best


def _iterate_smooth(q, Cb, R, mu, F, sweeps, polish):
    m = q.shape[0]
    if m == 0:
        return F
    if m == 1:
        return _smooth_gs_sweep(q, Cb, R, mu, jnp.zeros_like(F))
    F = jax.lax.fori_loop(0, sweeps, lambda _, F: _smooth_gs_sweep(q, Cb, R, mu, F), F)
    if polish == 0:
        return F
    tol = _tolerance(q)
    res_of = lambda F: jnp.max(_safe_norm(_smooth_g(q, Cb, R, mu, F)))

    def cond(carry):
        k, _, res = carry
        return (k < polish) & (res > tol)

    def body(carry):
        k, F, _ = carry
        F = _smooth_gs_sweep(q, Cb, R, mu, _smooth_newton(q, Cb, R, mu, F))
        return k + 1, F, res_of(F)

    return jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), F, res_of(F)))[1]


@functools.partial(jax.custom_jvp, nondiff_argnums=(5, 6))
def _solve_smooth(q, Cb, R, mu, F_init, sweeps, polish):
    return _iterate_smooth(q, Cb, R, mu, F_init, sweeps, polish)


@_solve_smooth.defjvp
def _solve_smooth_jvp(sweeps, polish, primals, tangents):
    q, Cb, R, mu, F_init = primals
    dq, dCb, dR, dmu, _ = tangents
    F = checkpoint_name(_solve_smooth(q, Cb, R, mu, F_init, sweeps, polish), CONTACT_NAME)
    m = F.shape[0]
    if m == 0:
        return F, jnp.zeros_like(F)
    # implicit function theorem on G(F; q, C, R, μ) = 0: a dense 2m solve
    J = _smooth_jacobian(q, Cb, R, mu, F)
    _, dG = jax.jvp(lambda *a: _smooth_g(*a, F), (q, Cb, R, mu), (dq, dCb, dR, dmu))
    dF = _solve_small(J, -dG.reshape(2 * m)).reshape(m, 2)
    return F, dF


def solve_contact(q, compliance, clearance, init=None, *, sweeps: int = 2, polish: int = 10,
                  smoothing=None):
    """Wall forces on the non-ideal stabilizers.

    **Arguments:**

    - `q`: ``(m, 2)`` stabilizer offsets from the hole centre without wall forces.
    - `compliance`: ``(m, m)`` scalar compliance (isotropic) or ``(m, m, 2, 2)`` blocks.
    - `clearance`: ``(m,)`` radial clearances ``R_i ≥ 0``.
    - `init`: optional ``(m, 2)`` warm start (no derivative flows through it).
    - `sweeps`, `polish`: static iteration counts (ignored for ``m = 1``, solved exactly).
    - `smoothing`: ``None`` (default: the exact Signorini law) or a force scale
      ``μ > 0`` (scalar or ``(m,)``, units of F*) of the smoothed law
      ``δ_i = −R_i F_i/(|F_i| + μ)`` (module docstring); differentiable, may be traced.

    **Returns:** ``F`` of shape ``(m, 2)``. Check `contact_residual` (with the same
    `smoothing`) for convergence.
    """
    q = jnp.asarray(q)
    m = q.shape[0]
    Cb = jnp.asarray(compliance, dtype=q.dtype)
    if Cb.ndim == 2:
        Cb = isotropic_compliance(Cb)
    R = jnp.broadcast_to(jnp.asarray(clearance, dtype=q.dtype), (m,))
    F0 = jnp.zeros_like(q) if init is None else jnp.asarray(init, dtype=q.dtype)
    if smoothing is not None:
        mu = jnp.broadcast_to(jnp.asarray(check_smoothing(smoothing), dtype=q.dtype), (m,))
        return _solve_smooth_jit(q, Cb, R, mu, F0, int(sweeps), int(polish))
    return _solve_jit(q, Cb, R, F0, int(sweeps), int(polish))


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


# jit so eager calls compile once per shape (inside other jits it simply inlines)
_solve_jit = jax.jit(_solve, static_argnums=(4, 5))
_solve_smooth_jit = jax.jit(_solve_smooth, static_argnums=(5, 6))
