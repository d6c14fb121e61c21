"""The CLI's ``[controller]`` table: run and sweep close the loop through the scenario's
options, the unit conversions, and the errors naming their key. Short runs only."""

import csv
import math

import jax
import numpy as np
import pytest

import bpm_jax as bpm
from bpm_jax.__main__ import main
from bpm_jax._scenario import ScenarioError, load_scenario

SCALED = """title = "hold"
[params]
segments = [1.0, 1.0]
rss_position = 0.1667
eta_pi = 0.5
epsilon = 0.1
walk = 0.1
weight = 2.45e-3
clearance = 0.0
[rss]
force = [0.0, 0.0]
[run]
length = 5.0
steps_per_unit = 20
initial_inclination_deg = 20.0
"""
CONTROLLER = """[controller]
kind = "pid_hold"
target_inclination_deg = 22.0
kp = 0.2
ki = 0.05
sensor_offset = 0.5
survey_interval = 0.25
noise_deg = 0.01
seed = 3
max_force = 0.05
max_rate = 0.5
"""
PHYSICAL = """title = "physical hold"
[physical]
segment_lengths = [3.66, 3.66]
rss_pad_distance = 0.6
flexural_stiffness = 7.2e6
distributed_weight = 1.08e3
weight_on_bit = 20e3
eta = 30.0
epsilon = 0.1
clearance = 0.0
rss_limit_kn = 16.0
[rss]
force_kn = [0.0, 0.0]
[run]
length_m = 36.6
steps_per_unit = 20
snap = true
initial_inclination_deg = 30.0
azimuth_deg = 45.0
kinematics = "exact"
rss_frame = "high_side"
[controller]
kind = "pid_hold"
target_inclination_deg = 32.0
target_azimuth_deg = 50.0
kp_kn_per_deg = 5.0
ki_kn_per_deg_m = 0.2
kd_kn_m_per_deg = 0.1
sensor_offset_m = "6 ft"
survey_interval_m = 3.66
noise_deg = "0.001 rad"
seed = 7
max_force_kn = "2.5 klbf"
max_rate_kn_per_m = 4.0
"""


def _rows(path):
    with open(path) as fh:
        next(fh)
        return list(csv.DictReader(fh))


def _column(rows, name):
    return np.array([float(r[name]) for r in rows])


def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _hand_hold():
    """The scaled scenario's controller, built from its numbers by hand."""
    return bpm.PIDHold(target=(math.radians(22.0), 0.0), kp=0.2, ki=0.05,
                       sensor=bpm.Sensor(offset=0.5, survey_interval=0.25, noise=math.radians(0.01),
                                         key=jax.random.key(3)),
                       actuator=bpm.Actuator(max_force=0.05, max_rate=0.5))


def _hand_params(eta_pi=0.5):
    return bpm.Params(segments=(1.0, 1.0), rss_position=0.1667, eta_pi=eta_pi, epsilon=0.1, walk=0.1,
                      weight=2.45e-3, clearance=0.0)


def test_run_closes_the_loop_as_a_direct_simulate(tmp_path, capsys):
    p = _write(tmp_path, SCALED + CONTROLLER)
    assert main(["run", str(p), "--out", str(tmp_path / "o")]) == 0
    rows = _rows(tmp_path / "o" / "trajectory.csv")
    tr = bpm.simulate(_hand_params(), bpm.rss_constant((0.0, 0.0)), 5.0, 20, controller=_hand_hold(),
                      initial_inclination=math.radians(20.0))
    hole, force = np.asarray(tr.hole_direction), np.asarray(tr.rss_force)
    assert len(rows) == 101
    # the CSV holds 11 significant digits
    for name, ref in (("hole_inclination", hole[:, 0]), ("hole_azimuth_arc", hole[:, 1]),
                      ("rss_force_2", force[:, 0]), ("rss_force_3", force[:, 1])):
        np.testing.assert_allclose(_column(rows, name), ref, rtol=1e-9, atol=1e-14, err_msg=name)
    # the loop acted: the open-loop force is zero, the applied one is not, within the limit
    assert np.max(np.abs(force)) > 5e-3 and np.max(np.linalg.norm(force, axis=1)) <= 0.05 * (1 + 1e-12)
    # in-process, the scenario's options give the same rollout to round-off
    sc = load_scenario(p)
    tr2 = bpm.simulate(sc.params, sc.rss, sc.length, sc.steps_per_unit, initial_inclination=sc.initial_inclination,
                       **sc.options)
    np.testing.assert_allclose(np.asarray(tr2.hole_direction), hole, rtol=0, atol=1e-12)
    # and it differs from the open loop (the controller really is passed on)
    open_loop = bpm.simulate(_hand_params(), bpm.rss_constant((0.0, 0.0)), 5.0, 20,
                             initial_inclination=math.radians(20.0))
    assert np.max(np.abs(np.asarray(open_loop.hole_direction) - hole)) > 1e-3


def test_physical_controller_units_against_hand_values(tmp_path, capsys):
    p = _write(tmp_path, PHYSICAL)
    sc = load_scenario(p)
    c = sc.options["controller"]
    ell, f_star = 3.66, 3 * 7.2e6 / 3.66**2  # ℓ1 [m], F* = 3EI/ℓ1² [N]
    per_rad = 180.0 / math.pi  # kN/° → kN/rad
    assert float(c.kp) == pytest.approx(5.0e3 * per_rad / f_star, rel=1e-12)
    assert float(c.ki) == pytest.approx(0.2e3 * per_rad * ell / f_star, rel=1e-12)
    assert float(c.kd) == pytest.approx(0.1e3 * per_rad / ell / f_star, rel=1e-12)
    assert float(c.actuator.max_force) == pytest.approx(2.5e3 * 0.45359237 * 9.80665 / f_star, rel=1e-12)
    assert float(c.actuator.max_rate) == pytest.approx(4.0e3 * ell / f_star, rel=1e-12)
    assert float(c.sensor.noise) == pytest.approx(1e-3, rel=1e-12)
    # 6 ft = 1.8288 m is 9.993 steps of 0.183 m: snapped to 10 steps, with a note
    assert c.sensor.offset == pytest.approx(0.5, rel=1e-12) and 6 * 0.3048 / ell * 20 != pytest.approx(10.0)
    assert any("sensor_offset_m" in n and "10 steps" in n for n in sc.notes)
    assert c.sensor.survey_interval == pytest.approx(1.0, rel=1e-12)
    assert np.array_equal(jax.random.key_data(c.sensor.key), jax.random.key_data(jax.random.key(7)))
    # the target is the direction whose true inclination and azimuth are (32°, 50°)
    t = bpm.direction_to_tangent(np.asarray(c.target), math.radians(45.0))
    inc, azi = bpm.tangent_to_angles(t)
    assert math.degrees(float(inc)) == pytest.approx(32.0, abs=1e-10)
    assert math.degrees(float(azi)) == pytest.approx(50.0, abs=1e-10)
    # small-arc picture: Θ3 ≈ δ sin I (not δ)
    assert float(c.target[1]) == pytest.approx(math.radians(5.0) * math.sin(math.radians(32.0)), rel=1e-2)

    assert main(["run", str(p), "--out", str(tmp_path / "o")]) == 0
    rows = _rows(tmp_path / "o" / "trajectory.csv")
    hand = bpm.PIDHold(target=tuple(np.asarray(c.target)), kp=5.0e3 * per_rad / f_star,
                       ki=0.2e3 * per_rad * ell / f_star, kd=0.1e3 * per_rad / ell / f_star,
                       sensor=bpm.Sensor(offset=0.5, survey_interval=1.0, noise=1e-3, key=jax.random.key(7)),
                       actuator=bpm.Actuator(max_force=2.5e3 * 0.45359237 * 9.80665 / f_star,
                                             max_rate=4.0e3 * ell / f_star))
    tr = bpm.simulate(sc.params, sc.rss, 10.0, 20, controller=hand, initial_inclination=math.radians(30.0),
                      kinematics="exact", rss_frame="high_side", initial_azimuth=math.radians(45.0))
    hole = np.asarray(tr.hole_direction)
    np.testing.assert_allclose(_column(rows, "hole_inclination"), hole[:, 0], rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(_column(rows, "hole_azimuth_arc"), hole[:, 1], rtol=1e-9, atol=1e-14)
    # the held hole surveys near (32°, 50°), 5° of azimuth from where it started
    assert float(rows[-1]["inclination_deg"]) == pytest.approx(32.0, abs=0.5)
    assert float(rows[-1]["azimuth_deg"]) == pytest.approx(50.0, abs=0.5)


def test_sweep_closes_every_case_loop(tmp_path, capsys):
    text = SCALED + CONTROLLER + "[sweep]\neta_pi = [0.3, 0.6]\nwindow = 2.0\n"
    p = _write(tmp_path, text)
    assert main(["sweep", str(p), "--out", str(tmp_path / "o"), "--quiet", "--no-store"]) == 0
    rows = _rows(tmp_path / "o" / "sweep.csv")
    assert [float(r["eta_pi"]) for r in rows] == [0.3, 0.6]
    kw = dict(grid={"eta_pi": np.array([0.3, 0.6])}, window=2.0, initial_inclination=math.radians(20.0))
    closed = bpm.sweep(_hand_params(), bpm.rss_constant((0.0, 0.0)), 5.0, 20, controller=_hand_hold(), **kw)
    opened = bpm.sweep(_hand_params(), bpm.rss_constant((0.0, 0.0)), 5.0, 20, **kw)
    for k in range(2):
        for col, ref in (("curvature_2", closed.curvature[k][0]), ("curvature_3", closed.curvature[k][1]),
                         ("growth_rate", closed.growth_rate[k])):
            assert float(rows[k][col]) == pytest.approx(float(ref), rel=1e-5, abs=1e-12), (k, col)
        assert np.max(np.abs(np.asarray(closed.final_direction[k]) - np.asarray(opened.final_direction[k]))) > 1e-3
    # and that sweep's case is the closed-loop simulate of its Params: the final direction
    tr = bpm.simulate(_hand_params(0.6), bpm.rss_constant((0.0, 0.0)), 5.0, 20, controller=_hand_hold(),
                      initial_inclination=math.radians(20.0))
    np.testing.assert_allclose(np.asarray(closed.final_direction[1]), np.asarray(tr.hole_direction[-1]),
                               rtol=0, atol=1e-12)


def test_stability_refuses_a_controller(tmp_path):
    p = _write(tmp_path, SCALED + CONTROLLER)
    with pytest.raises(SystemExit, match="closed_loop_critical_eta_pi"):
        main(["stability", str(p), "--out", str(tmp_path / "o")])


@pytest.mark.parametrize("old,new,match", [
    ("max_rate = 0.5", "max_rate = 0.5\nkpp = 1.0", r"\[controller\] kpp: unknown key"),
    ('kind = "pid_hold"', 'kind = "receding_horizon"', r"\[controller\] kind: .*RecedingHorizon"),
    ('kind = "pid_hold"\n', "", r"\[controller\] kind: missing"),
    ("sensor_offset = 0.5", "sensor_offset = 0.525", r"\[controller\] sensor_offset: .*whole number.*snap"),
    ("sensor_offset = 0.5", "sensor_offset = 0.0", r"\[controller\] sensor_offset: must be > 0"),
    ("sensor_offset = 0.5\n", "", r"\[controller\] sensor_offset: missing"),
    ("survey_interval = 0.25", "survey_interval = 0.26", r"\[controller\] survey_interval: .*whole number"),
    ("kp = 0.2", "kp = -0.2", r"\[controller\] kp: must be ≥ 0"),
    ("ki = 0.05", "ki = [0.05, 0.1, 0.2]", r"\[controller\] ki: expected a number or a .* pair"),
    ("kp = 0.2", "kp = \"fast\"", r"\[controller\] kp: expected numbers"),
    ("seed = 3\n", "", r"\[controller\] seed: noise_deg > 0 needs a seed"),
    ("seed = 3", "seed = 1.5", r"\[controller\] seed: expected an integer"),
    ("kp = 0.2", "kp_kn_per_deg = 0.2", r"\[controller\] kp_kn_per_deg: field units need a \[physical\]"),
    ("max_force = 0.05", "max_force = \"10 kN\"", r"\[controller\] max_force: .*give max_force_kn"),
    ("max_force = 0.05", "max_force = -1.0", r"\[controller\] max_force: must be > 0"),
    ("target_inclination_deg = 22.0", "target_inclination_deg = 22.0\ntarget = [0.4, 0.0]",
     r"\[controller\]: give target .* not both"),
    ("target_inclination_deg = 22.0", "target = [0.4]", r"\[controller\] target: expected \[inclination"),
    ("target_inclination_deg = 22.0", "target_inclination_deg = 200.0", r"\[controller\] target_inclination_deg"),
    ("target_inclination_deg = 22.0", "target_inclination_deg = \"22 ft\"",
     r"\[controller\] target_inclination_deg: .*length, expected a angle"),
    ("kp = 0.2", "kp = 0.2\nkd = 0.1\nkd_kn_m_per_deg = 0.1", r"\[controller\] kd_kn_m_per_deg: field units|not both"),
])
def test_bad_controller_tables_name_the_key(tmp_path, old, new, match):
    text = SCALED + CONTROLLER
    assert old in text
    p = _write(tmp_path, text.replace(old, new))
    with pytest.raises(ScenarioError, match=match):
        load_scenario(p)


@pytest.mark.parametrize("old,new,match", [
    ("sensor_offset_m = \"6 ft\"", "sensor_offset_m = \"6 ft\"\nsensor_offset = 0.5", r"\[controller\]: give .*not both"),
    ("kp_kn_per_deg = 5.0", "kp_kn_per_deg = \"5 kN/deg\"", r"\[controller\] kp_kn_per_deg: a plain number in kN/°"),
    ("max_force_kn = \"2.5 klbf\"", "max_force_kn = 20.0", r"\[controller\] max_force_kn: exceeds .*rss_limit_kn"),
    ("snap = true", "snap = false", r"\[controller\] sensor_offset_m: Sensor offset .* not a whole number"),
    ("survey_interval_m = 3.66", "survey_interval_m = \"12 ft\"", r"\[controller\] survey_interval_m"),
])
def test_bad_physical_controller_tables_name_the_key(tmp_path, old, new, match, capsys):
    assert old in PHYSICAL
    p = _write(tmp_path, PHYSICAL.replace(old, new))
    if "snap" in old:  # without snap, the segments are on the grid but 6 ft is not
        with pytest.raises(ScenarioError, match=match):
            load_scenario(p)
        assert main(["run", str(p), "--out", str(tmp_path / "o")]) == 2
        assert "[controller] sensor_offset_m" in capsys.readouterr().err
        return
    if "12 ft" in new:  # 12 ft = 3.6576 m: snapped (with a note) to 20 steps = 3.66 m
        sc = load_scenario(p)
        assert sc.options["controller"].sensor.survey_interval == pytest.approx(1.0)
        assert any("survey_interval_m" in n for n in sc.notes)
        p = _write(tmp_path, PHYSICAL.replace(old, new).replace("snap = true", "snap = false"
                                                                  ).replace("\"6 ft\"", "1.83"))
    with pytest.raises(ScenarioError, match=match):
        load_scenario(p)
