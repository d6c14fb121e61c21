import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bpm_jax._profile import ClearanceProfile, stabilizer_clearances
from bpm_jax.contact import solve_contact_ellipse


def _random_profile(kind="linear", K=9, m=3, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.uniform(1.0, 3.0, (K, m)) * 1e-3
    b = a * rng.uniform(0.3, 1.0, (K, m))
    ang = rng.uniform(-1.0, 1.0, (K, m))
    return ClearanceProfile(a, b, ang, origin=-0.5, spacing=0.25, kind=kind), (a, b, ang)


def test_linear_lookup_matches_numpy_interp():
    prof, (a, b, ang) = _random_profile()
    xs = np.linspace(-1.5, 2.5, 97)  # beyond both ends: first/last sample hold
    grid = -0.5 + 0.25 * np.arange(9)
    axes, angle = prof.at(xs)
    assert axes.shape == (97, 3, 2) and angle.shape == (97, 3)
    for i in range(3):
        np.testing.assert_allclose(axes[:, i, 0], np.interp(xs, grid, a[:, i]), rtol=1e-13)
        np.testing.assert_allclose(axes[:, i, 1], np.interp(xs, grid, b[:, i]), rtol=1e-13)
        np.testing.assert_allclose(angle[:, i], np.interp(xs, grid, ang[:, i]), rtol=1e-12, atol=1e-15)


def test_step_lookup_is_zero_order_hold():
    prof, (a, _, _) = _random_profile("step")
    grid = -0.5 + 0.25 * np.arange(9)
    xs = np.concatenate([grid, grid + 0.1, [-3.0, 9.0]])
    k = np.clip(np.searchsorted(grid, xs, side="right") - 1, 0, 8)
    np.testing.assert_array_equal(np.asarray(prof.at(xs)[0][:, :, 0]), a[k])


def test_constant_and_shared_columns():
    prof = ClearanceProfile.constant([1e-3, 2e-3], minor=[5e-4, 2e-3], angle=[0.3, 0.0])
    axes, angle = prof.at(jnp.array([-10.0, 0.0, 123.0]))
    np.testing.assert_array_equal(np.asarray(axes[:, 0]), [[1e-3, 5e-4]] * 3)
    np.testing.assert_array_equal(np.asarray(angle[:, 0]), [0.3] * 3)
    shared = ClearanceProfile.from_samples([0.0, 1.0, 2.0], [1e-3, 2e-3, 1e-3])  # (K,): all stabilizers
    axes, _ = stabilizer_clearances(shared, 1.5, jnp.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(np.asarray(axes[:, 0]), [1.5e-3, 2e-3, 1.5e-3], rtol=1e-13)
    np.testing.assert_allclose(np.asarray(axes[:, 1]), np.asarray(axes[:, 0]))  # minor defaults to major


def test_washout_constructor():
    prof = ClearanceProfile.washout([1e-3, 2e-3], start=1.0, end=2.0, enlargement=5e-4, spacing=0.25,
                                    minor_enlargement=0.0, angle=0.4)
    xi = np.asarray(prof.depths)
    assert xi[0] == 0.0 and xi[-1] >= 3.0
    inside = (xi >= 1.0) & (xi < 2.0)
    np.testing.assert_allclose(np.asarray(prof.major), np.array([1e-3, 2e-3]) + 5e-4 * inside[:, None])
    np.testing.assert_allclose(np.asarray(prof.minor), np.broadcast_to([1e-3, 2e-3], prof.minor.shape))
    np.testing.assert_allclose(np.asarray(prof.angle), 0.4)
    axes, _ = prof.at(jnp.array([0.99, 1.0, 1.99, 2.0]))
    np.testing.assert_allclose(np.asarray(axes[:, 0, 0]), [1e-3, 1.5e-3, 1.5e-3, 1e-3])


@pytest.mark.parametrize("bad, match", [
    (dict(major=[[1e-3, 1e-3]], minor=[[2e-3, 1e-3]]), "major semi-axis must be ≥ minor"),
    (dict(major=[1e-3], minor=[-1e-4]), "minor semi-axis must be ≥ 0"),
    (dict(major=[np.nan]), "non-finite"),
    (dict(major=[1e-3, 1e-3], spacing=0.0), "spacing"),
    (dict(major=[1e-3], kind="cubic"), "kind"),
    (dict(major=[1e-3, 1e-3], minor=[1e-3]), "samples"),
    (dict(major=np.ones((2, 3)) * 1e-3, minor=np.ones((2, 2)) * 1e-3), "columns"),
])
def test_validation_errors(bad, match):
    with pytest.raises(ValueError, match=match):
        ClearanceProfile(**bad)


def test_from_samples_validation():
    with pytest.raises(ValueError, match="increasing"):
        ClearanceProfile.from_samples([0.0, 2.0, 1.0], [1e-3] * 3)
    with pytest.raises(ValueError, match="uniformly spaced"):
        ClearanceProfile.from_samples([0.0, 1.0, 3.0], [1e-3] * 3)
    with pytest.raises(ValueError, match="samples"):
        ClearanceProfile.from_samples([0.0, 1.0, 2.0], [1e-3] * 2)
    with pytest.raises(ValueError, match="end"):
        ClearanceProfile.washout(1e-3, start=2.0, end=1.0, enlargement=1e-3, spacing=0.1)
    with pytest.raises(ValueError, match="positions"):
        stabilizer_clearances(_random_profile(m=3)[0], 0.0, jnp.zeros(2))


def test_jit_vmap_grad_over_values():
    prof, (a, b, ang) = _random_profile(m=2)
    scaled = lambda k: ClearanceProfile(k * a, k * b, ang, origin=-0.5, spacing=0.25)
    pos = jnp.array([0.3, 1.1])
    f = jax.jit(lambda p, x: stabilizer_clearances(p, x, pos)[0])
    # tracers pass validation; no retrace for new values
    out = f(prof, 0.7)
    out2 = f(scaled(2.0), 0.7)
    np.testing.assert_allclose(np.asarray(out2), 2 * np.asarray(out), rtol=1e-13)
    assert f._cache_size() == 1
    # vmap over a batch of profiles and over depths
    batch = jax.tree_util.tree_map(lambda *v: jnp.stack(v), scaled(1.0), scaled(2.0), scaled(3.0))
    bo = jax.vmap(f, in_axes=(0, None))(batch, 0.7)
    np.testing.assert_allclose(np.asarray(bo), np.asarray(out)[None] * np.array([1, 2, 3])[:, None, None], rtol=1e-13)
    xo = jax.vmap(f, in_axes=(None, 0))(prof, jnp.array([0.7, 1.2]))
    np.testing.assert_allclose(np.asarray(xo[0]), np.asarray(out), rtol=1e-14)
    # gradient w.r.t. the samples: the interpolation weights
    g = jax.grad(lambda p: f(p, 0.7)[0, 0])(prof)
    s = (0.7 - 0.3 - (-0.5)) / 0.25  # stabilizer 0 at depth 0.4 → between samples 3 and 4
    expect = np.zeros((9, 2))
    expect[3, 0], expect[4, 0] = 1 - (s - 3), s - 3
    np.testing.assert_allclose(np.asarray(g.major), expect, atol=1e-12)
    # and w.r.t. depth (linear: the local slope)
    dx = jax.grad(lambda x: f(prof, x)[1, 1])(0.7)
    assert np.isfinite(dx)


def test_step_changes_clearance_only_when_stabilizer_reaches_it():
    xi_w = 2.0
    pos = jnp.array([0.5, 1.25, 2.0])  # s̃_k
    prof = ClearanceProfile.washout(1e-3, start=xi_w, end=10.0, enlargement=1e-3, spacing=0.25)
    base = np.asarray(stabilizer_clearances(prof, 0.0, pos)[0][:, 0])
    for xi in np.arange(0.0, 6.0, 0.125):
        r = np.asarray(stabilizer_clearances(prof, xi, pos)[0][:, 0])
        reached = xi - np.asarray(pos) >= xi_w
        np.testing.assert_array_equal(r != base, reached)
    # linear profile: the ramp starts only after the last in-gauge sample (ξ_w − spacing)
    lin = ClearanceProfile.washout(1e-3, start=xi_w, end=10.0, enlargement=1e-3, spacing=0.25, kind="linear")
    for xi in np.arange(0.0, 6.0, 0.125):
        r = np.asarray(stabilizer_clearances(lin, xi, pos)[0][:, 0])
        np.testing.assert_array_equal(r > 1e-3, xi - np.asarray(pos) > xi_w - 0.25)


def test_contact_response_changes_only_after_stabilizer_reaches_step():
    # the force on a stabilizer pushed against the wall drops when the washout reaches it
    pos = jnp.array([1.0, 2.0])
    prof = ClearanceProfile.washout([1e-3, 1e-3], start=3.0, end=20.0, enlargement=1e-3, spacing=0.5)
    C = np.array([[0.05, 0.02], [0.02, 0.08]])
    q = np.array([[1.5e-3, 0.0], [0.0, 1.8e-3]])

    @jax.jit
    def force(xi):
        axes, angle = stabilizer_clearances(prof, xi, pos)
        return solve_contact_ellipse(q, C, axes, angle)

    F0 = np.asarray(force(0.0))
    assert np.all(np.linalg.norm(F0, axis=1) > 0)
    for xi in [3.5, 3.99, 4.0, 4.5, 4.99, 5.0, 6.0]:
        F = np.asarray(force(xi))
        changed = np.abs(F - F0).max(axis=1) > 1e-12
        expected = (xi - np.asarray(pos)) >= 3.0
        # a stabilizer's own step changes its force and (via coupling) the other's
        assert changed.any() == expected.any(), (xi, F, F0)
