"""Controller design by gradient and Monte Carlo robustness (issue 19, `bpm_jax._design`).

Checked against independent computations: central finite differences and the neutral
chain's closed-form gain derivative for the abscissa's gradient, separately computed
abscissas for the robust objective, and plain `simulate` runs (errors computed here in
NumPy, growth rates fitted to the simulated envelope) for the claims the design makes.
One grid (h = 1/20, sensor 0.5 ℓ1 = 10 steps behind the bit, as tests/test_control.py)
and one order-16 generator throughout."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bpm_jax as bpm

SPU = 20
OFFSET = 0.5
LENGTH = 20.0
ORDER = 16
ETAS = (0.2, 0.5)  # the design's formations: soft and hard rock
WALKS = (0.0, 0.1)


def params(eta_pi=0.2, walk=0.1):
    # ideal stabilizers, no gravity: the loop is linear about a straight hole
    return bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=eta_pi, epsilon=0.1, walk=walk, flip=0.0,
                      weight=0.0, clearance=0.0)


def pid(kp, ki, noise=0.0):
    # every controller has a sensor key (zero noise is no noise), so all runs share one program
    return bpm.PIDHold(kp=jnp.asarray(kp, float), ki=jnp.asarray(ki, float),
                       sensor=bpm.Sensor(offset=OFFSET, noise=noise, key=jax.random.key(7)))


UNTUNED = pid(0.3, 0.1)  # a gain that holds in hard rock (ηΠ = 0.5) but is too strong for soft rock


def abscissa(eta, kp, ki, walk=0.1):
    return bpm.closed_loop_abscissa(params(eta, walk), pid(kp, ki), order=ORDER)


def test_abscissa_gradients_match_central_differences():
    f = lambda x: abscissa(x[2], x[0], x[1])
    x0 = jnp.asarray([0.1, 0.05, 0.3])  # (kp, ki, ηΠ): the resolved root is the rightmost
    g = np.asarray(jax.grad(f)(x0))
    e = 1e-5
    fd = np.asarray([(f(x0.at[i].add(e)) - f(x0.at[i].add(-e))) / (2 * e) for i in range(3)])
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-9)
    assert np.all(np.abs(g) > 1e-2), g  # every direction matters here
    # where the neutral chain is the rightmost, abscissa = ln(ρ(C_F) kp)/d: ∂/∂kp = 1/(kp d)
    x1 = jnp.asarray([0.3, 0.1, 0.2])
    g1 = np.asarray(jax.grad(f)(x1))
    np.testing.assert_allclose(g1[0], 1 / (0.3 * OFFSET), rtol=1e-9)
    assert g1[1] == 0.0


def test_abscissa_is_the_rightmost_root_with_walk():
    # with walk the forward and backward whirls differ: the abscissa's Newton polish must
    # keep the generator's rightmost root, the one closed_loop_roots (Newton on the full
    # det Δ_cl from every eigenvalue, a separate computation) puts first
    for eta, kp, ki in ((0.2, 0.094, 0.1), (0.5, 0.1, 0.05)):
        root = bpm.closed_loop_roots(params(eta), pid(kp, ki), order=32)[0]
        np.testing.assert_allclose(float(abscissa(eta, kp, ki)), root.real, rtol=0, atol=1e-9)


@pytest.fixture(scope="module")
def tuned():
    return bpm.tune_gains(params(), UNTUNED, eta_pi=ETAS, walk=WALKS, order=ORDER, steps=14,
                          bounds={"ki": (0.0, None)})


def test_robust_objective_is_the_max_over_separate_abscissas(tuned):
    for c in (UNTUNED, tuned.controller):
        ra = bpm.robust_abscissa(params(), c, ETAS, WALKS, order=ORDER)
        sep = np.asarray([[float(bpm.closed_loop_abscissa(params(e, w), c, order=ORDER)) for w in WALKS]
                          for e in ETAS])
        np.testing.assert_allclose(np.asarray(ra.abscissa), sep, rtol=0, atol=1e-12)
        # the objective is the max of its own abscissas (those equal the separate ones to
        # rounding: a different program)
        assert float(ra.value) == np.max(np.asarray(ra.abscissa))
        t = 0.05
        sm = float(bpm.robust_abscissa(params(), c, ETAS, WALKS, order=ORDER, smooth=t).value)
        np.testing.assert_allclose(sm, t * np.log(np.sum(np.exp(sep / t))), rtol=1e-12)
        assert np.max(sep) <= sm <= np.max(sep) + t * np.log(sep.size)
    with pytest.raises(ValueError, match="eta_pi"):
        bpm.robust_abscissa(params(), UNTUNED, (0.2, -0.1), order=ORDER)


def test_tuning_moves_the_loop_inside_the_gain_bound(tuned):
    h = tuned.history
    assert h[0] > 0.5  # the untuned loop is unstable in soft rock (the neutral chain)
    assert tuned.objective < -0.03  # tuned: every design case decays
    assert tuned.objective == h[tuned.best_iteration] == np.min(h)
    again = bpm.robust_abscissa(params(), tuned.controller, ETAS, WALKS, order=ORDER).value
    np.testing.assert_allclose(float(again), tuned.objective, rtol=0, atol=1e-12)
    assert tuned.feedthrough < 0.55  # the default margin 0.5 on the bound ρ(C_F K_p) < 1
    # the abscissa is never left of the neutral chain's line ln ρ(C_F K_p)/d
    assert tuned.objective >= np.log(tuned.feedthrough) / OFFSET - 1e-12
    assert float(tuned.controller.ki) >= 0.0 and tuned.gains["kp"].shape == (len(h),)
    with pytest.raises(ValueError, match="gains"):
        bpm.tune_gains(params(), UNTUNED, gains=("kq",))


def _run(p, c, bit=1e-9):
    tr = bpm.simulate(p, jnp.zeros(2), LENGTH, SPU, controller=c, initial_bit_inclination=jnp.asarray([bit, 0.0]))
    return np.asarray(tr.xi), np.asarray(tr.hole_direction)


def _rate(xi, x, lo=5.0, hi=LENGTH, window=2.5):
    """Slope of log max |x| over consecutive windows (an envelope growth rate)."""
    edges = np.arange(lo, hi + 1e-9, window)
    amp = [np.max(np.linalg.norm(x[(xi >= a) & (xi < a + window)], axis=1)) for a in edges[:-1]]
    return np.polyfit(edges[:-1], np.log(amp), 1)[0]


def test_tuned_loop_holds_where_the_untuned_one_spirals(tuned):
    p = params(0.2)  # soft rock, with walk: an oscillating direction is a spiral hole
    rates = {}
    for name, c in (("untuned", UNTUNED), ("tuned", tuned.controller)):
        xi, d = _run(p, c)
        err = np.linalg.norm(d, axis=1)  # target (0, 0)
        end = 12.5 if name == "untuned" else LENGTH  # the untuned run while still small (linear)
        first, last = np.max(err[xi <= 2.5]), np.max(err[(xi >= end - 2.5) & (xi <= end)])
        rates[name] = (_rate(xi, d, 2.5, end), float(bpm.closed_loop_abscissa(p, c, order=ORDER)), first, last)
    r_u, a_u, first_u, last_u = rates["untuned"]
    r_t, a_t, first_t, last_t = rates["tuned"]
    # in simulation: the untuned loop grows, the tuned one decays
    assert r_u > 0.3 and last_u > 1e3 * first_u, rates
    assert r_t < -0.02 and last_t < 0.5 * first_t, rates
    assert last_u < 1e-2  # still the linear regime the theory describes
    # and the linear theory agrees on both signs; on the tuned loop's rate too (the
    # rollout's hold adds ~h/2 of delay: loose). The untuned loop's neutral chain grows
    # faster sampled than in the continuous limit (measured 1.20 against 0.70 per ℓ1;
    # `bpm_jax._design` docstring), so its rate is not compared
    assert a_u > 0 > a_t
    assert abs(r_t - a_t) < 0.03, rates


def test_monte_carlo_is_reproducible_and_equals_single_runs(tuned):
    c = pid(float(tuned.controller.kp), float(tuned.controller.ki), noise=1e-6)
    dist = {"eta_pi": bpm.Uniform(0.2, 0.5), "walk": bpm.Uniform(0.0, 0.2)}
    kw = dict(distributions=dist, n=3, key=jax.random.key(3), initial_bit_inclination=jnp.asarray([1e-3, 0.0]))
    mc = bpm.monte_carlo(params(), c, LENGTH, SPU, **kw)
    mc2 = bpm.monte_carlo(params(), c, LENGTH, SPU, **kw)
    for a, b in zip(mc.errors, mc2.errors):
        np.testing.assert_array_equal(a, b)
    assert set(mc.cases) == {"eta_pi", "walk"} and np.all((mc.cases["eta_pi"] >= 0.2) & (mc.cases["eta_pi"] <= 0.5))
    keys = jax.random.split(jax.random.fold_in(jax.random.key(3), 1), 3)
    w = int(LENGTH / 4 * SPU)
    for k in range(3):
        ck = bpm.PIDHold(kp=c.kp, ki=c.ki, sensor=bpm.Sensor(offset=OFFSET, noise=1e-6, key=keys[k]))
        _, d = _run(params(mc.cases["eta_pi"][k], mc.cases["walk"][k]), ck, bit=1e-3)
        e = np.linalg.norm(d, axis=1)
        np.testing.assert_allclose(mc.errors.rms[k], np.sqrt(np.mean(e ** 2)), rtol=1e-12)
        np.testing.assert_allclose(mc.errors.initial[k], np.max(e[:w]), rtol=1e-12)
        np.testing.assert_allclose(mc.errors.final[k], np.max(e[-w:]), rtol=1e-12)
    assert np.all(mc.errors.final < mc.errors.initial)  # tuned: decays across the uncertainty
    assert not np.any(mc.diverged)
    np.testing.assert_allclose(mc.quantiles["rms"][0.5], np.median(mc.errors.rms), rtol=1e-14)
    # the noise is per case: a different key, different errors
    mc3 = bpm.monte_carlo(params(), c, LENGTH, SPU, **dict(kw, key=jax.random.key(4)))
    assert not np.allclose(mc3.errors.rms, mc.errors.rms)
    with pytest.raises(ValueError, match="exactly one"):
        bpm.monte_carlo(params(), c, LENGTH, SPU)
