"""Closed-loop steering (issue 19): controllers in the rollout and the loop's linear
stability. Every closed-loop rollout here is one vmapped call of one compiled program
(the same grid, length and sensor offset), compared against the open-loop run, the
recorded trajectory, closed forms and the linear theory."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bpm_jax as bpm
from bpm_jax._control import limit_force

SPU = 20
LENGTH = 50.0
N = int(LENGTH * SPU)
OFFSET = 0.5  # 10 steps behind the bit
D = int(OFFSET * SPU)


def params(eta_pi=0.5, weight=0.0, walk=0.0):
    # ideal stabilizers (clearance 0), no tilt limit: the loop is linear about a straight hole
    return bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=eta_pi, epsilon=0.1, walk=walk, flip=0.0,
                      weight=weight, clearance=0.0)


def pid(kp=0.0, ki=0.0, kd=0.0, target=(0.0, 0.0), noise=0.0, key=0, max_force=np.inf, max_rate=np.inf):
    return bpm.PIDHold(target=target, kp=kp, ki=ki, kd=kd,
                       sensor=bpm.Sensor(offset=OFFSET, noise=noise, key=jax.random.key(key)),
                       actuator=bpm.Actuator(max_force=max_force, max_rate=max_rate))


STEP = np.asarray(bpm.per_step_forces(bpm.rss_step(1.0, (2e-2, 0.0)), N, 1 / SPU, jnp.float64))
ZERO = np.zeros((N, 2))
LIMITS = dict(max_force=0.01, max_rate=0.02)
HOLD = dict(target=(0.5, 0.0))
DRIFT = params(weight=0.02, walk=0.1)

# name: (params, controller, feed-forward, initial inclination, initial bit inclination)
CASES = {
    "zero_gains": (params(weight=2.45e-3), pid(), STEP, 0.1, 0.1),
    "delay": (params(), pid(kp=0.3, target=(0.1, 0.02)), ZERO, 0.05, 0.06),
    "noise_a": (params(), pid(kp=0.3, noise=1e-3, key=1), ZERO, 0.05, 0.06),
    "noise_a_again": (params(), pid(kp=0.3, noise=1e-3, key=1), ZERO, 0.05, 0.06),
    "noise_b": (params(), pid(kp=0.3, noise=1e-3, key=2), ZERO, 0.05, 0.06),
    "limits": (params(), pid(kp=5.0, target=(0.3, 0.1), **LIMITS), ZERO, 0.0, 0.0),
    "held": (DRIFT, pid(kp=0.2, ki=0.05, **HOLD), ZERO, 0.5, 0.5),
    "drifting": (DRIFT, pid(**HOLD), ZERO, 0.5, 0.5),
    "decay": (params(eta_pi=0.2), pid(kp=0.05), ZERO, 0.0, 1e-3),
    "growth": (params(eta_pi=0.13), pid(kp=0.05), ZERO, 0.0, 1e-3),
}
NAMES = list(CASES)


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


@pytest.fixture(scope="module")
def runs():
    p, c, f, i0, b0 = (_stack(list(x)) for x in zip(*CASES.values()))
    run = jax.vmap(lambda p, c, f, i0, b0: bpm.simulate(p, f, LENGTH, SPU, controller=c, initial_inclination=i0,
                                                        initial_bit_inclination=b0))
    tr = run(p, c, f, i0, b0)
    return {name: jax.tree_util.tree_map(lambda a: np.asarray(a[k]), tr) for k, name in enumerate(NAMES)}


def test_zero_gains_equal_the_open_loop_run(runs):
    p, _, f, i0, b0 = CASES["zero_gains"]
    open_loop = bpm.simulate(p, f, LENGTH, SPU, initial_inclination=i0, initial_bit_inclination=b0)
    closed = runs["zero_gains"]
    np.testing.assert_array_equal(closed.rss_force, np.asarray(open_loop.rss_force))
    for name in ("hole_direction", "bit_direction", "bit_tilt", "rss_force"):
        a, b = np.asarray(getattr(open_loop, name)), getattr(closed, name)
        assert np.max(np.abs(a)) > 1e-3  # a run that does something
        # the same arithmetic in another compiled program: equal up to rounding
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-15, err_msg=name)


def test_sensor_reads_the_hole_direction_d_behind(runs):
    # P-only, no limits: F_j = −kp (Θ(ξ_j − d) − target), so the measurement is
    # target − F_j/kp; it must be the trajectory's own hole direction D steps back
    tr = runs["delay"]
    meas = np.asarray([0.1, 0.02]) - tr.rss_force / 0.3
    np.testing.assert_allclose(meas[D:], tr.hole_direction[:-D], rtol=0, atol=1e-14)
    # before the sensor has drilled past ξ = 0 it sees the straight initial hole
    np.testing.assert_allclose(meas[:D], np.broadcast_to([0.05, 0.0], (D, 2)), rtol=0, atol=1e-14)
    assert np.ptp(tr.hole_direction[:, 0]) > 1e-3


def test_offset_must_be_whole_steps():
    with pytest.raises(ValueError, match="whole number"):
        bpm.simulate(params(), ZERO, LENGTH, SPU, controller=bpm.PIDHold(sensor=bpm.Sensor(offset=0.525)))
    with pytest.raises(ValueError, match="needs a PRNG key"):
        bpm.simulate(params(), ZERO, LENGTH, SPU, controller=bpm.PIDHold(sensor=bpm.Sensor(offset=0.5, noise=1e-3)))
    with pytest.raises(ValueError, match="> 0"):
        bpm.Sensor(offset=0.0)
    with pytest.raises(ValueError, match="controller must be"):
        bpm.simulate(params(), ZERO, LENGTH, SPU, controller="pid")


def test_noise_is_reproducible_and_has_its_deviation(runs):
    a, a2, b = runs["noise_a"], runs["noise_a_again"], runs["noise_b"]
    np.testing.assert_array_equal(a.rss_force, a2.rss_force)
    assert np.max(np.abs(a.rss_force - b.rss_force)) > 1e-4
    # the noise itself: measurement minus the true delayed direction
    noise = np.asarray([0.0, 0.0]) - a.rss_force[D:] / 0.3 - a.hole_direction[:-D]
    assert abs(np.std(noise) / 1e-3 - 1) < 0.15  # 1180 samples: ~2 % standard error
    assert abs(np.mean(noise)) < 1e-4


def test_actuator_and_rate_limits_hold(runs):
    f = runs["limits"].rss_force
    mag = np.linalg.norm(f, axis=1)
    rate = np.linalg.norm(np.diff(f, axis=0), axis=1)
    assert np.max(mag) <= 0.01 * (1 + 1e-12) and np.max(mag) > 0.0099  # saturated, never beyond
    assert np.max(rate) <= 0.02 / SPU * (1 + 1e-9) and np.max(rate) > 0.99 * 0.02 / SPU
    assert np.linalg.norm(f[0]) <= 0.02 / SPU * (1 + 1e-9)  # the tool starts from zero force


def test_limit_force_closed_form_and_finite_gradient_at_zero():
    act = bpm.Actuator(max_force=0.01, max_rate=0.02)
    f = limit_force(jnp.asarray([0.03, 0.04]), jnp.asarray([0.0, 0.0]), act, 1.0)
    np.testing.assert_allclose(f, [0.006, 0.008], rtol=1e-14)  # the direction kept, |F| = 0.01
    f = limit_force(jnp.asarray([0.0, 1.0]), jnp.asarray([0.004, 0.0]), act, 0.1)
    step = np.asarray([-0.004, 1.0])
    np.testing.assert_allclose(f, [0.004, 0.0] + 0.002 * step / np.linalg.norm(step), rtol=1e-14)  # along ΔF
    g = jax.jacfwd(lambda x: limit_force(x, jnp.zeros(2), act, 0.1))(jnp.zeros(2))
    np.testing.assert_array_equal(g, np.eye(2))
    g = jax.grad(lambda x: jnp.sum(limit_force(x, jnp.zeros(2), bpm.Actuator(0.0 + 1e-9), 0.1)))(jnp.zeros(2))
    assert np.all(np.isfinite(g))


def test_tuned_loop_holds_a_target_where_the_open_loop_drifts(runs):
    held, drifting = runs["held"], runs["drifting"]
    end = slice(-5 * SPU, None)  # the last 5 ℓ1
    err_open = np.max(np.abs(np.asarray(drifting.hole_direction)[end] - [0.5, 0.0]))
    err_held = np.max(np.abs(np.asarray(held.hole_direction)[end] - [0.5, 0.0]))
    assert err_open > 0.02
    assert err_held < 0.05 * err_open
    # and the hold is stable by the linear theory of the same loop
    assert bpm.closed_loop_abscissa(DRIFT, pid(kp=0.2, ki=0.05), inclination=0.5) < 0


def _fit_rate(xi, x, lo, hi, window=5.0):
    """Slope of the log of max |x| over consecutive windows on [lo, hi] (an envelope
    rate, for oscillating and monotone modes alike)."""
    edges = np.arange(lo, hi + 1e-9, window)
    amp = [np.max(np.abs(x[(xi >= a) & (xi < a + window)])) for a in edges[:-1]]
    return np.polyfit(edges[:-1], np.log(amp), 1)[0]


@pytest.fixture(scope="module")
def fine_rates():
    """The decay and growth cases' envelope rates at twice the grid density (one vmapped run)."""
    spu = 2 * SPU
    names = ("decay", "growth")
    p = _stack([CASES[n][0] for n in names])
    c = _stack([bpm.PIDHold(kp=CASES[n][1].kp, sensor=bpm.Sensor(offset=OFFSET)) for n in names])
    tr = jax.vmap(lambda p, c: bpm.simulate(p, jnp.zeros(2), LENGTH, spu, controller=c, initial_inclination=0.0,
                                            initial_bit_inclination=1e-3))(p, c)
    return {n: _fit_rate(np.asarray(tr.xi[k]), np.asarray(tr.hole_direction[k])[:, 0], 25.0, 50.0)
            for k, n in enumerate(names)}


@pytest.mark.parametrize("name", ["decay", "growth"])
def test_closed_loop_roots_match_simulated_rates(runs, fine_rates, name):
    p, c, *_ = CASES[name]
    no_noise = bpm.PIDHold(kp=c.kp, sensor=bpm.Sensor(offset=OFFSET))
    root = bpm.closed_loop_roots(p, no_noise)[0]
    tr = runs[name]
    rate = _fit_rate(np.asarray(tr.xi), np.asarray(tr.hole_direction)[:, 0], 25.0, 50.0)
    assert np.max(np.abs(tr.hole_direction)) < 0.05  # small: the linear regime
    # the rollout samples the sensor and holds the force over each step, O(h) off the
    # continuous-time limit of the theory (h = 0.05: the growth case's rate is 0.048
    # against the root's 0.032); the Richardson extrapolation of h and h/2 removes
    # that term: measured within 3.5 % (decay) and 4.0 % (growth) of the root
    extrapolated = 2 * fine_rates[name] - rate
    assert abs(extrapolated - root.real) < 0.06 * abs(root.real), (extrapolated, rate, fine_rates[name], root)
    assert abs(extrapolated - root.real) < abs(rate - root.real)  # the extrapolation converges toward it
    assert (rate > 0) == (root.real > 0)


def test_closed_loop_onset_lies_between_the_simulated_decay_and_growth(runs):
    """`closed_loop_critical_eta_pi` against independent checks: the simulated loop
    decays at ηΠ = 0.2 and grows at 0.13 (the runs above), so ηΠ* lies between; and
    at (ηΠ*, iω*) the characteristic matrix itself (a direct evaluation, not the
    generator the onset scans) is singular."""
    kp = CASES["decay"][1].kp
    assert CASES["growth"][1].kp == kp
    c = bpm.PIDHold(kp=kp, sensor=bpm.Sensor(offset=OFFSET))
    on = bpm.closed_loop_critical_eta_pi(params(), c)
    assert bool(on.has_onset)
    eta, omega = float(on.eta_pi), float(on.omega)
    assert 0.13 < eta < 0.2, eta  # measured 0.1399
    assert _fit_rate(np.asarray(runs["growth"].xi), np.asarray(runs["growth"].hole_direction)[:, 0], 25, 50) > 0
    assert _fit_rate(np.asarray(runs["decay"].xi), np.asarray(runs["decay"].hole_direction)[:, 0], 25, 50) < 0
    sv = np.linalg.svd(np.asarray(bpm.closed_loop_matrix(params(eta_pi=eta), c, 1j * omega)), compute_uv=False)
    assert sv[-1] < 1e-8 * sv[0], sv
    # and off the onset it is not: ηΠ* ± 5 % moves the root off the imaginary axis
    for e in (0.95 * eta, 1.05 * eta):
        sv = np.linalg.svd(np.asarray(bpm.closed_loop_matrix(params(eta_pi=e), c, 1j * omega)), compute_uv=False)
        assert sv[-1] > 1e-4 * sv[0]


def test_survey_stations_hold_the_command(survey_run):
    """A controller called only at stations: its force is the PI law of each station's
    measurement, held to the next station; the same schedule built by hand and run
    open loop gives the same trajectory."""
    p, c, tr, i0 = survey_run
    n = int(SURVEY * SPU)
    f = np.asarray(tr.rss_force)
    hole = np.asarray(tr.hole_direction)
    stations = np.arange(0, N, n)
    # the command of each station from the recorded hole, D steps behind it
    meas = np.stack([hole[j - D] if j >= D else np.asarray([i0, 0.0]) for j in stations])
    e = meas - np.asarray(c.target)
    z = np.cumsum(e, axis=0) * SURVEY
    cmd = -(0.2 * e + 0.05 * z)
    schedule = bpm.rss_piecewise(stations[1:] / SPU, cmd)
    forces = np.asarray(bpm.per_step_forces(schedule, N, 1 / SPU, jnp.float64))
    np.testing.assert_allclose(f[:N], forces, rtol=1e-12, atol=1e-15)
    assert np.ptp(cmd[:, 0]) > 1e-3  # the commands change from station to station
    open_loop = bpm.simulate(p, forces, LENGTH, SPU, initial_inclination=i0, initial_bit_inclination=i0)
    np.testing.assert_allclose(hole, np.asarray(open_loop.hole_direction), rtol=1e-12, atol=1e-14)


SURVEY = 1.5  # 30 steps between stations


@pytest.fixture(scope="module")
def survey_run():
    p, _, _, i0, _ = CASES["held"]
    c = bpm.PIDHold(target=(0.5, 0.0), kp=0.2, ki=0.05, sensor=bpm.Sensor(offset=OFFSET, survey_interval=SURVEY))
    return p, c, bpm.simulate(p, ZERO, LENGTH, SPU, controller=c, initial_inclination=i0,
                              initial_bit_inclination=i0), i0


def test_closed_loop_matrix_is_the_open_loop_one_without_gains():
    p = params(eta_pi=0.3, walk=0.2)
    s = 0.3 + 2.0j
    D = np.asarray(bpm.closed_loop_matrix(p, bpm.PIDHold(sensor=bpm.Sensor(offset=OFFSET)), s))
    np.testing.assert_allclose(D[:4, :4], np.asarray(bpm.characteristic_matrix(p, s)), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(np.linalg.det(D), np.linalg.det(D[:4, :4]) * s ** 2, rtol=1e-10)


def test_abscissa_gradient_matches_finite_differences():
    p = params()
    f = lambda k: bpm.closed_loop_abscissa(p, bpm.PIDHold(kp=k, ki=0.02, sensor=bpm.Sensor(offset=OFFSET)))
    g = jax.grad(f)(0.05)
    e = 1e-5
    fd = (f(0.05 + e) - f(0.05 - e)) / (2 * e)
    np.testing.assert_allclose(g, fd, rtol=1e-6)
    assert abs(g) > 0.1


def test_closed_loop_analysis_refuses_what_it_cannot_model():
    with pytest.raises(ValueError, match="every step"):
        bpm.closed_loop_abscissa(params(), bpm.PIDHold(sensor=bpm.Sensor(offset=0.5, survey_interval=1.0)))
    with pytest.raises(ValueError, match="kd"):
        bpm.closed_loop_abscissa(params(), bpm.PIDHold(kd=0.1))


# every wall with both kinematics: a P hold on each, the measurement read back from
# the recorded hole as in test_sensor_reads_the_hole_direction_d_behind (short runs).
# The exact kinematics in its transported frame, where the recorded rss_force is the
# command itself (with rss_frame="high_side" the record is the force in the
# transported frame, not the high-side command)
def _walled(**kw):
    base = dict(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.5, epsilon=0.1, walk=0.1, flip=0.0, weight=0.05,
                clearance=0.004)
    return bpm.Params(**{**base, **kw})


WASHOUT = bpm.ClearanceProfile.washout(0.004, 1.0, 3.0, 0.004, spacing=0.05, length=6.0)
WALLS = {
    "angles-circle": (_walled(), dict()),
    "angles-ellipse-smoothed": (_walled(clearance_minor=0.002, clearance_angle=0.4), dict(contact_smoothing=1e-3)),
    "exact-circle": (_walled(), dict(kinematics="exact")),
    "exact-ellipse": (_walled(clearance_minor=0.002, clearance_angle=0.4), dict(kinematics="exact")),
    "exact-profile-smoothed": (_walled(), dict(kinematics="exact", clearance_profile=WASHOUT, contact_smoothing=1e-3)),
    "angles-profile-tilt": (_walled(tilt_limit=0.01), dict(clearance_profile=WASHOUT)),
}


@pytest.mark.parametrize("name", list(WALLS))
def test_a_controller_works_with_every_wall_and_kinematics(name):
    p, kw = WALLS[name]
    kp, target = 0.3, np.asarray([0.52, 0.02])
    c = bpm.PIDHold(target=target, kp=kp, sensor=bpm.Sensor(offset=OFFSET))
    tr = bpm.simulate(p, ZERO[:100], 5.0, SPU, controller=c, initial_inclination=0.5, **kw)
    f, hole = np.asarray(tr.rss_force), np.asarray(tr.hole_direction)
    meas = target - f / kp
    np.testing.assert_allclose(meas[D:], hole[:-D], rtol=0, atol=1e-13)
    np.testing.assert_allclose(meas[:D], np.broadcast_to([0.5, 0.0], (D, 2)), rtol=0, atol=1e-13)
    assert np.max(np.abs(np.asarray(tr.contact_force))) > 1e-3  # the stabilizer is on its wall
    assert np.max(np.asarray(tr.ncp_residual)) < 1e-8
    assert np.ptp(f[:, 0]) > 1e-3 and np.ptp(f[:, 1]) > 1e-3  # it acts in both planes


# the other front ends: sweep and plan_rss close the loop through the same rollout
def test_sweep_with_a_controller_equals_simulate_reductions():
    from test_sweep import _assert_reductions

    p = _walled()
    c = bpm.PIDHold(target=(0.52, 0.02), kp=0.3, ki=0.1, sensor=bpm.Sensor(offset=OFFSET))
    L, w, etas = 5.0, 1.0, [0.4, 0.6]
    r = bpm.sweep(p, ZERO[:100], L, SPU, grid={"eta_pi": etas}, window=w, controller=c, initial_inclination=0.5)
    open_loop = bpm.sweep(p, ZERO[:100], L, SPU, grid={"eta_pi": etas}, window=w, initial_inclination=0.5)
    for i, e in enumerate(etas):
        tr = bpm.simulate(p.replace(eta_pi=e), ZERO[:100], L, SPU, controller=c, initial_inclination=0.5)
        _assert_reductions(r, i, tr, L, SPU, w)
    # the loop acts: its final directions are not the open loop's
    assert np.max(np.abs(r.final_direction - open_loop.final_direction)) > 1e-3


def test_plan_rss_plans_the_feed_forward_through_the_loop():
    # a P hold on the benchmark: with zero gains the loop is the open loop, so the plan is
    # open-loop plan_rss's; with gains it is the feed-forward that, through the loop,
    # reaches the target direction, and its trajectory is simulate's closed-loop run
    p = params(eta_pi=0.5, weight=2.45e-3)
    L, target = 10.0, bpm.SteeringTarget(final_direction=(0.03, -0.01))
    plan = lambda c: bpm.plan_rss(p, target, L, SPU, intervals=2, controller=c)
    zero = plan(bpm.PIDHold(kp=0.0, sensor=bpm.Sensor(offset=OFFSET)))
    ref = bpm.plan_rss(p, target, L, SPU, intervals=2)
    np.testing.assert_allclose(np.asarray(zero.schedule.forces), np.asarray(ref.schedule.forces), rtol=1e-9,
                               atol=1e-13)
    c = bpm.PIDHold(kp=0.2, sensor=bpm.Sensor(offset=OFFSET))
    res = plan(c)
    assert res.converged and res.loss < 1e-16
    np.testing.assert_allclose(np.asarray(res.trajectory.hole_direction[-1]), [0.03, -0.01], atol=1e-8)
    tr = bpm.simulate(p, res.schedule, L, SPU, controller=c)
    np.testing.assert_allclose(np.asarray(tr.hole_direction), np.asarray(res.trajectory.hole_direction), rtol=0,
                               atol=1e-15)
    # the applied force is the feed-forward plus the P command on the delayed hole
    ff = np.asarray(bpm.per_step_forces(res.schedule, int(L * SPU), 1 / SPU, jnp.float64))
    hole = np.asarray(tr.hole_direction)
    meas = np.concatenate([np.zeros((D, 2)), hole[:-D - 1]])
    np.testing.assert_allclose(np.asarray(tr.rss_force)[:-1], ff - 0.2 * meas, rtol=0, atol=1e-14)
    assert np.max(np.abs(np.asarray(res.schedule.forces) - np.asarray(ref.schedule.forces))) > 1e-4


def test_roots_are_found_at_double_roots():
    # walk and flip zero: both planes have the same roots, so each root of det Δ_cl is
    # double (two singular values vanish there); every one is found and the first is
    # the rightmost that the abscissa's separate Newton polish resolves
    p, c = params(eta_pi=0.2), bpm.PIDHold(kp=0.05, sensor=bpm.Sensor(offset=OFFSET))
    roots = bpm.closed_loop_roots(p, c)
    assert len(roots) == 6
    for r in roots:
        sv = np.linalg.svd(np.asarray(bpm.closed_loop_matrix(p, c, r)), compute_uv=False)
        assert sv[-2] < 1e-8 * sv[0], (r, sv[-3:])
    np.testing.assert_allclose(roots[0].real, float(bpm.closed_loop_abscissa(p, c)), rtol=0, atol=1e-9)


def test_fit_params_through_the_loop_recovers_the_truth():
    # a hole steered by a known PI hold: fitting ηΠ and walk through the same closed loop
    # recovers them from noise-free surveys (the controller held fixed)
    truth = params(eta_pi=0.5, weight=2.45e-3, walk=0.1)
    c = bpm.PIDHold(target=(0.05, 0.0), kp=0.2, ki=0.05, sensor=bpm.Sensor(offset=OFFSET))
    L = 10.0
    clean = bpm.simulate(truth, ZERO[:200], L, SPU, controller=c)
    assert np.ptp(np.asarray(clean.rss_force)[:, 0]) > 1e-3  # the loop steers
    res = bpm.fit_params(truth.replace(eta_pi=0.4, walk=0.05), bpm.DirectionRecord.from_trajectory(clean),
                         ZERO[:200], which=("eta_pi", "walk"), length=L, steps_per_unit=SPU, controller=c)
    assert res.converged
    np.testing.assert_allclose([float(res.estimates["eta_pi"]), float(res.estimates["walk"])], [0.5, 0.1],
                               rtol=0, atol=1e-7)
    np.testing.assert_allclose(np.asarray(res.trajectory.hole_direction), np.asarray(clean.hole_direction),
                               rtol=0, atol=1e-9)
