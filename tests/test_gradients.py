"""Gradients through `simulate`: transformation invariance, forward vs reverse mode,
checkpointed rollouts, and the smoothed contact law."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import bpm_jax as bpm
from bpm_jax._rollout import _chunk_size
from bpm_jax.contact import isotropic_compliance

# Transformation checks on a BHA with a single (ideal) stabilizer: cheap to compile, and
# still delays, the stiff bit law, gravity, walk and flip. Gradients through the contact
# solve inside rollouts are checked against finite differences in test_simulate.py, and
# under vmap / jax.checkpoint at the solver level below.
P = bpm.Params(segments=(1.0,), rss_position=0.3, eta_pi=0.3, epsilon=0.1, walk=0.1, flip=-0.05,
               weight=2.45e-3, clearance=())
SPU, L = 10, 4.0
N = int(L * SPU)
BREAKS = jnp.array([1.0, 2.5])
SCHED = jnp.array([[0.0, 0.0], [2e-2, 1e-2], [-1e-2, 1.5e-2]])


def loss(eta, sched_forces, step_forces, checkpoint=None):
    """Piecewise schedule plus a per-step perturbation, both differentiated."""
    f = bpm.per_step_forces(bpm.rss_piecewise(BREAKS, sched_forces), N, 1.0 / SPU, jnp.float64) + step_forces
    tr = bpm.simulate(P.replace(eta_pi=eta), f, L, SPU, checkpoint=checkpoint, initial_inclination=0.3)
    return jnp.sum(tr.hole_inclination ** 2) + jnp.sum(tr.xi * tr.hole_azimuth_arc) + jnp.sum(tr.bit_tilt ** 2)


GRAD = jax.jit(jax.grad(loss, argnums=(0, 1, 2)), static_argnames="checkpoint")


def batch(B=3, seed=0):
    rng = np.random.default_rng(seed)
    etas = jnp.asarray(rng.uniform(0.25, 0.6, B))
    sched = jnp.asarray(SCHED[None] * rng.uniform(0.5, 1.5, (B, 1, 1)))
    steps = jnp.asarray(rng.normal(size=(B, N, 2)) * 2e-3)
    return etas, sched, steps


def loop_grads(etas, sched, steps):
    gs = [GRAD(etas[b], sched[b], steps[b]) for b in range(etas.shape[0])]
    return [np.stack([np.asarray(g[k]) for g in gs]) for k in range(3)]


def assert_trees_close(a, b, rtol):
    for x, y in zip(a, b):
        x, y = np.asarray(x), np.asarray(y)
        np.testing.assert_allclose(x, y, rtol=rtol, atol=rtol * np.abs(y).max())


def test_vmap_of_grad_equals_grad_in_a_loop():
    args = batch()
    vg = jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1, 2))))(*args)
    assert_trees_close(vg, loop_grads(*args), rtol=1e-10)


def test_grad_of_vmapped_sum_equals_per_case_grads():
    args = batch(seed=1)
    total = jax.jit(jax.grad(lambda *a: jnp.sum(jax.vmap(loss)(*a)), argnums=(0, 1, 2)))(*args)
    assert_trees_close(total, loop_grads(*args), rtol=1e-10)


def test_forward_mode_equals_reverse_mode():
    etas, sched, steps = batch(seed=2)
    fwd = jax.jit(jax.jacfwd(loss, argnums=(0, 1, 2)))(etas[0], sched[0], steps[0])
    rev = GRAD(etas[0], sched[0], steps[0])
    assert_trees_close(fwd, rev, rtol=1e-10)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in rev)
    assert np.abs(np.asarray(rev[1])).min() > 0  # every schedule force matters


def test_checkpointed_rollout_is_bit_identical_and_has_the_same_gradient():
    rss = bpm.rss_piecewise(BREAKS, SCHED)
    plain = bpm.simulate(P, rss, L, SPU)
    chunked = bpm.simulate(P, rss, L, SPU, checkpoint=7)  # 5 chunks of 7 and a remainder of 5
    for a, b in zip(jax.tree_util.tree_leaves(plain), jax.tree_util.tree_leaves(chunked)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    etas, sched, steps = batch(seed=3)
    assert_trees_close(GRAD(etas[0], sched[0], steps[0], checkpoint=8), GRAD(etas[0], sched[0], steps[0]),
                       rtol=1e-11)


def test_checkpoint_option_validation():
    assert _chunk_size(None, 100) is None and _chunk_size(True, 100) == 10 and _chunk_size(7, 100) == 7
    assert _chunk_size(True, 160000) == 400 and _chunk_size(True, 97) == 10  # 97 is prime
    for bad in (0, -3, 2.5, "yes"):
        with pytest.raises(ValueError, match="checkpoint"):
            bpm.simulate(P, bpm.rss_piecewise(BREAKS, SCHED), L, SPU, checkpoint=bad)


def test_contact_tangent_under_vmap_and_checkpoint():
    # the custom_jvp of the contact solve batched, and inside jax.checkpoint (as in a
    # checkpointed rollout), on and off the wall
    rng = np.random.default_rng(4)
    C = jnp.asarray(bpm.contact_compliance((1.0, 1.0)))
    R = jnp.asarray([1e-3])
    f = lambda q, R: jnp.sum(bpm.solve_contact(q, C, R) ** 2 * jnp.array([[1.0, 2.0]])) + jnp.sum(R)
    qs = jnp.asarray(rng.normal(size=(8, 1, 2)) * 1.5e-3)
    g = jax.jit(jax.grad(f, argnums=(0, 1)))
    g_loop = [np.stack([np.asarray(g(q, R)[k]) for q in qs]) for k in range(2)]
    g_vmap = jax.jit(jax.vmap(jax.grad(f, argnums=(0, 1)), in_axes=(0, None)))(qs, R)
    g_ckpt = jax.jit(jax.vmap(jax.grad(jax.checkpoint(f), argnums=(0, 1)), in_axes=(0, None)))(qs, R)
    for k in range(2):
        np.testing.assert_allclose(np.asarray(g_vmap[k]), g_loop[k], rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(np.asarray(g_ckpt[k]), g_loop[k], rtol=1e-12, atol=1e-18)
    on = np.linalg.norm(np.asarray(qs[:, 0]), axis=-1) > 1e-3
    assert 0 < on.sum() < len(on)


# -- smoothed contact ----------------------------------------------------------------------
C1 = float(bpm.contact_compliance((1.0, 1.0))[0, 0])
C2 = jnp.asarray(bpm.contact_compliance((1.0, 1.0, 1.0)))
MUS = (1e-4, 1e-5, 1e-6, 1e-7)


@pytest.mark.parametrize(
    "q, R, C, kind",
    [
        ([[3e-3, 4e-3]], [1e-3], [[C1]], "wall"),
        ([[1e-4, 2e-4]], [1e-3], [[C1]], "free"),
        ([[1.0001e-3, 0.0]], [1e-3], [[C1]], "just on the wall"),
    ],
)
def test_smoothed_contact_converges_to_the_exact_law(q, R, C, kind):
    q, R = np.asarray(q), np.asarray(R)
    exact = np.asarray(bpm.solve_contact(q, C, R))
    Cb = isotropic_compliance(jnp.asarray(C))
    errs = []
    for mu in MUS:
        F = bpm.solve_contact(q, C, R, smoothing=mu)
        assert float(jnp.max(bpm.contact_residual(q, Cb, jnp.asarray(R), F, smoothing=mu))) < 1e-15
        errs.append(np.abs(np.asarray(F) - exact).max())
    errs = np.array(errs)
    if kind == "just on the wall":
        assert errs[-1] < 2 * np.sqrt(MUS[-1] * R[0] / C1), (kind, errs)
    else:
        assert errs[-1] < 1e-4 * max(np.abs(exact).max(), 1e-3), (kind, errs)
    # O(μ) away from a switch, O(sqrt μ) at one
    rate = 10 ** 0.4 if kind == "just on the wall" else 8.0
    assert np.all(errs[1:] <= errs[:-1] / rate + 1e-300), (kind, errs)


def test_smoothed_single_contact_with_rotated_block_solves_the_soft_law():
    a, b = 0.3, 0.07  # stage compliances are a I + b J
    block = jnp.array([[[[a, -b], [b, a]]]])
    for q in ([[4e-3, -1e-3]], [[9e-4, 3e-4]], [[0.0, 0.0]]):
        F = bpm.solve_contact(jnp.asarray(q), block, [1e-3], smoothing=2e-5)
        assert float(bpm.contact_residual(jnp.asarray(q), block, jnp.array([1e-3]), F, smoothing=2e-5)[0]) < 1e-16


def test_smoothed_iterative_contact_converges_and_differentiates():
    # two stabilizers (Gauss–Seidel sweeps and Newton on the smooth residual), one on
    # the wall and one free; the implicit tangent against central differences
    q = jnp.asarray([[3e-3, 1e-3], [1e-4, 0.0]])
    R = jnp.asarray([1e-3, 1e-2])
    exact = np.asarray(bpm.solve_contact(q, C2, R))
    jvp = jax.jit(lambda q, mu, dq, dmu: jax.jvp(lambda a, b: bpm.solve_contact(a, C2, R, smoothing=b),
                                                 (q, mu), (dq, dmu)))
    zq, zm = jnp.zeros_like(q), jnp.asarray(0.0)
    errs = []
    for mu in MUS:
        F, _ = jvp(q, jnp.asarray(mu), zq, zm)
        res = bpm.contact_residual(q, isotropic_compliance(C2), R, F, smoothing=mu)
        assert float(jnp.max(res)) < 1e-15
        errs.append(np.abs(np.asarray(F) - exact).max())
    assert errs[-1] < 1e-4 * np.abs(exact).max() and np.all(np.diff(np.log10(errs)) < -0.9), errs
    v, vm = jnp.asarray([[1.0, -0.5], [0.3, 2.0]]) * 1e-3, jnp.asarray(2e-6)
    x = (jnp.asarray([[3e-3, 1e-3], [9e-4, 2e-4]]), jnp.asarray(1e-5))
    _, t = jvp(*x, v, vm)
    e = 1e-6
    fd = (jvp(x[0] + e * v, x[1] + e * vm, zq, zm)[0] - jvp(x[0] - e * v, x[1] - e * vm, zq, zm)[0]) / (2 * e)
    np.testing.assert_allclose(np.asarray(t), np.asarray(fd), rtol=1e-6, atol=1e-12)


def test_smoothed_contact_derivatives_one_stabilizer():
    # forward and reverse: at the exact law's switch point, and centred
    check_grads(lambda q, R: bpm.solve_contact(q, [[C1]], R, smoothing=1e-5),
                (jnp.asarray([[1e-3, 0.0]]), jnp.asarray([1e-3])), order=1, modes=("fwd", "rev"), eps=1e-10, rtol=1e-5)
    g = jax.grad(lambda q: jnp.sum(bpm.solve_contact(q, [[C1]], [1e-3], smoothing=1e-5)))(jnp.zeros((1, 2)))
    assert np.all(np.isfinite(np.asarray(g))) and float(g[0, 0]) < 0


def test_smoothed_contact_gradient_is_continuous_across_a_switch():
    # |q| crosses R = 1e-3: the exact dF/dq jumps from 0 to −1/c, the smoothed one does not
    s = jnp.linspace(0.9e-3, 1.1e-3, 2001)

    def dF(mu):
        f = lambda x: bpm.solve_contact(jnp.stack([x, 0.0])[None], [[C1]], [1e-3], smoothing=mu)[0, 0]
        return np.asarray(jax.vmap(jax.grad(f))(s))

    exact = np.asarray(jax.vmap(jax.grad(lambda x: bpm.solve_contact(jnp.stack([x, 0.0])[None], [[C1]],
                                                                      [1e-3])[0, 0]))(s))
    jump = 1.0 / C1
    assert np.abs(np.diff(exact)).max() == pytest.approx(jump, rel=1e-12)  # one-sided: a step
    far = np.abs(np.asarray(s) - 1e-3) > 6e-5
    for mu, tol in ((1e-6, 0.1), (1e-7, 0.01)):
        d = dF(mu)
        # tends to the exact derivative away from the switch, continuous across it
        assert np.abs(d - exact)[far].max() < tol * jump
        assert np.abs(np.diff(d)).max() < 0.01 * jump


def test_smoothed_simulation_tends_to_the_exact_one():
    # the seed's Fig. 3.3.1 schedule, shortened (the configuration of test_inverse.py)
    p = bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.5, epsilon=0.1, weight=2.45e-3,
                   clearance=1e-3)
    rss = bpm.rss_piecewise((5.0, 10.0, 15.0), [(2e-3, -3e-3), (1e-3, -1.5e-3), (-1e-3, 1.5e-3), (0.0, 0.0)])
    ref = bpm.simulate(p, rss, 20.0, 10)
    on = np.linalg.norm(np.asarray(ref.contact_force[:, 0]), axis=-1) > 0
    assert 0.1 < on.mean() < 0.95  # the stabilizer goes onto the wall and leaves it
    exact = np.asarray(ref.hole_direction)
    sim = jax.jit(lambda mu: bpm.simulate(p, rss, 20.0, 10, contact_smoothing=mu))
    errs = []
    for mu in MUS:
        tr = sim(mu)
        assert float(jnp.max(tr.ncp_residual)) < 1e-14
        errs.append(np.abs(np.asarray(tr.hole_direction) - exact).max())
    assert np.all(np.diff(errs) < 0) and errs[-1] < 2e-3 * np.abs(exact).max(), errs
    with pytest.raises(ValueError, match="contact_smoothing"):
        bpm.simulate(p, rss, 20.0, 10, contact_smoothing=0.0)
    with pytest.raises(ValueError, match="contact_smoothing"):
        bpm.simulate(p, rss, 20.0, 10, contact_smoothing=-1e-5)
