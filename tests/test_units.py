"""Physical units in and out of the scaled model (bpm_jax._units)."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_survey import make_traj

import bpm_jax as bpm
from bpm_jax._units import Scales, from_physical, to_field

D = math.pi / 180


def printed(x, digits):
    """x rounded to `digits` significant digits (how the seed's table prints it)."""
    return float(f"{x:.{digits - 1}e}")


def table31(**changes):
    """The seed's Table 3.1 benchmark in SI units (η = 30 and ε = 0.1, see below)."""
    kw = dict(segment_lengths=(3.66, 3.66), rss_pad_distance=0.6, flexural_stiffness=7.2e6,
              distributed_weight=1.08e3, weight_on_bit=20e3, eta=30.0, epsilon=0.1,
              clearance=1e-3, rss_limit_kn=16.0)
    kw.update(changes)
    return from_physical(**kw)


# -- Table 3.1 ---------------------------------------------------------------------------
def test_table_3_1_scaled_column():
    p, sc, limit, _ = table31()
    assert p.segments == (1.0, 1.0)  # λ_(i) = 1
    assert printed(float(sc.force) / 1e3, 3) == 1.61e3  # F* = 1.61·10³ kN
    assert printed(float(p.weight), 3) == 2.45e-3  # w̃
    assert printed(float(limit), 1) == 1e-2  # ±16 kN ↔ ±10⁻²
    np.testing.assert_allclose(float(limit), 16.0 / 1612.4697661918838, rtol=1e-12)  # 0.00992
    for R, want in ((1e-3, 0.27e-3), (1e-2, 2.7e-3)):  # R̃* ∈ [0.27, 2.7]·10⁻³
        assert printed(float(table31(clearance=R).params.clearance), 2) == want
    # ηΠ ∈ [3.7, 8.37]·10⁻¹ for W ∈ [20, 45] kN: reproduced by η = 30 (0.372 and 0.837)
    assert printed(float(table31(weight_on_bit=20e3).params.eta_pi), 2) == 0.37
    assert printed(float(table31(weight_on_bit=45e3).params.eta_pi), 3) == 0.837
    # Δ: the numbers give 0.6/3.66 = 0.164, not the printed 1/6 (= 0.61 m/3.66 m)
    d = float(p.rss_position)
    assert d == pytest.approx(0.6 / 3.66, rel=1e-15)
    assert printed(d, 3) == 0.164 and abs(d - 1 / 6) > 2.7e-3


def test_interface_constants_give_the_same_bit():
    # H1…H5 with η = 30, χ = 3 (ε = 0.1), walk 8°, flip −5°
    ell, H1 = 3.66, 2.0e5
    H2, H3 = 30 * H1 * math.cos(8 * D), 30 * H1 * math.sin(8 * D)
    H4, H5 = 3 * H1 * ell**2 * math.cos(-5 * D), 3 * H1 * ell**2 * math.sin(-5 * D)
    a = table31(eta=None, epsilon=None, interface=(H1, H2, H3, H4, H5)).params
    b = table31(eta=30.0, epsilon=None, chi=3.0, walk_deg=8.0, flip_deg=-5.0).params
    for name in ("eta_pi", "epsilon", "walk", "flip"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-13, err_msg=name)
    np.testing.assert_allclose(a.epsilon, 0.1, rtol=1e-13)
    np.testing.assert_allclose(b.walk, 8 * D, rtol=1e-15)


def test_stabilizer_positions_equal_segment_lengths():
    a = table31(segment_lengths=(3.0, 4.5, 6.0), clearance=(1e-3, 2e-3)).params
    b = table31(segment_lengths=None, stabilizer_positions=(3.0, 7.5, 13.5), clearance=(1e-3, 2e-3)).params
    assert a.segments == b.segments == (1.0, 1.5, 2.0)
    np.testing.assert_allclose(a.clearance, [1e-3 / 3, 2e-3 / 3], rtol=1e-15)
    single = from_physical(segment_lengths=(4.0,), rss_pad_distance=1.0, flexural_stiffness=1e7,
                           weight_on_bit=3e4, eta=20.0, chi=2.0)
    assert single.params.n_nonideal == 0 and single.rss_limit is None and single.rss_force is None


# -- conversions -------------------------------------------------------------------------
def test_hand_computed_conversions():
    sc = Scales.from_stiffness(3.66, 7.2e6)
    # κ = 10⁻³ per ℓ1: 10⁻³/3.66 rad/m · 30 m · 180/π = 0.469638 °/30 m
    assert float(sc.curvature_to_dls(1e-3)) == pytest.approx(0.4696375, abs=1e-7)
    # 3 °/30 m = 0.1 °/m = 1.745329e-3 rad/m = 6.387905e-3 per ℓ1
    assert float(sc.curvature_from_dls(3.0)) == pytest.approx(6.387905e-3, abs=1e-9)
    assert float(sc.force_from_kn(16.0)) == pytest.approx(0.0099227, abs=1e-7)
    assert float(sc.moment) == pytest.approx(1612469.766 * 3.66, rel=1e-9)
    assert float(sc.flexural_stiffness) == pytest.approx(7.2e6, rel=1e-14)
    assert float(sc.moment_to_knm(1e-3)) == pytest.approx(5.90164, abs=1e-5)


def test_round_trips():
    sc = Scales.from_stiffness(2.7, 3.3e6)
    x = jnp.array([-0.3, 0.0, 1e-4, 2.5])
    for to, fro in ((sc.force_to_kn, sc.force_from_kn), (sc.curvature_to_dls, sc.curvature_from_dls),
                    (sc.length_to_m, sc.length_from_m)):
        np.testing.assert_allclose(fro(to(x)), x, rtol=1e-15, atol=1e-18)
        np.testing.assert_allclose(to(fro(x)), x, rtol=1e-15, atol=1e-18)
    s = table31(rss_force_kn=[[16.0, 0.0], [-8.0, 8.0]])
    np.testing.assert_allclose(s.scales.force_to_kn(s.rss_force), [[16.0, 0.0], [-8.0, 8.0]], rtol=1e-14)


def test_differentiable_and_jittable():
    def weight(ei):
        return table31(flexural_stiffness=ei).params.weight

    # w̃ = wℓ1/F* = wℓ1³/(3EI): dw̃/dEI = −w̃/EI
    g = jax.grad(weight)(7.2e6)
    assert float(g) == pytest.approx(-2.4513948e-3 / 7.2e6, rel=1e-6)
    f = jax.jit(lambda W, c: table31(weight_on_bit=W, clearance=c))
    s = f(45e3, 1e-2)
    assert isinstance(s.params, bpm.Params)
    assert float(s.params.eta_pi) == pytest.approx(0.8372, abs=1e-4)
    # traced values pass unchecked (no error for a negative weight under jit)
    f(-1.0, 1e-2)


# -- validation --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(segment_lengths=(3.66, -1.0)), "segment length ℓ_2"),
        (dict(segment_lengths=None), "exactly one of segment_lengths or stabilizer_positions"),
        (dict(segment_lengths=None, stabilizer_positions=(3.0, 2.0)), "stabilizer 2 at 2.0 m is not beyond stabilizer 1"),
        (dict(segment_lengths=None, stabilizer_positions=(0.0, 2.0)), "stabilizer 1 at 0.0 m is not beyond the bit"),
        (dict(rss_pad_distance=4.0), "between the bit and stabilizer 1"),
        (dict(rss_pad_distance=0.0), "rss_pad_distance"),
        (dict(flexural_stiffness=0.0), "flexural_stiffness EI"),
        (dict(weight_on_bit=-2e4), "weight_on_bit W"),
        (dict(distributed_weight=-1.0), "distributed_weight w"),
        (dict(clearance=None), "clearance .* is required"),
        (dict(clearance=(1e-3, 1e-3)), "one value per non-ideal stabilizer"),
        (dict(clearance=-1e-3), "clearance R"),
        (dict(eta=-3.0), "eta η"),
        (dict(epsilon=None), "exactly one of chi"),
        (dict(chi=3.0), "exactly one of chi"),
        (dict(eta=None), "give the bit"),
        (dict(interface=(1.0, 30.0, 0.0, 40.0, 0.0)), "not both"),
        (dict(eta=None, epsilon=None, interface=(1.0, -30.0, 0.0, 40.0, 0.0)), "H2"),
        (dict(eta=None, epsilon=None, interface=(1.0, 30.0, 0.0, 40.0, 0.0), walk_deg=3.0), "leave walk_deg"),
        (dict(walk_deg=95.0), "walk_deg"),
        (dict(rss_limit_kn=0.0), "rss_limit_kn"),
        (dict(rss_force_kn=(15.0, 6.0)), "exceeds the actuator limit 16 kN"),
        (dict(rss_force_kn=(1.0, 2.0, 3.0)), "shape"),
    ],
)
def test_bad_physical_values_are_rejected(changes, match):
    with pytest.raises(ValueError, match=match):
        table31(**changes)


# -- results in field units ----------------------------------------------------------------
def test_to_field_of_a_prescribed_hole():
    # plane-2 arc Θ2 = 0.4 + κξ, Θ3 = 0 at azimuth 100°, with known forces
    sc = Scales.from_stiffness(3.66, 7.2e6)
    k, h = 2e-3, 0.05
    xi = np.arange(0, 201) * h
    tr = make_traj(xi, 0.4 + k * xi, 0.0)
    T = xi.size
    tr = dataclasses.replace(tr, contact_force=jnp.full((T, 1, 2), 1e-3), bit_tilt=jnp.full((T, 2), 1e-3),
                             rss_force=jnp.full((T, 2), 5e-3))
    f = to_field(tr, sc, azimuth0_deg=100.0)
    np.testing.assert_allclose(f.md, 3.66 * xi, rtol=1e-15)
    np.testing.assert_allclose(f.inclination, np.rad2deg(0.4 + k * xi), rtol=1e-13)
    np.testing.assert_allclose(f.azimuth, 100.0, rtol=1e-13)
    dls = float(sc.curvature_to_dls(k))  # 0.939 °/30 m
    np.testing.assert_allclose(f.build_rate, dls, rtol=1e-9)
    np.testing.assert_allclose(f.dls, dls, rtol=1e-6)
    np.testing.assert_allclose(f.turn_rate, 0.0, atol=1e-9)
    np.testing.assert_allclose(f.contact_force, 1e-3 * 1612.4697661918838, rtol=1e-12)
    np.testing.assert_allclose(f.rss_force, 5e-3 * 1612.4697661918838, rtol=1e-12)
    np.testing.assert_allclose(f.bit_tilt, np.rad2deg(1e-3), rtol=1e-13)
    R = 3.66 / k
    np.testing.assert_allclose(f.tvd[-1], R * (math.sin(0.4 + k * xi[-1]) - math.sin(0.4)), rtol=1e-6)
    # a turn at constant inclination: Θ3 = sin(I)·Δφ, turn rate = dφ/dMD
    tr = make_traj(xi, 1.0, math.sin(1.0) * 1e-3 * xi)
    f = to_field(tr, sc)
    # (the mapping gives φ − φ0 = atan(Θ3/sin Θ2): 1e-4 below linear at the end)
    np.testing.assert_allclose(f.turn_rate, float(sc.curvature_to_dls(1e-3)), rtol=2e-4)
    np.testing.assert_allclose(f.inclination, np.rad2deg(1.0), atol=2e-3)  # O(Θ3²)
