"""Spiral limit cycles as rotating waves (`bpm.spiral_limit_cycle`).

References, each independent of the rotating-wave solve:
- long `simulate` runs that settle on the cycle (the nonlinear rollout with its gauge
  row, not the linear law with a constant gain), measured with NumPy: the pitch from
  the tilt's zero crossings, the hole-direction radius from the step chords
  |ΔΘ0| = 2 r sin(ωh/2) of a circle sampled at h, the gauge force, the turning sense;
  the wave's values are the h → 0 limit, reached at the scheme's third order;
- the Hopf point of `critical_eta_pi` (the branch's start, a → 0);
- central finite differences of the function itself for its implicit derivative.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from compile_count import count_compiles

import bpm_jax as bpm

# two BHAs, walk and flip of both signs; ideal stabilizers (zero clearance), no gravity
CASES = {
    "n2": dict(segments=(1.0, 1.0), rss_position=1 / 6, epsilon=0.1, clearance=0.0, walk=0.2, flip=0.1),
    "n3": dict(segments=(1.0, 0.8, 1.2), rss_position=0.25, epsilon=0.2, clearance=0.0, walk=-0.15, flip=0.05),
}
TILT = 0.003


def _period(x, h):
    """Mean period from linearly interpolated crossings of x about its mean, between
    crossings of the same type (whole periods: the mean's offset from the cycle's
    centre, which shifts up- and down-crossings opposite ways, cancels)."""
    x = x - x.mean()
    i = np.where(x[:-1] * x[1:] < 0)[0]
    t = i + x[i] / (x[i] - x[i + 1])
    k = len(t) - 1 - (len(t) - 1) % 2
    return 2 * (t[k] - t[0]) / k * h


def _below_onset(kw, frac=0.6):
    p = bpm.Params(eta_pi=0.15, tilt_limit=TILT, **kw)
    hp = bpm.critical_eta_pi(p)
    assert hp.status_name() == "onset"
    return p.replace(eta_pi=frac * float(hp.eta_pi)), hp


def _decay(gauge, spu, after=0.0):
    """Rate and angular frequency at which the gauge force |G(ξ)| settles on its final
    value: a line through log|G − G∞| at the local maxima of the deviation (between
    1e-9 and 1e-3 of G∞, after ξ = `after`), and π over the maxima's mean spacing.
    |G| does not change when the spiral is turned or drilled later, so it sees only the
    wave's non-trivial modes, at their co-rotating frequencies."""
    g = np.linalg.norm(np.asarray(gauge), axis=1)
    x = np.arange(len(g)) / spu
    d = np.abs(g - g[-1])
    peaks = np.where((d[1:-1] > d[:-2]) & (d[1:-1] >= d[2:]))[0] + 1
    sel = peaks[(d[peaks] < 1e-3 * g[-1]) & (d[peaks] > 1e-9 * g[-1]) & (x[peaks] > after)]
    assert len(sel) > 10
    return np.polyfit(x[sel], np.log(d[sel]), 1)[0], np.pi / np.mean(np.diff(x[sel]))


def _measured(p, spu, pitch, tr=None):
    """Pitch, direction radius, gauge force and sense of the settled `simulate` run."""
    h = 1 / spu
    if tr is None:
        tr = bpm.simulate(p, jnp.zeros(2), 160.0, spu, initial_bit_inclination=jnp.array([1e-3, 0.0]))
    w = 40 * spu
    psi = np.asarray(tr.bit_tilt)[-w:]
    chords = np.linalg.norm(np.diff(np.asarray(tr.hole_direction)[-w:], axis=0), axis=1)
    radius = chords / (2 * np.sin(np.pi * h / pitch))
    angle = np.unwrap(np.arctan2(psi[:, 1], psi[:, 0]))
    gauge = np.linalg.norm(np.asarray(tr.gauge_force)[-w:], axis=1)
    return dict(pitch=_period(psi[:, 0], h), radius=radius, gauge=gauge, tilt=np.linalg.norm(psi, axis=1),
                sense=np.sign(angle[-1] - angle[0]), omega=(angle[-1] - angle[0]) / ((len(angle) - 1) * h),
                decay=_decay(tr.gauge_force, spu))


@pytest.fixture(scope="module")
def waves():
    """Per case: the parameters below onset, their Hopf point and the wave."""
    out = {}
    for name, kw in CASES.items():
        p, hp = _below_onset(kw)
        out[name] = (p, hp, bpm.spiral_limit_cycle(p))
    return out


@pytest.fixture(scope="module")
def settled(waves):
    """Per case: `_measured` of a 160-ℓ1 run at 50 steps per ℓ1 from a small tilt."""
    return {name: _measured(p, 50, float(w.pitch)) for name, (p, _, w) in waves.items()}


@pytest.fixture(scope="module")
def settled25(waves):
    """Per case: the same at 25 steps per ℓ1 (for the h → 0 limit)."""
    return {name: _measured(p, 25, float(w.pitch)) for name, (p, _, w) in waves.items()}


@pytest.mark.parametrize("name", sorted(CASES))
def test_rotating_wave_is_the_cycle_simulate_settles_on(name, waves, settled, settled25):
    p, _, wave = waves[name]
    assert wave.status_name() == "spiral" and bool(wave.converged)
    assert float(wave.gauge_gain) > 0 and float(wave.residual) < 1e-10
    sim = settled[name]
    # a saturated, circular spiral: |ψ| = ψ*, constant chords
    np.testing.assert_allclose(sim["tilt"], TILT, rtol=1e-12)
    assert np.ptp(sim["radius"]) < 1e-9 * sim["radius"].mean()
    np.testing.assert_allclose(float(wave.tilt_amplitude), TILT)
    # the wave at the scheme's error (measured at 50 steps per ℓ1: pitch 4e-6,
    # radius 1e-5, gauge force 3e-5 relative)
    np.testing.assert_allclose(sim["pitch"], float(wave.pitch), rtol=2e-5)
    np.testing.assert_allclose(sim["radius"].mean(), float(wave.direction_amplitude), rtol=5e-5)
    np.testing.assert_allclose(sim["gauge"].mean(), float(wave.gauge_force), rtol=1.5e-4)
    assert sim["sense"] == float(wave.sense)
    # the derived amplitudes: dogleg = ω · radius, spiral radius = radius / ω
    om = 2 * np.pi / float(wave.pitch)
    np.testing.assert_allclose(float(wave.omega), om, rtol=1e-14)
    np.testing.assert_allclose(float(wave.curvature_amplitude), om * float(wave.direction_amplitude), rtol=1e-14)
    np.testing.assert_allclose(float(wave.spiral_radius), float(wave.direction_amplitude) / om, rtol=1e-14)
    # h → 0: the error of the 25-step run is 2³ = 8 times that of the 50-step one
    # (measured 8.1 and 8.2), so the wave is the limit, not a nearby number; the
    # Richardson extrapolation (8 x₅₀ − x₂₅)/7 of the runs is the wave to 1e-5 or
    # better (measured: pitch 6e-8 and 1.1e-7, radius 3e-7 and 4.6e-7, gauge force
    # 1.8e-6 and 1.9e-6)
    coarse = settled25[name]
    e25 = abs(coarse["pitch"] / float(wave.pitch) - 1)
    e50 = abs(sim["pitch"] / float(wave.pitch) - 1)
    assert 6.0 < e25 / e50 < 10.0, (e25, e50)
    rich = {f: (8 * np.mean(sim[f]) - np.mean(coarse[f])) / 7 for f in ("pitch", "radius", "gauge")}
    np.testing.assert_allclose(rich["pitch"], float(wave.pitch), rtol=1e-6)
    np.testing.assert_allclose(rich["radius"], float(wave.direction_amplitude), rtol=3e-6)
    np.testing.assert_allclose(rich["gauge"], float(wave.gauge_force), rtol=1e-5)


@pytest.mark.parametrize("name", sorted(CASES))
def test_wave_stability_is_the_rate_simulate_settles_at(name, waves, settled):
    # the rightmost non-trivial root of the co-rotating linearisation against the rate
    # and frequency at which the nonlinear rollout's gauge force settles
    _, _, wave = waves[name]
    root = complex(wave.rightmost)
    assert bool(wave.stable) and root.real < 0
    rate, freq = settled[name]["decay"]
    np.testing.assert_allclose(rate, root.real, rtol=2e-3)
    np.testing.assert_allclose(freq, abs(root.imag), rtol=2e-3)
    np.testing.assert_allclose(float(wave.multiplier), np.exp(root.real * float(wave.pitch)), rtol=1e-12)
    assert float(wave.trivial_residual) < 1e-5


def test_coexisting_waves_of_both_senses_each_attract(waves, settled):
    # n2 below onset has two saturated spirals of opposite senses, both stable: the
    # small-tilt start settles on the onset branch's, a rotating RSS kick in the other
    # sense (released after 15 ℓ1) on the other, each at its own pitch, gauge force
    # and predicted decay rate
    p, _, onset_wave = waves["n2"]
    ws = bpm.rotating_waves(p)
    names = ws.status_name()
    k = np.where(names == "spiral")[0]
    assert len(k) == 2 and set(np.asarray(ws.sense)[k]) == {-1.0, 1.0}
    assert np.all(names[len(k):] == "empty") and np.all(np.asarray(ws.residual)[k] < 1e-10)
    same = k[np.asarray(ws.sense)[k] == float(onset_wave.sense)][0]
    other = k[np.asarray(ws.sense)[k] != float(onset_wave.sense)][0]
    for f in ("pitch", "gauge_gain", "curvature_amplitude"):
        np.testing.assert_allclose(float(getattr(ws, f)[same]), float(getattr(onset_wave, f)), rtol=1e-10)
    assert bool(ws.stable[same]) and bool(ws.stable[other])
    spu, om = 50, float(ws.omega[other]) * float(ws.sense[other])
    xi = np.arange(160 * spu) / spu
    kick = 0.002 * np.stack([np.cos(om * xi), np.sin(om * xi)], 1) * (xi < 15.0)[:, None]
    tr = bpm.simulate(p, jnp.asarray(kick), 160.0, spu)
    sim = _measured(p, spu, float(ws.pitch[other]), tr)
    # the pitch, and the rotation rate of ψ (third order: 6.6e-5 at 25 steps, 8.0e-6 at 50)
    np.testing.assert_allclose(sim["pitch"], float(ws.pitch[other]), rtol=2e-5)
    np.testing.assert_allclose(sim["omega"], om, rtol=2e-5)
    np.testing.assert_allclose(sim["gauge"].mean(), float(ws.gauge_force[other]), rtol=1e-3)
    rate, freq = _decay(tr.gauge_force, spu, after=15.0)
    np.testing.assert_allclose(rate, complex(ws.rightmost[other]).real, rtol=2e-3)
    np.testing.assert_allclose(freq, abs(complex(ws.rightmost[other]).imag), rtol=2e-3)


def test_waves_scale_with_the_tilt_limit_and_one_is_unstable(waves):
    # homogeneity: ψ* enters only through |ψ| = ψ*, so amplitudes scale with it and
    # the pitch, gain and stability do not change; n3 has a third, unstable wave
    p, _, _ = waves["n3"]
    ws = bpm.rotating_waves(p)
    ws2 = bpm.rotating_waves(p.replace(tilt_limit=2 * TILT))
    k = np.where(ws.status_name() == "spiral")[0]
    assert len(k) == 3 and list(np.asarray(ws.stable)[k]) == [True, True, False]
    for f in ("pitch", "gauge_gain", "sense"):
        np.testing.assert_allclose(np.asarray(getattr(ws2, f))[k], np.asarray(getattr(ws, f))[k], rtol=1e-12)
    for f in ("direction_amplitude", "curvature_amplitude", "spiral_radius", "gauge_force"):
        np.testing.assert_allclose(np.asarray(getattr(ws2, f))[k], 2 * np.asarray(getattr(ws, f))[k], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(ws2.rightmost)[k], np.asarray(ws.rightmost)[k], rtol=1e-9)
    # the onset branch's wave is one of them
    w = waves["n3"][2]
    assert np.min(np.abs(np.asarray(ws.pitch)[k] - float(w.pitch))) < 1e-10 * float(w.pitch)


def test_both_senses_occur(waves):
    # walk of either sign: the two BHAs spiral in opposite senses (each checked
    # against its simulation above)
    assert {name: float(w.sense) for name, (_, _, w) in waves.items()} == {"n2": -1.0, "n3": 1.0}


def test_branch_starts_at_the_hopf_point(waves):
    p, hp, _ = waves["n2"]
    p = p.replace(eta_pi=(1 - 1e-7) * float(hp.eta_pi))
    wave = bpm.spiral_limit_cycle(p, onset=hp)
    assert 0 < float(wave.gauge_gain) < 1e-6
    np.testing.assert_allclose(float(wave.omega), float(hp.omega), rtol=1e-8)
    np.testing.assert_allclose(float(wave.onset), float(hp.eta_pi), rtol=1e-14)
    above = bpm.spiral_limit_cycle(p.replace(eta_pi=1.1 * float(hp.eta_pi)))
    assert above.status_name() == "above_onset" and np.isnan(float(above.pitch))


def test_gradients_match_finite_differences(waves):
    # (pitch, dogleg amplitude, gauge force) against (walk, flip, ηΠ, λ2 through a
    # rebuilt Params): one Jacobian, central differences of the function itself
    p, hp, _ = waves["n2"]

    def f(x):
        q = p.replace(walk=x[0], flip=x[1], eta_pi=x[2])
        w = bpm.spiral_limit_cycle(q)
        return jnp.stack([w.pitch, w.curvature_amplitude, w.gauge_force])

    x0 = jnp.asarray([p.walk, p.flip, p.eta_pi], dtype=float)
    J = np.asarray(jax.jacfwd(f)(x0))
    e = 1e-5
    fd = np.stack([(np.asarray(f(x0.at[k].add(e))) - np.asarray(f(x0.at[k].add(-e)))) / (2 * e) for k in range(3)],
                  axis=1)
    np.testing.assert_allclose(J, fd, rtol=1e-6, atol=1e-12)
    # λ2 (the `segments` override, traced, with its own onset search at each value),
    # against central differences; the override at the static λ is the static wave
    g = jax.grad(lambda l2: bpm.spiral_limit_cycle(p, segments=jnp.stack([1.0, l2])).pitch)(1.0)
    pl = lambda l2: float(bpm.spiral_limit_cycle(p, segments=jnp.asarray([1.0, l2])).pitch)
    np.testing.assert_allclose(float(g), (pl(1.0 + e) - pl(1.0 - e)) / (2 * e), rtol=1e-6)
    assert abs(float(g)) > 1e-3
    np.testing.assert_allclose(pl(1.0), float(waves["n2"][2].pitch), rtol=1e-12)
    # vmapped over λ2 values (each with its own onset search): the single calls
    l2 = jnp.asarray([0.9, 1.1])
    vm = jax.vmap(lambda v: bpm.spiral_limit_cycle(p, segments=jnp.stack([1.0, v])).pitch)(l2)
    for k in range(2):
        one = bpm.spiral_limit_cycle(p, segments=jnp.stack([1.0, l2[k]]))
        np.testing.assert_allclose(float(vm[k]), float(one.pitch), rtol=1e-12)


def test_branch_is_the_vmapped_wave_and_no_recompile(waves):
    p, hp, _ = waves["n2"]
    br = bpm.spiral_branch(p)  # 24 fractions of ηΠ*, one vmapped program
    np.testing.assert_allclose(np.asarray(br.eta_pi), np.linspace(0.3, 0.99, 24) * float(hp.eta_pi), rtol=1e-14)
    for k in (0, 11, 23):
        one = bpm.spiral_limit_cycle(p.replace(eta_pi=float(br.eta_pi[k])), onset=hp)
        np.testing.assert_allclose(float(br.pitch[k]), float(one.pitch), rtol=1e-12)
        np.testing.assert_allclose(float(br.spiral_radius[k]), float(one.spiral_radius), rtol=1e-12)
    assert np.all(br.status_name() == "spiral")
    # new values, same shapes: the onset search and the wave reuse their programs
    with count_compiles() as c:
        bpm.spiral_limit_cycle(p.replace(eta_pi=0.1, walk=0.25, tilt_limit=0.001))
    assert c.compiles == 0


def test_refuses_what_it_does_not_model():
    kw = CASES["n2"]
    with pytest.raises(ValueError, match="tilt limit"):
        bpm.spiral_limit_cycle(bpm.Params(eta_pi=0.1, **kw))
    with pytest.raises(ValueError, match="weight"):
        bpm.spiral_limit_cycle(bpm.Params(eta_pi=0.1, tilt_limit=TILT, **{**kw, "weight": 1e-3}))
    with pytest.raises(ValueError, match="circular clearances"):
        bpm.spiral_limit_cycle(bpm.Params(eta_pi=0.1, tilt_limit=TILT, **{**kw, "clearance": 1e-2,
                                                                          "clearance_minor": 5e-3}))
    with pytest.raises(ValueError, match="ideal stabilizers"):
        bpm.rotating_waves(bpm.Params(eta_pi=0.1, tilt_limit=TILT, **{**kw, "clearance": 1e-2}))
    with pytest.raises(ValueError, match="steps"):
        bpm.spiral_limit_cycle(bpm.Params(eta_pi=0.1, tilt_limit=TILT, **kw), steps=0)


def test_limit_cycle_command_writes_the_diagram(tmp_path, capsys, waves):
    import csv
    from pathlib import Path

    from bpm_jax.__main__ import main

    scenario = Path(bpm.__file__).parent / "scenarios" / "spiraling.toml"
    assert main(["limit-cycle", str(scenario), "--out", str(tmp_path), "--simulations", "2"]) == 0
    out = capsys.readouterr().out
    assert "no RSS force" in out  # the scenario's small RSS step is not used, and it says so
    assert (tmp_path / "limit_cycle.png").stat().st_size > 1000

    def read(name):
        with open(tmp_path / name) as fh:
            head = next(fh)
            return head, list(csv.DictReader(fh))

    head, rows = read("limit_cycle.csv")
    assert "onset" in head
    assert len(rows) == 24 and {r["status"] for r in rows} == {"spiral"}
    # the same branch from Python (the scenario is the benchmark BHA, walk 0.2, ψ* = 0.002)
    p = bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.12, epsilon=0.1, walk=0.2, clearance=0.0,
                   tilt_limit=0.002)
    br = bpm.spiral_branch(p)
    np.testing.assert_allclose([float(r["pitch"]) for r in rows], np.asarray(br.pitch), rtol=1e-9)
    np.testing.assert_allclose([float(r["curvature_amplitude"]) for r in rows], np.asarray(br.curvature_amplitude),
                               rtol=1e-9)
    assert [r["stable"] == "True" for r in rows] == list(np.asarray(br.stable))
    # every wave at 8 of those ηΠ: the branch's own wave is among them at each
    _, wrows = read("limit_cycle_waves.csv")
    etas = sorted({float(r["eta_pi"]) for r in wrows})
    assert len(etas) == 8
    for e in etas:
        k = int(np.argmin(np.abs(np.asarray(br.eta_pi) - e)))
        assert min(abs(float(r["pitch"]) - float(br.pitch[k])) for r in wrows if float(r["eta_pi"]) == e) < 1e-9
    # the simulated dots sit on the stable branch (25 steps per ℓ1: the grid's 3e-5)
    _, srows = read("limit_cycle_sim.csv")
    assert len(srows) == 2
    se = np.asarray([float(r["eta_pi"]) for r in srows])
    sim_pitch = np.asarray([float(r["pitch"]) for r in srows])
    np.testing.assert_allclose(sim_pitch, np.interp(se, np.asarray(br.eta_pi), np.asarray(br.pitch)), rtol=2e-4)
