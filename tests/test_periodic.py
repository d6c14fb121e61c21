"""Periodic orbits by shooting on the rollout (`bpm.periodic_orbit`, `bpm.periodic_branch`).

References, each independent of the shooting:
- the rotating wave of `spiral_limit_cycle` (a frequency-domain solve of the
  continuous model) where both apply: its pitch, radius and Floquet multiplier
  ``exp(rightmost · pitch)``, which the shooting orbit reaches at the grid's third
  order;
- public `simulate` runs from a straight hole (no state plumbing of the shooting):
  the period from zero crossings, the tilt swing, the mean curvature, and the rate at
  which the run's period-to-period change decays (a Prony fit in NumPy), against the
  multipliers of the monodromy Jacobian.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bpm_jax as bpm

# the n2 BHA of tests/test_limit_cycle.py, below onset; 25 steps per ℓ1 and one static
# step count for every orbit below, so the shooting compiles once
KW = dict(segments=(1.0, 1.0), rss_position=1 / 6, epsilon=0.1, clearance=0.0, walk=0.2, flip=0.1)
TILT, SPU, STEPS = 0.003, 25, 48
RUN = 503 / SPU  # the runs from an orbit's state: one static step count, > 14 periods + 3 steps


def _period(x, h):
    """Mean period from linearly interpolated crossings of x about its mean, between
    crossings of the same type (as tests/test_limit_cycle.py)."""
    x = x - x.mean()
    i = np.where(x[:-1] * x[1:] < 0)[0]
    t = i + x[i] / (x[i] - x[i + 1])
    k = len(t) - 1 - (len(t) - 1) % 2
    return 2 * (t[k] - t[0]) / k * h


def _at(y, xi, h):
    """Cubic Lagrange interpolation of the samples y (rows at ξ = j h) at ξ = xi."""
    s = np.asarray(xi) / h
    j0 = np.floor(s).astype(int) - 1
    out = 0.0
    for m in range(4):
        lm = np.ones_like(s)
        for q in range(4):
            if q != m:
                lm = lm * (s - j0 - q) / (m - q)
        out = out + lm[:, None] * y[j0 + m]
    return out


def _prony_modulus(e):
    """|μ| of the dominant complex pair from the sequence e_k (K, 2): least squares
    for e_{k+2} = α e_{k+1} + β e_k (both components), |μ|² = −β."""
    A = np.concatenate([np.stack([e[1:-1, c], e[:-2, c]], 1) for c in range(2)])
    b = np.concatenate([e[2:, c] for c in range(2)])
    alpha, beta = np.linalg.lstsq(A, b, rcond=None)[0]
    return np.sqrt(-beta), alpha


def _dominant(p, o, rss=(0.0, 0.0)):
    """The monodromy's (`jax.jacfwd` of `period_map`) largest multiplier other than the
    three trivial ones (the time shift, the two turns) and its eigenvector."""
    J = jax.jacfwd(lambda x: bpm.period_map(p, x, float(o.period), rss=rss, steps_per_unit=SPU, steps=STEPS))
    w, V = np.linalg.eig(np.asarray(J(o.state)))
    keep = np.argsort(np.abs(w - 1))[3:]  # the time shift's is off 1 by O(h) where contacts switch
    w, V = w[keep], V[:, keep]
    k = np.argmax(np.abs(w))
    return w[k], V[:, k]


@pytest.fixture(scope="module")
def wave_case():
    p = bpm.Params(eta_pi=0.15, tilt_limit=TILT, **KW)
    hp = bpm.critical_eta_pi(p)
    p = p.replace(eta_pi=0.6 * float(hp.eta_pi))
    wave = bpm.spiral_limit_cycle(p)
    start = bpm.settled_state(p, 40.0, steps_per_unit=SPU)
    orbit = bpm.periodic_orbit(p, 1.01 * float(wave.pitch), state=start, steps_per_unit=SPU, steps=STEPS,
                               iterations=5)
    return p, hp, wave, orbit


def test_shooting_orbit_is_the_rotating_wave(wave_case):
    p, _, wave, o = wave_case
    assert bool(o.converged) and float(o.residual) < 1e-14
    assert o.state.shape == (2 + 6 * 2 * SPU,) and o.planes == (0, 1)
    # the grid's error at 25 steps per ℓ1 (measured: pitch −3.46e-5, radius 4.4e-5,
    # |μ| 8.8e-5 relative; at 50 steps 4.3e-6, 6.1e-6, 1e-5: third order, ratio 8.1)
    np.testing.assert_allclose(float(o.period), float(wave.pitch), rtol=5e-5)
    assert abs(float(o.period) / float(wave.pitch) - 1) > 1e-5  # the grid's error, not a copy
    np.testing.assert_allclose(float(o.direction_amplitude), float(wave.direction_amplitude), rtol=6e-5)
    np.testing.assert_allclose(float(o.tilt_amplitude), TILT, rtol=2e-5)
    # no steady turn; the time shift's multiplier is 1
    assert np.max(np.abs(np.asarray(o.drift))) < 1e-7 and float(o.trivial_distance) < 1e-9
    # the largest non-trivial multiplier is the wave's exp(rightmost · pitch) (a pair)
    np.testing.assert_allclose(float(o.max_multiplier), float(wave.multiplier), rtol=1.5e-4)
    np.testing.assert_allclose(abs(complex(o.multipliers[1])), float(wave.multiplier), rtol=1.5e-4)
    assert bool(o.stable) == bool(wave.stable)


def test_multiplier_is_the_decay_of_a_perturbed_cycle(wave_case):
    # the orbit's state perturbed along the monodromy's dominant eigenvector, run on
    # (whole grid steps, no interpolation, no re-entry through the state vector): the
    # change of the tilt from one period to the next decays by |μ| and turns by arg μ
    # per period (a 2-term Prony fit in NumPy). A random perturbation is no test of
    # the largest multiplier: ψ sees the pairs at 0.299 and 0.295 far more than the
    # one at 0.552 (measured over periods 3..13: 0.35–0.44 for seeds 0–2; 0.555–0.567
    # only over periods 10..25, where a floor of ~1e-6 times the perturbation from the
    # time shift starts to show). Along the eigenvector, measured: |μ| −9e-5, 2 Re μ
    # +1e-5 relative over periods 2..13 (the real and the imaginary part alike); the
    # same vector with its rows scaled as in a different coordinate (× h², i.e. not
    # over h) is no eigenvector of the run and gives 0.357
    p, _, wave, o = wave_case
    T, h = float(o.period), 1 / SPU
    mu, v = _dominant(p, o)
    np.testing.assert_allclose(abs(mu), float(o.max_multiplier), rtol=1e-10)
    dx = 1e-5 * v.real / np.linalg.norm(v.real)
    tr = bpm.orbit_trajectory(p, o, RUN, perturbation=dx)
    tr0 = bpm.orbit_trajectory(p, o, RUN)
    psi, psi0 = np.asarray(tr.bit_tilt), np.asarray(tr0.bit_tilt)
    # the perturbed run minus the unperturbed one: the interpolation in time of _at (and
    # of the shooting's own map) leaves period-to-period changes of ~2e-8 on the orbit
    # itself (T is no whole number of steps), a floor the perturbation reaches by
    # period 10; their difference cancels it
    at = np.arange(15) * T + 1e-9
    e = np.diff(_at(psi, at, h) - _at(psi0, at, h), axis=0)[2:]  # periods 2..13
    mod, alpha = _prony_modulus(e)
    np.testing.assert_allclose(mod, float(o.max_multiplier), rtol=5e-4)
    np.testing.assert_allclose(alpha, 2 * complex(o.multipliers[0]).real, rtol=5e-4)
    # and unperturbed it stays on the orbit: one period later the same state, up to the
    # floor above (measured 1.7e-8 after one period, 3.7e-8 after two, growing
    # linearly: 2.2e-7 after 14, a phase drift of the run against the interpolated map's
    # period of ~1e-6 relative)
    np.testing.assert_allclose(_at(psi0, np.array([T, 2 * T]), h), psi0[[0, 0]], atol=5e-8)


def test_a_cycle_that_is_no_rotating_wave(wave_case):
    # walk 0 and a steady RSS force in plane 2: the hole builds while it ripples, the
    # gauge touches and leaves along the cycle (a piecewise smooth map on the grid);
    # found from a settled run, checked against public simulate
    p, _, wave, _ = wave_case
    q = p.replace(walk=0.0)
    f = (0.002, 0.0)
    o = bpm.periodic_orbit(q, float(wave.pitch), rss=f, steps_per_unit=SPU, steps=STEPS, settle=40.0, iterations=5)
    assert bool(o.converged) and float(o.residual) < 1e-12
    tr = bpm.simulate(q, jnp.asarray(f), 60.0, SPU, initial_bit_inclination=jnp.array([1e-3, 0.0]))
    psi = np.asarray(tr.bit_tilt)
    gauge = np.linalg.norm(np.asarray(tr.gauge_force), axis=1)[-20 * SPU:]
    assert gauge.min() == 0 and gauge.max() > 0  # saturated only part of the cycle
    late = psi[-20 * SPU:]
    # the shooting's period map interpolates the grid states in time, across the gauge's
    # switches (a piecewise smooth state): its period is the run's to ~3e-5 here
    # (measured −2.0e-5 from crossings, −3.3e-5 from a least-squares shift fit of the
    # last 20 ℓ1, the same at 120 ℓ1: not a transient)
    np.testing.assert_allclose(_period(late[:, 0], 1 / SPU), float(o.period), rtol=1e-4)
    assert abs(float(o.period) / float(wave.pitch) - 1) > 1e-2  # not the wave
    # the tilt's swing: the larger plane's (3) extreme on one side is where the gauge
    # touches down, a kink, ~1e-3 short of ψ*. The run's samples over ~15 periods (T/h
    # no whole number) cover the cycle's phases; measured 0.0029955 (0.0029963 over 80
    # ℓ1 of a 120 ℓ1 run) vs the orbit's 0.0029971 (sampled every h/16), 5e-4; at 50
    # steps per ℓ1 0.0029964 vs 0.0029962. (One run's grid samples with a parabola
    # through the extreme, as before, gave 0.0029807, 0.5 % short.)
    swing = np.max(np.ptp(late, axis=0)) / 2
    np.testing.assert_allclose(swing, float(o.tilt_amplitude), rtol=1e-3)
    assert TILT - float(o.tilt_amplitude) > 1e-6  # not ψ* (measured 2.9e-6 short; the run's 3.7e-6–4.5e-6)
    # the drift per period is the run's mean turn over a whole number of periods. Not to
    # rounding: each period of the run sees the contact switches at another sub-step
    # phase, and its turn scatters by ~1e-4 (plane 2) and ~5 % (plane 3, a mean turn
    # of 5.4e-5) from period to period once settled (by ~35 ℓ1); over these 10 periods
    # measured 1.9e-7 (5e-5) and 4.2e-7 (0.8 %) off
    T, h = float(o.period), 1 / SPU
    Theta = np.asarray(tr.hole_direction)
    t0 = 40.0
    turn = (_at(Theta, np.array([t0 + 10 * T]), h) - _at(Theta, np.array([t0]), h))[0] / 10
    np.testing.assert_allclose(turn, np.asarray(o.drift), rtol=0, atol=8e-7)
    # the hole direction's swing about the run's own mean turn (measured 0.0023875 vs the
    # orbit's 0.0023885, 4e-4; one run's grid samples gave 0.0023524, 1.5 % short)
    xi = np.arange(len(Theta))[-20 * SPU:] * h
    dswing = np.max(np.ptp(Theta[-20 * SPU:] - xi[:, None] / T * turn[None, :], axis=0)) / 2
    np.testing.assert_allclose(dswing, float(o.direction_amplitude), rtol=1e-3)
    # the largest multiplier against the decay of a perturbation along its eigenvector,
    # as in test_multiplier_is_the_decay_of_a_perturbed_cycle, only to a few %: the
    # period map interpolates in time across the gauge's switches, so the grid run's
    # linearisation changes from period to period with the sub-step phase of the
    # switches, and the map's is one of them (its time shift's multiplier is off 1 by
    # 0.011). Measured over periods 1, 2, 4..13, eigenvector's real / imaginary part:
    # −4.3 %, −4.3 %, −5.1 % / −0.7 %, +1.5 %, −1.5 % at 25 steps per ℓ1; at 50,
    # +1.8 to +4.4 % / −6.6 to +3.1 % (not shrinking; 2 Re μ off by up to 20 %, not
    # checked). (The run's approach from the straight hole is no check: nonlinear for
    # ~25 periods, its turn per period settling by ~35 ℓ1; a fit over 8 ℓ1 + 15
    # periods gave 0.368.)
    mu, v = _dominant(q, o, f)
    dx = 1e-5 * v.real / np.linalg.norm(v.real)
    psi = np.asarray(bpm.orbit_trajectory(q, o, RUN, perturbation=dx).bit_tilt)
    psi0 = np.asarray(bpm.orbit_trajectory(q, o, RUN).bit_tilt)
    at = np.arange(15) * T + 1e-9
    e = np.diff(_at(psi, at, h) - _at(psi0, at, h), axis=0)[2:]
    mod, _ = _prony_modulus(e)
    assert float(o.max_multiplier) < 1 and bool(o.stable)
    np.testing.assert_allclose(abs(mu), float(o.max_multiplier), rtol=1e-10)
    np.testing.assert_allclose(mod, float(o.max_multiplier), rtol=0.08)


def _eta(e):
    return bpm.Params(eta_pi=e, tilt_limit=TILT, **KW)


def test_continuation_in_eta_pi_follows_the_rotating_wave_branch(wave_case):
    p, hp, wave, o = wave_case
    br = bpm.periodic_branch(_eta, float(p.eta_pi), o, ds=0.02, n_points=3, iterations=3)
    assert np.all(br.converged), br.residual
    assert np.all(np.diff(br.p) > 0) and br.p[-1] < float(hp.eta_pi)
    for k in range(len(br.p)):
        w = bpm.spiral_limit_cycle(_eta(float(br.p[k])), onset=hp)
        np.testing.assert_allclose(br.period[k], float(w.pitch), rtol=5e-5)
        np.testing.assert_allclose(br.direction_amplitude[k], float(w.direction_amplitude), rtol=1e-4)
        np.testing.assert_allclose(br.max_multiplier[k], float(w.multiplier), rtol=5e-4)


def test_refuses_what_it_does_not_model(wave_case):
    p = wave_case[0]
    with pytest.raises(ValueError, match="constant force"):
        bpm.periodic_orbit(p, 1.4, rss=np.zeros((10, 2)), steps_per_unit=SPU)
    with pytest.raises(ValueError, match="period"):
        bpm.periodic_orbit(p, -1.0, steps_per_unit=SPU)
    with pytest.raises(ValueError, match="too few"):
        bpm.periodic_orbit(p, 1.4, steps_per_unit=SPU, steps=20)
    with pytest.raises(ValueError, match="symmetry"):
        bpm.periodic_orbit(p.replace(weight=0.01), 1.4, steps_per_unit=SPU, planes=(0, 1))
    with pytest.raises(ValueError, match="state"):
        bpm.periodic_orbit(p, 1.4, state=np.zeros(7), steps_per_unit=SPU)
