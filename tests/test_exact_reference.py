"""Exact 3D kinematics vs an independent NumPy/SciPy reference (tests/exact_reference.py).

The reference integrates the well path r (chords are differences of the delayed
path), the bit axis as a unit 3-vector and, for the transported RSS frame, a
rotation-minimising frame as its own ODE, with SciPy's LSODA (stiff-capable)
by the method of steps; see its module docstring for the model as read from the
documentation. Ideal stabilizers only. The simulator is compared through
frame-independent outputs (position, hole tangent, inclination, azimuth, |bit
tilt|) and, for the transported frame, the spin of its plane-2 axis.

Compile budget: one jitted function per (segments, rss_frame, length,
steps_per_unit), Params values, force and initial angles traced.
"""

import functools
import math

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import bpm_jax as bpm  # noqa: E402

try:  # run from the repository root
    from tests.exact_reference import beam_matrix, reference_exact, steady_curvature_angles
except ImportError:  # rootdir-less import mode puts tests/ itself on sys.path
    from exact_reference import beam_matrix, reference_exact, steady_curvature_angles

STEP_AT = 1.0


@functools.cache
def _compiled(segments, rss_frame, length, spu):
    n_steps = int(round(length * spu))
    xi = np.arange(n_steps) / spu
    on = jnp.asarray(xi >= STEP_AT - 1e-12)[:, None]

    def run(vals, force, inc, az):
        D, ep, eps, walk, flip, w = vals
        p = bpm.Params(segments=segments, rss_position=D, eta_pi=ep, epsilon=eps, walk=walk,
                       flip=flip, weight=w, clearance=0.0 if len(segments) > 1 else ())
        F = jnp.where(on, force[None, :], 0.0)
        tr = bpm.simulate(p, F, length, spu, kinematics="exact", initial_inclination=inc,
                          initial_azimuth=az, rss_frame=rss_frame)
        return dict(position=tr.position, tangent=tr.hole_tangent, inclination=tr.hole_inclination,
                    azimuth=tr.hole_azimuth, tilt=jnp.linalg.norm(tr.bit_tilt, axis=-1),
                    frame=tr.frame)

    return jax.jit(run)


CASES = {
    # single-stabilizer BHA, inclined start, gravity-toolface command that builds
    # and turns right: inclination 0.50 -> 0.96 rad, azimuth 0.30 -> 1.71 rad (81°)
    "large_turn_high_side": dict(segments=(1.0,), rss_position=1 / 6, eta_pi=0.5, epsilon=0.1,
                                 walk=0.0, flip=0.0, weight=2.45e-3, force=(0.01, 0.02),
                                 length=20.0, inclination=0.5, azimuth=0.3, rss_frame="high_side"),
    # two stabilizers (the first ideal), 0.02 rad from vertical, plane-3 push:
    # azimuth 1.0 -> 2.52 rad (87°), inclination 0.02 -> 0.37 rad
    "near_vertical_turn": dict(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.5, epsilon=0.1,
                               walk=0.0, flip=0.0, weight=0.0, force=(0.0, 0.03),
                               length=12.0, inclination=0.02, azimuth=1.0, rss_frame="transported"),
    # inclined start with an initial azimuth, walk, flip and gravity:
    # inclination 0.60 -> 0.91 rad, azimuth 2.00 -> 1.54 rad (26° left)
    "inclined_azimuth": dict(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.5, epsilon=0.1,
                             walk=0.1, flip=-0.05, weight=2.45e-3, force=(0.02, -0.03),
                             length=12.0, inclination=0.6, azimuth=2.0, rss_frame="transported"),
}


def _bpm(case, spu):
    c = case
    f = _compiled(c["segments"], c["rss_frame"], c["length"], spu)
    vals = jnp.array([c["rss_position"], c["eta_pi"], c["epsilon"], c["walk"], c["flip"], c["weight"]])
    out = f(vals, jnp.asarray(c["force"], dtype=float), jnp.asarray(c["inclination"]),
            jnp.asarray(c["azimuth"]))
    xs = _samples(c)
    idx = np.round(xs * spu).astype(int)
    return {k: np.asarray(v)[idx] for k, v in out.items()}


def _samples(case):
    return np.linspace(0.0, case["length"], int(5 * case["length"]) + 1)   # grid points


@functools.cache
def _reference(name, **over):
    c = dict(CASES[name], **over)
    # rtol 1e-11 (error ~1e-11, far below bpm's 1e-8) with a force; 1e-12 without (bpm 1e-11)
    rtol = 1e-11 if any(c["force"]) else 1e-12
    return reference_exact(c["segments"], c["rss_position"], c["eta_pi"], c["epsilon"], c["walk"],
                           c["flip"], c["weight"], c["force"], STEP_AT, c["length"], _samples(c),
                           c["inclination"], c["azimuth"], c["rss_frame"], rtol=rtol, atol=rtol * 1e-2)


def _errors(sim, ref):
    dazi = np.angle(np.exp(1j * (sim["azimuth"] - ref["azimuth"])))
    return dict(
        position=np.abs(sim["position"] - ref["position"]).max(),
        tangent=np.abs(sim["tangent"] - ref["tangent"]).max(),
        inclination=np.abs(sim["inclination"] - ref["inclination"]).max(),
        # azimuth error times sin(inclination): the arc, bounded near vertical
        azimuth_arc=np.abs(dazi * np.sin(ref["inclination"])).max(),
        tilt=np.abs(sim["tilt"] - ref["tilt"]).max(),
    )


# ---------------------------------------------------------------- the reference itself

def test_reference_statics_match_documented_closed_forms():
    """The reference's beam (docs/model.md) reproduces the documented steady curvature
    of the one-stabilizer BHA and the seed's closed forms for two stabilizers."""
    D = 1 / 6
    bm, bf = D * (2 - D) * (1 - D) / 2, (3 * D**2 - D**3) / 2 - 1
    for ep, walk, flip in ((0.5, 0.0, 0.0), (0.3, 0.2, -0.1)):
        kappa, _ = steady_curvature_angles((1.0,), D, ep, 0.1, walk, flip, (1.0, 0.0))
        ew, ef = np.exp(1j * walk), np.exp(1j * flip)
        closed = -(bm + ew * bf / (ep + ew)) / (0.1 * ep / ef + ep / (2 * (ep + ew)))
        assert abs(kappa - closed) < 1e-13          # measured 1e-15
    # the two-stabilizer beam equals the seed's corrected closed forms (2.6.1/2.6.2,
    # as coded independently in tests/reference_dde.py, with q = −w̃ sin⟨Θ⟩_(1))
    try:
        from tests.reference_dde import coefficients
    except ImportError:
        from reference_dde import coefficients
    c = coefficients(D, 1.0)
    M = beam_matrix((1.0, 1.0), D)
    for col, (g1, g2, F, S) in enumerate([(1, 0, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0), (0, 0, 0, -1)]):
        F1 = -(c["q_g1"] * g1 + c["q_g2"] * g2 + c["q_F"] * F + c["q_w"] * S) / c["C11"]
        F0 = c["fg"] * (g1 + g2) - c["cbar1"] * F - c["bbar1"] * F1 + c["fw"] * S
        m0 = -c["mg"] * (g1 + g2) + c["c1m"] * F + c["b1m"] * F1 - c["mw"] * S
        np.testing.assert_allclose(M[:, col], [F0, m0], atol=1e-14)   # measured 6e-16


def test_reference_solver_self_consistency():
    """LSODA (rtol 1e-12) vs Radau (rtol 1e-11) on a shortened transported case
    (the force step and one delayed interval)."""
    c = dict(CASES["inclined_azimuth"], length=2.0)
    xs = np.linspace(0.0, 2.0, 9)
    args = (c["segments"], c["rss_position"], c["eta_pi"], c["epsilon"], c["walk"], c["flip"],
            c["weight"], c["force"], STEP_AT, c["length"], xs, c["inclination"], c["azimuth"],
            c["rss_frame"])
    a = reference_exact(*args)
    b = reference_exact(*args, method="Radau", rtol=1e-11, atol=1e-13)
    # measured: position 1.2e-13, tangent 8.7e-13
    assert np.abs(a["position"] - b["position"]).max() < 6e-13
    assert np.abs(a["tangent"] - b["tangent"]).max() < 4e-12
    assert np.abs(np.linalg.norm(a["bit_axis"], axis=1) - 1).max() < 1e-12


# ---------------------------------------------------------------- simulator vs reference

# (case, steps_per_unit, tolerances); measured values in the comments
COMPARISONS = [
    # measured: position 5.3e-6, tangent 2.2e-5, inclination 2.1e-5, arc 1.2e-5, tilt 9.4e-7
    # (the high-side command converges at second order with a large constant: 2.2e-5, 5.4e-6,
    # 1.4e-6 in position at steps_per_unit 50, 100, 200 over ξ = 20)
    pytest.param("large_turn_high_side", 100, dict(position=2.5e-5, tangent=1e-4, inclination=1e-4,
                                                     azimuth_arc=5e-5, tilt=4e-6),
                 id="large_turn_high_side-spu100"),
    # measured: position 8.0e-9, tangent 1.5e-7, inclination 1.6e-7, arc 7.0e-8, tilt 1.7e-7
    pytest.param("near_vertical_turn", 200, dict(position=4e-8, tangent=7e-7, inclination=7e-7,
                                                 azimuth_arc=3.5e-7, tilt=8e-7),
                 id="near_vertical_turn-spu200"),
    # measured: position 1.7e-8, tangent 2.3e-7, inclination 2.0e-7, arc 2.2e-7, tilt 1.5e-7
    pytest.param("inclined_azimuth", 200, dict(position=8e-8, tangent=1e-6, inclination=9e-7,
                                               azimuth_arc=1e-6, tilt=7e-7),
                 id="inclined_azimuth-spu200"),
]


@pytest.mark.parametrize("name, spu, tol", COMPARISONS)
def test_exact_kinematics_match_reference(name, spu, tol):
    case = CASES[name]
    ref = _reference(name)
    sim = _bpm(case, spu)
    err = _errors(sim, ref)
    print(name, spu, {k: f"{v:.2e}" for k, v in err.items()})
    # the case really turns through tens of degrees
    turn = np.arccos(np.clip(ref["tangent"][0] @ ref["tangent"][-1], -1, 1))
    assert turn > math.radians(15)
    for k, v in err.items():
        assert v < tol[k], (k, v, tol[k])


def test_transported_frame_is_spin_free_and_starts_at_initial_azimuth():
    """bpm's frame plane 2 vs the reference's rotation-minimising frame (spin angle
    about the chord) on the non-planar inclined case; plane 2 starts at the high side
    (toward initial_azimuth), also for the near-vertical start."""
    name, spu = "inclined_azimuth", 200
    case, ref, sim = CASES[name], _reference(name), _bpm(CASES[name], spu)
    e2_sim, u = sim["frame"][:, 1], ref["u"]
    e2_ref = ref["e2"]
    spin = np.arctan2(np.einsum("ij,ij->i", e2_sim, np.cross(u, e2_ref)),
                      np.einsum("ij,ij->i", e2_sim, e2_ref))
    print("max spin", np.abs(spin).max())
    # measured: max spin 3.3e-9 rad at steps_per_unit 200
    assert np.abs(spin).max() < 1.6e-8
    inc, az = case["inclination"], case["azimuth"]
    high = np.array([math.cos(inc) * math.cos(az), math.cos(inc) * math.sin(az), -math.sin(inc)])
    np.testing.assert_allclose(sim["frame"][0, 1], high, atol=1e-12)
    case = CASES["near_vertical_turn"]
    inc, az = case["inclination"], case["azimuth"]
    high = np.array([math.cos(inc) * math.cos(az), math.cos(inc) * math.sin(az), -math.sin(inc)])
    np.testing.assert_allclose(_bpm(case, spu)["frame"][0, 1], high, atol=1e-12)


# ---------------------------------------------------------------- convergence

CONV_SPU = (50, 100, 200)


@functools.cache
def _convergence(name, **over):
    case = dict(CASES[name], **over)
    ref = _reference(name, **over)
    errs, sims = [], []
    for spu in CONV_SPU:
        sim = _bpm(case, spu)
        sims.append(sim["position"])
        errs.append(np.abs(sim["position"] - ref["position"]).max())
    self_diffs = [np.abs(a - b).max() for a, b in zip(sims[:-1], sims[1:])]
    return np.array(errs), np.array(self_diffs)


def _orders(e):
    return np.log2(e[:-1] / e[1:])


def test_position_convergence_without_lateral_load_is_third_order():
    """Gravity only (no RSS force, walk/flip): the position converges at third order."""
    errs, _ = _convergence("inclined_azimuth", force=(0.0, 0.0))
    orders = _orders(errs)
    print("gravity only: errors", errs, "orders", orders)
    # measured: errors 8.6e-10, 1.2e-10, 1.6e-11 at steps_per_unit 50, 100, 200;
    # orders 2.82, 2.90
    assert errs[-1] < 8e-11
    assert orders.min() > 2.6


def test_position_convergence_with_rss_force():
    """With an RSS force the position converges at second order (see the xfail below)."""
    errs, self_diffs = _convergence("inclined_azimuth")
    orders, self_orders = _orders(errs), _orders(self_diffs)
    print("errors", errs, "orders", orders, "self", self_diffs, "self orders", self_orders)
    # measured: errors 2.5e-7, 6.6e-8, 1.7e-8 at steps_per_unit 50, 100, 200;
    # orders 1.92, 1.96; self-convergence differences 1.8e-7, 4.9e-8 (order 1.91)
    assert errs[-1] < 8e-8
    assert orders.min() > 1.8


@pytest.mark.xfail(strict=True, reason=(
    "known limitation (docs/beyond-model-d.md 'Exact 3D kinematics'): with an RSS force the position converges at "
    "second order against the reference and in self-convergence; third order is the target"))
def test_position_convergence_with_rss_force_is_third_order():
    errs, self_diffs = _convergence("inclined_azimuth")
    assert _orders(errs).min() >= 2.5 and _orders(self_diffs).min() >= 2.5
