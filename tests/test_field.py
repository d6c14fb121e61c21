"""Field units, BHA decks and the tendency report (bpm_jax._units, _deck, _tendency).

Every expected number here is written from a definition or a hand calculation: the
exact unit definitions (1 ft = 0.3048 m, 1 in = 0.0254 m, 1 lb = 0.45359237 kg,
g = 9.80665 m/s², 1 US gal = 231 in³), I = π(OD⁴ − ID⁴)/64, Archimedes, and the
steady state of a one-stabilizer BHA solved from the independent beam of
`tests/beam_reference.py`.
"""

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from beam_reference import beam_solve
from test_survey import make_traj

import bpm_jax as bpm
from bpm_jax import _deck, _tendency
from bpm_jax import _units as U

DECK = Path(bpm.__file__).parent / "decks" / "push_the_bit_8.5in.toml"
LBF = 0.45359237 * 9.80665


# -- units -------------------------------------------------------------------------------
@pytest.mark.parametrize("value, unit, to, want", [
    (1.0, "ft", "m", 0.3048),
    (12.0, "in", "ft", 1.0),
    (1.0, "lbf", "N", 4.4482216152605),
    (25.0, "klbf", "kN", 25 * 4.4482216152605),
    (1.0, "ft·lbf", "N·m", 0.3048 * 4.4482216152605),
    (1.0, "ft-lbf", "N*m", 0.3048 * 4.4482216152605),  # other spellings of the same units
    (1.0, "lbf·in²", "N·m²", 4.4482216152605 * 0.0254**2),
    (1.0, "lbf/ft", "N/m", 4.4482216152605 / 0.3048),
    (1.0, "°/30m", "°/100ft", 30.48 / 30.0),  # 100 ft = 30.48 m
    (3.0, "°/30m", "°/10m", 1.0),
    (1.0, "deg/100 ft", "rad/m", math.pi / 180 / 30.48),
    (10.0, "ppg", "kg/m³", 10 * 0.45359237 / (231 * 0.0254**3)),  # 1198.26 kg/m³
    (1.0, "lb/ft3", "kg/m^3", 0.45359237 / 0.3048**3),
    (1.2, "sg", "g/cm³", 1.2),
    (30e6, "psi", "GPa", 30e6 * 4.4482216152605 / 0.0254**2 / 1e9),  # 206.84 GPa
    (180.0, "deg", "rad", math.pi),
])
def test_exact_conversions(value, unit, to, want):
    assert U.convert(value, unit, to) == pytest.approx(want, rel=1e-15)
    assert U.convert(U.convert(value, unit, to), to, unit) == pytest.approx(value, rel=1e-15)


def test_every_unit_round_trips_through_every_unit_of_its_dimension():
    x = np.array([-2.5, 0.0, 1e-3, 7.0e4])
    names = list(U.UNITS)
    assert {"ft", "in", "lbf", "klbf", "ft·lbf", "°/100ft", "°/30m", "°/10m"} <= set(names)
    for a in names:
        np.testing.assert_allclose(U.convert(U.to_si(x, a), U._SI_UNIT[U.unit_dimension(a)], a), x, rtol=1e-14)
        for b in names:
            if U.unit_dimension(a) == U.unit_dimension(b):
                np.testing.assert_allclose(U.convert(U.convert(x, a, b), b, a), x, rtol=1e-14, err_msg=(a, b))


def test_bad_units_are_refused_by_name():
    with pytest.raises(ValueError, match="cannot convert ft .length. to lbf .force."):
        U.convert(1.0, "ft", "lbf")
    with pytest.raises(ValueError, match="unknown unit 'furlong'"):
        U.convert(1.0, "furlong", "m")
    with pytest.raises(ValueError, match="UnitSystem dls = 'ft' is a unit of length"):
        bpm.UnitSystem.of("us", dls="ft")
    with pytest.raises(ValueError, match="weight_on_bit: cannot convert ft"):
        bpm.from_physical(segment_lengths=(3.66,), rss_pad_distance=0.6, flexural_stiffness=7.2e6,
                          weight_on_bit=bpm.Quantity(3.0, "ft"), eta=30.0, epsilon=0.1)
    with pytest.raises(ValueError, match="not a number followed by a unit"):
        bpm.parse_quantity("in 8.5")


def test_from_physical_takes_a_unit_per_argument():
    # the seed's Table 3.1 in SI, and the same BHA with each input in another unit
    si = bpm.from_physical(segment_lengths=(3.66, 3.66), rss_pad_distance=0.6, flexural_stiffness=7.2e6,
                           distributed_weight=1.08e3, weight_on_bit=20e3, eta=30.0, epsilon=0.1, clearance=1e-3,
                           rss_limit_kn=16.0, rss_force_kn=(8.0, 0.0))
    Q = bpm.Quantity
    us = bpm.from_physical(segment_lengths=Q((3.66 / 0.3048, 3.66 / 0.3048), "ft"),
                           rss_pad_distance=Q(0.6 / 0.0254, "in"),
                           flexural_stiffness=Q(7.2e6 / (LBF * 0.0254**2), "lbf·in²"),
                           distributed_weight=Q(1.08e3 * 0.3048 / LBF, "lbf/ft"),
                           weight_on_bit=Q(20e3 / LBF / 1e3, "klbf"), eta=30.0, epsilon=0.1,
                           clearance=Q(1.0, "mm"), rss_limit_kn=Q(16e3 / LBF, "lbf"),
                           rss_force_kn=Q((8e3 / LBF, 0.0), "lbf"))
    for name in ("rss_position", "eta_pi", "weight", "clearance"):
        np.testing.assert_allclose(getattr(us.params, name), getattr(si.params, name), rtol=1e-13, err_msg=name)
    assert us.params.segments == si.params.segments
    np.testing.assert_allclose(us.rss_limit, si.rss_limit, rtol=1e-13)
    np.testing.assert_allclose(us.rss_force, si.rss_force, rtol=1e-13)


def test_scales_give_each_output_in_its_unit():
    sc = U.Scales.from_stiffness(3.66, 7.2e6)
    # κ = 10⁻³ per ℓ1 = 10⁻³/3.66 rad/m; per 100 ft = 30.48 m; per 10 m
    k = 1e-3
    assert float(sc.curvature_to(k, "°/100ft")) == pytest.approx(k / 3.66 * 30.48 * 180 / math.pi, rel=1e-14)
    assert float(sc.curvature_to(k, "°/10m")) == pytest.approx(k / 3.66 * 10 * 180 / math.pi, rel=1e-14)
    assert float(sc.curvature_to(k, "°/30m")) == pytest.approx(float(sc.curvature_to_dls(k)), rel=1e-14)
    assert float(sc.curvature_from(sc.curvature_to(k, "°/100ft"), "°/100ft")) == pytest.approx(k, rel=1e-14)
    F = 3 * 7.2e6 / 3.66**2
    assert float(sc.force_to(1e-2, "klbf")) == pytest.approx(1e-2 * F / LBF / 1e3, rel=1e-14)
    assert float(sc.force_from(sc.force_to(1e-2, "lbf"), "lbf")) == pytest.approx(1e-2, rel=1e-14)
    assert float(sc.moment_to(1e-3, "ft·lbf")) == pytest.approx(1e-3 * F * 3.66 / (0.3048 * LBF), rel=1e-14)
    assert float(sc.length_to(2.0, "ft")) == pytest.approx(2 * 3.66 / 0.3048, rel=1e-14)
    assert float(sc.length_from(sc.length_to(2.0, "in"), "in")) == pytest.approx(2.0, rel=1e-14)


def test_to_field_in_us_units_is_the_si_result_converted():
    sc = U.Scales.from_stiffness(3.66, 7.2e6)
    xi = np.arange(0, 101) * 0.05
    tr = make_traj(xi, 0.4 + 2e-3 * xi, 1e-4 * xi)
    si = bpm.to_field(tr, sc, azimuth0_deg=30.0)
    us = bpm.to_field(tr, sc, azimuth0_deg=30.0, units="us")
    mixed = bpm.to_field(tr, sc, azimuth0_deg=30.0, units=bpm.UnitSystem.of("us", dls="°/10m"))
    np.testing.assert_allclose(us.md, np.asarray(si.md) / 0.3048, rtol=1e-14)
    np.testing.assert_allclose(us.tvd, np.asarray(si.tvd) / 0.3048, rtol=1e-14)
    np.testing.assert_allclose(us.dls, np.asarray(si.dls) * 30.48 / 30, rtol=1e-14)
    np.testing.assert_allclose(mixed.dls, np.asarray(si.dls) / 3, rtol=1e-14)
    np.testing.assert_allclose(mixed.md, us.md, rtol=1e-15)
    np.testing.assert_allclose(us.inclination, si.inclination, rtol=1e-15)  # angles stay degrees


# -- decks -------------------------------------------------------------------------------
SI_DECK = """
title = "two collars"
[hole]
diameter = 0.2159
mud_weight = 1200.0
[materials.steel]
youngs_modulus = 2.0e11
density = 7800.0
[[component]]
type = "bit"
name = "bit"
length = 0.3
od = 0.2159
material = "steel"
[[component]]
type = "rss"
name = "rss"
length = 4.0
od = 0.17
id = 0.06
pad_offset = 0.5
material = "steel"
[[component]]
type = "stabilizer"
name = "nbs"
length = 1.0
od = 0.17
id = 0.07
blade_od = 0.2127
blade_center = 0.4
material = "steel"
[[component]]
type = "collar"
name = "collar"
length = 9.0
od = 0.16
id = 0.07
youngs_modulus = 2.1e11
density = 7850.0
[[component]]
type = "stabilizer"
name = "ss"
length = 1.0
od = 0.16
id = 0.07
blade_od = 0.21
material = "steel"
[[component]]
type = "collar"
name = "above"
length = 9.0
od = 0.16
id = 0.07
material = "steel"
"""


def second_moment(od, idia):
    return math.pi * (od**4 - idia**4) / 64


def test_reduction_against_a_hand_calculation():
    deck = _deck.parse_deck(SI_DECK)
    red = _deck.reduce_deck(deck)
    # positions: bit 0.3, rss to 4.3, nbs blade centre 4.3 + 0.4, collar to 14.3, ss centre 14.3 + 0.5
    assert red.stabilizer_positions == pytest.approx((4.7, 14.8), rel=1e-15)
    assert red.rss_pad_distance == pytest.approx(0.8, rel=1e-15)
    # the span [0, 14.8]: bit 0.3, rss 4.0, nbs 1.0, collar 9.0, ss 0.5 (to its blade centre)
    parts = [(0.3, 2e11, 0.2159, 0.0, 7800), (4.0, 2e11, 0.17, 0.06, 7800), (1.0, 2e11, 0.17, 0.07, 7800),
             (9.0, 2.1e11, 0.16, 0.07, 7850), (0.5, 2e11, 0.16, 0.07, 7800)]
    L = 14.8
    ei = L / sum(length / (E * second_moment(od, idia)) for length, E, od, idia, _ in parts)
    assert red.flexural_stiffness == pytest.approx(ei, rel=1e-14)
    v = math.sqrt(sum(length / L * (ei / (E * second_moment(od, idia)) - 1) ** 2 for length, E, od, idia, _ in parts))
    assert red.ei_variation == pytest.approx(v, rel=1e-12)
    w = sum(length * 9.80665 * (rho - 1200.0) * math.pi / 4 * (od**2 - idia**2)
            for length, _, od, idia, rho in parts) / L
    assert red.distributed_weight == pytest.approx(w, rel=1e-14)
    assert red.clearance == pytest.approx(((0.2159 - 0.2127) / 2,), rel=1e-12)
    assert red.gauge_length is None and red.span == L
    assert "nor the 1 component(s) above it" in red.notes[0]
    # and into the model: ℓ1 = 4.7, λ2 = 10.1/4.7, F* = 3EI/ℓ1²
    setup = _deck.deck_setup(deck, weight_on_bit=50e3, eta=30.0, epsilon=0.1)
    assert setup.params.segments == pytest.approx((1.0, 10.1 / 4.7), rel=1e-14)
    assert float(setup.scales.force) == pytest.approx(3 * ei / 4.7**2, rel=1e-14)
    assert float(setup.params.clearance[0]) == pytest.approx(0.0016 / 4.7, rel=1e-10)


def test_uniform_bha_has_no_variation_and_a_flex_sub_warns():
    text = SI_DECK.replace("od = 0.16", "od = 0.17").replace("id = 0.06", "id = 0.07").replace("2.1e11", "2.0e11")
    text = text.replace('od = 0.2159\nmaterial', 'od = 0.17\nid = 0.07\nmaterial')  # the bit's body like the rest
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        red = _deck.reduce_deck(_deck.parse_deck(text))
    assert red.ei_variation == pytest.approx(0.0, abs=1e-14)
    assert red.flexural_stiffness == pytest.approx(2e11 * second_moment(0.17, 0.07), rel=1e-14)
    flex = text.replace('type = "collar"\nname = "collar"\nlength = 9.0\nod = 0.17',
                        'type = "flex"\nname = "flex sub"\nlength = 9.0\nod = 0.11')
    assert flex != text
    with pytest.warns(_deck.BhaDeckWarning, match=r"softest component 4 \('flex sub', flex\)"):
        _deck.reduce_deck(_deck.parse_deck(flex))


def test_example_deck_in_us_units():
    deck = _deck.load_deck(DECK)
    red = _deck.reduce_deck(deck)
    ft, inch = 0.3048, 0.0254
    # bit 1 ft, RSS 13 ft (pads 2 ft up), near-bit stabilizer 5 ft (centre 2.5), MWD 30 ft, string stab.
    assert red.stabilizer_positions == pytest.approx((16.5 * ft, 51.5 * ft), rel=1e-14)
    assert red.rss_pad_distance == pytest.approx(3.0 * ft, rel=1e-14)
    assert red.clearance == pytest.approx(((8.5 - 8.375) / 2 * inch,), rel=1e-12)
    assert red.gauge_length == pytest.approx(2 * inch, rel=1e-14)  # given as "2 in" in a deck in feet
    assert red.gauge_clearance == pytest.approx(0.01 * inch, rel=1e-9)
    assert deck.mud_density == pytest.approx(10 * 0.45359237 / (231 * inch**3), rel=1e-14)
    assert deck.drilling["weight_on_bit"] == pytest.approx(25e3 * LBF, rel=1e-14)
    # steel collar 6.75 × 2.8125 in at 30·10⁶ psi
    ei_nbs = 30e6 * LBF / inch**2 * second_moment(6.75 * inch, 2.8125 * inch)
    stab = next(c for c in deck.components if c.name == "near-bit stabilizer")
    assert stab.flexural_stiffness == pytest.approx(ei_nbs, rel=1e-14)
    assert red.ei_variation < 0.25  # no warning for the example


@pytest.mark.parametrize("old, new, match", [
    ('blade_od = 0.2127', 'blade_od = 0.22', r"component 3 \('nbs', stabilizer\): blade_od is larger than the hole"),
    ('blade_od = 0.2127', 'blade_od = 0.15', r"component 3 \('nbs', stabilizer\): blade_od 0.15 is smaller than the body"),
    ('blade_od = 0.2127\n', '', r"component 3 \('nbs', stabilizer\): blade_od missing"),
    ('pad_offset = 0.5', 'pad_offset = 5.0', r"component 2 \('rss', rss\): pad_offset 5.0 lies beyond its length"),
    ('id = 0.06', 'id = 0.2', r"component 2 \('rss', rss\): id 0.2 must be smaller than od"),
    ('name = "collar"\nlength = 9.0', 'name = "collar"\nlength = -9.0', r"component 4 \('collar', collar\): length"),
    ('type = "collar"\nname = "collar"', 'type = "colar"\nname = "collar"', r"component 4 \('collar'\): type 'colar'"),
    ('material = "steel"\n[[component]]\ntype = "rss"', 'material = "iron"\n[[component]]\ntype = "rss"',
     r"component 1 \('bit', bit\): material 'iron' is not in \[materials\]"),
    ('blade_center = 0.4', 'blade_centre = 0.4', r"component 3 \('nbs', stabilizer\): unknown key 'blade_centre'"),
    ('od = 0.17\nid = 0.06', 'od = "6.75 klbf"\nid = 0.06', r"component 2 \('rss', rss\): od: '6.75 klbf' is a force"),
    ('mud_weight = 1200.0', 'mud_weight = 9000.0', r"it would float"),
    ('[hole]\ndiameter = 0.2159', '[hole]\ndiameter = 0.2', r"\[hole\] diameter 0.2 is smaller than the bit"),
    ('type = "bit"', 'type = "sub"', "the first component must be the bit"),
])
def test_bad_decks_name_the_component_and_the_problem(old, new, match):
    assert old in SI_DECK
    with pytest.raises(_deck.DeckError, match=match):
        _deck.reduce_deck(_deck.parse_deck(SI_DECK.replace(old, new, 1)))


def test_pads_above_the_first_stabilizer_are_refused():
    # the near-bit stabilizer moved below the RSS: the pads are then above it
    comps = SI_DECK.split("[[component]]")
    text = "[[component]]".join([comps[0], comps[1], comps[3], comps[2]] + comps[4:])
    with pytest.raises(_deck.DeckError, match=r"component 3 \('rss', rss\): its pads at .* must lie between the bit "
                                              r"and the first stabilizer \('nbs'"):
        _deck.reduce_deck(_deck.parse_deck(text))


# -- tendency ------------------------------------------------------------------------------
ONE_STAB = """
title = "one stabilizer"
[units]
force = "kN"
[hole]
mud_weight = 1000.0
[[component]]
type = "bit"
length = 0.3
od = 0.2159
youngs_modulus = 2.0e11
density = 7800.0
[[component]]
type = "rss"
length = 3.2
od = 0.1714
id = 0.0572
pad_offset = 0.3
youngs_modulus = 2.0e11
density = 7800.0
[[component]]
type = "stabilizer"
length = 1.0
od = 0.1714
id = 0.0572
blade_od = 0.2159
youngs_modulus = 2.0e11
density = 7800.0
[drilling]
weight_on_bit = 60.0
inclination_deg = 40.0
eta = 30.0
epsilon = 0.1
[tendency]
rss_force = [0.0, 5.0, 10.0]
weight_on_bit = [40.0, 80.0]
"""


def hand_steady(p, f2, inc):
    """Steady (κ, ψ) of a one-stabilizer BHA in plane 2 from the independent beam, and the
    ideal stabilizer's reaction there:
    bit force F0 and moment m0 are affine in (κ, ψ) through g = −κ/2 − ψ (the chord mean
    of Θ = κξ + c over [0, 1] is Θ0 − κ/2); the bit law is ηΠψ = F0, εηΠκ = −m0."""
    q = np.array([-float(p.weight) * math.sin(inc), 0.0])
    delta = float(p.rss_position)

    def laws(kappa, psi):
        g = np.array([[-kappa / 2 - psi, 0.0]])
        r = beam_solve((1.0,), g, np.array([f2, 0.0]), delta, q, np.zeros((0, 2)))
        return np.array([float(p.eta_pi) * psi - r["bit_force"][0], float(p.eta_pi * p.epsilon) * kappa + r["bit_moment"][0]])

    r0 = laws(0.0, 0.0)
    J = np.stack([laws(1.0, 0.0) - r0, laws(0.0, 1.0) - r0], axis=1)
    kappa, psi = np.linalg.solve(J, -r0)
    # the ideal stabilizer's reaction from the same beam at the solution
    ideal = beam_solve((1.0,), np.array([[-kappa / 2 - psi, 0.0]]), np.array([f2, 0.0]), delta, q,
                       np.zeros((0, 2)))["ideal_force"]
    return kappa, psi, ideal


def test_tendency_of_a_one_stabilizer_bha_matches_the_hand_solution():
    pd = pytest.importorskip("pandas")
    deck = _deck.parse_deck(ONE_STAB)
    df = bpm.tendency(deck, units="si")
    assert isinstance(df, pd.DataFrame) and list(df["sweep"]) == ["weight_on_bit"] * 2 + ["rss_force"] * 3
    red = _deck.reduce_deck(deck)
    inc = math.radians(40.0)
    for _, row in df.iterrows():
        W, F = row["weight_on_bit_kN"] * 1e3, row["rss_force_kN"] * 1e3
        setup = bpm.from_physical(**red.physical(), weight_on_bit=W, eta=30.0, epsilon=0.1)
        ell, Fs = float(setup.scales.length), float(setup.scales.force)
        kappa, psi, ideal = hand_steady(setup.params, F / Fs, inc)
        per100ft = kappa / ell * 30.48 * 180 / math.pi
        assert row["build_deg_per_100ft"] == pytest.approx(per100ft, rel=1e-8, abs=1e-12)
        assert row["build_deg_per_30m"] == pytest.approx(per100ft * 30 / 30.48, rel=1e-8, abs=1e-12)
        assert row["walk_deg_per_100ft"] == pytest.approx(0.0, abs=1e-12)
        # the bit's side force: ηΠψ (the bit law) in kN; the ideal stabilizer's: the beam's reaction there
        assert row["side_force_bit_kN"] == pytest.approx(abs(float(setup.params.eta_pi) * psi) * Fs / 1e3, rel=1e-8)
        assert row["side_force_stabilizer_3_kN"] == pytest.approx(float(np.hypot(*ideal)) * Fs / 1e3, rel=1e-8)
    # more RSS force builds more; without it gravity drops the hole, less so at a higher WOB
    b = df["build_deg_per_100ft"].to_numpy()
    assert b[3] > b[2] and b[4] > b[3] and b[1] < 0 and b[0] < b[1]


def test_tendency_command_prints_and_plots(tmp_path, capsys):
    from bpm_jax.__main__ import main

    path = tmp_path / "bha.toml"
    path.write_text(ONE_STAB.replace("weight_on_bit = [40.0, 80.0]", ""))
    assert main(["tendency", str(path), "--out", str(tmp_path / "out"), "--units", "si"]) == 0
    text = capsys.readouterr().out
    assert "build_deg_per_100ft" in text and "tendency.png" in text
    csv = (tmp_path / "out" / "tendency.csv").read_text().splitlines()
    assert csv[0].startswith("# bpm_jax tendency") and len(csv) == 2 + 3
    assert (tmp_path / "out" / "tendency.png").stat().st_size > 1000
    cols = _tendency.tendency_columns(_deck.parse_deck(ONE_STAB), units="si")
    header = csv[1].split(",")
    j = header.index("build_deg_per_30m")
    np.testing.assert_allclose([float(r.split(",")[j]) for r in csv[2:]], cols["build_deg_per_30m"][2:], rtol=1e-5)
    # a gauge sweep of a deck whose only stabilizer is the ideal one would change nothing
    with pytest.raises(_deck.DeckError, match="gauge sweep needs a non-ideal"):
        _tendency.tendency_columns(_deck.parse_deck(ONE_STAB), gauge=[0.2159, 0.21], units="si")
    bad = tmp_path / "bad.toml"
    bad.write_text(ONE_STAB.replace('type = "rss"', 'type = "RSS"'))
    assert main(["tendency", str(bad)]) == 2
    assert "component 2" in capsys.readouterr().err


# -- scenario files: unit strings, deck references, output units -------------------------
US_SCENARIO = """
[physical]
stabilizer_positions = ["12 ft", "24 ft"]
rss_pad_distance = "2 ft"
flexural_stiffness = "2.9e9 lbf·in²"
distributed_weight = "80 lbf/ft"
weight_on_bit = "25 klbf"
clearance = "0.0625 in"
eta = 30.0
epsilon = 0.1
rss_limit_kn = "3.6 klbf"
[rss]
force_kn = ["3 klbf", "0 kN"]
step_at_m = "30 ft"
[run]
length_m = "240 ft"
steps_per_unit = 20
[stability]
walk_deg = {start = "-0.5 rad", stop = "30 deg", num = 3}
"""
SI_SCENARIO = f"""
[physical]
stabilizer_positions = [{12 * 0.3048!r}, {24 * 0.3048!r}]
rss_pad_distance = {2 * 0.3048!r}
flexural_stiffness = {2.9e9 * LBF * 0.0254**2!r}
distributed_weight = {80 * LBF / 0.3048!r}
weight_on_bit = {25e3 * LBF!r}
clearance = {0.0625 * 0.0254!r}
eta = 30.0
epsilon = 0.1
rss_limit_kn = {3.6 * LBF!r}
[rss]
force_kn = [{3 * LBF!r}, 0.0]
step_at_m = {30 * 0.3048!r}
[run]
length_m = {240 * 0.3048!r}
steps_per_unit = 20
[stability]
walk_deg = {{start = {-0.5 * 180 / math.pi!r}, stop = 30.0, num = 3}}
"""


def test_scenario_values_with_units_are_the_si_numbers(tmp_path):
    from bpm_jax._scenario import load_scenario

    (tmp_path / "us.toml").write_text(US_SCENARIO)
    (tmp_path / "si.toml").write_text(SI_SCENARIO)
    us, si = load_scenario(tmp_path / "us.toml"), load_scenario(tmp_path / "si.toml")
    for name in ("rss_position", "eta_pi", "weight", "clearance"):
        np.testing.assert_allclose(np.asarray(getattr(us.params, name)), np.asarray(getattr(si.params, name)),
                                   rtol=1e-14)
    assert us.params.segments == si.params.segments and us.length == pytest.approx(si.length, rel=1e-14)
    assert us.length == pytest.approx(20.0, rel=1e-14)  # 240 ft / 12 ft
    np.testing.assert_allclose(np.asarray(us.rss.forces), np.asarray(si.rss.forces), rtol=1e-14)
    assert float(us.rss_limit) == pytest.approx(float(si.rss_limit), rel=1e-14)
    assert float(us.scales.length) == pytest.approx(12 * 0.3048, rel=1e-15)
    np.testing.assert_allclose(us.stability["curves"]["walk"], [-0.5, (math.pi / 6 - 0.5) / 2, math.pi / 6],
                               rtol=1e-14)
    np.testing.assert_allclose(us.stability["curves"]["walk"], si.stability["curves"]["walk"], rtol=1e-14)
    # a scaled scenario has no physical outputs to put in units
    from bpm_jax.__main__ import main

    scaled = Path(bpm.__file__).parent / "scenarios" / "benchmark_step.toml"
    with pytest.raises(SystemExit, match="--units needs a \\[physical\\] scenario"):
        main(["run", str(scaled), "--units", "us", "--out", str(tmp_path / "o")])


def test_scenario_references_a_deck_relative_to_itself(tmp_path):
    from bpm_jax._scenario import ScenarioError, load_scenario

    (tmp_path / "decks").mkdir()
    (tmp_path / "decks" / "bha.toml").write_text(DECK.read_text())
    text = """
[physical]
deck = "decks/bha.toml"
hole_diameter = "8.75 in"
weight_on_bit = "20 klbf"
[rss]
force_kn = ["2 klbf", "0 N"]
[run]
length_m = 100.0
steps_per_unit = 20
snap = true
[output]
units = "us"
"""
    (tmp_path / "s.toml").write_text(text)
    sc = load_scenario(tmp_path / "s.toml")
    inch, ft = 0.0254, 0.3048
    ell = 16.5 * ft  # bit 1 ft + RSS 13 ft + half the 5-ft near-bit stabilizer
    assert float(sc.scales.length) == pytest.approx(ell, rel=1e-14)
    # the scenario's hole: (8.75 − 8.375)/2 in of clearance at the near-bit stabilizer
    assert float(np.asarray(sc.params.clearance)[0]) == pytest.approx(0.1875 * inch / ell, rel=1e-12)
    assert float(sc.params.rss_position) == pytest.approx(3.0 / 16.5, rel=1e-12)
    # η = 30 from the deck's [drilling], the WOB from the scenario: ηΠ = η W ℓ1² / (3 EI)
    ei = _deck.reduce_deck(_deck.load_deck(DECK)).flexural_stiffness
    assert float(sc.params.eta_pi) == pytest.approx(30.0 * 20e3 * LBF * ell**2 / (3 * ei), rel=1e-12)
    assert float(sc.rss_limit) * float(sc.scales.force) == pytest.approx(3.6e3 * LBF, rel=1e-12)  # deck's limit
    assert sc.output_units == "us"
    for old, new, match in [
        ('weight_on_bit = "20 klbf"', 'weight_on_bit = "20 ft"', r"\[physical\] weight_on_bit: '20 ft' is a length, "
                                                                 "expected a force"),
        ('weight_on_bit = "20 klbf"', 'weight_on_bit = "20 kilolbf"', r"weight_on_bit: unknown unit 'kilolbf'"),
        ('deck = "decks/bha.toml"', 'deck = "bha.toml"', r"\[physical\] deck: .*bha.toml: no such deck file"),
        ('hole_diameter = "8.75 in"', 'clearance = 0.01', r"\[physical\] clearance: the deck gives"),
        ('hole_diameter = "8.75 in"', 'hole_diameter = "8.3 in"', r"hole_diameter: .* smaller than the bit"),
        ('length_m = 100.0', 'length = "100 m"', r"\[run\] length: '100 m' has a unit, but length is scaled; "
                                                 "give length_m"),
        ('units = "us"', 'units = "imperial"', r"\[output\] units: expected one of si, us"),
    ]:
        (tmp_path / "bad.toml").write_text(text.replace(old, new))
        with pytest.raises(ScenarioError, match=match):
            load_scenario(tmp_path / "bad.toml")


def test_run_in_us_and_si_units_convert_exactly(tmp_path, monkeypatch):
    from bpm_jax import plot
    from bpm_jax.__main__ import main

    src = (Path(bpm.__file__).parent / "scenarios" / "table31_physical.toml").read_text()
    p = tmp_path / "s.toml"
    p.write_text(src.replace("length_m = 300.0", "length_m = 60.0").replace('dir = "bpm_run_physical"',
                                                                            'dir = "x"\nunits = "us"'))
    seen = {}
    orig = plot.well_path

    def spy(path, **kw):  # the well path figure's data and axis unit
        seen[kw["units"]] = np.asarray(path.tvd)
        return orig(path, **kw)

    monkeypatch.setattr(plot, "well_path", spy)
    assert main(["run", str(p), "--out", str(tmp_path / "us")]) == 0  # [output] units = "us"
    assert main(["run", str(p), "--out", str(tmp_path / "si"), "--units", "si"]) == 0  # the flag wins

    def table(d):
        lines = (tmp_path / d / "trajectory.csv").read_text().splitlines()[1:]
        head = lines[0].split(",")
        vals = np.array([[float(x) for x in r.split(",")] for r in lines[1:]])
        return {h: vals[:, j] for j, h in enumerate(head)}

    us, si = table("us"), table("si")
    assert "md_m" not in us and "md_ft" not in si
    for a, b, factor in [("md_ft", "md_m", 0.3048), ("tvd_ft", "tvd_m", 0.3048), ("north_ft", "north_m", 0.3048),
                         ("east_ft", "east_m", 0.3048), ("dls_deg_per_100ft", "dls_deg_per_30m", 30 / 30.48),
                         ("rss_force_2_klbf", "rss_force_2_kn", LBF), ("contact_force_1_klbf", "contact_force_1_kn", LBF),
                         ("inclination_deg", "inclination_deg", 1.0), ("xi", "xi", 1.0)]:
        np.testing.assert_allclose(us[a] * factor, si[b], rtol=1e-10, atol=1e-300, err_msg=a)
    assert np.max(si["dls_deg_per_30m"]) > 1.0 and np.max(si["contact_force_1_kn"]) > 0.0
    np.testing.assert_allclose(seen["ft"] * 0.3048, seen["m"], rtol=1e-13)
    # the survey in each run's units, the same stations read back (SI) from either
    heads = [(tmp_path / d / "survey.csv").read_text().splitlines()[0] for d in ("us", "si")]
    assert heads == ["MD_ft,INC_deg,AZI_deg,TVD_ft,N_ft,E_ft,DLS_deg_per_100ft",
                     "MD_m,INC_deg,AZI_deg,TVD_m,N_m,E_m,DLS_deg_per_30m"]
    s_us, s_si = (bpm.read_survey_csv(tmp_path / d / "survey.csv") for d in ("us", "si"))
    # (12 significant digits in ft and in m; the DLS, recomputed over each interval, is the
    # most sensitive: measured 6e-9 relative)
    for name in s_si._fields:
        np.testing.assert_allclose(getattr(s_us, name), getattr(s_si, name), rtol=1e-8, atol=1e-9, err_msg=name)


THREE_STAB = ONE_STAB.split("[[component]]\ntype = \"stabilizer\"")[0] + """[[component]]
type = "stabilizer"
name = "near-bit"
length = 1.0
od = 0.1714
id = 0.0572
blade_od = 0.2127
youngs_modulus = 2.0e11
density = 7800.0
[[component]]
type = "collar"
length = 4.0
od = 0.1714
id = 0.0572
youngs_modulus = 2.0e11
density = 7800.0
[[component]]
type = "stabilizer"
name = "string"
length = 1.0
od = 0.1714
id = 0.0572
blade_od = 0.2100
youngs_modulus = 2.0e11
density = 7800.0
[[component]]
type = "collar"
length = 4.0
od = 0.1714
id = 0.0572
youngs_modulus = 2.0e11
density = 7800.0
[[component]]
type = "stabilizer"
name = "top"
length = 1.0
od = 0.1714
id = 0.0572
blade_od = 0.2159
youngs_modulus = 2.0e11
density = 7800.0
[drilling]
weight_on_bit = 60.0
rss_force = 5.0
inclination_deg = 40.0
eta = 30.0
epsilon = 0.1
"""


def test_gauge_sweep_varies_each_stabilizer(tmp_path):
    deck = _deck.parse_deck(THREE_STAB)
    red = _deck.reduce_deck(deck)
    assert red.stabilizer_positions == pytest.approx((4.0, 9.0, 14.0), rel=1e-14)  # by hand from the lengths
    g = [0.214, 0.211]
    cols = _tendency.tendency_columns(deck, gauge=g, units="si")  # every non-ideal stabilizer in turn
    assert cols["sweep"].tolist() == ["gauge"] * 4 and cols["stabilizer"].tolist() == ["near-bit"] * 2 + ["string"] * 2
    np.testing.assert_allclose(cols["gauge_od_nearbit_m"], [0.214, 0.211, 0.2127, 0.2127], rtol=1e-15)
    np.testing.assert_allclose(cols["gauge_od_string_m"], [0.2100, 0.2100, 0.214, 0.211], rtol=1e-15)
    hole, inc = 0.2159, math.radians(40.0)
    for j in range(4):
        # the independent check: steady_state of the deck's BHA with that stabilizer's clearance set by hand
        clear = np.array([hole - cols["gauge_od_nearbit_m"][j], hole - cols["gauge_od_string_m"][j]]) / 2
        setup = bpm.from_physical(**{**red.physical(), "clearance": clear}, weight_on_bit=60e3, eta=30.0, epsilon=0.1)
        ell, Fs = float(setup.scales.length), float(setup.scales.force)
        s = bpm.steady_state(setup.params, np.array([5e3 / Fs, 0.0]), inc)
        kappa = np.asarray(s.curvature)
        assert cols["build_deg_per_30m"][j] == pytest.approx(kappa[0] / ell * 30 * 180 / math.pi, rel=1e-10)
        assert cols["side_force_string_kN"][j] == pytest.approx(
            float(np.hypot(*np.asarray(s.contact_force)[1])) * Fs / 1e3, rel=1e-10, abs=1e-9)
    # the two stabilizers' gauges act differently, and each sweep moves the rates
    b = cols["build_deg_per_30m"]
    assert abs(b[0] - b[1]) > 1e-4 and abs(b[2] - b[3]) > 1e-4 and abs((b[0] - b[1]) - (b[2] - b[3])) > 1e-4
    one = _tendency.tendency_columns(deck, gauge=g, stabilizer="string", units="si")
    np.testing.assert_allclose(one["build_deg_per_30m"], b[2:], rtol=1e-12)
    assert _tendency.tendency_columns(deck, gauge=g, stabilizer=[2], units="si")["stabilizer"].tolist() == ["string"] * 2
    with pytest.raises(_deck.DeckError, match="'top': the last stabilizer is the model's ideal one"):
        _tendency.tendency_columns(deck, gauge=g, stabilizer=3, units="si")
    with pytest.raises(_deck.DeckError, match=r"stabilizer 'mid': no stabilizer of that name; .*1 'near-bit'"):
        _tendency.tendency_columns(deck, gauge=g, stabilizer="mid", units="si")
    fig = _tendency.plot_tendency(cols)
    assert [a.get_xlabel() for a in fig.axes[2:4]] == ["near-bit blade OD [m]", "string blade OD [m]"]
    # the command's --stabilizer
    from bpm_jax.__main__ import main

    (tmp_path / "bha.toml").write_text(THREE_STAB + "[tendency]\ngauge = [0.214, 0.211]\n")
    assert main(["tendency", str(tmp_path / "bha.toml"), "--units", "si", "--stabilizer", "2", "--out",
                 str(tmp_path / "o")]) == 0
    lines = (tmp_path / "o" / "tendency.csv").read_text().splitlines()[1:]
    k = lines[0].split(",").index("build_deg_per_30m")
    assert [r.split(",")[1] for r in lines[1:]] == ["string", "string"]
    np.testing.assert_allclose([float(r.split(",")[k]) for r in lines[1:]], b[2:], rtol=1e-5)
