"""Exact-direction kinematics (`bpm_jax._exact`): checks against the angle
formulation where it is valid, geometric invariants where it is not.

Runs share a few grids (N = 240 steps at 20 per unit, and one long build) so the
file compiles only a handful of rollouts.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bpm_jax as bpm
from bpm_jax import high_side_toolface, initial_frame, simulate_exact

SPU = 20
L = 12.0


def bench(**kw):
    base = dict(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.5, epsilon=0.1, weight=2.45e-3, clearance=1e-3)
    base.update(kw)
    return bpm.Params(**base)


def rz(alpha):
    """Rotation about the vertical (down) axis by `alpha`, clockwise seen from above
    (azimuth + alpha), acting on (north, east, down)."""
    c, s = math.cos(alpha), math.sin(alpha)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot2(alpha):
    c, s = math.cos(alpha), math.sin(alpha)
    return np.array([[c, -s], [s, c]])


def angle_positions(traj, azimuth0=0.0):
    wp = bpm.well_path(traj, azimuth0_deg=math.degrees(azimuth0))
    return np.stack([np.asarray(wp.north), np.asarray(wp.east), np.asarray(wp.tvd)], axis=-1)


def trapezoid_path(xi, tangent):
    """Independent integral of sampled tangents (trapezoid rule), from 0."""
    t = np.asarray(tangent)
    steps = 0.5 * np.diff(np.asarray(xi))[:, None] * (t[1:] + t[:-1])
    return np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])


def simpson_path(xi, tangent):
    """Simpson's rule over pairs of steps: positions at every second sample, from 0."""
    t = np.asarray(tangent)
    h = float(xi[1] - xi[0])
    n = (len(t) - 1) // 2 * 2
    steps = h / 3 * (t[0:n:2] + 4 * t[1:n:2] + t[2:n + 1:2])
    return np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])


def finite(tree):
    return all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jax.tree_util.tree_leaves(tree))


def unit_norm_error(v):
    return float(np.abs(np.linalg.norm(np.asarray(v), axis=-1) - 1.0).max())


# -- (a) small deviations: agreement with the angle formulation to second order ---------------
def _deviation_errors(params_of, inc_of, force, scales):
    errs = []
    for s in scales:
        p = params_of(s)
        a = bpm.simulate(p, jnp.asarray(force) * s, L, SPU, initial_inclination=inc_of(s))
        e = simulate_exact(p, jnp.asarray(force) * s, L, SPU, initial_inclination=inc_of(s))
        t_angle = np.asarray(bpm.direction_to_tangent(a.hole_direction))
        errs.append((np.abs(t_angle - np.asarray(e.hole_tangent)).max(),
                     np.abs(angle_positions(a) - np.asarray(e.position)).max()))
    return np.asarray(errs)


def test_small_deviations_near_vertical_agree_to_second_order():
    # 3D path (plane-2 start, force in both planes, walk), no gravity: the angle
    # formulation is the linearisation about vertical; scale the start and the force
    p = bench(weight=0.0, walk=0.1)
    errs = _deviation_errors(lambda s: p, lambda s: 0.2 * s, [0.02, 0.015], (1.0, 0.5, 0.25))
    ratios = errs[:-1] / errs[1:]
    # the deviation is ~0.44 rad at s = 1; errors fall at least like s² (measured: like s³)
    assert errs[0, 0] < 2e-2 and errs[0, 1] < 0.1
    assert np.all(ratios > 6.0), ratios


def test_small_deviations_inclined_with_gravity_agree_to_second_order():
    # inclined reference (0.8 rad, azimuth well defined), deviations scaled: force and
    # weight ∝ s. The angle formulation's arcs are first-order: errors ∝ s²
    p = bench(walk=0.1)
    errs = _deviation_errors(lambda s: p.replace(weight=0.02 * s), lambda s: 0.8, [0.02, 0.015], (1.0, 0.5, 0.25))
    ratios = errs[:-1] / errs[1:]
    assert np.all(ratios > 3.0), ratios
    assert np.all(ratios < 5.0), ratios  # really second order, not better


# -- (b) vertical start, plane-3 step -----------------------------------------------------------
def test_vertical_start_with_plane3_step():
    p = bench()
    f = 2e-2
    # a straight vertical hole, then from ξ = 0 a plane-3 force (frame: plane 2 north, 3 east)
    e = simulate_exact(p, jnp.asarray([0.0, f]), L, SPU)
    assert finite(e)
    assert unit_norm_error(e.hole_tangent) < 1e-14 and unit_norm_error(e.bit_axis) < 1e-14
    pos = np.asarray(e.position)
    assert np.abs(pos[:, 0]).max() < 1e-14  # nothing goes north
    assert pos[-1, 1] > 0.5 and np.all(np.diff(pos[:, 1]) >= 0)  # the hole turns east, plane 3
    np.testing.assert_allclose(np.asarray(e.hole_azimuth), math.pi / 2, atol=1e-12)
    # plane 2 is the left side of a hole heading east: toolface −90° (once off vertical)
    np.testing.assert_allclose(np.asarray(e.toolface)[1:], -math.pi / 2, atol=1e-12)
    # the same physics as the angle formulation's plane-2 force in the vertical plane of azimuth 90°
    a = bpm.simulate(p, jnp.asarray([f, 0.0]), L, SPU)
    np.testing.assert_allclose(np.asarray(e.hole_inclination), np.asarray(a.hole_inclination), atol=2e-5)
    np.testing.assert_allclose(pos, angle_positions(a, math.pi / 2), atol=2e-4)
    np.testing.assert_allclose(np.asarray(e.contact_force[:, 0, 1]), np.asarray(a.contact_force[:, 0, 0]), atol=1e-5)
    assert np.abs(np.asarray(e.contact_force[:, 0, 0])).max() < 1e-14


def test_vertical_start_any_force_direction_is_the_same_problem():
    # at vertical the frame's plane 2 can point anywhere: a force turned by β in the
    # frame of azimuth 0 is the force of the frame of azimuth β (no special case)
    p = bench(walk=0.1, flip=-0.05)
    f = np.array([2e-2, 5e-3])
    beta = 0.9
    e0 = simulate_exact(p, jnp.asarray(rot2(beta) @ f), L, SPU)
    e1 = simulate_exact(p, jnp.asarray(f), L, SPU, initial_azimuth=beta)
    np.testing.assert_allclose(np.asarray(e0.position), np.asarray(e1.position), atol=1e-13)
    np.testing.assert_allclose(np.asarray(e0.hole_tangent), np.asarray(e1.hole_tangent), atol=1e-13)
    np.testing.assert_allclose(np.asarray(e0.contact_force), np.asarray(e1.contact_force) @ rot2(beta).T, atol=1e-13)
    np.testing.assert_allclose(np.asarray(e0.bit_tilt), np.asarray(e1.bit_tilt) @ rot2(beta).T, atol=1e-13)


# -- (c) vertical to horizontal ------------------------------------------------------------------
def test_build_from_vertical_through_horizontal():
    p = bench()
    az = 0.7
    length = 60.0
    e = simulate_exact(p, jnp.asarray([4e-2, 0.0]), length, SPU, initial_azimuth=az)
    a = bpm.simulate(p, jnp.asarray([4e-2, 0.0]), length, SPU)
    assert finite(e)
    assert unit_norm_error(e.hole_tangent) < 1e-14 and unit_norm_error(e.bit_axis) < 1e-14
    xi = np.asarray(e.xi)
    inc = np.asarray(e.hole_inclination)
    inc_a = np.asarray(a.hole_inclination)
    small = inc < 0.3
    assert small.sum() > 50
    # while the angles are small: the angle formulation (planar build: its inclination is exact)
    assert np.abs(inc - inc_a)[small].max() < 2e-4
    np.testing.assert_allclose(np.asarray(e.position)[small], angle_positions(a, az)[small], atol=2e-4)
    # through horizontal: smooth, monotone build, still in the vertical plane of azimuth 0.7
    assert inc.max() > 2.0
    after = xi > 3.0
    assert np.all(np.diff(inc[after]) > 0)
    k = int(np.argmax(inc > math.pi / 2))
    second = np.abs(np.diff(inc[k - 20:k + 20], 2)).max()
    assert second < 1e-4  # no kink at π/2 (h² κ' ~ 1e-6)
    np.testing.assert_allclose(np.asarray(e.hole_azimuth), az, atol=1e-12)
    np.testing.assert_allclose(np.asarray(e.toolface), 0.0, atol=1e-12)  # the frame stays the high side
    tan_pos = np.asarray(e.position)[:, :2] @ np.array([-math.sin(az), math.cos(az)])
    assert np.abs(tan_pos).max() < 1e-12
    assert np.asarray(e.position)[-1, 2] < np.asarray(e.position)[k, 2]  # it climbs after horizontal
    # the planar angle formulation carries the inclination exactly: the two agree
    # all the way (to third order in the BHA's own angles)
    assert np.abs(inc - inc_a).max() < 2e-3


# -- (d) rotation about the vertical -------------------------------------------------------------
@pytest.mark.parametrize("inc0", [0.0, 0.3])
def test_rotation_about_vertical_is_a_symmetry(inc0):
    p = bench(walk=0.1, flip=-0.05)
    f = jnp.asarray([2e-2, 1.2e-2])
    alpha = 1.1
    e0 = simulate_exact(p, f, L, SPU, initial_inclination=inc0)
    e1 = simulate_exact(p, f, L, SPU, initial_inclination=inc0, initial_azimuth=alpha)
    R = rz(alpha)
    for name in ("hole_inclination", "bit_inclination", "bit_tilt", "contact_force", "stabilizer_offset",
                 "bit_force", "bit_moment", "toolface"):
        np.testing.assert_allclose(np.asarray(getattr(e1, name)), np.asarray(getattr(e0, name)), atol=1e-12,
                                   err_msg=name)
    np.testing.assert_allclose(np.asarray(e1.position), np.asarray(e0.position) @ R.T, atol=1e-12)
    np.testing.assert_allclose(np.asarray(e1.hole_tangent), np.asarray(e0.hole_tangent) @ R.T, atol=1e-13)
    moved = np.asarray(e0.hole_inclination) > 1e-3
    dphi = np.mod(np.asarray(e1.hole_azimuth - e0.hole_azimuth) + math.pi, 2 * math.pi) - math.pi
    np.testing.assert_allclose(dphi[moved], alpha, atol=1e-9)
    # a genuinely 3D path whose frame turns away from the high side
    assert np.ptp(np.asarray(e0.hole_azimuth)[moved]) > 0.05
    assert np.abs(np.asarray(e0.toolface)).max() > 1e-3


def test_frame_is_orthonormal_and_transported_without_spin():
    p = bench(walk=0.1, flip=-0.05)
    e = simulate_exact(p, jnp.asarray([2e-2, 1.2e-2]), L, SPU, initial_inclination=0.3)
    fr = np.asarray(e.frame)
    np.testing.assert_allclose(np.einsum("tai,tbi->tab", fr, fr), np.broadcast_to(np.eye(3), fr.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(fr), 1.0, atol=1e-14)
    # the axis is the chord direction extrapolated half a step: within h κ / 2
    c1 = np.asarray(e.chords[:, 0])
    c1 = c1 / np.linalg.norm(c1, axis=-1, keepdims=True)
    mid = c1[1:] + c1[:-1]
    mid = mid / np.linalg.norm(mid, axis=-1, keepdims=True)
    assert np.abs(fr[:, 0] - c1).max() < 2e-3
    off_mid = np.abs(fr[:-1, 0] - mid).max(axis=-1)
    # second-order accurate mid-step direction, except at the few steps where the
    # chord's rate jumps or kinks (ξ = 0: the force tilts the bit at once, so T jumps;
    # ξ = 1: that jump passes stabilizer 1; contact switches)
    start_off = np.abs(fr[:, 0] - c1).max(axis=-1)
    assert np.median(off_mid) < 1e-6 < 1e-2 * np.median(start_off) and off_mid.max() < 1e-3
    # minimal rotation: e2 moves only along the axis; its e3 component is second order
    de2 = fr[1:, 1] - fr[:-1, 1]
    spin = np.abs(np.einsum("ti,ti->t", de2, fr[:-1, 2])).max()
    turn = np.linalg.norm(fr[1:, 0] - fr[:-1, 0], axis=-1).max()
    assert spin < turn**2, (spin, turn)  # a frame spinning with the high side would be O(turn)
    # toolface converts frame components to high side / right side
    hs = np.asarray(e.to_high_side(e.rss_force))
    np.testing.assert_allclose(np.linalg.norm(hs, axis=-1), np.linalg.norm(np.asarray(e.rss_force), axis=-1), atol=1e-15)
    tau = np.asarray(high_side_toolface(jnp.asarray(fr)))
    np.testing.assert_allclose(tau, np.asarray(e.toolface), atol=0)


def test_initial_frame_is_high_side_for_an_inclined_start():
    inc, az = 0.6, 2.0
    t = bpm.angles_to_tangent(inc, az)
    fr = np.asarray(initial_frame(t, jnp.asarray(az)))
    high = np.array([math.cos(inc) * math.cos(az), math.cos(inc) * math.sin(az), -math.sin(inc)])
    right = np.array([-math.sin(az), math.cos(az), 0.0])
    np.testing.assert_allclose(fr, np.stack([np.asarray(t), high, right]), atol=1e-15)
    assert abs(float(high_side_toolface(jnp.asarray(fr)))) < 1e-15


def test_high_side_command_turns_at_constant_toolface():
    # gravity-toolface command from an inclined hole: (build, right turn) fixed
    # relative to the high side, whereas the transported frame drifts off it in 3D
    p = bench(walk=0.1)
    cmd = jnp.asarray([2e-2, 1.2e-2])
    e = simulate_exact(p, cmd, L, SPU, initial_inclination=0.5, rss_frame="high_side")
    assert finite(e)
    np.testing.assert_allclose(np.asarray(e.to_high_side(e.rss_force)), np.broadcast_to(cmd, e.rss_force.shape),
                               atol=1e-15)
    az = np.asarray(e.hole_azimuth)[np.asarray(e.xi) > 2.0]  # after the initial bit transient
    assert np.all(np.diff(az) > 0) and az[-1] - az[0] > 0.1  # a right-hand turn throughout
    t = simulate_exact(p, cmd, L, SPU, initial_inclination=0.5)
    assert np.abs(np.asarray(t.toolface)).max() > 1e-3  # the transported frame has turned off the high side
    # at the start both frames are the high-side frame
    np.testing.assert_allclose(np.asarray(e.position[:2]), np.asarray(t.position[:2]), atol=1e-15)


# -- (e) the position is the integral of the tangent ------------------------------------------------
def test_position_is_the_integral_of_the_tangent():
    p = bench(walk=0.1, flip=-0.05)
    e = simulate_exact(p, jnp.asarray([2e-2, 1.2e-2]), L, SPU, initial_inclination=0.3)
    pos = np.asarray(e.position)
    xi = np.asarray(e.xi)
    # quadrature of the sampled tangents, independent of the stepper's stage rule:
    # trapezoid over the whole hole (the initial bit transient, rate 1/(ηΠε) = 20, is
    # under-resolved by h = 0.05), Simpson after it
    np.testing.assert_allclose(pos, trapezoid_path(xi, e.hole_tangent), atol=1e-4)
    j0 = int(np.argmax(xi >= 2.0))
    simpson = simpson_path(xi[j0:], e.hole_tangent[j0:])
    np.testing.assert_allclose(pos[j0::2][: len(simpson)] - pos[j0], simpson, atol=5e-6)
    # chords are window means of the tangent: λ c_k = R(ξ − s_{k−1}) − R(ξ − s_k)
    t0 = np.asarray(bpm.angles_to_tangent(0.3, 0.0))

    def R_at(j):  # position at grid index j (straight history before 0)
        return pos[j] if j >= 0 else j / SPU * t0

    for j in range(0, len(pos), 7):
        np.testing.assert_allclose(np.asarray(e.chords[j, 0]), R_at(j) - R_at(j - SPU), atol=1e-13)
        np.testing.assert_allclose(np.asarray(e.chords[j, 1]), R_at(j - SPU) - R_at(j - 2 * SPU), atol=1e-13)


# -- (f) transformations -------------------------------------------------------------------------
def test_gradient_matches_central_differences():
    # reverse mode through the per-step checkpointed rollout (checkpoint=1) against
    # central differences of the plain one; vertical start, so the guards at zero
    # (inclination and toolface at vertical) are on the path

    def loss(x, checkpoint=None):
        p = bench(eta_pi=x[0], walk=0.1)
        e = simulate_exact(p, x[1:3], L, SPU, initial_azimuth=x[3], checkpoint=checkpoint)
        return (e.position[-1] @ jnp.asarray([1.0, 2.0, 3.0]) + jnp.sum(e.hole_inclination)
                + jnp.sum(e.bit_inclination) + 1e-2 * jnp.sum(e.toolface))

    x0 = jnp.asarray([0.5, 2e-2, 1e-2, 0.4])
    g = np.asarray(jax.grad(loss)(x0, 1))
    assert np.all(np.isfinite(g))
    fd = []
    for i, step in enumerate((1e-5, 1e-6, 1e-6, 1e-5)):
        dx = jnp.zeros(4).at[i].set(step)
        fd.append((float(loss(x0 + dx)) - float(loss(x0 - dx))) / (2 * step))
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-8)


def test_vmap_over_params_and_forces_matches_a_loop():
    eps = jnp.asarray([0.3, 0.5])
    forces = jnp.asarray([[2e-2, 0.0], [1e-2, 1.5e-2]])

    def run(ep, f):
        return simulate_exact(bench(eta_pi=ep), f, L, SPU, initial_inclination=0.2)

    batched = jax.jit(jax.vmap(run))(eps, forces)
    for i in range(2):
        single = run(eps[i], forces[i])
        np.testing.assert_allclose(np.asarray(batched.position[i]), np.asarray(single.position), atol=1e-13)
        np.testing.assert_allclose(np.asarray(batched.contact_force[i]), np.asarray(single.contact_force), atol=1e-13)


# -- (g) bad inputs ----------------------------------------------------------------------------
def test_bad_inputs_raise():
    p = bench()
    with pytest.raises(ValueError, match="Params"):
        simulate_exact({"eta_pi": 0.5}, (0.0, 0.0), L, SPU)
    with pytest.raises(ValueError, match="whole number of steps"):
        simulate_exact(p, (0.0, 0.0), 1.03, SPU)
    with pytest.raises(ValueError, match="steps_per_unit"):
        simulate_exact(p, (0.0, 0.0), L, 2.5)
    with pytest.raises(ValueError, match="non-finite"):
        simulate_exact(p, (np.nan, 0.0), L, SPU)
    with pytest.raises(ValueError, match="initial_azimuth"):
        simulate_exact(p, (0.0, 0.0), L, SPU, initial_azimuth=np.inf)
    with pytest.raises(ValueError, match="initial_azimuth"):
        simulate_exact(p, (0.0, 0.0), L, SPU, initial_azimuth=[0.0, 1.0])
    with pytest.raises(ValueError, match="straight up"):
        simulate_exact(p, (0.0, 0.0), L, SPU, initial_inclination=math.pi)
    with pytest.raises(ValueError, match="bit axis"):
        simulate_exact(p, (0.0, 0.0), L, SPU, initial_inclination=0.2, initial_bit_inclination=1.2)
    with pytest.raises(ValueError, match="not finite"):
        simulate_exact(p, (0.0, 0.0), L, SPU, initial_inclination=np.nan)
    with pytest.raises(ValueError, match="rss_frame"):
        simulate_exact(p, (0.0, 0.0), L, SPU, rss_frame="toolface")
    with pytest.raises(ValueError, match="checkpoint"):
        simulate_exact(p, (0.0, 0.0), L, SPU, checkpoint=-3)
