"""Elliptical clearances and clearance profiles inside the simulator.

The solver itself is checked against brute force in test_ellipse.py and the profile
lookups against numpy.interp in test_profile.py; here the references are the
circular model (a = b), the free offsets of the steady state (which side of the
ellipse they reach), a run without the profile change (bit-identical up to the
moment the stabilizer reaches it), and central finite differences.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bpm_jax as bpm

THREE = dict(segments=(1.0, 1.0, 1.0), eta_pi=0.3, walk=0.1, flip=0.05, weight=0.01)
RSS = bpm.rss_step(2.0, (0.02, 0.005))


def test_circle_as_ellipse_or_profile_reproduces_the_circular_model():
    p = bpm.Params(clearance=(0.01, 0.008), **THREE)
    ref = bpm.simulate(p, RSS, 20.0, 50)
    assert np.max(np.abs(np.asarray(ref.contact_force))) > 0
    runs = [
        bpm.simulate(p.replace(clearance_minor=(0.01, 0.008), clearance_angle=(0.4, -1.0)), RSS, 20.0, 50),
        bpm.simulate(p, RSS, 20.0, 50, clearance_profile=bpm.ClearanceProfile.constant(jnp.array([0.01, 0.008]))),
    ]
    for r in runs:
        for name in ("hole_direction", "bit_direction", "contact_force", "stabilizer_offset"):
            np.testing.assert_allclose(getattr(r, name), getattr(ref, name), atol=1e-13, rtol=0)
        assert float(r.ncp_residual.max()) < 1e-12
    # with the bit gauge row as well
    pg = p.replace(tilt_limit=0.02)
    a = bpm.simulate(pg, RSS, 20.0, 50)
    b = bpm.simulate(pg.replace(clearance_minor=(0.01, 0.008)), RSS, 20.0, 50)
    assert np.max(np.abs(np.asarray(a.gauge_force))) > 0
    np.testing.assert_allclose(b.hole_direction, a.hole_direction, atol=1e-12)
    # one step releasing the gauge leaves the elliptical solver's polish at a residual of
    # ~6e-9 rad (the circular solver converges there), which the trajectory reports
    np.testing.assert_allclose(b.gauge_force, a.gauge_force, atol=1e-7)
    assert float(b.ncp_residual.max()) < 1e-8


def test_stabilizer_in_an_ellipse_touches_first_along_the_short_axis():
    # free (no wall) steady offset of the stabilizer is 0.00712 for a 0.005 push:
    # between the semi-axes b = 0.004 and a = 0.01
    base = dict(segments=(1.0, 1.0), eta_pi=0.3)
    free = bpm.steady_state(bpm.Params(clearance=1.0, **base), jnp.array([0.005, 0.0])).stabilizer_offset
    assert 0.004 < float(jnp.linalg.norm(free)) < 0.01
    for angle in (0.0, np.pi / 2):  # major axis along plane 2, then along plane 3
        p = bpm.Params(clearance=0.01, clearance_minor=0.004, clearance_angle=angle, **base)
        for direction in ((1.0, 0.0), (0.0, 1.0)):
            f = 0.005 * jnp.array(direction)
            tr = bpm.simulate(p, f, 30.0, 50)
            ss = bpm.steady_state(p, f)
            along_major = np.isclose(abs(np.dot(direction, (np.cos(angle), np.sin(angle)))), 1.0)
            force = float(jnp.linalg.norm(tr.contact_force[-1, 0]))
            if along_major:
                assert force == 0.0  # floats: the long axis leaves room
            else:
                assert force > 1e-4  # on the wall along the short axis
                np.testing.assert_allclose(jnp.linalg.norm(tr.stabilizer_offset[-1, 0]), 0.004, rtol=1e-9)
            np.testing.assert_allclose(ss.contact_force, tr.contact_force[-1], atol=1e-8)


def test_clearance_step_along_depth_acts_only_once_the_stabilizer_reaches_it():
    p = bpm.Params(clearance=(0.002, 0.002), segments=(1.0, 1.0, 1.0), eta_pi=0.3)
    f = jnp.array([0.02, 0.0])  # presses both stabilizers on the wall
    xi_w, L = 6.0, 12.0
    plain = bpm.simulate(p, f, L, 50, clearance_profile=bpm.ClearanceProfile.constant(jnp.array([0.002, 0.002])))
    assert np.all(np.linalg.norm(np.asarray(plain.contact_force[-50:]), axis=-1) > 0)
    xi = np.asarray(plain.xi)
    for k, s_k in ((0, 1.0), (1, 2.0)):  # washout in stabilizer k's column only
        enl = np.zeros(2)
        enl[k] = 0.006
        prof = bpm.ClearanceProfile.washout(jnp.array([0.002, 0.002]), xi_w, xi_w + 3.0, jnp.asarray(enl),
                                            spacing=0.02, length=L)
        tr = bpm.simulate(p, f, L, 50, clearance_profile=prof)
        before = xi < xi_w + s_k - 1e-9
        for name in ("hole_direction", "contact_force", "bit_tilt"):
            a, b = np.asarray(getattr(tr, name)), np.asarray(getattr(plain, name))
            # the same to rounding: the two rollouts are different programs, whose float
            # operations XLA may order differently (a few 1e-17 seen)
            np.testing.assert_allclose(a[before], b[before], rtol=0, atol=1e-15)
            assert np.max(np.abs(a[~before] - b[~before])) > 1e-6
        # the washed-out stabilizer's wall force changes the moment it enters the zone
        j = int(np.argmax(~before))
        assert not np.allclose(tr.contact_force[j, k], plain.contact_force[j, k])


def test_profile_values_are_differentiable_and_vmappable():
    p = bpm.Params(clearance=(0.002, 0.002), segments=(1.0, 1.0, 1.0), eta_pi=0.3)
    f = jnp.array([0.02, 0.004])

    def final(e):
        prof = bpm.ClearanceProfile.washout(jnp.array([0.002, 0.002]), 2.0, 4.0, e, spacing=0.02, length=8.0,
                                            kind="linear")
        tr = bpm.simulate(p, f, 8.0, 50, clearance_profile=prof)
        return tr.hole_inclination[-1] + 0.3 * tr.hole_azimuth_arc[-1]

    e0 = 0.001  # the stabilizers stay on the enlarged wall (no switch)
    g = jax.grad(final)(e0)
    # a step of 1e-6: the contact solve's residual is ~1e-17 at most steps but can be
    # ~6e-10 at one (seen at XLA's optimisation level 0, the suite's), which a 1e-7
    # difference quotient amplifies to 8e-5; at 1e-6 it agrees to 6e-10 either way
    fd = (final(e0 + 1e-6) - final(e0 - 1e-6)) / 2e-6
    assert g != 0
    np.testing.assert_allclose(g, fd, rtol=1e-5)
    es = jnp.array([0.0, 0.001, 0.003])
    # vmapped and single runs round differently; where one step's contact solve stops at
    # a residual of ~6e-10 (above) that difference grows to 6e-12 in the end direction
    np.testing.assert_allclose(jax.vmap(final)(es), [final(e) for e in es], rtol=0, atol=5e-11)


def test_elliptical_walls_with_exact_kinematics_and_in_a_sweep():
    p = bpm.Params(clearance=(0.01, 0.008), clearance_minor=(0.005, 0.008), clearance_angle=(0.3, 0.0),
                   tilt_limit=0.03, **THREE)
    tr = bpm.simulate(p, RSS, 10.0, 50, kinematics="exact", initial_inclination=0.3)
    ang = bpm.simulate(p, RSS, 10.0, 50, initial_inclination=0.3)
    assert np.all(np.isfinite(np.asarray(tr.position)))
    sc = bpm.Scales.from_stiffness(3.66, 7.2e6)
    wp = bpm.well_path(tr, sc)  # the exact path itself, in metres
    np.testing.assert_allclose(np.stack([wp.north, wp.east, wp.tvd], -1), np.asarray(tr.position) * 3.66, rtol=1e-6)
    ft = bpm.to_field(tr, sc)  # field units of the exact run: its own path and angles
    np.testing.assert_allclose(ft.north, np.asarray(tr.position)[:, 0] * 3.66, rtol=1e-12)
    np.testing.assert_allclose(ft.inclination, np.degrees(np.asarray(tr.hole_inclination)), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ft.bit_inclination, np.degrees(np.asarray(tr.bit_inclination)), rtol=1e-12, atol=1e-12)
    t = np.asarray(tr.hole_tangent)  # dogleg severity: the turning of the tangent per 30 m, by numpy
    turn = np.arctan2(np.linalg.norm(np.cross(t[2:], t[:-2]), axis=-1), np.sum(t[2:] * t[:-2], axis=-1))
    dls = np.degrees(turn / (2 * 3.66 / 50)) * 30.0
    np.testing.assert_allclose(np.asarray(ft.dls)[1:-1][10:-10], dls[10:-10], rtol=2e-2, atol=1e-3)
    with pytest.raises(ValueError, match="true azimuths"):
        bpm.to_field(tr, sc, azimuth0_deg=10.0)
    assert float(tr.ncp_residual.max()) < 1e-8  # (the elliptical polish stalls near 1e-9 at some switches)
    # the two kinematics start alike (they part at second order in the angles, test_exact.py)
    np.testing.assert_allclose(tr.hole_inclination[:50], ang.hole_inclination[:50], atol=1e-4)
    res = bpm.sweep(p, RSS, 10.0, 50, grid={"clearance_minor": [[0.002, 0.008], [0.005, 0.008]]}, window=2.0, initial_inclination=0.3)
    np.testing.assert_allclose(res.curvature[1], np.polyfit(
        np.asarray(ang.xi[-101:-1]), np.asarray(ang.hole_direction[-101:-1]), 1)[0], rtol=1e-6)
    assert res.max_contact_force[0, 0] != res.max_contact_force[1, 0]


def test_wall_options_validation():
    with pytest.raises(ValueError, match="must not exceed clearance"):
        bpm.Params(clearance=0.01, clearance_minor=0.02, segments=(1.0, 1.0))
    with pytest.raises(ValueError, match="clearance_minor"):
        bpm.Params(clearance=0.01, clearance_minor=-0.001, segments=(1.0, 1.0))
    with pytest.raises(ValueError, match="no non-ideal"):
        bpm.Params(clearance=(), clearance_minor=0.001, segments=(1.0,))
    p = bpm.Params(clearance=(0.01, 0.01), segments=(1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="stabilizer columns"):
        bpm.simulate(p, jnp.zeros(2), 2.0, 50, clearance_profile=bpm.ClearanceProfile.constant(jnp.ones(3) * 0.01))
    with pytest.raises(ValueError, match="ClearanceProfile"):
        bpm.simulate(p, jnp.zeros(2), 2.0, 50, clearance_profile=0.01)
    with pytest.raises(ValueError, match="kinematics"):
        bpm.simulate(p, jnp.zeros(2), 2.0, 50, kinematics="euler")


def test_steady_state_takes_simulates_walls_and_refuses_what_has_no_steady_state():
    # smoothed elliptical walls with a saturated bit gauge: the steady state is where a long
    # simulate() with the same walls settles (the smoothing covers the gauge row in both)
    p = bpm.Params(segments=(1.0, 1.0), eta_pi=0.5, walk=0.1, flip=0.05, clearance=2e-3, clearance_minor=1e-3,
                   clearance_angle=0.3, tilt_limit=0.004)
    f = jnp.array([0.03, 0.01])
    mu = 2e-3
    ss = bpm.steady_state(p, f, contact_smoothing=mu)
    tr = bpm.simulate(p, f, 80.0, 50, contact_smoothing=mu)
    kap = (np.asarray(tr.hole_direction[-1]) - np.asarray(tr.hole_direction[-501])) / 10.0
    np.testing.assert_allclose(np.asarray(ss.curvature), kap, rtol=1e-7)
    np.testing.assert_allclose(np.asarray(ss.contact_force), np.asarray(tr.contact_force[-1]), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ss.gauge_force), np.asarray(tr.gauge_force[-1]), rtol=1e-6)
    assert np.linalg.norm(np.asarray(ss.gauge_force)) > 0 and np.all(np.linalg.norm(ss.contact_force, axis=-1) > 0)
    assert float(ss.residual) < 1e-12 and float(ss.ncp_residual) < 1e-12
    # the smoothed law is soft: the exact-contact steady state differs by O(μ)
    hard = bpm.steady_state(p, f)
    assert 1e-6 < np.abs(np.asarray(hard.curvature - ss.curvature)).max() < 1e-2
    with pytest.raises(ValueError, match="clearance_profile"):
        bpm.steady_state(p, f, clearance_profile=bpm.ClearanceProfile.constant(np.array([2e-3])))
    with pytest.raises(ValueError, match="kinematics"):
        bpm.steady_state(p, f, kinematics="exact")
    with pytest.raises(ValueError, match="contact_smoothing"):
        bpm.steady_state(p, f, contact_smoothing=-1.0)


@pytest.mark.parametrize("kw", [dict(iterations=0), dict(iterations=True), dict(ncp_sweeps=-1), dict(ncp_polish=1.5)])
def test_steady_state_refuses_bad_iteration_counts(kw):
    # checked before anything is traced: a clear error, not a silent zero-step solve
    p = bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.2, epsilon=0.1, clearance=1e-3)
    with pytest.raises(ValueError, match=f"{next(iter(kw))} must be an integer"):
        bpm.steady_state(p, (1e-2, 0.0), **kw)
