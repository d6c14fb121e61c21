"""Bit-tilt saturation (Params.tilt_limit): the gauge law, limit cycles, sweeps, gradients.

References used here, each independent of the gauge code path:
- model D itself (``tilt_limit=None``: the step without the gauge row);
- the law written out from the trajectory outputs (ψ = R(ϖ)(F0 − G)/ηΠ, |ψ| ≤ ψ*,
  G ∥ ψ, complementarity);
- the linear Hopf analysis (`critical_eta_pi`: ηΠ*, ω) for onset and pitch;
- positive homogeneity of the model (no gravity, no RSS force, ideal stabilizer);
- zero crossings counted with NumPy on `simulate` output for the sweep metrics;
- central finite differences for gradients.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bpm_jax as bpm

SPU = 25
BENCH = dict(segments=(1.0, 1.0), rss_position=1 / 6, epsilon=0.1, clearance=0.0)


def _period(x, h):
    """Mean period from linearly interpolated crossings of x about its mean."""
    x = x - x.mean()
    i = np.where(x[:-1] * x[1:] < 0)[0]
    t = i + x[i] / (x[i] - x[i + 1])
    return 2 * (t[-1] - t[0]) / (len(t) - 1) * h


def _half_p2p(x):
    return np.max(np.ptp(x, axis=0)) / 2


#: the rollout length of the unforced runs with a tilt limit (ψ* set, zero RSS force,
#: `SPU`, a kicked bit): shorter runs are the first samples of one this long (the
#: rollout is causal; on XLA:CPU they came out bit for bit those of the shorter
#: run's own program), so one compiled program serves the tests below
SPIRAL_LENGTH = 240.0


def _spiral(p, length, initial_bit_inclination):
    """`simulate(p, 0, length, SPU, initial_bit_inclination=...)` for `p` with a tilt
    limit: the first ``length · SPU + 1`` samples of the `SPIRAL_LENGTH` run."""
    assert p.has_tilt_limit and length <= SPIRAL_LENGTH
    tr = bpm.simulate(p, jnp.zeros(2), SPIRAL_LENGTH, SPU, initial_bit_inclination=initial_bit_inclination)
    n = int(round(length * SPU)) + 1
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[:n], tr)  # (NumPy slices: nothing to compile)


@pytest.fixture(scope="module")
def hopf_walk():
    p = bpm.Params(eta_pi=0.15, walk=0.2, **BENCH)
    return bpm.critical_eta_pi(p, contact="ideal")


def test_none_and_inf_reproduce_model_d():
    p = bpm.Params(segments=(1.0, 1.0), eta_pi=0.3, clearance=0.01, weight=0.01, walk=0.1, flip=0.05)
    rss = bpm.rss_step(2.0, (0.02, 0.005))
    ref = bpm.simulate(p, rss, 20.0, 50)
    assert np.all(np.asarray(ref.gauge_force) == 0)
    assert float(ref.ncp_residual.max()) < 1e-12
    assert np.max(np.abs(np.asarray(ref.contact_force))) > 0  # the stabilizer does touch
    runs = [bpm.simulate(p.replace(tilt_limit=t), rss, 20.0, 50) for t in (np.inf, 10.0)]
    runs.append(jax.vmap(lambda t: bpm.simulate(p.replace(tilt_limit=t), rss, 20.0, 50))(jnp.array([np.inf, 10.0])))
    for name in ("hole_direction", "bit_direction", "contact_force", "bit_force", "bit_tilt"):
        want = np.asarray(getattr(ref, name))
        for r in runs[:2]:
            np.testing.assert_allclose(getattr(r, name), want, atol=1e-13, rtol=0)
        for k in range(2):
            np.testing.assert_allclose(getattr(runs[2], name)[k], want, atol=1e-13, rtol=0)
        assert np.all(np.asarray(runs[0].gauge_force) == 0)


def test_gauge_law_holds_along_a_saturated_run():
    # walk and flip rotate the tilt off the force; a large push saturates it
    psi_star = 0.01
    p = bpm.Params(segments=(1.0, 1.0), eta_pi=0.3, clearance=0.01, walk=0.3, flip=0.1, weight=0.002,
                   tilt_limit=psi_star)
    tr = bpm.simulate(p, bpm.rss_step(1.0, (0.03, 0.01)), 15.0, 50)
    psi = np.asarray(tr.bit_tilt)
    G = np.asarray(tr.gauge_force)
    F0 = np.asarray(tr.bit_force)
    c, s = np.cos(0.3), np.sin(0.3)
    cut = F0 - G
    want = np.stack([c * cut[:, 0] - s * cut[:, 1], s * cut[:, 0] + c * cut[:, 1]], axis=-1) / 0.3
    np.testing.assert_allclose(psi, want, atol=1e-13)  # ψ = R(ϖ)(F0 − G)/ηΠ
    r = np.linalg.norm(psi, axis=1)
    g = np.linalg.norm(G, axis=1)
    assert np.all(r <= psi_star * (1 + 1e-12))
    on = g > 0
    assert on.mean() > 0.5 and (~on).sum() > 10  # saturated most of the run, free at first
    np.testing.assert_allclose(r[on], psi_star, rtol=1e-12)
    # G points along +ψ (the wall pushes the back of the gauge toward the tilt)
    np.testing.assert_allclose(np.sum(G[on] * psi[on], axis=1), g[on] * r[on], rtol=1e-10)
    assert float(tr.ncp_residual.max()) < 1e-12


def test_steady_state_with_saturation_matches_simulation_and_closed_form():
    f = jnp.array([0.03, 0.0])
    kappas = {}
    for t in (None, 0.05, 0.01, 0.005):  # unsaturated tilt: 0.0134
        p = bpm.Params(eta_pi=0.3, segments=(1.0, 1.0), clearance=0.0, tilt_limit=t)
        ss = bpm.steady_state(p, f)
        tr = bpm.simulate(p, f, 60.0, 50)
        k_sim = (tr.hole_direction[-1] - tr.hole_direction[-501]) / 10.0
        np.testing.assert_allclose(ss.curvature, k_sim, atol=1e-10)
        np.testing.assert_allclose(ss.gauge_force, tr.gauge_force[-1], atol=1e-10)
        kappas[t] = float(ss.curvature[0])
        assert float(ss.residual) < 1e-12
        if t is not None and t < 0.0134:
            np.testing.assert_allclose(np.linalg.norm(ss.bit_tilt), t, rtol=1e-12)
            assert np.linalg.norm(ss.gauge_force) > 0
        elif t is not None:
            assert np.all(np.asarray(ss.gauge_force) == 0)
    # closed form on the saturated branch (ideal stabilizer, planar): ψ = −ψ* fixed, so
    # εηΠ κ = −m0(g = −mid·κ − ψ) is one linear equation in κ. m0 is affine in (g, f):
    # probe the statics (checked against a beam solver in test_bha) at two κ values.
    seg = (1.0, 1.0)
    mids = np.array([0.5, 1.5])

    c11 = float(bpm.contact_compliance(seg)[0, 0])

    def m0(kappa, psi):
        g = jnp.asarray(-mids[:, None] * np.array([kappa, 0.0]) - np.array([psi, 0.0]))
        free = bpm.bha_statics(seg, g, f, 1 / 6, jnp.zeros(2), jnp.zeros((1, 2)))
        fc = -free.deflection / c11  # R̃* = 0: the wall force holds the stabilizer centred
        return float(bpm.bha_statics(seg, g, f, 1 / 6, jnp.zeros(2), fc).bit_moment[0])

    for t in (0.01, 0.005):
        a0, a1 = m0(0.0, -t), m0(1.0, -t)
        kappa = -a0 / (0.3 * 0.1 + (a1 - a0))  # εηΠκ + a0 + (a1 − a0)κ = 0
        np.testing.assert_allclose(kappas[t], kappa, rtol=1e-9)
    # saturation caps the build rate below the unsaturated one
    assert kappas[None] == kappas[0.05] > kappas[0.01] > kappas[0.005] > 0


def test_limit_cycle_below_onset_decay_above():
    hp = bpm.critical_eta_pi(bpm.Params(eta_pi=0.15, **BENCH), contact="ideal")
    eta_c = float(hp.eta_pi)
    np.testing.assert_allclose(eta_c, 0.147, atol=1e-3)  # seed §3.1
    h = 1 / SPU
    w = 20 * SPU
    out = {}
    for eta in (0.8 * eta_c, 1.1 * eta_c):
        p = bpm.Params(eta_pi=eta, tilt_limit=0.002, **BENCH)
        tr = _spiral(p, 240.0, jnp.array([1e-3, 0.0]))
        kappa = np.diff(np.asarray(tr.hole_direction), axis=0) / h
        out[eta] = [_half_p2p(kappa[-2 * w:-w]), _half_p2p(kappa[-w:]), _half_p2p(kappa[:w])]
        assert np.all(np.linalg.norm(np.asarray(tr.bit_tilt), axis=1) <= 0.002 * (1 + 1e-12))
    below, above = out[0.8 * eta_c], out[1.1 * eta_c]
    # below onset: a bounded, sustained oscillation (same amplitude in the last two windows)
    assert below[1] > 1e-3
    np.testing.assert_allclose(below[1], below[0], rtol=1e-3)
    # above onset: the oscillation dies away
    assert above[1] < 1e-6 * above[2]
    # without the limit the same case below onset grows without bound
    free = bpm.simulate(bpm.Params(eta_pi=0.8 * eta_c, **BENCH), jnp.zeros(2), 120.0, SPU,
                        initial_bit_inclination=jnp.array([1e-3, 0.0]))
    assert float(np.max(np.abs(np.asarray(free.bit_tilt)))) > 1.0


def test_homogeneity_amplitude_linear_in_tilt_limit_pitch_unchanged():
    # no gravity, no RSS force, ideal stabilizer: the model is positively homogeneous,
    # so the attracting cycle scales with ψ* (same initial perturbation for both)
    h = 1 / SPU
    w = 30 * SPU
    res = {}
    for walk in (0.0, 0.2):  # planar rippling, 3D spiral
        for t in (0.002, 0.004, 0.008):
            p = bpm.Params(eta_pi=0.11, walk=walk, tilt_limit=t, **BENCH)
            tr = bpm.simulate(p, jnp.zeros(2), 300.0, SPU, initial_bit_inclination=jnp.array([1e-3, 0.0]))
            kappa = np.diff(np.asarray(tr.hole_direction), axis=0)[-w:] / h
            c = np.argmax(np.ptp(kappa, axis=0))
            res[walk, t] = (_half_p2p(kappa), _period(kappa[:, c], h), _half_p2p(np.asarray(tr.hole_direction)[-w:]))
    for walk in (0.0, 0.2):
        a1, p1, d1 = res[walk, 0.002]
        for t in (0.004, 0.008):
            a, pt, d = res[walk, t]
            np.testing.assert_allclose(a / a1, t / 0.002, rtol=2e-3)
            np.testing.assert_allclose(pt, p1, rtol=1e-3)
    # walk turns the rippling into a spiral of a different pitch
    assert abs(res[0.2, 0.002][1] - res[0.0, 0.002][1]) > 0.02


def test_pitch_approaches_linear_period_near_onset(hopf_walk):
    eta_c = float(hopf_walk.eta_pi)
    pitch_lin = 2 * np.pi / float(hopf_walk.omega)
    np.testing.assert_allclose(pitch_lin, float(hopf_walk.pitch), rtol=1e-12)
    errs = []
    h = 1 / SPU
    for frac in (0.6, 0.8, 0.95):
        p = bpm.Params(eta_pi=frac * eta_c, walk=0.2, tilt_limit=0.002, **BENCH)
        tr = _spiral(p, 200.0, jnp.array([1e-3, 0.0]))
        psi = np.asarray(tr.bit_tilt)[-40 * SPU:]
        assert np.min(np.linalg.norm(psi, axis=1)) > 0.95 * 0.002  # saturated spiral: |ψ| ≈ ψ*
        errs.append(abs(_period(psi[:, 0], h) - pitch_lin))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 2e-3 * pitch_lin


def test_sweep_limit_cycle_metrics_match_simulate(hopf_walk):
    base = bpm.Params(walk=0.2, **BENCH)
    eta = [0.6 * float(hopf_walk.eta_pi), 1.2 * float(hopf_walk.eta_pi)]
    tl = [0.002, np.inf]
    L, win = 160.0, 40.0
    x0 = jnp.array([1e-3, 0.0])
    r = bpm.sweep(base, jnp.zeros(2), L, SPU, grid={"eta_pi": eta, "tilt_limit": tl}, window=win,
                  initial_bit_inclination=x0)
    names = r.status_names()
    assert names[0, 0] == "bounded" and names[0, 1] == "blew_up"
    assert names[1, 0] in ("decaying", "settled") and names[1, 1] in ("decaying", "settled")
    assert np.isnan(r.pitch[0, 1]) and r.max_gauge_force[0, 1] == 0
    # the bounded case against reductions of the stored trajectory
    tr = _spiral(base.replace(eta_pi=eta[0], tilt_limit=0.002), L, x0)
    h = 1 / SPU
    w = int(win * SPU)
    kappa = np.diff(np.asarray(tr.hole_direction), axis=0) / h
    k2 = kappa[-w:]
    c = np.argmax(np.ptp(k2, axis=0))
    np.testing.assert_allclose(r.curvature_amplitude[0, 0], _half_p2p(k2), rtol=1e-9)
    np.testing.assert_allclose(r.pitch[0, 0], _period(k2[:, c], h), rtol=2e-3)
    psi = np.asarray(tr.bit_tilt)[:-1]
    dev = np.linalg.norm(psi[-w:] - psi[-2 * w:-w].mean(axis=0), axis=1)
    np.testing.assert_allclose(r.circularity[0, 0], dev.min() / dev.max(), rtol=1e-6)
    assert r.circularity[0, 0] > 0.9  # walk makes it a spiral
    np.testing.assert_allclose(r.spiral_radius[0, 0], r.curvature_amplitude[0, 0] * (r.pitch[0, 0] / (2 * np.pi)) ** 2)
    np.testing.assert_allclose(r.saturated_fraction[0, 0], 1.0)
    np.testing.assert_allclose(r.max_gauge_force[0, 0], np.max(np.linalg.norm(np.asarray(tr.gauge_force), axis=1)),
                               rtol=1e-12)
    np.testing.assert_allclose(r.amplitude[0, 0], 0.002, rtol=1e-3)  # a near-circular spiral: |ψ| ≈ ψ*
    # a list mixing Params with and without a limit runs the gauge row for all (None → ∞)
    lst = bpm.sweep([base.replace(eta_pi=eta[1]), base.replace(eta_pi=eta[1], tilt_limit=0.002)], jnp.zeros(2),
                    L, SPU, window=win, initial_bit_inclination=x0)
    np.testing.assert_array_equal(lst.cases["tilt_limit"], [np.inf, 0.002])


def _central(f, x, eps):
    return (f(x + eps) - f(x - eps)) / (2 * eps)


def test_gradients_wrt_rss_force_and_tilt_limit_match_fd():
    # steering with the tilt saturated most of the way (no switch near the samples)
    p0 = bpm.Params(segments=(1.0, 1.0), eta_pi=0.3, clearance=0.005, walk=0.1, weight=0.002)
    T = 6.0

    def final(force, t):
        tr = bpm.simulate(p0.replace(tilt_limit=t), jnp.array([force, 0.3 * force]), T, 50,
                          initial_inclination=0.2)
        return tr.hole_inclination[-1] + 0.5 * tr.hole_azimuth_arc[-1]

    f0, t0 = 0.03, 0.01
    gf, gt = jax.grad(final, argnums=(0, 1))(f0, t0)
    assert np.isfinite(gf) and np.isfinite(gt) and gt != 0
    np.testing.assert_allclose(gf, _central(lambda f: final(f, t0), f0, 1e-6), rtol=1e-5)
    np.testing.assert_allclose(gt, _central(lambda t: final(f0, t), t0, 1e-7), rtol=1e-5)
    # finite at zero force (nothing saturates) and with an infinite limit (inactive row)
    g0 = jax.grad(final, argnums=(0, 1))(0.0, jnp.inf)
    assert np.all(np.isfinite(np.asarray(g0))) and float(g0[1]) == 0.0
    # (the d/dforce at a finite, never-reached limit, by the gradient program above)
    np.testing.assert_allclose(g0[0], jax.grad(final, argnums=(0, 1))(0.0, 1.0)[0], rtol=1e-10)


def test_gradient_of_limit_cycle_amplitude_wrt_tilt_limit():
    # homogeneity: the late-window tilt is proportional to ψ*, so d(mean |ψ|)/dψ* = mean |ψ|/ψ*
    p = bpm.Params(eta_pi=0.11, walk=0.2, **BENCH)

    def amp(t):
        tr = bpm.simulate(p.replace(tilt_limit=t), jnp.zeros(2), 120.0, SPU,
                          initial_bit_inclination=jnp.array([1e-3, 0.0]) * t / 0.002)
        return jnp.mean(jnp.linalg.norm(tr.bit_tilt[-500:], axis=-1))

    t = 0.002
    a, g = jax.value_and_grad(amp)(t)
    np.testing.assert_allclose(g, a / t, rtol=1e-8)


def test_tilt_limit_validation_and_tracing():
    with pytest.raises(ValueError, match="tilt_limit"):
        bpm.Params(tilt_limit=-0.01, **BENCH)
    with pytest.raises(ValueError, match="tilt_limit"):
        bpm.Params(tilt_limit=float("nan"), **BENCH)
    assert not bpm.Params(**BENCH).has_tilt_limit
    assert bpm.Params(tilt_limit=np.inf, **BENCH).has_tilt_limit
    # traced values pass construction
    f = jax.jit(lambda t: bpm.Params(tilt_limit=t, **BENCH).tilt_limit * 2)
    assert float(f(0.5)) == 1.0
    # ψ* = 0: the hole follows the bit axis exactly
    tr = bpm.simulate(bpm.Params(eta_pi=0.3, tilt_limit=0.0, **BENCH), jnp.array([0.02, 0.0]), 4.0, 50)
    np.testing.assert_allclose(tr.hole_direction, tr.bit_direction, atol=1e-15)


def test_float32_saturated_spiral():
    with jax.enable_x64(False):
        p = bpm.Params(eta_pi=0.11, walk=0.2, tilt_limit=0.002, **BENCH)
        tr = bpm.simulate(p, jnp.zeros(2), 120.0, SPU, initial_bit_inclination=jnp.array([1e-3, 0.0]))
        assert tr.bit_tilt.dtype == jnp.float32
        r = np.linalg.norm(np.asarray(tr.bit_tilt[-500:]), axis=1)
    assert np.all(np.isfinite(r)) and np.all(r <= 0.002 * (1 + 1e-5)) and r.min() > 0.9 * 0.002
