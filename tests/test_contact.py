import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import bpm_jax as bpm
from bpm_jax.contact import isotropic_compliance


def kkt_violation(q, C, R, F):
    """Independent KKT check of the Signorini problem δ = q + C F."""
    q, C, R, F = map(np.asarray, (q, C, R, F))
    d = q + C @ F if C.ndim == 2 else q + np.einsum("ijab,jb->ia", C, F)
    worst = 0.0
    for i in range(len(R)):
        nd, nf = np.linalg.norm(d[i]), np.linalg.norm(F[i])
        worst = max(worst, nd - R[i])  # no penetration
        if nf > 0:
            worst = max(worst, abs(nd - R[i]))  # force only on the wall
            worst = max(worst, np.linalg.norm(F[i] / nf + d[i] / max(nd, 1e-300)) if R[i] > 0 else 0.0)
    return worst


def test_zero_clearance_is_ideal():
    C = bpm.contact_compliance((1.0, 1.0, 1.0))
    q = np.array([[3e-3, -1e-3], [2e-3, 5e-3]])
    F = bpm.solve_contact(q, C, np.zeros(2))
    np.testing.assert_allclose(np.asarray(F), -np.linalg.solve(C, q), rtol=1e-12, atol=1e-15)


def test_one_stabilizer_closed_form():
    c = bpm.contact_compliance((1.0, 1.0))[0, 0]
    for q, R in [((3e-3, 4e-3), 1e-3), ((1e-4, 0.0), 1e-3), ((0.0, -2e-3), 2e-3), ((-6e-3, 8e-3), 0.0)]:
        q = np.array([q])
        F = np.asarray(bpm.solve_contact(q, [[c]], [R]))[0]
        nq = np.linalg.norm(q[0])
        expected = np.zeros(2) if nq <= R else -(nq - R) / c * q[0] / nq
        np.testing.assert_allclose(F, expected, rtol=1e-13, atol=1e-18)


def test_one_stabilizer_rotated_compliance():
    # blocks a I + b J arise in the implicit stages: check KKT directly
    a, b = 0.3, 0.07
    block = np.array([[[[a, -b], [b, a]]]])
    for q in [(4e-3, -1e-3), (1e-2, 2e-2)]:
        q = np.array([q])
        F = bpm.solve_contact(q, block, [1e-3])
        assert kkt_violation(q, block, np.array([1e-3]), F) < 1e-13


def _primal_projection(q, C, R, iters=20000):
    """Independent solver: accelerated projected gradient on the primal
    min ½(δ − q)ᵀ C⁻¹ (δ − q) over the product of discs |δ_i| ≤ R_i."""
    Ci = np.linalg.inv(C)
    L = np.linalg.eigvalsh(Ci).max()

    def proj(d):
        nd = np.linalg.norm(d, axis=1, keepdims=True)
        return np.where(nd > R[:, None], d * R[:, None] / np.maximum(nd, 1e-300), d)

    def fun(d):
        e = d - q
        return 0.5 * np.einsum("ip,ij,jp->", e, Ci, e)

    d = proj(q.copy())
    y, t = d.copy(), 1.0
    for _ in range(iters):
        d_new = proj(y - (Ci @ (y - q)) / L)
        t_new = 0.5 * (1 + np.sqrt(1 + 4 * t * t))
        y = d_new + (t - 1) / t_new * (d_new - d)
        d, t = d_new, t_new
    return d, fun


@pytest.mark.parametrize("segments", [(1.0, 1.0, 1.0), (1.0, 0.8, 1.2, 1.0)])
def test_several_stabilizers_kkt_and_scipy(segments):
    C = bpm.contact_compliance(segments)
    m = len(segments) - 1
    rng = np.random.default_rng(3)
    for _ in range(8):
        q = rng.normal(size=(m, 2)) * 3e-3
        R = rng.uniform(2e-4, 3e-3, size=m)
        F = bpm.solve_contact(q, C, R, sweeps=4, polish=8)
        assert kkt_violation(q, C, R, F) < 1e-10
        res = bpm.contact_residual(q, isotropic_compliance(jnp.asarray(C)), jnp.asarray(R), F)
        assert float(res.max()) < 1e-10
        # strictly convex projection: ours is feasible and at least as good as the primal solver's
        d_ref, fun = _primal_projection(q, C, R)
        d = q + C @ np.asarray(F)
        assert np.all(np.linalg.norm(d, axis=1) <= R * (1 + 1e-12))
        assert fun(d) <= fun(d_ref) * (1 + 1e-12) + 1e-20
        np.testing.assert_allclose(d, d_ref, atol=1e-8 * R.max())


def _fd_jvp(f, x, v, eps=1e-7):
    return (f(x + eps * v) - f(x - eps * v)) / (2 * eps)


@pytest.mark.parametrize(
    "q, R, kind",
    [
        (np.array([[2e-4, 1e-4]]), np.array([1e-3]), "free"),
        (np.array([[3e-3, -2e-3]]), np.array([1e-3]), "wall"),
        (np.array([[1.0001e-3, 0.0]]), np.array([1e-3]), "near switch (on)"),
        (np.array([[0.9999e-3, 0.0]]), np.array([1e-3]), "near switch (off)"),
        (np.array([[3e-3, 1e-3], [-2e-3, 4e-3]]), np.array([1e-3, 5e-4]), "two, both wall"),
        (np.array([[3e-3, 1e-3], [1e-4, 0.0]]), np.array([1e-3, 1e-2]), "two, one free"),
    ],
)
def test_implicit_tangent_matches_finite_differences(q, R, kind):
    m = q.shape[0]
    segs = (1.0,) * (m + 1)
    C = jnp.asarray(bpm.contact_compliance(segs))

    def f(qq):
        return bpm.solve_contact(qq, C, R, sweeps=6, polish=8)

    rng = np.random.default_rng(0)
    for _ in range(3):
        v = rng.normal(size=q.shape) * 1e-3
        _, t = jax.jvp(f, (jnp.asarray(q),), (jnp.asarray(v),))
        fd = _fd_jvp(lambda x: np.asarray(f(x)), q, v, eps=1e-9 if "near" in kind else 1e-7)
        np.testing.assert_allclose(np.asarray(t), fd, rtol=1e-5, atol=1e-9, err_msg=kind)

    def g(RR):
        return bpm.solve_contact(q, C, RR, sweeps=6, polish=8)

    v = np.ones(m) * 1e-4
    _, t = jax.jvp(g, (jnp.asarray(R),), (jnp.asarray(v),))
    fd = _fd_jvp(lambda x: np.asarray(g(x)), R, v, eps=1e-9 if "near" in kind else 1e-6)
    np.testing.assert_allclose(np.asarray(t), fd, rtol=1e-5, atol=1e-9, err_msg=kind)


def test_reverse_mode_matches_forward():
    C = jnp.asarray(bpm.contact_compliance((1.0, 1.0, 1.0)))
    q = jnp.asarray([[3e-3, 1e-3], [-2e-3, 4e-3]])
    R = jnp.asarray([1e-3, 5e-4])
    check_grads(lambda qq, RR: bpm.solve_contact(qq, C, RR), (q, R), order=1, modes=("fwd", "rev"), eps=1e-7)


@pytest.mark.parametrize(
    "q, R",
    [
        (np.zeros((1, 2)), np.array([1e-3])),  # centred, zero force
        (np.zeros((1, 2)), np.array([0.0])),  # centred ideal stabilizer
        (np.array([[1e-3, 0.0]]), np.array([1e-3])),  # exactly zero gap, zero force
        (np.array([[0.6e-3, 0.8e-3]]), np.array([1e-3])),
    ],
)
def test_gradients_finite_at_kinks(q, R):
    C = jnp.asarray(bpm.contact_compliance((1.0, 1.0)))

    def loss(qq, RR):
        F = bpm.solve_contact(qq, C, RR)
        return jnp.sum(F**2) + jnp.sum(F)

    gq, gR = jax.grad(loss, argnums=(0, 1))(jnp.asarray(q), jnp.asarray(R))
    assert np.all(np.isfinite(np.asarray(gq))) and np.all(np.isfinite(np.asarray(gR)))


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_block_elimination_solves_the_kkt_systems_the_solver_builds(dtype):
    # The Newton step and the tangent solve N C + D (active rows) or identity rows (free
    # rows) by block elimination without pivoting; its validity rests on each active row
    # being a 2×2 scaling of a matrix with a positive-definite symmetric part. Against
    # NumPy's pivoted LU on such systems: symmetric and stage-like (skew) compliances,
    # free rows, pinned rows (w = 1) and w down to 1e-12 (a wall force far below the
    # wall's curvature), m = 2..4.
    from bpm_jax.contact._linalg import solve_blocks

    rng = np.random.default_rng(7)
    solve = jax.jit(solve_blocks)
    worst = 0.0
    for _ in range(300):
        m = int(rng.integers(2, 5))
        A = rng.normal(size=(2 * m, 2 * m))
        C = A @ A.T + 0.05 * np.eye(2 * m)
        C += rng.uniform(0.0, 0.05) * np.trace(C) / (2 * m) * np.kron(np.eye(m), [[0.0, -1.0], [1.0, 0.0]])
        Cb = C.reshape(m, 2, m, 2).transpose(0, 2, 1, 3)
        rows = np.zeros((m, m, 2, 2))
        free = rng.random(m) < 0.25
        free[0] = False  # at least one active row
        for i in range(m):
            t = rng.uniform(0, 2 * np.pi)
            n = np.array([np.cos(t), np.sin(t)])
            nn, P = np.outer(n, n), np.eye(2) - np.outer(n, n)
            w = 1.0 if rng.random() < 0.15 else 10.0 ** rng.uniform(-12, 0)
            rows[i] = np.einsum("ab,jbc->jac", nn + w * P, Cb[i])
            rows[i, i] += (1 - w) * P
            if free[i]:
                rows[i] = 0.0
                rows[i, i] = np.eye(2)
        r = np.where(free[:, None], 0.0, rng.normal(size=(m, 2)))
        J = rows.transpose(0, 2, 1, 3).reshape(2 * m, 2 * m)
        x = np.asarray(solve(jnp.asarray(rows, dtype), jnp.asarray(r, dtype)), float).reshape(-1)
        ref = np.linalg.solve(J, r.reshape(-1))
        assert np.all(x[np.repeat(free, 2)] == 0.0)
        # backward error, the measure a stable solve bounds (the forward error also
        # carries the systems' conditioning)
        worst = max(worst, np.abs(J @ x - r.reshape(-1)).max() / (np.abs(J).max() * np.abs(ref).max()))
    eps = np.finfo(dtype).eps
    assert worst < 50 * eps, worst
