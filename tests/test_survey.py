"""3D well path, minimum curvature and survey files (bpm_jax._survey)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bpm_jax as bpm
from bpm_jax._survey import (
    angles_to_tangent,
    direction_to_tangent,
    minimum_curvature,
    ratio_factor,
    read_survey_csv,
    survey,
    survey_from_stations,
    tangent_to_angles,
    well_path,
    write_survey_csv,
)
from bpm_jax._units import Scales

D = math.pi / 180


def make_traj(xi, th2, th3, rss=None):
    """A Trajectory holding a prescribed hole direction (other outputs zero)."""
    xi = jnp.asarray(xi, float)
    T = xi.shape[0]
    z2 = jnp.zeros((T, 2))
    th2 = jnp.broadcast_to(jnp.asarray(th2, float), (T,))
    th3 = jnp.broadcast_to(jnp.asarray(th3, float), (T,))
    return bpm.Trajectory(
        xi=xi, hole_inclination=th2, hole_azimuth_arc=th3, bit_inclination=th2,
        bit_azimuth_arc=th3, bit_tilt=z2, contact_force=jnp.zeros((T, 1, 2)),
        stabilizer_offset=jnp.zeros((T, 1, 2)), chord_inclination=jnp.zeros((T, 2, 2)),
        bit_force=z2, bit_moment=z2, ideal_force=z2,
        rss_force=z2 if rss is None else jnp.asarray(rss, float), ncp_residual=jnp.zeros((T,)),
    )


# -- direction mapping ------------------------------------------------------------------
def test_direction_mapping_vertical_and_first_order():
    np.testing.assert_allclose(direction_to_tangent(jnp.array([0.0, 0.0]), 0.7), [0, 0, 1], atol=1e-16)
    phi0 = 0.4
    for inc in (0.2, 1.0, 1.5):
        a = 1e-5  # azimuth change
        t = direction_to_tangent(jnp.array([inc, a * math.sin(inc)]), phi0)
        i, az = tangent_to_angles(t)
        assert abs(float(i) - inc) < 1e-9
        assert abs(float(az) - (phi0 + a)) < 1e-9
        # Θ3 = 0: exactly inclination Θ2 at azimuth φ0
        t0 = direction_to_tangent(jnp.array([inc, 0.0]), phi0)
        np.testing.assert_allclose(t0, angles_to_tangent(inc, phi0), atol=1e-15)
    # isotropic at vertical: a small Θ3 alone tilts the hole toward φ0 + 90°
    i, az = tangent_to_angles(direction_to_tangent(jnp.array([0.0, 1e-3]), phi0))
    assert abs(float(i) - 1e-3) < 1e-9 and abs(float(az) - (phi0 + math.pi / 2)) < 1e-12


def test_angles_finite_gradients_at_vertical():
    f = lambda d: sum(tangent_to_angles(direction_to_tangent(d, 0.3), 0.3))  # noqa: E731
    g = jax.jit(jax.grad(f))(jnp.zeros(2))
    assert np.all(np.isfinite(np.asarray(g)))
    i, az = tangent_to_angles(jnp.array([0.0, 0.0, 1.0]), 0.3)
    assert float(i) == 0.0 and abs(float(az) - 0.3) < 1e-15


# -- minimum curvature: hand-checked cases ----------------------------------------------
def test_straight_hole_lies_on_the_line():
    md = np.array([0.0, 12.0, 30.0, 95.5, 300.0])
    mc = minimum_curvature(md, np.full(5, 35.0), np.full(5, 120.0), start=(1.0, 2.0, 3.0))
    t = np.array([math.sin(35 * D) * math.cos(120 * D), math.sin(35 * D) * math.sin(120 * D), math.cos(35 * D)])
    pos = np.stack([mc.north, mc.east, mc.tvd], axis=1)
    np.testing.assert_allclose(pos, np.array([1.0, 2.0, 3.0]) + md[:, None] * t, atol=1e-12)
    # identical tangents: zero dogleg (up to rounding of the cross product)
    assert np.abs(np.asarray(mc.dogleg)).max() < 1e-13 and np.abs(np.asarray(mc.dls)).max() < 1e-13


def test_constant_build_arc_is_exact():
    # build 3°/30 m from 10° at azimuth 60°: radius R = 30/(3°)
    R = 30.0 / (3 * D)
    md = np.array([0.0, 7.0, 30.0, 31.0, 200.0, 600.0])
    inc0 = 10.0
    inc = inc0 + 3.0 * md / 30.0
    mc = minimum_curvature(md, inc, np.full_like(md, 60.0))
    i0, i = inc0 * D, inc * D
    horiz = R * (np.cos(i0) - np.cos(i))
    np.testing.assert_allclose(mc.north, horiz * math.cos(60 * D), atol=1e-10)
    np.testing.assert_allclose(mc.east, horiz * math.sin(60 * D), atol=1e-10)
    np.testing.assert_allclose(mc.tvd, R * (np.sin(i) - np.sin(i0)), atol=1e-10)
    np.testing.assert_allclose(mc.dls[1:], 3.0, rtol=1e-12)
    np.testing.assert_allclose(mc.dogleg[1:], np.diff(inc), rtol=1e-12)


def test_any_circular_arc_in_3d_is_exact():
    # a circle in a tilted plane: t(s) = cos(ks) a + sin(ks) b, r(s) = (sin(ks) a + (1 - cos(ks)) b)/k
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    a, b = q[:, 0], q[:, 1]
    if a[2] < 0:
        a = -a
    k = 0.02
    s = np.sort(rng.uniform(0, 60, size=9))
    s = np.concatenate([[0.0], s])
    t = np.cos(k * s)[:, None] * a + np.sin(k * s)[:, None] * b
    inc, azi = tangent_to_angles(jnp.asarray(t))
    mc = minimum_curvature(s, inc, azi, degrees=False)
    r = (np.sin(k * s)[:, None] * a + (1 - np.cos(k * s))[:, None] * b) / k
    np.testing.assert_allclose(np.stack([mc.north, mc.east, mc.tvd], 1), r, atol=1e-11)
    np.testing.assert_allclose(mc.dogleg[1:], k * np.diff(s), rtol=1e-10)


def test_helix_converges_at_second_order():
    inc, w, a0, L = 40 * D, 0.01, 0.3, 300.0  # constant inclination, azimuth rate 0.01 rad/m

    def err(n):
        md = np.linspace(0.0, L, n + 1)
        mc = minimum_curvature(md, np.full_like(md, 40.0), np.rad2deg(a0 + w * md))
        N = math.sin(inc) / w * (np.sin(a0 + w * md) - math.sin(a0))
        E = -math.sin(inc) / w * (np.cos(a0 + w * md) - math.cos(a0))
        V = md * math.cos(inc)
        return np.abs(np.stack([mc.north - N, mc.east - E, mc.tvd - V])).max()

    e = [err(n) for n in (10, 20, 40)]
    orders = np.log2(np.array(e[:-1]) / np.array(e[1:]))
    np.testing.assert_allclose(orders, 2.0, atol=0.05)
    assert e[-1] < 5e-2


def test_dls_of_a_turn_at_constant_inclination():
    # turning 4° of azimuth over 30 m at 90°: dogleg = 4° exactly; at 30° it is less
    mc = minimum_curvature([0.0, 30.0], [90.0, 90.0], [10.0, 14.0])
    assert abs(float(mc.dls[1]) - 4.0) < 1e-12
    mc = minimum_curvature([0.0, 30.0], [30.0, 30.0], [10.0, 14.0])
    # cos β = cos²I + sin²I cos ΔA
    beta = math.acos(math.cos(30 * D) ** 2 + math.sin(30 * D) ** 2 * math.cos(4 * D)) / D
    assert abs(float(mc.dogleg[1]) - beta) < 1e-9


# -- the ratio factor at zero dogleg ----------------------------------------------------
def test_ratio_factor_series_and_direct_agree():
    b = np.array([0.0, 1e-8, 0.0999, 0.1001, 0.5, 2.0])
    exact = np.where(b == 0, 1.0, np.tan(b / 2) / np.where(b == 0, 1, b / 2))
    np.testing.assert_allclose(ratio_factor(jnp.asarray(b)), exact, rtol=1e-15)
    g = jax.jit(jax.vmap(jax.grad(ratio_factor)))(jnp.asarray(b))
    x = b / 2
    xs = np.where(x < 1e-3, 1.0, x)
    dexact = np.where(x < 1e-3, 0.5 * (2 * x / 3 + 8 * x**3 / 15),
                      0.5 * (xs / np.cos(xs) ** 2 - np.tan(xs)) / xs**2)
    np.testing.assert_allclose(g, dexact, rtol=1e-7, atol=1e-12)
    assert float(g[0]) == 0.0


@pytest.mark.parametrize("inc0", [0.0, 25.0])
def test_gradient_at_zero_dogleg_is_finite_and_matches_fd(inc0):
    md = jnp.array([0.0, 30.0, 60.0, 90.0])
    azi = jnp.full(4, 70.0)

    def end(inc, azi):
        mc = minimum_curvature(md, inc, azi)
        return mc.north[-1] + 2 * mc.east[-1] + 3 * mc.tvd[-1] + mc.dls[-1] ** 2

    inc = jnp.full(4, inc0)
    gi, ga = jax.jit(jax.grad(end, argnums=(0, 1)))(inc, azi)
    end = jax.jit(end)
    assert np.all(np.isfinite(np.asarray(gi))) and np.all(np.isfinite(np.asarray(ga)))
    eps = 1e-5
    for k in range(4):
        e = jnp.zeros(4).at[k].set(eps)
        lo = inc - e if inc0 > 0 else inc  # inclination cannot go below 0: one-sided at vertical
        fd = (end(inc + e, azi) - end(lo, azi)) / (eps if inc0 == 0 else 2 * eps)
        assert abs(float(gi[k]) - float(fd)) < 1e-5 * (1 + abs(float(fd)))
        if inc0 > 0:
            fda = (end(inc, azi + e) - end(inc, azi - e)) / (2 * eps)
            assert abs(float(ga[k]) - float(fda)) < 1e-5 * (1 + abs(float(fda)))


def test_minimum_curvature_rejects_bad_stations():
    with pytest.raises(ValueError, match="increase strictly: station 2"):
        minimum_curvature([0.0, 30.0, 30.0], [0, 1, 2], [0, 0, 0])
    with pytest.raises(ValueError, match="inclination"):
        minimum_curvature([0.0, 30.0], [0, 190.0], [0, 0])


# -- the simulated path ------------------------------------------------------------------
def test_well_path_of_a_prescribed_arc_and_a_kink():
    # constant curvature in plane 2: Θ2 = 0.3 + κξ, Θ3 = 0, azimuth0 = 30°
    h, k = 0.01, 0.05
    xi = np.arange(0, 2001) * h
    tr = make_traj(xi, 0.3 + k * xi, 0.0)
    sc = Scales.from_stiffness(2.0, 1e6)
    wp = well_path(tr, sc, azimuth0_deg=30.0)
    R = 2.0 / k
    i = 0.3 + k * xi
    horiz = R * (math.cos(0.3) - np.cos(i))
    np.testing.assert_allclose(wp.north, horiz * math.cos(30 * D), atol=5e-6)
    np.testing.assert_allclose(wp.east, horiz * math.sin(30 * D), atol=5e-6)
    np.testing.assert_allclose(wp.tvd, R * (np.sin(i) - math.sin(0.3)), atol=5e-6)
    np.testing.assert_allclose(wp.md, 2.0 * xi)
    # a kink (Θ0 jumps with the RSS force at ξ = 1): piecewise straight, integrated exactly
    xi = np.arange(0, 301) * h
    f = np.where(xi[:, None] >= 1.0, [[1e-2, 0.0]], [[0.0, 0.0]])
    tr = make_traj(xi, np.where(xi >= 1.0, 0.2, 0.0), 0.0, rss=f)
    wp = well_path(tr)
    seg = np.clip(xi - 1.0, 0, None)
    np.testing.assert_allclose(wp.north, seg * math.sin(0.2), atol=1e-13)
    np.testing.assert_allclose(wp.tvd, np.minimum(xi, 1.0) + seg * math.cos(0.2), atol=1e-13)


@pytest.fixture(scope="module")
def simulated():
    # a 3D hole at 29° start inclination, 150 m long with ℓ1 = 3 m (stations on grid points)
    p = bpm.Params(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.37, epsilon=0.1,
                   weight=2.45e-3, clearance=1e-3, walk=0.1)
    tr = bpm.simulate(p, bpm.rss_constant((1e-2, 1e-2)), 50.0, 10, initial_inclination=0.5)
    return tr, Scales.from_stiffness(3.0, 7.2e6)


def test_survey_of_simulation_matches_its_well_path(simulated):
    tr, sc = simulated
    wp = jax.tree_util.tree_map(np.asarray, well_path(tr, sc, azimuth0_deg=45.0))
    errs = []
    for iv in (3.0, 7.5, 60.0):
        s = survey(tr, sc, iv, azimuth0_deg=45.0)
        np.testing.assert_allclose(s.md[-1], 150.0, rtol=1e-12)
        idx = np.round(np.asarray(s.md) / 0.3).astype(int)  # stations fall on grid points
        np.testing.assert_allclose(s.md, wp.md[idx], atol=1e-9)
        errs.append(np.abs(np.stack([s.north - wp.north[idx], s.east - wp.east[idx],
                                     s.tvd - wp.tvd[idx]])).max())
    # the hole's direction has kinks (the start, stabilizers passing them): about first
    # order (measured 0.015, 0.066 m and, at 60 m, ~1 m over 150 m)
    assert errs[0] < errs[1] < errs[2], errs
    assert errs[0] < 0.03 and errs[0] < errs[2] / 10, errs
    # the last (partial) station is kept; survey angles at stations are the simulated
    # direction
    np.testing.assert_allclose(s.md, [0, 60, 120, 150], atol=1e-9)
    inc, azi = tangent_to_angles(direction_to_tangent(tr.hole_direction[idx], 45 * D), 45 * D)
    np.testing.assert_allclose(s.inclination, np.rad2deg(inc), atol=1e-10)
    np.testing.assert_allclose(s.azimuth, np.rad2deg(azi), atol=1e-10)


def test_survey_jits_with_explicit_stations(simulated):
    tr, sc = simulated
    st = jnp.array([0.0, 60.0, 120.0, 150.0])
    a = jax.jit(lambda t: survey(t, sc, stations=st))(tr)
    b = survey(tr, sc, 60.0)
    np.testing.assert_allclose(a.tvd, b.tvd, atol=1e-12)
    with pytest.raises(ValueError, match="stations"):
        jax.jit(lambda t: survey(t, sc, 30.0))(tr)


# -- survey files ------------------------------------------------------------------------
def test_csv_round_trip(tmp_path):
    s = survey_from_stations([0.0, 30.0, 60.0, 95.0, 140.0], [0.0, 2.0, 5.5, 9.0, 9.0],
                             [0.0, 30.0, 33.0, 40.0, 355.0], start=(5.0, -3.0, 1000.0))
    p = write_survey_csv(tmp_path / "s.csv", s)
    text = open(p).read().splitlines()
    assert text[0] == "MD_m,INC_deg,AZI_deg,TVD_m,N_m,E_m,DLS_deg_per_30m"
    r = read_survey_csv(p)
    for name in s._fields:
        np.testing.assert_allclose(getattr(r, name), getattr(s, name), rtol=1e-11, atol=1e-9, err_msg=name)
    assert float(r.tvd[0]) == 1000.0  # tie-in from the file's first row


def test_csv_in_us_units(tmp_path):
    # the same survey in ft (1 ft = 0.3048 m exactly) and °/100 ft: the numbers by hand
    s = survey_from_stations([0.0, 30.0, 60.0, 95.0, 140.0], [0.0, 2.0, 5.5, 9.0, 9.0],
                             [0.0, 30.0, 33.0, 40.0, 355.0], start=(5.0, -3.0, 1000.0))
    p = write_survey_csv(tmp_path / "us.csv", s, units="us")
    lines = open(p).read().splitlines()
    assert lines[0] == "MD_ft,INC_deg,AZI_deg,TVD_ft,N_ft,E_ft,DLS_deg_per_100ft"
    row = np.array([float(v) for v in lines[2].split(",")])
    np.testing.assert_allclose(row[[0, 3, 4, 5]], np.array([s.md[1], s.tvd[1], s.north[1], s.east[1]]) / 0.3048,
                               rtol=1e-11)
    np.testing.assert_allclose(row[1:3], [2.0, 30.0], rtol=1e-12)
    # a dogleg of D per 30 m is D · 30.48 / 30 per 100 ft
    np.testing.assert_allclose(row[6], float(s.dls[1]) * 30.48 / 30.0, rtol=1e-11)
    r = read_survey_csv(p)  # back in SI, by the header's units
    for name in s._fields:
        np.testing.assert_allclose(getattr(r, name), getattr(s, name), rtol=1e-11, atol=1e-9, err_msg=name)
    # headers that name feet in other spellings are read as feet too; metres stay metres
    q = tmp_path / "ft.txt"
    q.write_text("MD (ft), Incl, Azim\n0, 0, 0\n100, 3, 45\n")
    np.testing.assert_allclose(read_survey_csv(q).md, [0.0, 30.48], rtol=1e-14)
    q.write_text("MD[m] INC AZI\n0 0 0\n100 3 45\n")
    np.testing.assert_allclose(read_survey_csv(q).md, [0.0, 100.0], rtol=1e-14)
    q.write_text("MD (km), INC, AZI\n0, 0, 0\n1, 3, 45\n")
    with pytest.raises(ValueError, match="line 1: column 'MD \\(km\\)': depths in m or ft only"):
        read_survey_csv(q)
    with pytest.raises(ValueError, match="units"):
        write_survey_csv(tmp_path / "x.csv", s, units="imperial")


def test_read_plain_three_column_files(tmp_path):
    ref = survey_from_stations([100.0, 130.0, 160.0], [1.0, 4.0, 8.0], [200.0, 210.0, 215.0])
    p = tmp_path / "a.txt"
    p.write_text("# exported from the rig\nMD  INC  AZI\n\n100 1 200\n130\t4  210\n160 8 215\n")
    r = read_survey_csv(p)
    np.testing.assert_allclose(r.tvd, ref.tvd, atol=1e-12)
    np.testing.assert_allclose(r.dls, ref.dls, atol=1e-12)
    p = tmp_path / "b.csv"
    p.write_text("100,1,200\n130,4,210\n160,8,215\n")
    np.testing.assert_allclose(read_survey_csv(p).north, ref.north, atol=1e-12)
    p = tmp_path / "c.csv"
    p.write_text("Azimuth (deg);Measured Depth;Incl\n200;100;1\n210;130;4\n215;160;8\n")
    np.testing.assert_allclose(read_survey_csv(p).east, ref.east, atol=1e-12)


@pytest.mark.parametrize(
    "text, match",
    [
        ("MD,INC,AZI\n0,0,0\n30,1\n", "line 3: expected 3 values, found 2"),
        ("MD,INC,AZI\n0,0,0\n30,x,5\n", "line 3: column 2 value 'x' is not a number"),
        ("0 0 0\n30 1 5\n30 2 5\n", "line 3: measured depth 30.0 does not increase"),
        ("0 0 0\n30 1 5\n20 2 5\n", "line 3: measured depth 20.0"),
        ("0 0 0 0\n", "line 1: 4 columns without a header"),
        ("DEPTHX,INC,AZI\n0,0,0\n", "lacks column\\(s\\) MD"),
        ("# nothing\n\n", "no survey stations"),
        ("0 0 0\n30 200 5\n", "line 2: inclination 200.0"),
        ("0 0 0\n30 nan 5\n", "line 2: column 2 value 'nan' is not finite"),
    ],
)
def test_malformed_files_name_the_line(tmp_path, text, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ValueError, match=match):
        read_survey_csv(p)


def test_direction_record_from_a_field_survey_inverts_the_tangent_mapping(tmp_path):
    import bpm_jax as bpm

    rng = np.random.default_rng(3)
    d = np.stack([rng.uniform(0.0, 1.4, 20), rng.uniform(-0.3, 0.3, 20)], axis=-1)
    back = np.asarray(bpm.tangent_to_direction(bpm.direction_to_tangent(d, 0.7), 0.7))
    np.testing.assert_allclose(back, d, atol=1e-12)
    # a simulated hole → survey CSV → model-unit record recovers the simulated directions
    p = bpm.Params(segments=(1.0, 1.0), eta_pi=0.4, weight=2.45e-3, clearance=1e-3)
    tr = bpm.simulate(p, bpm.rss_step(1.0, (5e-3, 3e-3)), 40.0, 10, initial_inclination=0.3)
    sc = bpm.Scales(3.66, 1.61e6)
    path = tmp_path / "s.csv"
    bpm.write_survey_csv(path, bpm.survey(tr, sc, interval=14.64, azimuth0_deg=30.0))
    rec = bpm.DirectionRecord.from_survey(bpm.read_survey_csv(path), sc, azimuth0_deg=30.0)
    k = np.round(np.asarray(rec.xi) * 10).astype(int)
    np.testing.assert_allclose(np.asarray(rec.xi), k / 10, atol=1e-9)
    np.testing.assert_allclose(np.asarray(rec.inclination)[1:], np.asarray(tr.hole_inclination)[k][1:], atol=1e-8)
    np.testing.assert_allclose(np.asarray(rec.azimuth_arc)[1:], np.asarray(tr.hole_azimuth_arc)[k][1:], atol=1e-8)
