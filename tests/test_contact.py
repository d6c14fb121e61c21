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
