"""The receding-horizon controller (issue 19): with a perfect model its horizon plan is
`plan_rss`'s optimum (run directly: same target, horizon, intervals and regularisation),
and the one rollout applies that plan's first force; with a wrong model it still holds
the target. One vmapped rollout serves both cases."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bpm_jax as bpm

SPU = 20
DT = 1.0  # survey interval = the plan's interval (20 steps)
K = 4  # intervals in the horizon
LENGTH = 10.0
START = np.array([0.05, 0.0])
TARGET = (0.1, 0.03)
SMOOTH, SCALE, FINAL_W = 1e-3, 0.1, 2.0


def params(eta_pi=0.5, walk=0.1, weight=0.0):
    return bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=eta_pi, epsilon=0.1, walk=walk, flip=0.0,
                      weight=weight, clearance=0.0)


def mpc(model):
    return bpm.RecedingHorizon(model=model, target=TARGET, intervals=K, profile_weight=1.0, final_weight=FINAL_W,
                               smoothness=SMOOTH, force_scale=SCALE, sensor=bpm.Sensor(offset=0.5, survey_interval=DT))


TRUE = params()
OTHER = params(eta_pi=0.4, walk=0.15, weight=0.005)  # a truth the controller's model (TRUE) gets wrong


@pytest.fixture(scope="module")
def runs():
    truths = jax.tree_util.tree_map(lambda *x: jnp.stack(x), TRUE, OTHER)
    ctrls = jax.tree_util.tree_map(lambda *x: jnp.stack(x), mpc(TRUE), mpc(params(eta_pi=0.5)))
    run = jax.vmap(lambda p, c: bpm.simulate(p, jnp.zeros(2), LENGTH, SPU, controller=c, initial_inclination=START))
    tr = run(truths, ctrls)
    return [jax.tree_util.tree_map(lambda a: np.asarray(a[k]), tr) for k in range(2)]


@pytest.fixture(scope="module")
def planned():
    xi = DT * np.arange(1, K + 1)
    profile = bpm.DirectionRecord(xi=xi, inclination=np.full(K, TARGET[0]), azimuth_arc=np.full(K, TARGET[1]))
    target = bpm.SteeringTarget(profile=profile, final_direction=TARGET, final_weight=FINAL_W)
    return bpm.plan_rss(TRUE, target, K * DT, SPU, intervals=K, max_force=SCALE, smoothness=SMOOTH,
                        initial_inclination=START)


def test_perfect_model_reproduces_plan_rss(runs, planned):
    assert planned.converged and not np.any(planned.at_limit)  # the optimum is inside the box: unconstrained
    F = np.asarray(planned.schedule.forces)
    assert np.min(np.abs(F)) > 1e-3  # a plan that does something in both planes
    plan = np.asarray(mpc(TRUE).plan(START, SPU, DT))
    # plan_rss's iterative optimum (tol 1e-10 on the objective) against the exact
    # least-squares solve: measured 8e-7 relative
    np.testing.assert_allclose(plan, F, rtol=0, atol=1e-5 * np.max(np.abs(F)))
    # the rollout applies the plan's first force from the first station until the next
    n = int(DT * SPU)
    applied = np.asarray(runs[0].rss_force)
    np.testing.assert_allclose(applied[:n], np.broadcast_to(plan[0], (n, 2)), rtol=1e-12, atol=0)
    assert np.max(np.abs(applied[n] - plan[0])) > 1e-4  # and re-plans at the next station


def test_a_wrong_model_still_holds_the_target(runs):
    # the last ℓ1 of the 10: within 3 % of the initial error (measured 0.3 % with the
    # perfect model, 1.7 % with the wrong ηΠ, walk and weight; no integral action)
    start_err = np.max(np.abs(START - np.asarray(TARGET)))
    for tr in runs:
        err = np.max(np.abs(np.asarray(tr.hole_direction)[-SPU:] - TARGET))
        assert err < 0.03 * start_err, err


def test_refusals():
    with pytest.raises(ValueError, match="affine model"):
        bpm.RecedingHorizon(model=params()._replace_unchecked(clearance=0.01))
    with pytest.raises(ValueError, match="underdetermined"):
        bpm.RecedingHorizon(model=TRUE, profile_weight=0.0, final_weight=1.0, intervals=3)
    with pytest.raises(ValueError, match="nothing to steer"):
        bpm.RecedingHorizon(model=TRUE, profile_weight=0.0)
    odd = bpm.Params(segments=(1.0, 1.03), rss_position=1 / 6, eta_pi=0.5, epsilon=0.1, walk=0.0, flip=0.0,
                     weight=0.0, clearance=0.0)
    with pytest.raises(ValueError, match="whole number"):
        bpm.simulate(TRUE, jnp.zeros(2), LENGTH, SPU, controller=bpm.RecedingHorizon(model=odd))
