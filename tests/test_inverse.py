"""RSS force planning and parameter calibration through the differentiable rollout."""

import numpy as np
import optax
import pytest

import bpm_jax as bpm
from bpm_jax._inverse import DirectionRecord, SteeringTarget, fit_params, plan_rss

BENCH = bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.5, epsilon=0.1, weight=2.45e-3,
                   clearance=1e-3)
# the seed's Fig. 3.3.1 schedule (breaks 400, 800, 1200 over ξ = 1600), shortened 80× on a coarse grid
FIG331 = np.array([(2e-3, -3e-3), (1e-3, -1.5e-3), (-1e-3, 1.5e-3), (0.0, 0.0)])
L, SPU = 20.0, 10
BREAKS = (5.0, 10.0, 15.0)


@pytest.fixture(scope="module")
def hidden():
    tr = bpm.simulate(BENCH, bpm.rss_piecewise(BREAKS, FIG331), L, SPU)
    on = np.linalg.norm(np.asarray(tr.contact_force[:, 0]), axis=-1) > 0
    assert 0.2 < on.mean() < 0.95  # the stabilizer goes onto the wall and leaves it
    return tr


def test_plan_rss_recovers_a_hidden_schedule(hidden):
    res = plan_rss(BENCH, SteeringTarget(profile=DirectionRecord.from_trajectory(hidden)), L, SPU, intervals=4)
    assert res.converged and not res.at_limit.any()
    np.testing.assert_array_equal(np.asarray(res.schedule.breaks), BREAKS)
    # stated tolerance: 1e-9 in scaled force (3e-7 of the largest force)
    np.testing.assert_allclose(np.asarray(res.schedule.forces), FIG331, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(res.trajectory.hole_direction), np.asarray(hidden.hole_direction),
                               rtol=0, atol=1e-10)
    assert res.loss < 1e-18 and res.loss_history[0] > 1e12 * res.loss
    assert res.iterations == len(res.loss_history) - 1

    # a noisy survey (1e-4 rad per station): forces within 1e-5 (0.3% of the largest one)
    rng = np.random.default_rng(0)
    sig = 1e-4
    noisy = DirectionRecord(np.asarray(hidden.xi), np.asarray(hidden.hole_inclination) + sig * rng.normal(size=hidden.xi.shape),
                   np.asarray(hidden.hole_azimuth_arc) + sig * rng.normal(size=hidden.xi.shape))
    res = plan_rss(BENCH, SteeringTarget(profile=noisy), L, SPU, intervals=4)
    assert res.converged
    np.testing.assert_allclose(np.asarray(res.schedule.forces), FIG331, rtol=0, atol=1e-5)
    assert np.abs(np.asarray(res.trajectory.hole_direction - hidden.hole_direction)).max() < 3 * sig
    assert res.loss == pytest.approx(sig**2, rel=0.2)  # mean square per station and plane: the noise floor


def test_plan_rss_reports_active_limits(hidden):
    res = plan_rss(BENCH, SteeringTarget(profile=DirectionRecord.from_trajectory(hidden)), L, SPU, intervals=4,
                   max_force=2.5e-3)
    F = np.asarray(res.schedule.forces)
    assert np.all(np.abs(F) <= 2.5e-3)
    assert res.at_limit[0]  # interval 1 needs |F_3| = 3e-3
    assert res.loss > 1e-8
    # optax first-order optimizers work too (same compiled loss)
    res = plan_rss(BENCH, SteeringTarget(profile=DirectionRecord.from_trajectory(hidden)), L, SPU, intervals=4,
                   optimizer=optax.adam(0.1), max_steps=8)
    assert res.loss_history[-1] < 0.5 * res.loss_history[0]


def test_plan_rss_end_point_and_final_direction():
    # a deviated start, a norm limit and a smoothness penalty; n = 1 keeps compilation short
    p = bpm.Params(segments=(1.0,), rss_position=0.3, eta_pi=0.5, epsilon=0.1, weight=2.45e-3, clearance=())
    true = bpm.simulate(p, bpm.rss_piecewise(BREAKS, FIG331), L, SPU, initial_inclination=0.3)
    wp = bpm.well_path(true, azimuth0_deg=30.0)
    end = np.array([wp.north[-1], wp.east[-1], wp.tvd[-1]])  # ℓ1 units
    target = SteeringTarget(final_direction=true.hole_direction[-1], end_point=end, end_point_weight=10.0,
                            azimuth0_deg=30.0)
    res = plan_rss(p, target, L, SPU, intervals=4, limit="norm", max_force=5e-3, smoothness=1e-7,
                   initial_inclination=0.3)
    F = np.asarray(res.schedule.forces)
    assert np.all(np.linalg.norm(F, axis=-1) <= 5e-3) and not res.at_limit.any()
    wp = bpm.well_path(res.trajectory, azimuth0_deg=30.0)
    miss = np.array([wp.north[-1], wp.east[-1], wp.tvd[-1]]) - end
    assert np.linalg.norm(miss) < 1e-3  # ℓ1 units, over a hole of length 20
    assert np.abs(np.asarray(res.trajectory.hole_direction[-1] - true.hole_direction[-1])).max() < 1e-5
    assert res.objective >= res.loss


def test_fit_params_recovers_truth_with_standard_errors():
    truth = BENCH.replace(walk=0.1)
    # same configuration as `hidden`: the forward rollout compiles once for both
    rss = bpm.rss_piecewise((1.0, 7.0, 14.0), [(0.0, 0.0), (2e-2, -1e-2), (-1e-2, 2e-2), (0.0, 0.0)])
    length = L
    clean = bpm.simulate(truth, rss, length, SPU)
    xi = np.asarray(clean.xi)[::2]
    start = truth.replace(eta_pi=0.4, walk=0.05, clearance=1.5e-3)
    names = ("eta_pi", "walk", "clearance")
    true = np.array([0.5, 0.1, 1e-3])
    sig = 1e-4
    rng = np.random.default_rng(0)
    est, se = [], []
    for _ in range(8):
        obs = DirectionRecord(xi, np.asarray(clean.hole_inclination)[::2] + sig * rng.normal(size=xi.shape),
                     np.asarray(clean.hole_azimuth_arc)[::2] + sig * rng.normal(size=xi.shape))
        res = fit_params(start, obs, rss, which=names, length=length, steps_per_unit=SPU)
        assert res.converged and res.names == names
        assert res.residual_std == pytest.approx(sig, rel=0.15)
        e = np.array([float(res.estimates[n]) for n in names])
        s = np.array([float(res.standard_errors[n]) for n in names])
        assert np.all(np.abs(e - true) < 3.5 * s), (e, s)  # within ~3 standard errors
        np.testing.assert_allclose(np.sqrt(np.diag(res.covariance)), s)
        assert isinstance(res.params, bpm.Params) and float(res.params.eta_pi) == e[0]
        est.append(e)
        se.append(s)
    est, se = np.array(est), np.array(se)
    # Gauss–Newton errors match the Monte-Carlo spread (8 draws: the sample spread itself
    # scatters by ~25%; benchmarks/calibration.py runs 40 draws: ratios 1.05, 1.01, 1.06)
    ratio = np.std(est, axis=0, ddof=1) / se.mean(axis=0)
    assert np.all((0.4 < ratio) & (ratio < 2.0)), ratio
    z = (est - true) / se
    assert 0.6 < np.sqrt(np.mean(z**2)) < 1.5, z
    assert np.all(se.mean(axis=0) < [1e-3, 1e-3, 5e-5])  # and small: the data determine all three
    assert np.all(np.abs(est.mean(axis=0) - true) < 2 * se.mean(axis=0))  # no bias beyond the spread


def test_inverse_validation(hidden):
    prof = DirectionRecord.from_trajectory(hidden)
    tgt = SteeringTarget(profile=prof)
    with pytest.raises(ValueError, match="shape"):
        DirectionRecord([0.0, 1.0], [0.0])
    with pytest.raises(ValueError, match="weights"):
        DirectionRecord([0.0, 1.0], [0.0, 0.1], weights=[-1.0, 1.0])
    with pytest.raises(ValueError, match="non-finite"):
        DirectionRecord([0.0, 1.0], [0.0, np.nan])
    with pytest.raises(ValueError, match="needs a profile"):
        SteeringTarget()
    with pytest.raises(ValueError, match="shape"):
        SteeringTarget(end_point=[1.0, 2.0])
    with pytest.raises(ValueError, match="azimuth0_deg"):
        SteeringTarget(end_point=[1.0, 2.0, 3.0], azimuth0_deg=float("nan"))
    with pytest.raises(ValueError, match="final_weight"):
        SteeringTarget(final_direction=[0.1, 0.0], final_weight=-1.0)
    bad_plans = [
        (dict(target=prof), "SteeringTarget"),
        (dict(), "exactly one"),
        (dict(intervals=4, breaks=[10.0]), "exactly one"),
        (dict(breaks=[20.0, 10.0]), "strictly increasing"),
        (dict(breaks=[10.0, 20.0]), "inside"),
        (dict(intervals=0), "positive integer"),
        (dict(intervals=4, max_force=0.0), "max_force"),
        (dict(intervals=4, max_force=[1e-2, 1e-2], limit="norm"), "max_force"),
        (dict(intervals=4, limit="circle"), "limit"),
        (dict(intervals=4, smoothness=-1.0), "smoothness"),
        (dict(intervals=4, initial_forces=np.zeros((3, 2))), "initial_forces"),
        (dict(intervals=4, max_steps=0), "max_steps"),
        (dict(intervals=4, optimizer="sgd"), "optimizer"),
        (dict(intervals=4, contact_smoothing=0.0), "contact_smoothing"),
    ]
    for kw, match in bad_plans:
        kw = dict(kw)
        target = kw.pop("target", tgt)
        with pytest.raises(ValueError, match=match):
            plan_rss(BENCH, target, L, SPU, **kw)
    with pytest.raises(ValueError, match="stations"):
        plan_rss(BENCH, tgt, 10.0, SPU, intervals=2)  # survey reaches ξ = 20
    with pytest.raises(ValueError, match="whole number of steps"):
        plan_rss(BENCH, tgt, 20.05, SPU, intervals=2)
    rss = bpm.rss_piecewise(BREAKS, FIG331)
    with pytest.raises(ValueError, match="cannot fit"):
        fit_params(BENCH, prof, rss, which=("segments",), steps_per_unit=SPU)
    with pytest.raises(ValueError, match="log space"):
        fit_params(BENCH.replace(clearance=0.0), prof, rss, which=("clearance",), steps_per_unit=SPU)
    with pytest.raises(ValueError, match="no non-ideal"):
        fit_params(bpm.Params(segments=(1.0,)), prof, rss, which=("clearance",), steps_per_unit=SPU)
    with pytest.raises(ValueError, match="cannot determine"):
        fit_params(BENCH, DirectionRecord([1.0], [0.0]), rss, which=("eta_pi", "walk"), steps_per_unit=SPU)
    with pytest.raises(ValueError, match="distinct"):
        fit_params(BENCH, prof, rss, which=("walk", "walk"), steps_per_unit=SPU)
    with pytest.raises(ValueError, match="DirectionRecord"):
        fit_params(BENCH, hidden, rss, steps_per_unit=SPU)


def test_planner_and_fitter_take_simulates_wall_options():
    # a washout zone with soft walls: the fit recovers ηΠ from noise-free data only when
    # the objective simulates the same walls (without the profile it is biased)
    p = BENCH.replace(eta_pi=0.5, clearance=2e-3)
    prof = bpm.ClearanceProfile.washout(2e-3, 6.0, 12.0, 4e-3, spacing=0.5, length=L)
    rss = bpm.rss_piecewise((1.0, 7.0, 14.0), [(0.0, 0.0), (2e-2, -1e-2), (-1e-2, 2e-2), (0.0, 0.0)])
    opts = dict(clearance_profile=prof, contact_smoothing=1e-4, initial_bit_inclination=(0.01, 0.0))
    clean = bpm.simulate(p, rss, L, SPU, **opts)
    assert np.max(np.abs(np.asarray(clean.contact_force))) > 0
    xi = np.asarray(clean.xi)[::2]
    obs = DirectionRecord(xi, np.asarray(clean.hole_inclination)[::2], np.asarray(clean.hole_azimuth_arc)[::2])
    start = p.replace(eta_pi=0.4)
    fit = fit_params(start, obs, rss, which=("eta_pi",), length=L, steps_per_unit=SPU, **opts)
    assert fit.converged and abs(float(fit.estimates["eta_pi"]) - 0.5) < 1e-6
    np.testing.assert_allclose(fit.trajectory.hole_direction, bpm.simulate(fit.params, rss, L, SPU, **opts).hole_direction)
    plain = fit_params(start, obs, rss, which=("eta_pi",), length=L, steps_per_unit=SPU)
    assert abs(float(plain.estimates["eta_pi"]) - 0.5) > 1e3 * abs(float(fit.estimates["eta_pi"]) - 0.5)
    # the planner's forward run is simulate's with the same options
    target = SteeringTarget(final_direction=np.asarray(clean.hole_direction)[-1])
    plan = plan_rss(p, target, L, SPU, intervals=4, max_steps=5, **opts)
    np.testing.assert_allclose(plan.trajectory.hole_direction,
                               bpm.simulate(p, plan.schedule, L, SPU, **opts).hole_direction)
    with pytest.raises(ValueError, match="stabilizer columns"):
        plan_rss(p, target, L, SPU, intervals=4, clearance_profile=bpm.ClearanceProfile.constant(np.ones(3) * 1e-3))


def test_planner_and_fitter_take_the_exact_kinematics():
    # data from the exact kinematics, inclined and off north: planning and fitting with
    # kinematics="exact" recover the hidden schedule and ηΠ; the angle kinematics cannot
    p = bpm.Params(segments=(1.0,), rss_position=0.3, eta_pi=0.5, epsilon=0.1, weight=2.45e-3, clearance=())
    rss = bpm.rss_piecewise(BREAKS, FIG331)
    kw = dict(kinematics="exact", initial_inclination=0.5, initial_azimuth=0.7)
    true = bpm.simulate(p, rss, L, SPU, **kw)
    record = DirectionRecord.from_trajectory(true)
    res = plan_rss(p, SteeringTarget(profile=record), L, SPU, intervals=4, **kw)
    assert isinstance(res.trajectory, bpm.ExactTrajectory) and res.converged
    np.testing.assert_allclose(np.asarray(res.schedule.forces), FIG331, rtol=0, atol=1e-8)
    angles = plan_rss(p, SteeringTarget(profile=record), L, SPU, intervals=4, initial_inclination=0.5)
    assert np.abs(np.asarray(angles.schedule.forces) - FIG331).max() > 1e2 * np.abs(
        np.asarray(res.schedule.forces) - FIG331).max()
    fit = fit_params(p.replace(eta_pi=0.4), DirectionRecord.from_trajectory(true, every=2), rss, length=L,
                     steps_per_unit=SPU, **kw)
    assert fit.converged and abs(float(fit.estimates["eta_pi"]) - 0.5) < 1e-7
    # an end point in the frame of well_path: initial_azimuth comes from the target's azimuth0_deg
    wp = bpm.well_path(true)
    end = np.array([wp.north[-1], wp.east[-1], wp.tvd[-1]])
    target = SteeringTarget(end_point=end, final_direction=np.asarray(true.hole_direction)[-1],
                            azimuth0_deg=float(np.degrees(0.7)))
    res = plan_rss(p, target, L, SPU, intervals=4, kinematics="exact", initial_inclination=0.5)
    wp = bpm.well_path(res.trajectory)
    assert np.linalg.norm(np.array([wp.north[-1], wp.east[-1], wp.tvd[-1]]) - end) < 1e-3
    with pytest.raises(ValueError, match="azimuth"):
        plan_rss(p, target, L, SPU, intervals=4, kinematics="exact", initial_azimuth=0.2)
    with pytest.raises(ValueError, match="kinematics"):
        fit_params(p, record, rss, length=L, steps_per_unit=SPU, kinematics="euler")
