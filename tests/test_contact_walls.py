"""The one contact solver with every wall (issue 14): smoothing now composes with
ellipses and clearance profiles.

The smoothed elliptical law is checked against an independent solve: SciPy
minimising the convex energy it is the optimality condition of, written here
from the formula (no bpm_jax code), and against the limits it must reach (the
smoothed circle for a = b, the hard ellipse as μ → 0).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import optimize

import bpm_jax as bpm
from bpm_jax.contact import Circle, Ellipse, Smoothed, residual, solve

jax.config.update("jax_enable_x64", True)


def _energy_solution(q, C, axes, angle, mu):
    """argmin ½FᵀCF + qᵀF + Σ φ(h_i(F_i)), φ(h) = h − ρ log(1 + h/ρ), ρ = μ a_i, with
    h_i(F) = sqrt(Fᵀ M_i F): symmetric C only (an energy exists)."""
    m = q.shape[0]
    Ms = []
    for (a, b), t in zip(axes, angle):
        R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
        Ms.append(R @ np.diag([a * a, b * b]) @ R.T)
    rho = mu * axes[:, 0]
    Cf = np.kron(C, np.eye(2))

    def energy(x):
        F = x.reshape(m, 2)
        val = 0.5 * x @ Cf @ x + q.ravel() @ x
        grad = Cf @ x + q.ravel()
        g = np.zeros((m, 2))
        for i in range(m):
            h = np.sqrt(F[i] @ Ms[i] @ F[i] + 1e-300)
            val += h - rho[i] * np.log1p(h / rho[i])
            g[i] = Ms[i] @ F[i] / (h + rho[i])
        return val, grad + g.ravel()

    x0 = -np.linalg.solve(Cf, q.ravel())
    out = optimize.minimize(energy, x0, jac=True, method="BFGS", options=dict(gtol=1e-14, maxiter=10000))
    return out.x.reshape(m, 2)


@pytest.mark.parametrize("m", [1, 2, 3])
def test_smoothed_ellipse_matches_an_independent_energy_minimisation(m):
    rng = np.random.default_rng(10 + m)
    S = rng.normal(size=(m, m))
    C = S @ S.T / m + 0.5 * np.eye(m)
    q = rng.normal(size=(m, 2))
    a = 0.3 + 0.7 * rng.random(m)
    axes = np.stack([a, a * (0.2 + 0.7 * rng.random(m))], -1)
    angle = rng.normal(size=m)
    mu = 0.05
    ref = _energy_solution(q, C, axes, angle, mu)
    F = bpm.solve_contact_ellipse(q, C, axes, angle, smoothing=mu)
    np.testing.assert_allclose(F, ref, atol=1e-7)
    res = bpm.ellipse_contact_residual(q, C, axes, angle, F, smoothing=mu)
    assert float(jnp.max(res)) < 1e-13


def test_smoothed_ellipse_limits():
    rng = np.random.default_rng(4)
    m = 3
    S = rng.normal(size=(m, m))
    C = jnp.asarray(S @ S.T / m + 0.5 * np.eye(m))
    q = jnp.asarray(rng.normal(size=(m, 2)))
    R = jnp.array([0.4, 0.0, 0.7])
    # a = b: exactly the smoothed circle, values and tangents
    circ = lambda q: bpm.solve_contact(q, C, R, smoothing=0.03)
    ell = lambda q: bpm.solve_contact_ellipse(q, C, jnp.stack([R, R], -1), jnp.array([0.3, 1.0, -2.0]),
                                              smoothing=0.03)
    (F1, dF1), (F2, dF2) = (jax.jvp(f, (q,), (jnp.ones_like(q),)) for f in (circ, ell))
    np.testing.assert_allclose(F2, F1, atol=1e-13)
    np.testing.assert_allclose(dF2, dF1, atol=1e-12)
    # μ → 0: the hard ellipse, error O(μ)
    axes = jnp.stack([R + 0.2, 0.5 * R + 0.1], -1)
    ang = jnp.array([0.3, 1.0, -2.0])
    hard = bpm.solve_contact_ellipse(q, C, axes, ang)
    errs = [float(jnp.max(jnp.abs(bpm.solve_contact_ellipse(q, C, axes, ang, smoothing=mu) - hard)))
            for mu in (1e-2, 1e-3, 1e-4)]
    assert errs[0] > 5 * errs[1] > 25 * errs[2], errs
    assert errs[-1] < 1e-3


def test_one_solver_tangent_is_the_finite_difference_for_every_wall():
    rng = np.random.default_rng(7)
    m = 3
    S = rng.normal(size=(m, m))
    C = jnp.asarray(S @ S.T / m + 0.5 * np.eye(m))
    Cb = C[:, :, None, None] * jnp.eye(2)
    Cb = Cb + 0.02 * jnp.einsum("ij,ab->ijab", jnp.eye(m), jnp.array([[0.0, -1.0], [1.0, 0.0]]))  # a stage-like J part
    q = jnp.asarray(rng.normal(size=(m, 2)))
    walls = {
        "circle": Circle(jnp.array([0.4, 0.2, 0.7])),
        "ellipse": Ellipse(jnp.array([[0.5, 0.2], [0.3, 0.3], [0.9, 0.4]]), jnp.array([0.2, 0.0, 1.3])),
    }
    walls["smooth circle"] = Smoothed(walls["circle"], jnp.asarray(0.05))
    walls["smooth ellipse"] = Smoothed(walls["ellipse"], jnp.asarray(0.05))
    dq = jnp.asarray(rng.normal(size=(m, 2)))
    eps = 1e-6

    # one compiled program per wall type (the wall is an argument): value, tangents and
    # the central differences of the offsets and of the wall geometry (clearances /
    # axes / μ, by the same rule), all in one call, the solves batched (two solver
    # instances in the program, not six: the compile is most of this test's time)
    @jax.jit
    def check(wall):
        dwall = jax.tree_util.tree_map(lambda x: 0.1 * jnp.ones_like(x), wall)
        h = lambda x, t: solve(jax.tree_util.tree_map(lambda w, d: w + t * d, wall, dwall), x, Cb,
                               jnp.zeros_like(x), 2, 10)
        t0 = jnp.zeros(())
        tangents = (jnp.stack([dq, jnp.zeros_like(dq)]), jnp.array([0.0, 1.0]))
        F, (dF, dG) = jax.vmap(lambda tq, tt: jax.jvp(h, (q, t0), (tq, tt)), out_axes=(None, 0))(*tangents)
        xs = jnp.stack([q + eps * dq, q - eps * dq, q, q])
        ts = jnp.array([0.0, 0.0, eps, -eps])
        Fs = jax.vmap(h)(xs, ts)
        fd, fdg = (Fs[0] - Fs[1]) / (2 * eps), (Fs[2] - Fs[3]) / (2 * eps)
        return jnp.max(residual(wall, q, Cb, F)), dF, fd, dG, fdg

    for name, wall in walls.items():
        res, dF, fd, dG, fdg = check(wall)
        assert float(res) < 1e-13, name
        np.testing.assert_allclose(dF, fd, atol=1e-6, err_msg=name)
        np.testing.assert_allclose(dG, fdg, atol=1e-6, err_msg=name)


BASE = dict(segments=(1.0, 1.0, 1.0), eta_pi=0.3, walk=0.1, flip=0.05, weight=0.01)
RSS = bpm.rss_step(1.0, (0.02, 0.006))


def test_smoothing_with_ellipses_and_profiles_in_the_rollout():
    p = bpm.Params(clearance=(0.01, 0.008), **BASE)
    circ = bpm.simulate(p, RSS, 8.0, 20, contact_smoothing=1e-3)
    # a = b ellipses and a constant profile: the smoothed circle
    for kw in (dict(params=p.replace(clearance_minor=(0.01, 0.008), clearance_angle=(0.4, -1.0))),
               dict(params=p, clearance_profile=bpm.ClearanceProfile.constant(jnp.array([0.01, 0.008])))):
        q = kw.pop("params")
        tr = bpm.simulate(q, RSS, 8.0, 20, contact_smoothing=1e-3, **kw)
        np.testing.assert_allclose(tr.contact_force, circ.contact_force, atol=1e-12)
        np.testing.assert_allclose(tr.hole_direction, circ.hole_direction, atol=1e-13)
    # a real ellipse: tends to the hard ellipse as μ → 0, residual of the smoothed law tiny
    pe = p.replace(clearance=(0.012, 0.008), clearance_minor=(0.004, 0.006), clearance_angle=(0.4, -1.0))
    hard = bpm.simulate(pe, RSS, 8.0, 20)
    assert float(jnp.max(jnp.abs(hard.contact_force))) > 0
    errs = []
    for mu in (1e-3, 1e-4, 1e-5):
        tr = bpm.simulate(pe, RSS, 8.0, 20, contact_smoothing=mu)
        assert float(jnp.max(tr.ncp_residual)) < 1e-12
        errs.append(float(jnp.max(jnp.abs(tr.hole_direction - hard.hole_direction))))
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-2 * float(jnp.max(jnp.abs(hard.hole_direction))), errs


def test_smoothed_profile_gradient_is_the_finite_difference():
    p = bpm.Params(clearance=(0.01, 0.008), **BASE, tilt_limit=0.015)
    prof = lambda w: bpm.ClearanceProfile.washout(jnp.array([0.006, 0.005]), 2.0, 3.0, w, spacing=0.25,
                                                  length=8.0, minor_enlargement=0.5 * w, angle=0.3)

    def loss(w, mu):
        tr = bpm.simulate(p, RSS, 5.0, 20, clearance_profile=prof(w), contact_smoothing=mu)
        return jnp.sum(tr.bit_tilt[-1] ** 2) + tr.hole_inclination[-1]

    f = jax.jit(loss)
    g = jax.grad(loss, argnums=(0, 1))(0.004, 1e-3)
    eps = 1e-7
    fd_w = (f(0.004 + eps, 1e-3) - f(0.004 - eps, 1e-3)) / (2 * eps)
    fd_mu = (f(0.004, 1e-3 + eps) - f(0.004, 1e-3 - eps)) / (2 * eps)
    assert np.isfinite(g[0]) and np.isfinite(g[1]) and g[0] != 0 and g[1] != 0
    np.testing.assert_allclose(g[0], fd_w, rtol=1e-5)
    np.testing.assert_allclose(g[1], fd_mu, rtol=1e-5)
