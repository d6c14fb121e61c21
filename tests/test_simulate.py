import jax
import jax.numpy as jnp
import numpy as np
import pytest
from beam_reference import beam_solve

import bpm_jax as bpm


def bench(eta_pi=0.5, clearance=1e-3, weight=2.45e-3, walk=0.0, flip=0.0, epsilon=0.1):
    return bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=eta_pi, epsilon=epsilon,
                      walk=walk, flip=flip, weight=weight, clearance=clearance)


STEP = bpm.rss_step(at=1.0, force=(2e-2, 0.0))


# -- symmetries and invariants ---------------------------------------------------------
def test_planar_case_keeps_plane3_exactly_zero():
    for ep in (0.5, 0.05):
        tr = bpm.simulate(bench(ep), STEP, length=6.0, steps_per_unit=50)
        assert np.all(np.asarray(tr.hole_azimuth_arc) == 0.0)
        assert np.all(np.asarray(tr.bit_azimuth_arc) == 0.0)
        assert np.all(np.asarray(tr.contact_force[..., 1]) == 0.0)
        assert np.abs(np.asarray(tr.hole_inclination)).max() > 1e-2


def test_identical_planes_without_gravity_walk_flip():
    both = bpm.rss_step(1.0, (2e-2, 2e-2))
    for ep in (0.5, 0.2, 0.05):
        tr = bpm.simulate(bench(ep, clearance=1e-2, weight=0.0), both, length=8.0, steps_per_unit=50)
        np.testing.assert_allclose(np.asarray(tr.hole_inclination), np.asarray(tr.hole_azimuth_arc), rtol=0, atol=1e-13)
        # the circular clearance couples the planes: not the planar response
        planar = bpm.simulate(bench(ep, clearance=1e-2, weight=0.0), STEP, length=8.0, steps_per_unit=50)
        assert np.abs(np.asarray(tr.hole_inclination - planar.hole_inclination)).max() > 1e-3


def test_ideal_stabilizers_decouple_and_superpose():
    p = bench(0.3, clearance=0.0, weight=0.0)
    a = bpm.simulate(p, bpm.rss_step(1.0, (2e-2, 0.0)), length=6.0, steps_per_unit=50)
    b = bpm.simulate(p, bpm.rss_step(1.0, (0.0, 1e-2)), length=6.0, steps_per_unit=50)
    ab = bpm.simulate(p, bpm.rss_step(1.0, (2e-2, 1e-2)), length=6.0, steps_per_unit=50)
    np.testing.assert_allclose(np.asarray(ab.hole_direction), np.asarray(a.hole_direction + b.hole_direction), atol=1e-14)
    np.testing.assert_allclose(np.asarray(b.hole_azimuth_arc), 0.5 * np.asarray(a.hole_inclination), atol=1e-14)


@pytest.mark.parametrize("alpha", [0.7, -2.0])
def test_rotating_the_force_rotates_the_response(alpha):
    # isotropic statics and circular walls: without gravity the planes are a 2-vector
    p = bench(0.2, clearance=1e-3, weight=0.0, walk=0.15, flip=-0.2)
    f = np.array([2e-2, 5e-3])
    c, s = np.cos(alpha), np.sin(alpha)
    Rm = np.array([[c, -s], [s, c]])
    a = bpm.simulate(p, bpm.rss_step(1.0, f), length=6.0, steps_per_unit=50)
    b = bpm.simulate(p, bpm.rss_step(1.0, Rm @ f), length=6.0, steps_per_unit=50)
    np.testing.assert_allclose(np.asarray(b.hole_direction), np.asarray(a.hole_direction) @ Rm.T, atol=1e-13)
    np.testing.assert_allclose(np.asarray(b.contact_force[:, 0]), np.asarray(a.contact_force[:, 0]) @ Rm.T, atol=1e-13)


@pytest.mark.parametrize("inc", [0.0, 0.4])
def test_straight_hole_stays_straight(inc):
    p = bench(0.2, weight=0.0)
    tr = bpm.simulate(p, bpm.rss_constant((0.0, 0.0)), length=5.0, steps_per_unit=50, initial_inclination=(inc, 0.1))
    # only rounding (sums of stage weights) may show
    np.testing.assert_allclose(np.asarray(tr.hole_inclination), inc, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.asarray(tr.hole_azimuth_arc), 0.1, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(np.asarray(tr.contact_force), 0.0)
    if inc == 0.0:  # vertical start: bit-for-bit straight
        tr = bpm.simulate(p, bpm.rss_constant((0.0, 0.0)), length=5.0, steps_per_unit=50)
        np.testing.assert_array_equal(np.asarray(tr.hole_direction), 0.0)
        np.testing.assert_array_equal(np.asarray(tr.bit_direction), 0.0)


def test_chords_stay_window_means_of_the_history():
    p = bench(0.2, clearance=1e-3)
    st = bpm.init_state(p, 20, initial_inclination=0.2)
    np.testing.assert_allclose(np.asarray(st.chords), 0.2 * np.asarray([[1, 0], [1, 0]]))
    step = jax.jit(bpm.step)
    for _ in range(97):
        st, _ = step(st, jnp.array([2e-2, 1e-2]), p)
    # rebuild the chord means from the stored whole-step integrals of Θ0
    n_now = int(st.index)
    rows = np.asarray(st.history)[:, 2, :]
    def window(a, b):  # steps [a, b)
        return sum(rows[j % rows.shape[0]] for j in range(a, b))
    np.testing.assert_allclose(np.asarray(st.chords[0]), window(n_now - 20, n_now), atol=1e-13)
    np.testing.assert_allclose(np.asarray(st.chords[1]), window(n_now - 40, n_now - 20), atol=1e-13)


# -- steady curvature ---------------------------------------------------------------------
def steady_curvature_one_stabilizer(F, delta, eta_pi, eps, walk, flip):
    """Closed form for n = 1 (λ = 1), complex notation v = v2 + i v3 (docs/model.md, "Steady curvature")."""
    bm = delta * (2 - delta) * (1 - delta) / 2
    bf = (3 * delta**2 - delta**3) / 2 - 1
    ew, ef = np.exp(1j * walk), np.exp(1j * flip)
    k = -F * (bm + ew * bf / (eta_pi + ew)) / (eta_pi * eps / ef + eta_pi / (2 * (eta_pi + ew)))
    return np.array([k.real, k.imag])


def steady_curvature_beam(segments, F, delta, eta_pi, eps, walk, flip):
    """Steady state of an ideal BHA from the independent beam solver: Θ0 = κξ + c, θ0 = Θ0 + ψ."""
    seg = np.asarray(segments)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    mids = 0.5 * (s[:-1] + s[1:])
    n = len(seg)

    def rot(a, v):
        return np.array([np.cos(a) * v[0] - np.sin(a) * v[1], np.sin(a) * v[0] + np.cos(a) * v[1]])

    def residual(x):
        kap, psi, fc = x[:2], x[2:4], x[4:].reshape(n - 1, 2)
        g = -mids[:, None] * kap[None, :] - psi[None, :]
        r = beam_solve(segments, g, F, delta, np.zeros(2), fc)
        return np.concatenate([eta_pi * eps * kap + rot(flip, r["bit_moment"]),
                               eta_pi * psi - rot(walk, r["bit_force"]), r["deflection"].ravel()])

    size = 4 + 2 * (n - 1)
    r0 = residual(np.zeros(size))
    J = np.stack([residual(e) - r0 for e in np.eye(size)], axis=1)
    return np.linalg.solve(J, -r0)[:2]


def test_steady_curvature_closed_form_one_stabilizer():
    F = np.array([3e-3, -1e-3])
    for walk, flip in [(0.0, 0.0), (0.2, -0.25)]:
        p = bpm.Params(segments=(1.0,), rss_position=0.3, eta_pi=0.6, epsilon=0.2, walk=walk, flip=flip, weight=0.0, clearance=())
        tr = bpm.simulate(p, bpm.rss_constant(F), length=40.0, steps_per_unit=50)
        kap = (np.asarray(tr.hole_direction[-1]) - np.asarray(tr.hole_direction[-501])) / 10.0
        np.testing.assert_allclose(kap, steady_curvature_one_stabilizer(complex(*F), 0.3, 0.6, 0.2, walk, flip), rtol=1e-8)
        np.testing.assert_allclose(kap, steady_curvature_beam((1.0,), F, 0.3, 0.6, 0.2, walk, flip), rtol=1e-8)


def test_steady_curvature_ideal_benchmark_and_linearity():
    F = np.array([2e-3, 1e-3])
    p = bench(0.5, clearance=0.0, weight=0.0, walk=0.1, flip=0.05)
    tr = bpm.simulate(p, bpm.rss_constant(F), length=60.0, steps_per_unit=50)
    kap = (np.asarray(tr.hole_direction[-1]) - np.asarray(tr.hole_direction[-501])) / 10.0
    np.testing.assert_allclose(kap, steady_curvature_beam((1.0, 1.0), F, 1 / 6, 0.5, 0.1, 0.1, 0.05), rtol=1e-7)
    tr2 = bpm.simulate(p, bpm.rss_constant(3 * F), length=60.0, steps_per_unit=50)
    np.testing.assert_allclose(np.asarray(tr2.hole_direction), 3 * np.asarray(tr.hole_direction), rtol=1e-12, atol=1e-15)


# -- the seed's scenarios (chapter 3) ------------------------------------------------------
def _extrema_amplitudes(x):
    d = np.diff(x)
    idx = np.where(np.sign(d[1:]) != np.sign(d[:-1]))[0] + 1
    return np.abs(np.diff(x[idx]))


def test_fig_3_1_1_damped_decaying_growing():
    def ptp(tr, lo, hi):
        xi = np.asarray(tr.xi)
        return np.ptp(np.asarray(tr.bit_tilt[:, 0])[(xi >= lo) & (xi <= hi)])

    runs = {ep: bpm.simulate(bench(ep, clearance=1e-2), STEP, length=10.0, steps_per_unit=100) for ep in (0.5, 0.2, 0.05)}
    tr = runs[0.5]
    # no oscillation: once the stabilizers have passed the kink the tilt is flat; upper wall only
    assert ptp(tr, 6, 10) < 1e-2 * ptp(tr, 1, 4)
    assert np.all(np.asarray(tr.contact_force[:, 0, 0]) <= 0)
    tr = runs[0.2]
    amp = _extrema_amplitudes(np.asarray(tr.bit_tilt[:, 0])[np.asarray(tr.xi) > 3])
    assert len(amp) >= 8 and 0.05 < ptp(tr, 8, 10) / ptp(tr, 3, 5) < 0.8  # oscillation that decays
    assert np.all(np.asarray(tr.contact_force[:, 0, 0]) <= 0)
    tr = runs[0.05]
    assert ptp(tr, 8, 10) > 3 * ptp(tr, 3, 5)  # growing
    F = np.asarray(tr.contact_force[:, 0, 0])
    assert F.min() < 0 < F.max()  # bounces between the walls
    assert np.any(F == 0)


def test_hopf_onset_between_0_14_and_0_155():
    # seed §3.1: ηΠ* ≈ 0.147 for the ideal benchmark
    def growth(ep):
        tr = bpm.simulate(bench(ep, clearance=0.0, weight=0.0), STEP, length=60.0, steps_per_unit=50)
        xi = np.asarray(tr.xi)
        t = np.asarray(tr.bit_tilt[:, 0])
        a1 = np.ptp(t[(xi > 20) & (xi < 30)])
        a2 = np.ptp(t[xi > 50])
        return a2 / a1
    assert growth(0.14) > 1.0 > growth(0.155)


def test_larger_clearance_delays_first_contact():
    # seed Fig. 3.2.1 (ηΠ = 0.2 chosen here): later first contact, more bit tilt, more build
    rss = bpm.rss_step(1.0, (0.7e-3, 0.7e-3))
    first, tilt, build = [], [], []
    for R in (0.0, 1e-3, 1.5e-3, 2e-3):
        tr = bpm.simulate(bench(0.2, clearance=R), rss, length=20.0, steps_per_unit=50)
        on = np.linalg.norm(np.asarray(tr.contact_force[:, 0]), axis=-1) > 0
        first.append(np.asarray(tr.xi)[on][0])
        tilt.append(-float(tr.bit_tilt[-1, 0]))
        build.append(float(tr.hole_inclination[-1]))
    assert first[0] < first[1] < first[2] < first[3]
    assert tilt[0] < tilt[1] < tilt[2] < tilt[3]
    assert build[0] < build[1] < build[2] < build[3]
    tr0 = bpm.simulate(bench(0.2, clearance=0.0), rss, length=20.0, steps_per_unit=50)
    after = np.asarray(tr0.xi) >= 1.0
    assert np.linalg.norm(np.asarray(tr0.contact_force[after, 0]), axis=-1).min() > 0  # ideal: always held


def test_fig_3_3_1_long_path():
    rss = bpm.rss_piecewise(breaks=(400.0, 800.0, 1200.0),
                            forces=[(2e-3, -3e-3), (1e-3, -1.5e-3), (-1e-3, 1.5e-3), (0.0, 0.0)])
    # without gravity the settled curvature is constant (gravity makes it drift with inclination)
    tr = bpm.simulate(bench(0.2, clearance=1e-3, weight=0.0), rss, length=1600.0, steps_per_unit=20)
    xi = np.asarray(tr.xi)
    Th = np.asarray(tr.hole_direction)
    for end in (400.0, 800.0, 1200.0, 1600.0):
        # constant curvature over the last stretch before each switch
        k1 = (Th[xi == end - 50][0] - Th[xi == end - 100][0]) / 50
        k2 = (Th[xi == end - 1][0] - Th[xi == end - 51][0]) / 50
        assert np.all(np.abs(k1 - k2) <= 1e-3 * np.abs(k1).max() + 1e-9)
    tr = bpm.simulate(bench(0.2, clearance=1e-3), rss, length=1600.0, steps_per_unit=20)
    F = np.linalg.norm(np.asarray(tr.contact_force[:, 0]), axis=-1)
    assert F[(xi > 390) & (xi < 400)].min() > 0  # on the wall while steering
    assert np.all(F[xi > 1300] == 0.0)  # zero force in the last section: the stabilizer leaves the wall
    assert float(np.max(tr.ncp_residual)) < 1e-12


# -- numerics -------------------------------------------------------------------------------
def test_third_order_convergence_smooth_case():
    p = bench(0.3, clearance=0.0, weight=2.45e-3, walk=0.2, flip=-0.1)
    rss = bpm.rss_step(1.0, (2e-2, 1e-2))
    ref = bpm.simulate(p, rss, length=10.0, steps_per_unit=1600, initial_inclination=0.3)
    errs = []
    for spu in (50, 100, 200):
        tr = bpm.simulate(p, rss, length=10.0, steps_per_unit=spu, initial_inclination=0.3)
        errs.append(float(np.abs(np.asarray(tr.hole_direction) - np.asarray(ref.hole_direction[:: 1600 // spu])).max()))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 2.7), (errs, orders)


@pytest.mark.parametrize("eta_pi, epsilon", [(0.5, 2e-3), (1.0, 1e-3), (0.25, 4e-3), (2.0, 0.1)])
def test_stiff_bit_relaxation_stable_at_default_grid(eta_pi, epsilon):
    p = bench(eta_pi, clearance=1e-3, epsilon=epsilon)
    rss = bpm.rss_step(1.0, (2e-2, 1e-2))
    a = bpm.simulate(p, rss, length=20.0, steps_per_unit=50)
    b = bpm.simulate(p, rss, length=20.0, steps_per_unit=400)
    xi = np.asarray(a.xi)
    assert np.all(np.isfinite(np.asarray(a.hole_direction)))
    # the bit's boundary layer after the force step (width ~ηΠε) is not resolved by h = 0.02,
    # but it is damped (L-stability), and the hole is accurate once it has passed
    assert np.abs(np.asarray(a.bit_direction) - np.asarray(b.bit_direction[::8])).max() < 1e-3
    err = np.abs(np.asarray(a.hole_direction) - np.asarray(b.hole_direction[::8])).max(axis=1)
    assert err[xi > 1.1].max() < 1e-4


@pytest.mark.parametrize("segments, clearance", [((1.0, 1.0, 1.0), (1e-3, 2e-3)), ((1.0, 0.8, 1.2, 1.0), 1e-3)])
def test_several_non_ideal_stabilizers_converge(segments, clearance):
    p = bpm.Params(segments=segments, rss_position=0.25, eta_pi=0.4, epsilon=0.1, walk=0.1, flip=0.1,
                   weight=2.45e-3, clearance=clearance)
    tr = bpm.simulate(p, bpm.rss_step(1.0, (2e-2, -1e-2)), length=12.0, steps_per_unit=20)
    assert float(np.max(tr.ncp_residual)) < 1e-10
    F = np.linalg.norm(np.asarray(tr.contact_force), axis=-1)
    assert F.max() > 0


# -- JAX transformations -------------------------------------------------------------------------
def test_jit_matches_disable_jit():
    p = bench(0.2, clearance=1e-3)
    rss = bpm.rss_step(0.1, (2e-2, 1e-2))
    a = bpm.simulate(p, rss, length=0.8, steps_per_unit=5)
    with jax.disable_jit():
        b = bpm.simulate(p, rss, length=0.8, steps_per_unit=5)
    np.testing.assert_allclose(np.asarray(a.hole_direction), np.asarray(b.hole_direction), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(np.asarray(a.contact_force), np.asarray(b.contact_force), rtol=1e-12, atol=1e-15)


def test_vmap_matches_loop_over_params_and_forces():
    eps = jnp.array([0.5, 0.2, 0.1])
    Rs = jnp.array([0.0, 1e-3, 2e-3])
    fs = jnp.array([[2e-2, 0.0], [1e-2, 1e-2], [0.0, -2e-2]])

    def run(e, R, f):
        return bpm.simulate(bench(e, clearance=R), bpm.rss_step(1.0, f), length=4.0, steps_per_unit=25).hole_direction

    batched = jax.vmap(run)(eps, Rs, fs)
    for i in range(3):
        np.testing.assert_allclose(np.asarray(batched[i]), np.asarray(run(eps[i], Rs[i], fs[i])), rtol=1e-12, atol=1e-15)
    # per-step force arrays batch too
    arr = jnp.broadcast_to(fs[:, None, :], (3, 100, 2))
    b2 = jax.vmap(lambda f: bpm.simulate(bench(0.3), f, length=4.0, steps_per_unit=25).hole_direction)(arr)
    one = bpm.simulate(bench(0.3), arr[1], length=4.0, steps_per_unit=25)
    np.testing.assert_allclose(np.asarray(b2[1]), np.asarray(one.hole_direction))


def test_no_retrace_on_new_parameter_values():
    from bpm_jax._rollout import _simulate

    bpm.simulate(bench(0.3), STEP, length=3.0, steps_per_unit=20)
    n0 = _simulate._cache_size()
    for ep, R, w in [(0.4, 2e-3, 1e-3), (0.7, 0.0, 0.0)]:
        bpm.simulate(bench(ep, clearance=R, weight=w, walk=0.1), bpm.rss_step(2.0, (1e-2, 3e-3)), length=3.0, steps_per_unit=20)
    assert _simulate._cache_size() == n0


def test_float32_runs_close_to_float64():
    ref = bpm.simulate(bench(0.2), STEP, length=10.0, steps_per_unit=50)
    with jax.enable_x64(False):
        tr = bpm.simulate(bench(0.2), STEP, length=10.0, steps_per_unit=50)
        assert tr.hole_inclination.dtype == jnp.float32
        h32 = np.asarray(tr.hole_direction, dtype=np.float64)
    scale = np.abs(np.asarray(ref.hole_direction)).max()
    assert np.abs(h32 - np.asarray(ref.hole_direction)).max() < 1e-4 * scale


def test_step_is_jittable_and_matches_simulate():
    p = bench(0.2)
    st = bpm.init_state(p, 20)
    step = jax.jit(bpm.step)
    outs = []
    for j in range(60):
        f = jnp.array([2e-2, 0.0]) if j >= 20 else jnp.zeros(2)
        st, o = step(st, f, p)
        outs.append(np.asarray(o.hole_direction))
    tr = bpm.simulate(p, STEP, length=3.0, steps_per_unit=20)
    np.testing.assert_allclose(np.array(outs), np.asarray(tr.hole_direction[:60]), rtol=1e-12, atol=1e-15)


# -- input validation ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(rss_position=0.0), "rss_position"),
        (dict(rss_position=1.2), "rss_position"),
        (dict(segments=(1.1, 1.0)), "λ_\\(1\\)"),
        (dict(segments=(1.0, -1.0)), "segment"),
        (dict(eta_pi=0.0), "eta_pi"),
        (dict(eta_pi=-1.0), "eta_pi"),
        (dict(epsilon=0.0), "epsilon"),
        (dict(clearance=-1e-3), "clearance"),
        (dict(clearance=(1e-3, 2e-3)), "one value per non-ideal stabilizer"),
        (dict(eta_pi=float("nan")), "not finite"),
        (dict(clearance=float("nan")), "non-finite"),
        (dict(weight=-1.0), "weight"),
        (dict(walk=2.0), "walk"),
    ],
)
def test_bad_params_raise(kwargs, match):
    base = dict(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.2, epsilon=0.1, walk=0.0, flip=0.0,
                weight=2.45e-3, clearance=1e-3)
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        bpm.Params(**base)


def test_single_stabilizer_needs_empty_clearance():
    with pytest.raises(ValueError, match="clearance=\\(\\)"):
        bpm.Params(segments=(1.0,), clearance=1e-3)
    bpm.Params(segments=(1.0,), clearance=())


def test_incompatible_grid_raises_with_hint():
    p = bpm.Params(segments=(1.0, 0.55), clearance=1e-3)
    with pytest.raises(ValueError, match="steps_per_unit values that work include \\[20, 40"):
        bpm.simulate(p, STEP, length=2.0, steps_per_unit=50)
    with pytest.raises(ValueError, match="whole number of steps"):
        bpm.simulate(bench(), STEP, length=1.234, steps_per_unit=10)


def test_bad_forces_raise():
    with pytest.raises(ValueError, match="non-finite"):
        bpm.simulate(bench(), np.array([np.nan, 0.0]), length=2.0, steps_per_unit=10)
    with pytest.raises(ValueError, match="per-step"):
        bpm.simulate(bench(), np.zeros((7, 2)), length=2.0, steps_per_unit=10)
    with pytest.raises(ValueError, match="initial direction"):
        bpm.simulate(bench(), STEP, length=2.0, steps_per_unit=10, initial_inclination=float("nan"))
    with pytest.raises(ValueError, match="strictly increasing"):
        bpm.rss_piecewise(breaks=(2.0, 1.0), forces=[(0, 0)] * 3)
    with pytest.raises(ValueError, match="need 3 force pairs"):
        bpm.rss_piecewise(breaks=(1.0, 2.0), forces=[(0, 0)] * 2)


def test_params_inside_transformations():
    # construction with tracers must not validate or call bool() on them
    f = jax.jit(lambda e, R: bpm.simulate(bench(e, clearance=R), STEP, length=2.0, steps_per_unit=10).hole_inclination[-1])
    g = jax.grad(f, argnums=(0, 1))(0.3, 1e-3)
    assert all(np.isfinite(float(x)) for x in g)


def test_simulate_under_user_jit_and_batched_params():
    f = jax.jit(bpm.simulate, static_argnames=("length", "steps_per_unit"))
    a = f(bench(0.3), STEP, length=3.0, steps_per_unit=20)
    b = bpm.simulate(bench(0.3), STEP, length=3.0, steps_per_unit=20)
    np.testing.assert_allclose(np.asarray(a.hole_direction), np.asarray(b.hole_direction), rtol=1e-13, atol=1e-16)
    # a Params whose leaves all carry a leading batch axis can be vmapped directly
    B = 3
    P = bpm.Params(segments=(1.0, 1.0), rss_position=jnp.full(B, 1 / 6), eta_pi=jnp.array([0.3, 0.5, 0.8]),
                   epsilon=jnp.full(B, 0.1), walk=jnp.zeros(B), flip=jnp.zeros(B), weight=jnp.zeros(B),
                   clearance=jnp.array([[1e-3], [2e-3], [0.0]]))
    out = jax.vmap(lambda p: bpm.simulate(p, STEP, 3.0, 20).hole_inclination)(P)
    one = bpm.simulate(bench(0.5, clearance=2e-3, weight=0.0), STEP, 3.0, 20).hole_inclination
    np.testing.assert_allclose(np.asarray(out[1]), np.asarray(one), rtol=1e-12, atol=1e-16)


def test_gradient_through_simulate_matches_finite_differences():
    names = ("eta_pi", "epsilon", "walk", "flip", "weight", "clearance", "rss_position")
    x0 = np.array([0.3, 0.1, 0.1, -0.1, 2.45e-3, 1e-3, 1 / 6, 2e-2])

    def loss(x):
        p = bpm.Params(segments=(1.0, 1.0), **{k: x[i] for i, k in enumerate(names)})
        tr = bpm.simulate(p, bpm.rss_step(1.0, jnp.stack([x[7], 1e-2])), 6.0, 50)
        return jnp.sum(tr.hole_inclination**2) + jnp.sum(tr.hole_azimuth_arc)

    g = np.asarray(jax.jit(jax.grad(loss))(jnp.asarray(x0)))
    f = jax.jit(loss)
    for i in range(len(x0)):
        e = 1e-6 * abs(x0[i])
        dx = np.zeros_like(x0)
        dx[i] = e
        fd = (float(f(x0 + dx)) - float(f(x0 - dx))) / (2 * e)
        assert abs(g[i] - fd) <= 1e-6 * abs(fd) + 1e-9, (i, g[i], fd)


def test_grad_with_respect_to_params_pytree_and_optax():
    import optax

    p = bench(0.3, clearance=1e-3)
    rss = bpm.rss_step(1.0, (2e-2, 1e-2))

    def loss(p, rss):
        return jnp.sum(bpm.simulate(p, rss, 3.0, 20).hole_inclination ** 2)

    gp, gr = jax.grad(loss, argnums=(0, 1))(p, rss)
    assert isinstance(gp, bpm.Params) and isinstance(gr, bpm.RssSchedule)
    e = 1e-7
    fd = (loss(p.replace(eta_pi=0.3 + e), rss) - loss(p.replace(eta_pi=0.3 - e), rss)) / (2 * e)
    assert float(gp.eta_pi) == pytest.approx(float(fd), rel=1e-6)
    # gradients and optimizer states are pytrees of the same kind and are not validated
    opt = optax.adam(1e-3)
    state = opt.init(p)
    updates, _ = opt.update(gp, state, p)
    p2 = optax.apply_updates(p, updates)
    assert isinstance(p2, bpm.Params) and float(p2.eta_pi) != 0.3


@pytest.mark.parametrize("segments", [(1.0, 0.5, 1.5, 1.0), (1.0, 1.0, 1.0)])
def test_default_contact_solver_converges_over_random_bhas(segments):
    # randomized BHAs and force schedules in the ranges users sweep; defaults only
    m = len(segments) - 1
    rng = np.random.default_rng(1)
    B = 24
    eta = rng.choice([0.2, 0.5, 1.0], size=B)
    walk, flip = rng.uniform(-0.3, 0.3, size=(2, B))
    cl = 10 ** rng.uniform(np.log10(5e-4), np.log10(3e-3), size=(B, m))
    mag, ang = rng.uniform(0, 2e-2, size=(2, B, 4))
    ang = ang * 2 * np.pi / 2e-2
    forces = np.stack([mag * np.cos(ang), mag * np.sin(ang)], -1)
    inc = rng.uniform(0, 1.2, size=B)

    def run(e, w, f, c, fo, i0):
        p = bpm.Params(segments=segments, rss_position=0.3, eta_pi=e, epsilon=0.1, walk=w, flip=f,
                       weight=2.45e-3, clearance=c)
        rss = bpm.rss_piecewise(breaks=jnp.array([1.0, 5.0, 9.0]), forces=fo)
        tr = bpm.simulate(p, rss, length=14.0, steps_per_unit=20, initial_inclination=i0)
        return jnp.max(tr.ncp_residual), jnp.mean(jnp.linalg.norm(tr.contact_force, axis=-1) > 0)

    res, on = jax.jit(jax.vmap(run))(*map(jnp.asarray, (eta, walk, flip, cl, forces, inc)))
    assert float(np.max(res)) < 1e-10
    assert float(np.mean(on)) > 0.2  # the walls were really in play


def test_error_through_contact_switches_goes_to_zero():
    # switches fall between grid points, where the contact force has a kink: convergent but irregular
    p = bench(0.3, clearance=1e-3, walk=0.2, flip=-0.1)
    rss = bpm.rss_step(1.0, (2e-2, 1e-2))
    ref = bpm.simulate(p, rss, length=10.0, steps_per_unit=3200, initial_inclination=0.3)
    errs = {}
    for spu in (25, 100, 400):
        tr = bpm.simulate(p, rss, length=10.0, steps_per_unit=spu, initial_inclination=0.3)
        errs[spu] = float(np.abs(np.asarray(tr.hole_direction) - np.asarray(ref.hole_direction[:: 3200 // spu])).max())
    on = np.linalg.norm(np.asarray(ref.contact_force[:, 0]), axis=-1) > 0
    assert 0.05 < on.mean() < 0.999  # it really switches
    # observed: about first to second order through the switches (3e-4, 3e-5, 8e-6)
    assert errs[100] < errs[25] / 2 and errs[400] < errs[100] / 2, errs


@pytest.mark.parametrize(
    "clearance, force",
    [(0.0, (2e-3, 1e-3)), (1e-3, (2e-3, 1e-3)), (1e-3, (2e-3, -3e-3)), (3e-3, (1e-3, 0.0))],
)
def test_steady_state_matches_long_simulation(clearance, force):
    p = bench(0.5, clearance=clearance, weight=0.0, walk=0.1, flip=0.05)
    ss = jax.jit(bpm.steady_state)(p, jnp.asarray(force))
    tr = bpm.simulate(p, bpm.rss_constant(force), length=80.0, steps_per_unit=50)
    kap = (np.asarray(tr.hole_direction[-1]) - np.asarray(tr.hole_direction[-501])) / 10.0
    np.testing.assert_allclose(np.asarray(ss.curvature), kap, rtol=1e-7)
    np.testing.assert_allclose(np.asarray(ss.contact_force), np.asarray(tr.contact_force[-1]), rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(np.asarray(ss.bit_tilt), np.asarray(tr.bit_tilt[-1]), rtol=1e-6)
    assert float(ss.residual) < 1e-14 and float(ss.ncp_residual) < 1e-14
    if clearance == 3e-3:  # this stabilizer floats in the steady state
        assert np.all(np.asarray(ss.contact_force) == 0.0)


def test_steady_state_closed_form_gravity_and_gradient():
    F = np.array([3e-3, -1e-3])
    p = bpm.Params(segments=(1.0,), rss_position=0.3, eta_pi=0.6, epsilon=0.2, walk=0.2, flip=-0.25, clearance=())
    ss = bpm.steady_state(p, F)
    np.testing.assert_allclose(np.asarray(ss.curvature),
                               steady_curvature_one_stabilizer(complex(*F), 0.3, 0.6, 0.2, 0.2, -0.25), rtol=1e-12)
    # with gravity: quasi-steady at the current inclination
    p = bench(0.5, clearance=1e-3, walk=0.1, flip=-0.1)
    tr = bpm.simulate(p, bpm.rss_constant((2e-3, 1e-3)), length=80.0, steps_per_unit=50, initial_inclination=0.8)
    kap = (np.asarray(tr.hole_direction[-1]) - np.asarray(tr.hole_direction[-501])) / 10.0
    ss = bpm.steady_state(p, jnp.array([2e-3, 1e-3]), inclination=float(tr.hole_inclination[-251]))
    np.testing.assert_allclose(np.asarray(ss.curvature), kap, rtol=2e-3)
    # differentiable: d(build)/d(force) against finite differences, on the wall
    f = jax.jit(lambda a: bpm.steady_state(p, jnp.stack([a, 1e-3]), inclination=0.8).curvature[0])
    g = float(jax.grad(f)(2e-3))
    fd = (float(f(2e-3 + 1e-8)) - float(f(2e-3 - 1e-8))) / 2e-8
    assert g == pytest.approx(fd, rel=1e-6)


def test_float32_long_path_keeps_its_digits():
    # 32000 steps of small increments onto O(1) angles: compensated sums keep float32 close
    rss = bpm.rss_piecewise(breaks=(400.0, 800.0, 1200.0),
                            forces=[(2e-3, -3e-3), (1e-3, -1.5e-3), (-1e-3, 1.5e-3), (0.0, 0.0)])
    ref = bpm.simulate(bench(0.2), rss, 1600.0, 20)
    with jax.enable_x64(False):
        tr = bpm.simulate(bench(0.2), rss, 1600.0, 20)
        h32 = np.asarray(tr.hole_direction, dtype=np.float64)
    scale = np.abs(np.asarray(ref.hole_direction)).max()
    assert scale > 1.0
    assert np.abs(h32 - np.asarray(ref.hole_direction)).max() < 1e-3 * scale
