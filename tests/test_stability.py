import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bpm_jax as bpm


def bench(eta_pi=0.2, **kw):
    base = dict(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=eta_pi, epsilon=0.1, weight=0.0, clearance=0.0)
    base.update(kw)
    return bpm.Params(**base)


def test_benchmark_hopf_matches_seed_and_simulation():
    h = jax.jit(bpm.critical_eta_pi)(bench())
    assert float(h.eta_pi) == pytest.approx(0.147, abs=1e-3)  # seed §3.1
    assert float(h.residual) < 1e-12
    assert float(h.pitch) == pytest.approx(2 * np.pi / float(h.omega))
    # the rightmost pair sits on the imaginary axis there, left of it above, right below
    at = bpm.linear_stability(bench(float(h.eta_pi)))
    assert abs(at.roots[0].real) < 1e-9 and abs(abs(at.roots[0].imag) - float(h.omega)) < 1e-8
    assert bpm.linear_stability(bench(float(h.eta_pi) + 0.01)).stable
    assert not bpm.linear_stability(bench(float(h.eta_pi) - 0.01)).stable


def test_rightmost_root_matches_simulated_decay_and_period():
    p = bench(0.2)
    r = bpm.linear_stability(p)
    s0 = r.roots[0]
    assert r.residuals[0] < 1e-10 and r.zero_root_residual < 1e-12
    tr = bpm.simulate(p, bpm.rss_step(1.0, (2e-2, 0.0)), 40.0, 100)
    xi = np.asarray(tr.xi)
    t = np.asarray(tr.bit_tilt[:, 0])
    sel = xi > 8
    x, y = xi[sel], t[sel] - t[sel][-200:].mean()
    i = np.where((y[1:-1] > y[:-2]) & (y[1:-1] > y[2:]))[0] + 1
    period = np.diff(x[i]).mean()
    rate = np.polyfit(x[i], np.log(np.abs(y[i])), 1)[0]
    assert period == pytest.approx(2 * np.pi / abs(s0.imag), rel=2e-3)
    assert rate == pytest.approx(s0.real, rel=3e-2)


def test_free_contact_is_the_one_stabilizer_bha_rescaled():
    # floating middle stabilizer: the BHA is a one-span BHA of length 2ℓ1. Rescaling by
    # ℓ1' = 2ℓ1 gives Δ' = Δ/2, F*' = F*/4 so ηΠ' = 4ηΠ, χ' = χ/4 so ε' = ε/4, s' = 2s.
    p = bench(0.3, walk=0.1, flip=-0.2)
    q = bpm.Params(segments=(1.0,), rss_position=1 / 12, eta_pi=1.2, epsilon=0.025, walk=0.1, flip=-0.2, clearance=())
    a = bpm.linear_stability(p, "free", n_roots=3).roots
    b = bpm.linear_stability(q, "ideal", n_roots=3).roots
    np.testing.assert_allclose(2 * a, b, rtol=1e-8)


def test_critical_eta_pi_vmaps_over_other_parameters():
    eps = jnp.array([0.08, 0.1, 0.12])
    f = jax.jit(jax.vmap(lambda e: bpm.critical_eta_pi(bench(epsilon=e)).eta_pi))
    batched = np.asarray(f(eps))
    for i, e in enumerate(eps):
        assert batched[i] == pytest.approx(float(bpm.critical_eta_pi(bench(epsilon=float(e))).eta_pi), rel=1e-12)
    assert np.all(np.diff(batched) < 0)  # a stiffer bit (larger ε) is stable to smaller ηΠ


def test_bad_contact_raises():
    with pytest.raises(ValueError, match="contact must be one of"):
        bpm.linear_stability(bench(), "sticky")
    with pytest.raises(ValueError, match="needs rss"):
        bpm.linear_stability(bench(), "steady")


def test_steady_contact_linearisation_matches_simulated_sliding_mode():
    # stabilizer held on the wall by a constant plane-2 force; a small plane-3 kick excites
    # the sliding (tangential) mode, stiffened by the wall curvature: neither ideal nor free
    p = bench(0.3, clearance=1e-3)
    F = (2e-2, 0.0)
    steady = bpm.linear_stability(p, "steady", F).roots
    ideal = bpm.linear_stability(p, "ideal").roots
    free = bpm.linear_stability(p, "free").roots
    sliding = [r for r in steady if np.min(np.abs(r - ideal)) > 1e-6][0]
    spu = 100
    f = np.zeros((60 * spu, 2))
    f[:, 0] = F[0]
    f[30 * spu: 31 * spu, 1] = 2e-4
    tr = bpm.simulate(p, jnp.asarray(f), 60.0, spu)
    assert np.all(np.linalg.norm(np.asarray(tr.contact_force[5 * spu:, 0]), axis=-1) > 0)  # always on the wall
    xi = np.asarray(tr.xi)
    t = np.asarray(tr.bit_tilt[:, 1])
    sel = xi > 33
    x, y = xi[sel], t[sel] - t[sel][-300:].mean()
    i = (np.where((y[1:-1] > y[:-2]) & (y[1:-1] > y[2:]))[0] + 1)[:10]
    period = np.diff(x[i]).mean()
    rate = np.polyfit(x[i], np.log(np.abs(y[i])), 1)[0]
    assert period == pytest.approx(2 * np.pi / abs(sliding.imag), rel=1.5e-3)
    assert abs(period - 2 * np.pi / abs(ideal[0].imag)) > 5e-3  # distinguishable from ideal
    assert abs(free[0].real - rate) > 0.3  # and far from free
    assert rate == pytest.approx(sliding.real, rel=3e-2)


def test_pseudospectral_generator_converges_to_the_characteristic_roots():
    p = bench(0.2, weight=2.45e-3)
    ref = bpm.linear_stability(p, method="grid", n_roots=4).roots
    errs = []
    for M in (8, 16, 32):
        ev = np.linalg.eigvals(np.asarray(bpm.generator_matrix(p, order=M)))
        errs.append(max(np.min(np.abs(ev - r)) for r in ref))
        # the rigid rotation and Y + const: a (split) double zero
        assert np.sort(np.abs(ev))[1] < 1e-6
    assert errs[0] > 1e3 * errs[1] > 0 and errs[2] < 1e-10  # spectral accuracy


@pytest.mark.parametrize("contact", ["ideal", "free", "steady"])
def test_spectral_and_grid_methods_find_the_same_rightmost_roots(contact):
    q = bpm.Params(segments=(1.0, 0.5, 1.5), rss_position=0.2, eta_pi=0.3, epsilon=0.05, walk=0.2, flip=-0.1,
                   weight=1e-3, clearance=(1e-3, 2e-3))
    a = bpm.linear_stability(q, contact, rss=(1e-2, 3e-3), method="grid", n_roots=4)
    b = bpm.linear_stability(q, contact, rss=(1e-2, 3e-3), n_roots=4)
    np.testing.assert_allclose(b.roots, a.roots, rtol=1e-9, atol=1e-12)
    assert np.all(b.residuals < 1e-10) and b.stable == a.stable


def test_stability_boundary_finds_onsets_and_limits_of_the_steady_contact():
    p = bench(0.2, clearance=1e-2)
    ideal = bpm.stability_boundary(p, "ideal")
    assert ideal.has_onset and ideal.onset == pytest.approx(float(bpm.critical_eta_pi(p).eta_pi), rel=1e-9)
    assert ideal.pitch == pytest.approx(2 * np.pi / ideal.omega)
    # a floating stabilizer: the rescaled one-span BHA, stable over the whole range
    assert not bpm.stability_boundary(p, "free").has_onset
    q = p.replace(walk=0.3, flip=0.1)
    F = (2e-2, 5e-3)
    at0 = bpm.stability_boundary(q.replace(clearance=0.0), "steady", F)
    assert at0.onset == pytest.approx(bpm.stability_boundary(q, "ideal").onset, rel=1e-7)  # R̃* = 0 is ideal
    assert not bpm.stability_boundary(q.replace(clearance=0.5), "steady", F).has_onset  # floats: free
    mid = bpm.stability_boundary(q, "steady", F)
    assert 0.13 < mid.onset < at0.onset - 0.02  # the sliding stabilizer moves the onset
    # the nonlinear simulation on the wall decays/grows at the steady-contact root
    r = bpm.sweep(q, bpm.rss_step(1.0, F), 50.0, 50, grid={"eta_pi": [mid.onset - 0.01, mid.onset + 0.01]},
                  window=12.0)
    s_above = bpm.linear_stability(q.replace(eta_pi=mid.onset + 0.01), "steady", rss=F, n_roots=1).roots[0]
    assert r.growth_rate[0] > 0.01 and not r.stable[0]
    assert r.growth_rate[1] == pytest.approx(s_above.real, rel=0.1)


def test_critical_eta_pi_vmaps_over_segment_values():
    # traced λ values give the same onset as rebuilding Params with static segments
    lam2 = jnp.array([0.8, 1.0, 1.25])
    f = jax.jit(jax.vmap(lambda l2: bpm.critical_eta_pi(bench(), segments=jnp.stack([1.0, l2])).eta_pi))
    batched = np.asarray(f(lam2))
    for i, l2 in enumerate([0.8, 1.0, 1.25]):
        ref = float(bpm.critical_eta_pi(bench(segments=(1.0, l2))).eta_pi)
        assert batched[i] == pytest.approx(ref, rel=1e-10)
    # and it differentiates: d ηΠ*/d λ2 against a central difference
    g = jax.grad(lambda l2: bpm.critical_eta_pi(bench(), segments=jnp.stack([1.0, l2])).eta_pi)(1.0)
    fd = (float(bpm.critical_eta_pi(bench(segments=(1.0, 1.001))).eta_pi)
          - float(bpm.critical_eta_pi(bench(segments=(1.0, 0.999))).eta_pi)) / 0.002
    assert float(g) == pytest.approx(fd, rel=1e-4)
    with pytest.raises(ValueError, match="λ_\\(1\\) = 1"):
        bpm.critical_eta_pi(bench(), segments=[2.0, 1.0])


def test_stability_functions_take_simulates_options_or_say_why_not():
    p = bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.3, epsilon=0.1, walk=0.2, clearance=0.0)
    # both kinematics linearise to the same equations about a straight hole
    a = bpm.critical_eta_pi(p)
    b = bpm.critical_eta_pi(p, kinematics="exact")
    assert float(a.eta_pi) == float(b.eta_pi) and np.isfinite(float(a.eta_pi))
    with pytest.raises(ValueError, match="exact \\(Signorini\\) contact law"):
        bpm.critical_eta_pi(p, contact_smoothing=1e-3)
    with pytest.raises(ValueError, match="clearance_profile"):
        bpm.stability_boundary(p, clearance_profile=bpm.ClearanceProfile.constant(np.array([0.01])))
    with pytest.raises(ValueError, match="kinematics"):
        bpm.linear_stability(p.replace(clearance=0.01), "steady", jnp.array([0.02, 0.0]), kinematics="exact")
    with pytest.raises(ValueError, match="kinematics"):
        bpm.onset_curve(p, "walk", [0.1], kinematics="euler")
