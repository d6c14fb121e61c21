import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.optimize import minimize, minimize_scalar

from bpm_jax.contact import (
    contact_residual,
    ellipse_contact_residual,
    ellipse_support,
    isotropic_compliance,
    project_ellipse,
    solve_contact,
    solve_contact_ellipse,
)

J = np.array([[0.0, -1.0], [1.0, 0.0]])


def _rot(t):
    return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])


def _brute_projection(p, a, b, ang):
    """Nearest point of the filled ellipse: dense angle grid, then bounded refinement."""
    u = _rot(ang).T @ p
    if (u[0] / a) ** 2 + (u[1] / b) ** 2 <= 1:
        return p
    f = lambda t: (a * np.cos(t) - u[0]) ** 2 + (b * np.sin(t) - u[1]) ** 2
    th = np.linspace(-np.pi, np.pi, 4001)
    k = np.argmin(f(th))
    h = th[1] - th[0]
    t = minimize_scalar(f, bounds=(th[k] - h, th[k] + h), method="bounded", options=dict(xatol=1e-14)).x
    return _rot(ang) @ np.array([a * np.cos(t), b * np.sin(t)])


def _gauge(x, a, b, ang):
    u = _rot(ang).T @ x
    return np.sqrt((u[0] / a) ** 2 + (u[1] / b) ** 2)


@pytest.mark.parametrize("ratio", [1.0, 0.7, 0.2, 0.01])
def test_projection_against_brute_force(ratio):
    rng = np.random.default_rng(int(ratio * 100))
    P, A, ANG = rng.normal(size=(60, 2)) * 1.5, rng.uniform(0.5, 2.0, 60), rng.uniform(-3.2, 3.2, 60)
    B = A * ratio
    X = np.asarray(project_ellipse(P, A, B, ANG))  # batched call
    for p, a, b, ang, x in zip(P, A, B, ANG, X):
        y = _brute_projection(p, a, b, ang)
        if _gauge(p, a, b, ang) <= 1:
            np.testing.assert_array_equal(x, p)  # exact identity inside
            continue
        assert abs(_gauge(x, a, b, ang) - 1) < 1e-13  # on the boundary
        # as close as the brute-force optimum (distance is flat at the optimum, so the
        # positions agree only to ~sqrt(eps) of the brute-force search)
        assert np.linalg.norm(p - x) <= np.linalg.norm(p - y) + 1e-13
        np.testing.assert_allclose(x, y, atol=1e-6 * a)


def test_projection_boundary_center_and_degenerate():
    a, b, ang = 2.0, 0.5, 0.3
    on = _rot(ang) @ np.array([a * np.cos(1.1), b * np.sin(1.1)])
    np.testing.assert_allclose(np.asarray(project_ellipse(on, a, b, ang)), on, atol=1e-15)
    np.testing.assert_array_equal(np.asarray(project_ellipse(np.zeros(2), a, b, ang)), 0.0)
    # point ellipse: everything goes to the centre
    np.testing.assert_array_equal(np.asarray(project_ellipse(np.array([0.3, -0.2]), 0.0, 0.0, 0.0)), 0.0)
    # segment (b = 0): the clamp b ≥ 1e-6 a (float64) keeps it a very thin ellipse, no NaN
    for p in [(0.5, 0.7), (3.0, 0.1), (-2.5, -1.0), (0.0, 1.0), (1.0, 0.0)]:
        x = np.asarray(project_ellipse(np.array(p), 2.0, 0.0, 0.0))
        np.testing.assert_allclose(x, [np.clip(p[0], -2, 2), 0.0], atol=3e-6)


def test_projection_gradients_finite_everywhere():
    f = lambda p, a, b, t: jnp.sum(project_ellipse(p, a, b, t) ** 2)
    g = jax.jit(jax.grad(f, argnums=(0, 1, 2, 3)))
    a, b, ang = 2.0, 0.5, 0.3
    on = jnp.asarray(_rot(ang) @ np.array([a * np.cos(1.1), b * np.sin(1.1)]))
    for p, a_, b_ in [(jnp.zeros(2), a, b), (on, a, b), (1.0001 * on, a, b), (jnp.zeros(2), 0.0, 0.0),
                      (jnp.array([0.3, 0.1]), 0.0, 0.0), (jnp.array([0.3, 0.1]), 1.0, 0.0),
                      (jnp.array([1.0, 0.0]), 1.0, 1.0)]:
        grads = g(p, a_, b_, ang)
        assert all(np.all(np.isfinite(np.asarray(x))) for x in grads), (p, a_, b_, grads)
    # inside: identity Jacobian
    Jin = jax.jacobian(project_ellipse)(jnp.array([0.3, 0.1]), a, b, ang)
    np.testing.assert_allclose(np.asarray(Jin), np.eye(2), atol=0)
    # outside: against finite differences (also a, b and angle)
    p = jnp.array([2.5, 1.0])
    check_grads(lambda p, a, b, t: project_ellipse(p, a, b, t), (p, 2.0, 0.5, 0.3), order=1, modes=("fwd", "rev"),
                atol=1e-6, rtol=1e-6)


# -- the contact solver ---------------------------------------------------------------------
def _spd_blocks(m, rng, rotational=0.0):
    """Random block compliance (m, m, 2, 2) with blocks αI + βJ, symmetric part SPD."""
    A = rng.normal(size=(m, m))
    S = (A @ A.T + 0.5 * m * np.eye(m)) * 0.05
    Cb = np.einsum("ij,ab->ijab", S, np.eye(2))
    if rotational:
        K = rng.normal(size=(m, m)) * rotational * S.max()
        Cb = Cb + np.einsum("ij,ab->ijab", K, J)
    full = Cb.transpose(0, 2, 1, 3).reshape(2 * m, 2 * m)
    assert np.linalg.eigvalsh(0.5 * (full + full.T)).min() > 0
    return Cb


def _symmetric_blocks(m, rng):
    """SPD (2m × 2m) block compliance (C = Cᵀ) with rotational βJ parts in the off-diagonal blocks."""
    Cb = _spd_blocks(m, rng)
    for i in range(m):
        for j in range(i + 1, m):
            beta = 0.2 * rng.normal() * Cb[i, j, 0, 0]
            Cb[i, j] += beta * J
            Cb[j, i] -= beta * J  # (βJ)ᵀ = −βJ
    full = Cb.transpose(0, 2, 1, 3).reshape(2 * m, 2 * m)
    np.testing.assert_allclose(full, full.T)
    assert np.linalg.eigvalsh(full).min() > 0
    return Cb


def _brute_contact(q, Cb, axes, angle):
    """Independent solve: projection of q onto the product of ellipses in the C⁻¹ metric,
    min ½(δ − q)ᵀ C⁻¹ (δ − q) s.t. δ_iᵀ D_i δ_i ≤ 1 (SLSQP, smooth); F = C⁻¹ (δ − q)."""
    m = q.shape[0]
    full = Cb.transpose(0, 2, 1, 3).reshape(2 * m, 2 * m)
    Ci = np.linalg.inv(full)
    qf = q.reshape(-1)
    D = [_rot(t) @ np.diag([1 / a**2, 1 / b**2]) @ _rot(t).T for (a, b), t in zip(axes, angle)]
    obj = lambda d: 0.5 * (d - qf) @ Ci @ (d - qf)
    jac = lambda d: Ci @ (d - qf)
    cons = [dict(type="ineq", fun=lambda d, i=i: 1 - d[2 * i:2 * i + 2] @ D[i] @ d[2 * i:2 * i + 2],
                 jac=lambda d, i=i: np.concatenate([np.zeros(2 * i), -2 * D[i] @ d[2 * i:2 * i + 2],
                                                    np.zeros(2 * (m - i - 1))])) for i in range(m)]
    best = None
    for start in (np.zeros(2 * m), 0.5 * np.concatenate([np.asarray(axes)[i, 1] * qf[2 * i:2 * i + 2]
                                                         / max(np.linalg.norm(qf[2 * i:2 * i + 2]), 1e-300)
                                                         for i in range(m)])):
        r = minimize(obj, start, jac=jac, constraints=cons, method="SLSQP", options=dict(ftol=1e-16, maxiter=500))
        if best is None or r.fun < best.fun:
            best = r
    d = best.x
    return (Ci @ (d - qf)).reshape(m, 2), obj, d


@pytest.mark.parametrize("m", [1, 2, 3])
def test_solver_against_brute_force(m):
    rng = np.random.default_rng(10 + m)
    for _ in range(4):
        Cb = _symmetric_blocks(m, rng)
        a = rng.uniform(1.0, 2.0, m)
        axes = np.stack([a, a * rng.uniform(0.2, 1.0, m)], axis=-1)
        angle = rng.uniform(-3, 3, m)
        q = rng.normal(size=(m, 2)) * 2.0
        F = np.asarray(solve_contact_ellipse(q, Cb, axes, angle))
        F_ref, obj, d_ref = _brute_contact(q, Cb, axes, angle)
        d = (q + np.einsum("ijab,jb->ia", Cb, F)).reshape(-1)
        res = np.asarray(ellipse_contact_residual(q, Cb, axes, angle, F))
        assert res.max() < 1e-12, res
        for i in range(m):
            assert _gauge(d[2 * i:2 * i + 2], *axes[i], angle[i]) <= 1 + 1e-12
        # at least as good as SLSQP's optimum (pulled back onto the ellipses, as SLSQP may
        # violate the constraints slightly)
        d_feas = np.concatenate([d_ref[2 * i:2 * i + 2] / max(1.0, _gauge(d_ref[2 * i:2 * i + 2], *axes[i], angle[i]))
                                 for i in range(m)])
        assert obj(d) <= obj(d_feas) + 1e-13 * abs(obj(d_feas))
        np.testing.assert_allclose(F, F_ref, atol=1e-5 * np.abs(F_ref).max() + 1e-9)


def _kkt(q, Cb, axes, angle, F):
    """Independent KKT check: δ ∈ E, F ∥ −∇(δᵀDδ) with δ on the wall where F ≠ 0."""
    d = q + np.einsum("ijab,jb->ia", Cb, F)
    worst = 0.0
    for i in range(len(q)):
        a, b = axes[i]
        u, f = _rot(angle[i]).T @ d[i], _rot(angle[i]).T @ F[i]
        g = np.sqrt((u[0] / a) ** 2 + (u[1] / b) ** 2)
        worst = max(worst, g - 1)
        if np.linalg.norm(f) > 0:
            n = np.array([u[0] / a**2, u[1] / b**2])
            n /= np.linalg.norm(n)
            worst = max(worst, abs(g - 1), np.linalg.norm(f / np.linalg.norm(f) + n))
    return worst


@pytest.mark.parametrize("m", [1, 2, 3])
def test_solver_nonsymmetric_stage_compliance_kkt(m):
    rng = np.random.default_rng(20 + m)
    for _ in range(5):
        Cb = _spd_blocks(m, rng, rotational=0.01)
        axes = np.stack([np.full(m, 1.5), rng.uniform(0.3, 1.5, m)], axis=-1)
        angle = rng.uniform(-3, 3, m)
        q = rng.normal(size=(m, 2)) * 2.5
        F = np.asarray(solve_contact_ellipse(q, Cb, axes, angle))
        assert _kkt(q, Cb, axes, angle, F) < 1e-10
        assert np.asarray(ellipse_contact_residual(q, Cb, axes, angle, F)).max() < 1e-12


@pytest.mark.parametrize("m", [1, 2])
def test_circle_reproduces_solve_contact(m):
    rng = np.random.default_rng(30 + m)
    for rot in (0.0, 0.01):
        Cb = _spd_blocks(m, rng, rotational=rot)
        R = rng.uniform(0.5, 1.5, m)
        q = rng.normal(size=(m, 2)) * 2.0
        angle = rng.uniform(-3, 3, m)  # irrelevant for a circle
        axes = np.stack([R, R], axis=-1)
        F_c = solve_contact(q, Cb, R)
        F_e = solve_contact_ellipse(q, Cb, axes, angle)
        np.testing.assert_allclose(np.asarray(F_e), np.asarray(F_c), rtol=0, atol=1e-12 * np.abs(F_c).max() + 1e-15)
        np.testing.assert_allclose(np.asarray(ellipse_contact_residual(q, Cb, axes, angle, F_c)),
                                   np.asarray(contact_residual(q, jnp.asarray(Cb), jnp.asarray(R), F_c)), atol=1e-14)
        # tangents: q, C and R (both semi-axes move together)
        dC = np.einsum("ij,ab->ijab", rng.normal(size=(m, m)), np.eye(2) + 0.1 * J) * 0.01
        dq, dR = rng.normal(size=q.shape), rng.normal(size=m) * 0.1
        _, t_c = jax.jvp(lambda q, C, R: solve_contact(q, C, R), (q, Cb, R), (dq, dC, dR))
        _, t_e = jax.jvp(lambda q, C, R: solve_contact_ellipse(q, C, jnp.stack([R, R], -1), angle),
                         (q, Cb, R), (dq, dC, dR))
        np.testing.assert_allclose(np.asarray(t_e), np.asarray(t_c), rtol=0, atol=1e-11 * np.abs(t_c).max() + 1e-14)


def test_zero_axes_is_pinned():
    rng = np.random.default_rng(4)
    Cb = _spd_blocks(2, rng)
    q = rng.normal(size=(2, 2))
    F = solve_contact_ellipse(q, Cb, np.zeros((2, 2)), 0.0)
    full = Cb.transpose(0, 2, 1, 3).reshape(4, 4)
    np.testing.assert_allclose(np.asarray(F).reshape(-1), -np.linalg.solve(full, q.reshape(-1)), rtol=1e-12)
    # one pinned, one elliptical: KKT on the elliptical one, δ = 0 on the pinned one
    axes = np.array([[0.0, 0.0], [0.5, 0.2]])
    F = np.asarray(solve_contact_ellipse(q * 3, Cb, axes, 0.4))
    d = q * 3 + np.einsum("ijab,jb->ia", Cb, F)
    np.testing.assert_allclose(d[0], 0.0, atol=1e-13)
    assert np.asarray(ellipse_contact_residual(q * 3, Cb, axes, jnp.full(2, 0.4), F)).max() < 1e-12


def test_segment_no_nan():
    rng = np.random.default_rng(5)
    Cb = _spd_blocks(2, rng)
    axes = np.array([[1.0, 0.0], [0.8, 0.0]])
    f = lambda q, ax: solve_contact_ellipse(q, Cb, ax, 0.3)
    value_and_grads = jax.jit(lambda q, ax: (f(q, ax), jax.grad(lambda q, ax: jnp.sum(f(q, ax)), (0, 1))(q, ax)))
    for q in rng.normal(size=(5, 2, 2)) * 2:
        F, grads = value_and_grads(q, axes)
        assert np.all(np.isfinite(np.asarray(F)))
        assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)
        # residual floor ~ eps·a/κ on the nearly flat side of the clamped segment
        assert np.asarray(ellipse_contact_residual(q, Cb, axes, jnp.full(2, 0.3), F)).max() < 1e-9


@pytest.mark.parametrize("m", [1, 2])
def test_jvp_against_finite_differences(m):
    rng = np.random.default_rng(40 + m)
    Cb = _spd_blocks(m, rng, rotational=0.01)
    axes = np.stack([np.full(m, 1.2), np.full(m, 0.5)], axis=-1)
    angle = rng.uniform(-1, 1, m)
    q = rng.normal(size=(m, 2))
    q = 2.0 * q / np.linalg.norm(q, axis=1, keepdims=True)  # all on the wall, away from switches
    F = np.asarray(solve_contact_ellipse(q, Cb, axes, angle))
    assert np.all(np.linalg.norm(F, axis=1) > 1e-2)
    # the compliance enters through its αI + βJ block structure: perturb (α, β)
    blocks = lambda ab: jnp.einsum("ij,ab->ijab", ab[0], jnp.eye(2)) + jnp.einsum("ij,ab->ijab", ab[1], J)
    ab = np.stack([Cb[:, :, 0, 0], Cb[:, :, 1, 0]])
    f = lambda q, ab, ax, an: solve_contact_ellipse(q, blocks(ab), ax, an)
    check_grads(f, (q, ab, axes, angle), order=1, modes=("fwd", "rev"), eps=1e-6, atol=1e-6, rtol=1e-6)


def test_finite_gradients_at_zero_gap_and_zero_force():
    Cb = isotropic_compliance(jnp.array([[0.05, 0.02], [0.02, 0.08]]))
    axes = jnp.array([[1.0, 0.4], [0.8, 0.8]])
    angle = jnp.array([0.3, 0.0])
    on_wall = jnp.stack([jnp.asarray(_rot(0.3) @ np.array([0.0, 0.4])), jnp.array([0.8, 0.0])])
    loss = lambda q, ax, an: jnp.sum(solve_contact_ellipse(q, Cb, ax, an) ** 2) + jnp.sum(
        solve_contact_ellipse(q, Cb, ax, an))
    grad = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))
    for q in (jnp.zeros((2, 2)), on_wall, (1.0 + 1e-12) * on_wall):
        for g in grad(q, axes, angle):
            assert np.all(np.isfinite(np.asarray(g)))
    g = grad(jnp.zeros((2, 2)), jnp.zeros((2, 2)), angle)  # pinned, zero force
    assert all(np.all(np.isfinite(np.asarray(x))) for x in g)


def test_first_contact_along_short_axis():
    c = 0.05
    a, b, psi = 2e-3, 1e-3, 0.4
    phis = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    solve = jax.jit(jax.vmap(lambda q: solve_contact_ellipse(q[None], [[c]], jnp.array([a, b]), psi)[0]))

    def touching(r):
        Q = r * np.stack([np.cos(psi + phis), np.sin(psi + phis)], -1)
        return np.linalg.norm(np.asarray(solve(Q)), axis=1) > 0

    assert not touching(0.999 * b).any()
    hit = touching(1.001 * b)
    assert hit.any()  # first contact just above r = b, only around the short axis
    off = np.abs(np.angle(np.exp(2j * (phis[hit] - np.pi / 2)))) / 2  # angle to the short axis, mod π
    assert np.all(off < 0.1)
    assert not touching(0.999 * a)[[0, 36]].any()  # along the long axis: free up to r = a
    assert touching(1.001 * a)[[0, 36]].all()
    # with the real BHA compliance (two non-ideal stabilizers, the second one far from the wall)
    from bpm_jax import contact_compliance
    C = np.asarray(contact_compliance((1.0, 1.0, 1.0)))
    for phi, r_first in ((np.pi / 2, b), (0.0, a)):
        e = np.array([np.cos(psi + phi), np.sin(psi + phi)])
        for r, touch in ((0.999 * r_first, False), (1.001 * r_first, True)):
            F = np.asarray(solve_contact_ellipse(np.stack([r * e, np.zeros(2)]), C, [[a, b], [5e-3, 5e-3]], psi))
            assert (np.linalg.norm(F[0]) > 0) == touch
    # the free set is the ellipse itself
    r_wall = 1 / np.sqrt(np.cos(phis) ** 2 / a**2 + np.sin(phis) ** 2 / b**2)
    Q_in = 0.999 * r_wall[:, None] * np.stack([np.cos(psi + phis), np.sin(psi + phis)], -1)
    assert not np.any(np.asarray(solve(Q_in)))
    assert np.all(np.linalg.norm(np.asarray(solve(Q_in * 1.002 / 0.999)), axis=1) > 0)


def test_rotation_invariance():
    rng = np.random.default_rng(6)
    Cb = _spd_blocks(3, rng, rotational=0.01)  # αI + βJ blocks commute with rotations
    axes = np.stack([np.full(3, 1.0), rng.uniform(0.3, 1.0, 3)], -1)
    angle = rng.uniform(-3, 3, 3)
    q = rng.normal(size=(3, 2)) * 2
    F = np.asarray(solve_contact_ellipse(q, Cb, axes, angle))
    for th in (0.7, -2.0, np.pi):
        Rt = _rot(th)
        F_rot = np.asarray(solve_contact_ellipse(q @ Rt.T, Cb, axes, angle + th))
        np.testing.assert_allclose(F_rot, F @ Rt.T, atol=1e-12 * np.abs(F).max())
    # ψ and ψ + π are the same ellipse
    np.testing.assert_allclose(np.asarray(solve_contact_ellipse(q, Cb, axes, angle + np.pi)), F, atol=1e-12)


def test_vmap_jit_float32_and_warm_start():
    rng = np.random.default_rng(7)
    Cb = _spd_blocks(2, rng, rotational=0.01)
    axes = jnp.array([[1.0, 0.5], [0.9, 0.6]])
    angle = jnp.array([0.2, -0.5])
    Q = rng.normal(size=(6, 2, 2)) * 2
    batched = jax.vmap(lambda q, an: solve_contact_ellipse(q, Cb, axes, an))(Q, jnp.stack([angle] * 6))
    loop = np.stack([np.asarray(solve_contact_ellipse(q, Cb, axes, angle)) for q in Q])
    np.testing.assert_allclose(np.asarray(batched), loop, atol=1e-13)
    # warm start from the solution stays there
    F = solve_contact_ellipse(Q[0], Cb, axes, angle)
    np.testing.assert_allclose(np.asarray(solve_contact_ellipse(Q[0], Cb, axes, angle, F)), np.asarray(F), atol=1e-13)
    # float32 in, float32 out, converged to float32 accuracy; circle agrees with solve_contact
    q32 = jnp.asarray(Q[1], jnp.float32)
    C32, ax32, an32 = jnp.asarray(Cb, jnp.float32), axes.astype(jnp.float32), angle.astype(jnp.float32)
    F32 = solve_contact_ellipse(q32, C32, ax32, an32)
    assert F32.dtype == jnp.float32
    assert float(jnp.max(ellipse_contact_residual(q32, C32, ax32, an32, F32))) < 1e-5
    F64 = np.asarray(solve_contact_ellipse(Q[1], Cb, axes, angle))
    np.testing.assert_allclose(np.asarray(F32), F64, atol=1e-4 * np.abs(F64).max())
    R32 = jnp.array([0.8, 0.7], jnp.float32)
    np.testing.assert_allclose(np.asarray(solve_contact_ellipse(q32, C32, jnp.stack([R32, R32], -1), an32)),
                               np.asarray(solve_contact(q32, C32, R32)), atol=1e-5 * float(jnp.abs(F32).max()))


def test_support_function_and_validation():
    F = jnp.array([[0.3, -0.4], [0.0, 0.0]])
    v, h = ellipse_support(F, jnp.array([[2.0, 2.0], [1.0, 0.5]]), jnp.array([0.1, 0.2]))
    np.testing.assert_allclose(np.asarray(v[0]), 2.0 * np.array([0.3, -0.4]) / 0.5, rtol=1e-14)
    np.testing.assert_allclose(np.asarray(h), [1.0, 0.0], rtol=1e-14)
    # h_E(F) = max over the boundary of xᵀF
    th = np.linspace(0, 2 * np.pi, 200001)
    pts = (_rot(0.2) @ np.stack([1.0 * np.cos(th), 0.5 * np.sin(th)])).T
    f = np.array([0.7, -0.2])
    _, h = ellipse_support(f, jnp.array([1.0, 0.5]), 0.2)
    np.testing.assert_allclose(float(h), (pts @ f).max(), rtol=1e-9)
    with pytest.raises(ValueError, match="a ≥ b"):
        solve_contact_ellipse(np.ones((1, 2)), [[0.1]], [[1.0, 2.0]], 0.0)
    with pytest.raises(ValueError, match="≥ 0"):
        solve_contact_ellipse(np.ones((1, 2)), [[0.1]], [[1.0, -0.1]], 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        project_ellipse(np.ones(2), 1.0, 0.5, np.nan)
