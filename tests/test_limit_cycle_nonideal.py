"""Spiral limit cycles with non-ideal stabilizers (`bpm.spiral_limit_cycle` with a
clearance), split from `test_limit_cycle.py` so that the two files run on different
workers.

References, each independent of the rotating-wave solve: long `simulate` runs that
settle on the cycle (the nonlinear rollout with its contact rows), Newton shooting on
the rollout started from the wave's exact state, homogeneity, the ideal limit and
central differences.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_limit_cycle import CASES, TILT, _below_onset, _decay, _measured

import bpm_jax as bpm

# Non-ideal stabilizers (a clearance): below the ideal onset a saturated spiral on which
# each stabilizer either slides round its wall (|δ| = R̃*, a constant wall force) or
# floats (|δ| < R̃*, no force). n2: its one stabilizer on the wall; n4: two on the wall
# and the third floating. The straight hole is stable too here (floating stabilizers),
# so the runs start on the spiral's side: an RSS force turning at the wave's frequency
# for 15 ℓ1, then released.
NONIDEAL = {
    "n2_wall": (CASES["n2"], 2e-4),
    "n4_float": (dict(segments=(1.0, 0.8, 0.8, 1.0), rss_position=0.25, epsilon=0.2, clearance=0.0, walk=0.15,
                      flip=0.05), (5e-5, 5e-5, 1e-3)),
}


@pytest.fixture(scope="module")
def nonideal():
    out = {}
    for name, (kw, R) in NONIDEAL.items():
        p, hp = _below_onset(kw)
        p = p.replace(clearance=jnp.asarray(R))
        out[name] = (p, hp, bpm.spiral_limit_cycle(p, onset=hp))
    return out


@pytest.mark.parametrize("name", sorted(NONIDEAL))
def test_nonideal_wave_is_the_cycle_simulate_settles_on(name, nonideal):
    p, _, wave = nonideal[name]
    assert wave.status_name() == "spiral" and float(wave.residual) < 1e-10
    R = np.broadcast_to(np.asarray(NONIDEAL[name][1]), (p.n_nonideal,))
    on = np.asarray(wave.on_wall)
    assert list(on) == ([True] if name == "n2_wall" else [True, True, False])
    spu, om = 50, float(wave.omega) * float(wave.sense)
    xi = np.arange(160 * spu) / spu
    kick = 0.002 * np.stack([np.cos(om * xi), np.sin(om * xi)], 1) * (xi < 15.0)[:, None]
    tr = bpm.simulate(p, jnp.asarray(kick), 160.0, spu)
    sim = _measured(p, spu, float(wave.pitch), tr)
    w = 40 * spu
    offset = np.linalg.norm(np.asarray(tr.stabilizer_offset)[-w:], axis=-1)
    force = np.linalg.norm(np.asarray(tr.contact_force)[-w:], axis=-1)
    # on the wall all along the cycle, or floating (no force) all along it
    np.testing.assert_allclose(offset[:, on], np.broadcast_to(R[on], offset[:, on].shape), rtol=1e-9)
    assert np.all(offset[:, ~on] < 0.9 * R[~on]) and np.all(force[:, ~on] == 0)
    assert np.all(force[:, on] > 0) and np.all(np.ptp(force, axis=0) < 1e-6 * force.max())
    np.testing.assert_allclose(sim["tilt"], TILT, rtol=1e-12)
    # the wave at the scheme's error (measured at 50 steps per ℓ1: pitch 4e-6, offset
    # of the floating stabilizer 6e-6, wall forces 1e-5, gauge force 1e-5)
    np.testing.assert_allclose(sim["pitch"], float(wave.pitch), rtol=2e-5)
    np.testing.assert_allclose(sim["radius"].mean(), float(wave.direction_amplitude), rtol=5e-5)
    np.testing.assert_allclose(offset.mean(0), np.asarray(wave.stabilizer_offset), rtol=5e-5)
    np.testing.assert_allclose(force.mean(0), np.asarray(wave.wall_force), rtol=5e-5, atol=1e-15)
    np.testing.assert_allclose(sim["gauge"].mean(), float(wave.gauge_force), rtol=1.5e-4)
    assert sim["sense"] == float(wave.sense)
    # its stability: the rate at which the run settles on it after the release
    root = complex(wave.rightmost)
    assert bool(wave.stable)
    rate, freq = _decay(tr.gauge_force, spu, after=15.0)
    np.testing.assert_allclose(rate, root.real, rtol=2e-3)
    np.testing.assert_allclose(freq, abs(root.imag), rtol=2e-3)


def test_nonideal_wave_is_the_shooting_orbit(nonideal):
    # the wave's exact state (wave_state) is a periodic orbit of the rollout up to the
    # grid's error, and Newton shooting from it converges to the discretised model's
    # own cycle: its period, amplitude, wall force and Floquet multiplier are the
    # wave's (measured at 25 steps per ℓ1: 3.4e-5, 6e-5, 1.6e-4, 2.4e-4)
    p, _, wave = nonideal["n2_wall"]
    spu = 25
    x = bpm.wave_state(p, wave, steps_per_unit=spu)
    drift = np.max(np.abs(np.asarray(bpm.period_map(p, x, float(wave.pitch), steps_per_unit=spu)) - np.asarray(x)))
    assert drift < 5e-3 * float(wave.direction_amplitude)  # measured 2e-3: O(h³)
    o = bpm.periodic_orbit(p, float(wave.pitch), state=x, steps_per_unit=spu, iterations=4)
    assert bool(o.converged) and float(o.residual) < 1e-14
    np.testing.assert_allclose(float(o.period), float(wave.pitch), rtol=1e-4)
    assert abs(float(o.period) / float(wave.pitch) - 1) > 1e-6  # the grid's error: not the wave copied
    np.testing.assert_allclose(float(o.direction_amplitude), float(wave.direction_amplitude), rtol=1.5e-4)
    np.testing.assert_allclose(float(o.max_multiplier), float(wave.multiplier), rtol=1e-3)
    assert bool(o.stable) == bool(wave.stable)
    tr = bpm.orbit_trajectory(p, o, float(o.period))
    force = np.linalg.norm(np.asarray(tr.contact_force)[:, 0], axis=-1)
    np.testing.assert_allclose(force.mean(), float(wave.wall_force[0]), rtol=5e-4)


def test_nonideal_waves_scale_with_clearance_and_tilt_limit(nonideal):
    # homogeneity: ψ* and every clearance doubled together double every amplitude and
    # force; the pitch, the gains and the stability do not change. R̃* → 0 is the ideal
    # stabilizers' wave; a floating stabilizer's clearance does not enter at all
    for name in NONIDEAL:
        p, hp, w = nonideal[name]
        w2 = bpm.spiral_limit_cycle(p.replace(tilt_limit=2 * TILT, clearance=2 * p.clearance), onset=hp)
        for f in ("pitch", "gauge_gain", "sense"):
            np.testing.assert_allclose(float(getattr(w2, f)), float(getattr(w, f)), rtol=1e-9)
        for f in ("direction_amplitude", "gauge_force", "stabilizer_offset", "wall_force"):
            np.testing.assert_allclose(np.asarray(getattr(w2, f)), 2 * np.asarray(getattr(w, f)), rtol=1e-9)
        np.testing.assert_allclose(complex(w2.rightmost), complex(w.rightmost), rtol=1e-7)
        tiny = bpm.spiral_limit_cycle(p.replace(clearance=1e-9 * p.clearance), onset=hp)
        ideal = bpm.spiral_limit_cycle(p.replace(clearance=0.0 * p.clearance), onset=hp)
        np.testing.assert_allclose(float(tiny.pitch), float(ideal.pitch), rtol=1e-6)
        np.testing.assert_allclose(np.asarray(tiny.wall_force), np.asarray(ideal.wall_force), rtol=1e-5)
        assert float(abs(w.pitch / ideal.pitch - 1)) > 1e-3  # the clearance matters
    p, hp, w = nonideal["n4_float"]
    looser = bpm.spiral_limit_cycle(p.replace(clearance=p.clearance.at[2].set(5e-3)), onset=hp)
    np.testing.assert_allclose(float(looser.pitch), float(w.pitch), rtol=1e-10)


def test_row_compliance_is_the_rollouts(nonideal):
    # the co-rotating linearisation's contact compliance (for a traced λ) is the
    # rollout's static one (`static_contact`) at the static segments
    from bpm_jax._limit_cycle import _row_compliance
    from bpm_jax._step import static_contact

    for name in NONIDEAL:
        p = nonideal[name][0]
        C = jax.jit(_row_compliance)((p, jnp.asarray(p.segments)))
        ref = jax.jit(lambda q: static_contact(q, jnp.float64, True)[0])(p)
        np.testing.assert_allclose(np.asarray(C), np.asarray(ref), rtol=1e-12, atol=1e-15)


def test_nonideal_gradients_match_finite_differences(nonideal):
    # (pitch, wall force, gauge force) against (clearance, walk): the implicit
    # derivative through both continuations, against central differences
    p, _, _ = nonideal["n2_wall"]

    def f(x):
        w = bpm.spiral_limit_cycle(p.replace(clearance=x[0], walk=x[1]))
        return jnp.stack([w.pitch, w.wall_force[0], w.gauge_force])

    x0 = jnp.asarray([2e-4, float(p.walk)])
    J = np.asarray(jax.jacfwd(f)(x0))
    fd = np.stack([(np.asarray(f(x0.at[k].add(e))) - np.asarray(f(x0.at[k].add(-e)))) / (2 * e)
                   for k, e in ((0, 1e-8), (1, 1e-5))], axis=1)
    np.testing.assert_allclose(J, fd, rtol=1e-5, atol=1e-12)
    assert np.all(np.abs(J[:, 0]) > 0)


def test_nonideal_wave_ends_where_the_gauge_lets_go(nonideal):
    # opening the clearance lowers the gauge gain; where it reaches 0 the saturated
    # spiral meets the wall-bounded one (a fold) and no saturated spiral exists for a
    # larger clearance: the n2 wave at 2e-4 is one, at 6e-4 there is none, and a run
    # started like the one that reached it settles on the straight hole instead
    p, hp, w = nonideal["n2_wall"]
    gains = [float(bpm.spiral_limit_cycle(p.replace(clearance=r), onset=hp).gauge_gain) for r in (1e-4, 2e-4, 3e-4)]
    assert gains[0] > gains[1] > gains[2] > 0
    far = p.replace(clearance=6e-4)
    assert bpm.spiral_limit_cycle(far, onset=hp).status_name() != "spiral"
    spu, om = 50, float(w.omega) * float(w.sense)
    xi = np.arange(160 * spu) / spu
    kick = 0.002 * np.stack([np.cos(om * xi), np.sin(om * xi)], 1) * (xi < 15.0)[:, None]
    tr = bpm.simulate(far, jnp.asarray(kick), 160.0, spu)
    assert np.max(np.abs(np.asarray(tr.bit_tilt)[-50 * spu:])) < 1e-12


def test_limit_cycle_command_with_a_clearance(tmp_path, capsys):
    # the CLI's branch with the scenario's clearance is spiral_branch's; it says that
    # rotating_waves (ideal stabilizers only) is left out
    import csv
    from pathlib import Path

    from bpm_jax.__main__ import main

    text = (Path(bpm.__file__).parent / "scenarios" / "spiraling.toml").read_text()
    assert "clearance = 0.0\n" in text
    scenario = tmp_path / "loose.toml"
    scenario.write_text(text.replace("clearance = 0.0\n", "clearance = 1e-4\n"))
    assert main(["limit-cycle", str(scenario), "--out", str(tmp_path), "--simulations", "0"]) == 0
    assert "limit_cycle_waves.csv is not written" in capsys.readouterr().out
    assert not (tmp_path / "limit_cycle_waves.csv").exists()
    with open(tmp_path / "limit_cycle.csv") as fh:
        next(fh)
        rows = list(csv.DictReader(fh))
    p = bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.12, epsilon=0.1, walk=0.2, clearance=1e-4,
                   tilt_limit=0.002)
    br = bpm.spiral_branch(p)
    ok = br.status_name() == "spiral"
    assert ok.sum() > 10 and [r["status"] for r in rows] == list(br.status_name())
    np.testing.assert_allclose([float(r["pitch"]) for r in rows if r["status"] == "spiral"],
                               np.asarray(br.pitch)[ok], rtol=1e-9)
    ideal = bpm.spiral_branch(p.replace(clearance=0.0))
    assert np.all(np.abs(np.asarray(br.pitch)[ok] / np.asarray(ideal.pitch)[ok] - 1) > 1e-4)
