"""Onsets ηΠ* (issue 13): `critical_eta_pi` returns the onset, whatever the configuration.

Independent checks: the discretised simulator's own linearisation (`jax.jacfwd` of
`bpm.step` over the whole state, tests/step_linearisation.py), nonlinear runs that
decay above the onset and grow below it at the rate of the rightmost root, and
finite differences of the onset.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from compile_count import count_compiles
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from step_linearisation import steady_state_at_start, step_map_roots

import bpm_jax as bpm

DEG = np.pi / 180
# a few fixed BHA structures (segments are static: each tuple is one compile)
SEGMENTS = ((1.0, 1.0), (1.0, 0.8, 1.2), (1.0, 0.5, 1.0, 1.5))


def bench(eta_pi=0.2, **kw):
    base = dict(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=eta_pi, epsilon=0.1, weight=0.0, clearance=0.0)
    base.update(kw)
    # one clearance value per non-ideal stabilizer (the same value for each), the shape
    # the property tests draw: a BHA structure then compiles its programs once per file
    base["clearance"] = per_stabilizer(base["clearance"], base["segments"])
    return bpm.Params(**base)


def per_stabilizer(clearance, segments):
    """A scalar clearance as one (equal) value per non-ideal stabilizer."""
    return tuple(np.broadcast_to(np.asarray(clearance, float), (len(segments) - 1,)).tolist())


def test_the_reported_wrong_roots_are_now_onsets():
    # issue 13: walk = flip = −15°; the old Newton from (0.15, 4.7) gave −6.986, 0.1549 and −5.16
    w = -15 * DEG
    p = bench(walk=w, flip=w, clearance=1e-2)
    h = bpm.critical_eta_pi(p)
    b = bpm.stability_boundary(p)
    assert bool(h.has_onset) and h.status_name() == "onset"
    assert float(h.eta_pi) == pytest.approx(b.onset, rel=1e-10) and float(h.eta_pi) == pytest.approx(0.19296, abs=1e-5)
    p3 = bench(segments=(1.0, 1.0, 1.0), walk=w, flip=w, clearance=1e-2)
    h3 = bpm.critical_eta_pi(p3)
    assert float(h3.eta_pi) == pytest.approx(bpm.stability_boundary(p3).onset, rel=1e-10)
    assert float(h3.eta_pi) == pytest.approx(0.2651, abs=1e-4)
    ps = p.replace(clearance=per_stabilizer(1e-3, p.segments))
    hs = bpm.critical_eta_pi(ps, "steady", rss=(2e-3, 2e-3))
    assert bool(hs.has_onset) and float(hs.eta_pi) == pytest.approx(
        bpm.stability_boundary(ps, "steady", (2e-3, 2e-3)).onset, rel=1e-10)
    assert 0 < float(hs.eta_pi) < 0.3
    # at each onset the rightmost pair sits on the imaginary axis at ω
    for q, c, f, x in ((p, "ideal", None, h), (p3, "ideal", None, h3), (ps, "steady", (2e-3, 2e-3), hs)):
        r = bpm.linear_stability(q.replace(eta_pi=float(x.eta_pi)), c, f, n_roots=2)
        assert abs(r.roots[0].real) < 1e-9 and abs(abs(r.roots[0].imag) - float(x.omega)) < 1e-8


def test_guess_path_never_returns_a_non_onset():
    w = -15 * DEG
    p = bench(walk=w, flip=w)
    # from the guess that used to give ηΠ = −6.986: converges there, is refused
    bad = bpm.critical_eta_pi(p, guess=(-7.0, 1.9))
    assert bad.status_name() == "nonpositive" and np.isnan(float(bad.eta_pi)) and not bool(bad.has_onset)
    # another branch of det Δ = 0, crossing at a higher frequency: not the rightmost pair there
    p3 = bench(segments=(1.0, 1.0, 1.0), walk=w, flip=w)
    other = bpm.critical_eta_pi(p3, guess=(0.1, 10.0))
    assert other.status_name() == "not_rightmost" and np.isnan(float(other.eta_pi))
    # from the guess that used to give the other branch's 0.1549, the onset itself
    assert float(bpm.critical_eta_pi(p3, guess=(0.155, 4.76)).eta_pi) == pytest.approx(0.26507, abs=1e-5)
    # too few iterations: not converged, not returned
    short = bpm.critical_eta_pi(p, guess=(0.3, 3.0), iterations=2)
    assert short.status_name() == "not_converged" and np.isnan(float(short.eta_pi))
    # a good guess: the continuation path gives the scan's answer
    good = bpm.critical_eta_pi(p, guess=(0.19, 4.4))
    assert bool(good.has_onset) and float(good.eta_pi) == pytest.approx(float(bpm.critical_eta_pi(p).eta_pi),
                                                                          rel=1e-12)
    assert np.all(np.isnan(np.asarray(good.bracket)))


def test_no_onset_in_range_is_reported_not_invented():
    p = bench(clearance=1e-2)
    free = bpm.critical_eta_pi(p, "free")  # the floating stabilizer: stable over the whole range
    assert free.status_name() == "no_onset" and not bool(free.has_onset) and np.isnan(float(free.eta_pi))
    # unstable across the whole range: no loss of stability inside it either
    low = bpm.critical_eta_pi(p, eta_pi_range=(0.02, 0.1))
    assert low.status_name() == "no_onset"


def _params(draw, segments, contact):
    m = len(segments) - 1
    kw = dict(segments=segments,
              rss_position=draw(st.floats(0.1, 0.5)),
              epsilon=draw(st.floats(0.05, 0.4)),
              walk=draw(st.floats(-30.0, 30.0)) * DEG,
              flip=draw(st.floats(-30.0, 30.0)) * DEG,
              weight=draw(st.floats(0.0, 5e-3)),
              clearance=tuple(draw(st.floats(0.0, 5e-3)) for _ in range(m)))
    F = None
    if contact == "steady":
        mag, ang = draw(st.floats(0.0, 5e-2)), draw(st.floats(-np.pi, np.pi))
        F = (mag * np.cos(ang), mag * np.sin(ang))
    return bpm.Params(eta_pi=0.3, **kw), F


@st.composite
def configurations(draw, contacts, segments=SEGMENTS):
    segs = draw(st.sampled_from(segments))
    contact = draw(st.sampled_from(contacts))
    p, F = _params(draw, segs, contact)
    return p, contact, F


_generator = jax.jit(bpm.generator_matrix, static_argnames=("contact", "order"))


def _abscissa(p, contact, F):
    t = None if contact != "steady" else bpm.contact_tangent(p, jnp.asarray(F))
    ev = np.linalg.eigvals(np.asarray(_generator(p, contact, tangent=t, order=48)))
    ev = ev[np.abs(ev) > 1e-5]
    return ev.real.max()


def _check_onset(p, contact, F):
    h = bpm.critical_eta_pi(p, contact, F)
    b = bpm.stability_boundary(p, contact, F)
    assert not float(h.eta_pi) <= 0  # never negative (NaN when there is none)
    assert bool(h.has_onset) == b.has_onset
    if not b.has_onset:
        assert np.isnan(float(h.eta_pi))
        return
    e = float(h.eta_pi)
    assert e == pytest.approx(b.onset, rel=1e-8)
    # a check outside the scan and its bracket: a finer generator (order 48) has the
    # system stable just above ηΠ* and unstable just below
    assert _abscissa(p.replace(eta_pi=e * 1.002), contact, F) < 0 < _abscissa(p.replace(eta_pi=e * 0.998), contact, F)


@settings(max_examples=14, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(configurations(("ideal", "free")))
def test_property_critical_eta_pi_is_the_onset_ideal_and_free(config):
    _check_onset(*config)


@settings(max_examples=8, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(configurations(("steady",), SEGMENTS[:2]))
def test_property_critical_eta_pi_is_the_onset_steady(config):
    _check_onset(*config)


def test_step_map_linearisation_agrees_with_linear_stability():
    # the simulator's own one-step map, linearised by jacfwd (buffer included):
    # μ = exp(s h) up to the integrator's third order
    w = -15 * DEG
    p = bpm.Params(segments=(1.0, 0.8, 1.2), eta_pi=0.25, epsilon=0.1, walk=w, flip=10 * DEG, weight=2e-3,
                   clearance=(0.0, 0.0))
    ls = bpm.linear_stability(p, "ideal", n_roots=4).roots
    # two more step-map roots than compared: the 4th root's conjugate ties with it in
    # real part, and which of the pair a truncation keeps depends on LAPACK's order
    s25, s50 = step_map_roots(p, 25, n_roots=6), step_map_roots(p, 50, n_roots=6)
    for r in ls[:4]:
        e25, e50 = np.min(np.abs(s25 - r)), np.min(np.abs(s50 - r))
        assert e50 < 5e-5 * max(abs(r), 1.0) and (e25 > 6 * e50 or e25 < 1e-9)  # third order
    # about a steady state with the bit tilt saturated: the gauge row linearised
    q = bpm.Params(segments=(1.0, 1.0), eta_pi=0.3, epsilon=0.1, walk=w, flip=w, clearance=(1e-3,),
                   tilt_limit=0.005)
    F = (3e-2, 0.0)
    r = bpm.linear_stability(q, "steady", F, n_roots=5)
    assert r.active.tolist() == [True, True]  # stabilizer on the wall, tilt on its limit
    s25, s50 = step_map_roots(q, 25, F, n_roots=7), step_map_roots(q, 50, F, n_roots=7)
    for root in r.roots[:5]:
        e25, e50 = np.min(np.abs(s25 - root)), np.min(np.abs(s50 - root))
        assert e50 < 1e-4 * max(abs(root), 1.0) and (e25 > 6 * e50 or e25 < 1e-9)
    # without the gauge row the saturated state would look far less damped
    assert bpm.linear_stability(q.replace(tilt_limit=None), "steady", F, n_roots=1).roots[0].real > \
        r.roots[0].real + 0.3


@functools.partial(jax.jit, static_argnums=4)
def _kicked_and_base(p, f, base, bits, steps):
    """Rollouts of `bpm.step` from `base` with each of the bit directions `bits`
    (vmapped: one compile for every call with the same shapes)."""

    def run(bit):
        def body(s, _):
            s, out = bpm.step(s, f, p)
            return s, (out.bit_direction, out.contact_force)

        return jax.lax.scan(body, dataclasses.replace(base, bit_direction=bit), None, length=steps)[1]

    return jax.vmap(run)(bits)


def _grow(p, F, spu=50, length=80.0, kick=1e-5, after=25.0):
    """Rate of change of a small bit-direction kick about the steady state: rollouts
    of `bpm.step` from the steady state with and without the kick, the envelope of
    the plane-2 bit-direction difference (peak-to-trough swings, so the neutral
    rigid rotation drops out)."""
    base = steady_state_at_start(p, spu, F)
    bits = jnp.stack([base.bit_direction + jnp.array([kick, 0.0]), base.bit_direction])
    bit, force = _kicked_and_base(p, jnp.asarray(F), base, bits, int(length * spu))
    (bit_k, bit_b), force = bit, force[0]
    y = np.asarray(bit_k[:, 0] - bit_b[:, 0])
    xi = np.arange(y.size) / spu
    sel = xi > after  # once the other modes (Re s < −0.2) have died out
    x, y = xi[sel], y[sel]
    i = np.where((y[1:-1] > y[:-2]) & (y[1:-1] > y[2:]))[0] + 1
    j = np.where((y[1:-1] < y[:-2]) & (y[1:-1] < y[2:]))[0] + 1
    j = np.array([j[j > k][0] for k in i[:-1]])
    swing = y[i[:-1]] - y[j]
    return np.polyfit(x[i[:-1]], np.log(swing), 1)[0], np.linalg.norm(np.asarray(force), axis=-1).min(axis=0)


def test_onset_against_nonlinear_simulation_with_two_nonideal_stabilizers():
    w = -15 * DEG
    p = bpm.Params(segments=(1.0, 1.0, 1.0), eta_pi=0.3, epsilon=0.1, walk=w, flip=w, clearance=(5e-4, 5e-4))
    F = (4e-2, 0.0)
    h = bpm.critical_eta_pi(p, "steady", F)
    assert bool(h.has_onset)
    e = float(h.eta_pi)
    for fac in (1.04, 0.96):
        q = p.replace(eta_pi=e * fac)
        root = bpm.linear_stability(q, "steady", F, n_roots=1)
        assert root.active.tolist() == [True, True]
        rate, min_force = _grow(q, F)
        assert np.all(min_force > 1e-3)  # both stabilizers stay on the wall
        assert (rate < 0) == (fac > 1)  # decays above the onset, grows below
        assert rate == pytest.approx(root.roots[0].real, rel=2e-3)


def test_onset_curve_over_walk_is_one_compile_and_matches_single_calls():
    p = bench(clearance=1e-2)
    walks = np.linspace(-30, 30, 7) * DEG
    curve = bpm.onset_curve(p, "walk", walks)
    for w, e in zip(walks[::3], curve.eta_pi[::3]):
        assert e == pytest.approx(float(bpm.critical_eta_pi(p.replace(walk=float(w))).eta_pi), rel=1e-10)
    assert np.all(curve.status == "onset")
    # walk makes the BHA more prone to spiraling either way, flip |ς| less so
    assert curve.eta_pi[0] > curve.eta_pi[3] and curve.eta_pi[-1] > curve.eta_pi[3]
    # new values, same shapes: no retrace, no recompile
    with count_compiles() as c:
        bpm.onset_curve(p.replace(epsilon=0.12), "walk", walks + 0.01)
        bpm.critical_eta_pi(p.replace(walk=0.2, epsilon=0.13))
        bpm.stability_boundary(p.replace(walk=0.1))
    assert c.traces == 0 and c.compiles == 0


def test_onset_vmaps_jits_and_differentiates_over_walk():
    p = bench()
    walks = jnp.array([-0.3, 0.0, 0.2])
    f = jax.jit(jax.vmap(lambda w: bpm.critical_eta_pi(p.replace(walk=w)).eta_pi))
    np.testing.assert_allclose(np.asarray(f(walks)),
                               [float(bpm.critical_eta_pi(p.replace(walk=float(w))).eta_pi) for w in walks],
                               rtol=1e-12)
    g = jax.grad(lambda w: bpm.critical_eta_pi(p.replace(walk=w)).eta_pi)(0.2)
    e = lambda w: float(bpm.critical_eta_pi(p.replace(walk=w)).eta_pi)
    assert float(g) == pytest.approx((e(0.2 + 1e-5) - e(0.2 - 1e-5)) / 2e-5, rel=1e-6)
    # and through the steady state (a stabilizer sliding on the wall), w.r.t. the RSS force
    q = bench(clearance=1e-3, walk=-15 * DEG, flip=-15 * DEG)
    gs = jax.grad(lambda f: bpm.critical_eta_pi(q, "steady", jnp.stack([f, 2e-3])).eta_pi)(2e-3)
    es = lambda f: float(bpm.critical_eta_pi(q, "steady", (f, 2e-3)).eta_pi)
    assert float(gs) == pytest.approx((es(2e-3 + 1e-7) - es(2e-3 - 1e-7)) / 2e-7, rel=1e-4)


def test_bad_onset_arguments_raise():
    with pytest.raises(ValueError, match="eta_pi_range"):
        bpm.critical_eta_pi(bench(), eta_pi_range=(0.5, 0.1))
    with pytest.raises(ValueError, match="needs rss"):
        bpm.critical_eta_pi(bench(), "steady")
    with pytest.raises(ValueError, match="parameter must be one of"):
        bpm.onset_curve(bench(), "eta_pi", [0.1])
    with pytest.raises(ValueError, match="walk"):
        bpm.onset_curve(bench(), "walk", [0.0, 2.0])  # 2 rad ≥ π/2


def test_every_search_path_is_one_program():
    # the scan, the refinement of stability_boundary's other crossings and the guess
    # path are one compiled program: after the first call, none of them compiles
    p = bpm.Params(segments=(1.0, 0.8, 1.2), rss_position=0.3, eta_pi=0.3, epsilon=0.1, walk=0.1, flip=-0.1,
                   weight=1e-3, clearance=(2e-3, 2e-3))
    h = bpm.critical_eta_pi(p, "free")
    with count_compiles() as c:
        b = bpm.stability_boundary(p, "free")  # its one crossing goes through the refinement path
        g = bpm.critical_eta_pi(p, "free", guess=(float(b.crossings[0]), 1.0))
    assert c.traces == 0 and c.compiles == 0
    # floating stabilizers: stability is regained (not lost) as ηΠ decreases through
    # the crossing, so there is no onset, and no path reports one
    assert h.status_name() == "no_onset" and b.loses_stability.tolist() == [False] and not b.has_onset
    assert b.abscissa[0] < 0 < b.abscissa[-1]
    assert not bool(g.has_onset) and g.status_name() != "onset" and np.isnan(float(g.eta_pi))
