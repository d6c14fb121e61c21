import csv
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

import bpm_jax as bpm
from bpm_jax.__main__ import main
from bpm_jax._scenario import ScenarioError, load_scenario

SCEN = Path(bpm.__file__).parent / "scenarios"


def _rows(path):
    with open(path) as fh:
        next(fh)
        return list(csv.DictReader(fh))


def _edit(tmp_path, name, old, new):
    text = (SCEN / name).read_text()
    assert old in text
    p = tmp_path / name
    p.write_text(text.replace(old, new))
    return p


def test_run_scaled_scenario_matches_simulate(tmp_path, capsys):
    p = _edit(tmp_path, "benchmark_step.toml", "length = 10.0", "length = 3.0")
    assert main(["run", str(p), "--out", str(tmp_path / "o")]) == 0
    assert "wrote" in capsys.readouterr().out
    rows = _rows(tmp_path / "o" / "trajectory.csv")
    sc = load_scenario(p)
    tr = bpm.simulate(sc.params, sc.rss, 3.0, 50)
    assert len(rows) == 151
    assert float(rows[-1]["hole_inclination"]) == pytest.approx(float(tr.hole_inclination[-1]), rel=1e-9)
    for f in ("step_response.png", "well_path.png"):
        assert (tmp_path / "o" / f).stat().st_size > 1000


def test_run_physical_scenario_writes_field_units_and_survey(tmp_path):
    p = _edit(tmp_path, "table31_physical.toml", "length_m = 300.0", "length_m = 60.0")
    assert main(["run", str(p), "--out", str(tmp_path / "o")]) == 0
    rows = _rows(tmp_path / "o" / "trajectory.csv")
    assert float(rows[-1]["md_m"]) == pytest.approx(60.0, abs=3.66 / 20)
    sv = bpm.read_survey_csv(tmp_path / "o" / "survey.csv")
    assert np.asarray(sv.md)[0] == 0.0 and np.asarray(sv.md)[1] == pytest.approx(30.0)
    assert np.asarray(sv.inclination)[-1] > 30.0  # 16 kN builds
    sc = load_scenario(p)
    assert sc.params.rss_position == pytest.approx(0.6 / 3.66)


def test_sweep_command_writes_metrics_and_map(tmp_path, capsys):
    p = _edit(tmp_path, "benchmark_step.toml", "num = 12", "num = 3")
    p.write_text(p.read_text().replace("num = 8", "num = 2").replace("length = 40.0", "length = 8.0")
                 .replace("window = 10.0", "window = 2.0"))
    flags = os.environ.get("XLA_FLAGS")
    assert main(["sweep", str(p), "--out", str(tmp_path / "o"), "--quiet", "--cpu-devices", "2"]) == 0
    # the device-count flag is the command's only (this process's backend is running; a
    # flag left behind would give the processes it starts later, e.g. Dask workers, two
    # devices)
    assert os.environ.get("XLA_FLAGS") == flags
    out = capsys.readouterr().out
    assert "6 cases on" in out
    rows = _rows(tmp_path / "o" / "sweep.csv")
    assert len(rows) == 6 and {"eta_pi", "clearance", "status", "growth_rate", "contact_fraction_1"} <= set(rows[0])
    assert (tmp_path / "o" / "stability_map.png").exists()


def test_run_and_sweep_take_simulates_options_from_the_scenario(tmp_path, capsys):
    # the exact kinematics, a washout zone given in metres and soft walls in kN: the CLI
    # passes [run] and [profile] to simulate and sweep through the one option path
    p = _edit(tmp_path, "table31_physical.toml", "length_m = 300.0", "length_m = 60.0")
    p.write_text(p.read_text().replace("azimuth_deg = 45.0", "azimuth_deg = 45.0\nkinematics = \"exact\"\n"
                                       "contact_smoothing_kn = 0.5\nncp_polish = 12\n")
                 + "\n[profile]\nkind = \"washout\"\nstart_m = 20.0\nend_m = 35.0\nenlargement_m = 0.01\n"
                   "spacing_m = 1.83\n\n[sweep]\neta_pi = [0.3, 0.6]\nwindow = 2.0\n")
    sc = load_scenario(p)
    assert sc.exact and sc.options["initial_azimuth"] == pytest.approx(np.radians(45.0))
    assert sc.options["contact_smoothing"] == pytest.approx(500.0 / float(sc.scales.force))
    prof = sc.options["clearance_profile"]
    ell = float(sc.scales.length)
    np.testing.assert_allclose(np.asarray(prof.at(30.0 / ell)[0]), [[(0.005 + 0.01) / ell] * 2], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(prof.at(10.0 / ell)[0]), [[0.005 / ell] * 2], rtol=1e-12)
    assert main(["run", str(p), "--out", str(tmp_path / "o")]) == 0
    rows = _rows(tmp_path / "o" / "trajectory.csv")
    tr = bpm.simulate(sc.params, sc.rss, sc.length, sc.steps_per_unit, initial_inclination=sc.initial_inclination,
                      **sc.options)
    assert isinstance(tr, bpm.ExactTrajectory)
    assert float(rows[-1]["north"]) == pytest.approx(float(tr.north[-1]), rel=1e-9)
    assert float(rows[-1]["azimuth_deg"]) == pytest.approx(float(np.degrees(tr.hole_azimuth[-1])), rel=1e-9)
    sv = bpm.read_survey_csv(tmp_path / "o" / "survey.csv")
    assert np.asarray(sv.azimuth)[-1] == pytest.approx(float(np.degrees(tr.hole_azimuth[-1])), abs=1e-6)
    assert np.max(np.asarray(tr.contact_force)) > 0
    assert main(["sweep", str(p), "--out", str(tmp_path / "s"), "--quiet"]) == 0
    rows = _rows(tmp_path / "s" / "sweep.csv")
    r = bpm.sweep(sc.params, sc.rss, sc.length, sc.steps_per_unit, grid=sc.sweep_grid,
                  window=2.0, initial_inclination=sc.initial_inclination, **sc.options)
    assert float(rows[1]["curvature_2"]) == pytest.approx(float(r.curvature[1, 0]), rel=1e-5)
    # the linear analysis has fixed walls: the profile is refused with the reason
    with pytest.raises(SystemExit, match="clearance_profile"):
        main(["stability", str(p), "--out", str(tmp_path / "t")])


@pytest.mark.parametrize("old,new,match", [
    ("steps_per_unit = 50", "steps_per_unit = 50\nkinematics = \"euler\"", r"\[run\] kinematics: expected one of"),
    ("steps_per_unit = 50", "steps_per_unit = 50\nrss_frame = \"high_side\"", r"\[run\] rss_frame: applies to"),
    ("steps_per_unit = 50", "steps_per_unit = 50\ncontact_smoothing = -1.0", r"\[run\] contact_smoothing: must be > 0"),
    ("steps_per_unit = 50", "steps_per_unit = 50\nncp_polish = 0", r"\[run\] ncp_polish: expected a positive"),
    ("[output]", "[profile]\nstart = 1.0\nend = 2.0\nspacing = 0.5\n\n[output]", r"\[profile\] enlargement: missing"),
    ("[output]", "[profile]\nkind = \"samples\"\nstart = 1.0\n\n[output]", r"\[profile\] start: not a key"),
    ("[output]", "[profile]\nkind = \"samples\"\ndepths = [0.0, 1.0]\nmajor = [[0.01, 0.01], [0.02, 0.02]]\n\n"
     "[output]", r"\[profile\].*column"),
])
def test_bad_run_options_and_profiles_name_the_key(tmp_path, old, new, match):
    p = _edit(tmp_path, "benchmark_step.toml", old, new)
    with pytest.raises(ScenarioError, match=match):
        load_scenario(p)


@pytest.mark.parametrize("old,new,match", [
    ("eta_pi = 0.2\n", "eta_pi = 0.2\netapi = 1\n", r"\[params\] etapi: unknown key"),
    ("eta_pi = 0.2\n", "eta_pi = \"fast\"\n", r"\[params\] eta_pi: expected a finite number"),
    ("eta_pi = 0.2\n", "eta_pi = -0.2\n", r"\[params\].*eta_pi"),
    ("[rss]\nstep_at = 1.0\nforce = [0.02, 0.0]\n", "", r"\[rss\]: missing table"),
    ("force = [0.02, 0.0]", "force = [0.02]", r"\[rss\] force: wrong shape"),
    ("steps_per_unit = 50", "steps_per_unit = 7.5", r"\[run\] steps_per_unit: expected a positive integer"),
    ("[output]", "[outputs]", r"outputs: unknown top-level key"),
    ("clearance = { start", "clearanc = { start", r"\[sweep\] clearanc: unknown key"),
    ("length = 10.0", "length_m = 10.0", r"metres need a \[physical\] scenario"),
])
def test_bad_scenarios_name_the_key(tmp_path, old, new, match):
    p = _edit(tmp_path, "benchmark_step.toml", old, new)
    with pytest.raises(ScenarioError, match=match):
        load_scenario(p)


def test_bad_physical_scenarios_and_cli_exit_code(tmp_path, capsys):
    p = _edit(tmp_path, "table31_physical.toml", "force_kn = [16.0, 0.0]", "force_kn = [20.0, 0.0]")
    with pytest.raises(ScenarioError, match="actuator limit"):
        load_scenario(p)
    assert main(["run", str(p)]) == 2
    assert "actuator limit" in capsys.readouterr().err
    q = _edit(tmp_path, "table31_physical.toml", "snap = true", "snap = false")
    q.write_text(q.read_text().replace("segment_lengths = [3.66, 3.66]", "segment_lengths = [3.66, 5.0]"))
    with pytest.raises(ScenarioError, match="steps_per_unit.*snap = true"):
        load_scenario(q)
    q.write_text(q.read_text().replace("snap = false", "snap = true"))
    sc = load_scenario(q)
    assert sc.params.segments == (1.0, 1.35) and "snapped" in sc.notes[0]  # 5.0/3.66 = 1.366 → 27/20
    r = tmp_path / "both.toml"
    shutil.copy(SCEN / "table31_physical.toml", r)
    r.write_text(r.read_text() + "\n[params]\nsegments = [1.0, 1.0]\n")
    with pytest.raises(ScenarioError, match="exactly one of"):
        load_scenario(r)


def test_spiraling_scenario_run_and_limit_cycle_sweep(tmp_path):
    sc = load_scenario(SCEN / "spiraling.toml")
    assert float(sc.params.tilt_limit) == 0.002 and sc.params.has_tilt_limit
    p = _edit(tmp_path, "spiraling.toml", "length = 100.0", "length = 20.0")
    p.write_text(p.read_text().replace("num = 9", "num = 2").replace("[0.001, 0.002, 0.004]", "[0.002, 0.004]")
                 .replace("length = 120.0", "length = 40.0").replace("window = 30.0", "window = 10.0"))
    assert main(["run", str(p), "--out", str(tmp_path / "r"), "--quiet"]) == 0
    assert main(["sweep", str(p), "--out", str(tmp_path / "s"), "--quiet"]) == 0
    rows = _rows(tmp_path / "s" / "sweep.csv")
    assert len(rows) == 4 and {"pitch", "curvature_amplitude", "circularity", "saturated_fraction"} <= set(rows[0])
    assert (tmp_path / "s" / "limit_cycle_map.png").exists()
    # elliptical clearances and a tilt limit in [params] parse like the other leaves
    q = _edit(tmp_path, "benchmark_step.toml", "clearance = 0.01\n",
              "clearance = 0.01\nclearance_minor = 0.005\nclearance_angle = 0.3\ntilt_limit = 0.05\n")
    s2 = load_scenario(q)
    assert s2.params.has_ellipse and float(s2.params.clearance_minor) == 0.005
    bad = _edit(tmp_path, "benchmark_step.toml", "clearance = 0.01\n", "clearance = 0.01\nclearance_minor = 0.02\n")
    with pytest.raises(ScenarioError, match="clearance_minor"):
        load_scenario(bad)


def test_stability_command_writes_onset_curves(tmp_path, capsys):
    # fewer values than the shipped scenario (13 each): the curves are one padded batch of
    # searches, so the run time scales with the number of values
    p = _edit(tmp_path, "benchmark_step.toml", "walk_deg = { start = -30.0, stop = 30.0, num = 13 }",
              "walk_deg = [-20.0, 0.0, 20.0]")
    p.write_text(p.read_text().replace("flip_deg = { start = -30.0, stop = 30.0, num = 13 }",
                                       "flip_deg = { start = -30.0, stop = 30.0, num = 3 }"))
    assert main(["stability", str(p), "--out", str(tmp_path / "s")]) == 0
    assert "ηΠ*(walk)" in capsys.readouterr().out
    rows = _rows(tmp_path / "s" / "onset_curves.csv")
    assert [r["parameter"] for r in rows].count("walk") == 3 and [r["parameter"] for r in rows].count("flip") == 3
    sc = load_scenario(p)
    for r in rows[::2]:
        q = sc.params.replace(**{r["parameter"]: float(r["value"])})
        assert float(r["eta_pi_critical"]) == pytest.approx(float(bpm.critical_eta_pi(q).eta_pi), rel=1e-9)
        assert r["status"] == "onset"
    assert (tmp_path / "s" / "onset_curves.png").stat().st_size > 1000
    # the steady-contact linearisation about the scenario's final RSS force
    p2 = _edit(tmp_path, "benchmark_step.toml", "flip_deg = { start = -30.0, stop = 30.0, num = 13 }",
               "flip_deg = [10.0]\nwalk = [0.1]\nforce = [0.02, 0.005]")
    p2.write_text(p2.read_text().replace("walk_deg = { start = -30.0, stop = 30.0, num = 13 }\n", ""))
    assert main(["stability", str(p2), "--out", str(tmp_path / "t"), "--contact", "steady"]) == 0
    rows = _rows(tmp_path / "t" / "onset_curves.csv")
    sc2 = load_scenario(p2)
    q = sc2.params.replace(walk=0.1)
    assert float(rows[1]["eta_pi_critical"]) == pytest.approx(
        float(bpm.critical_eta_pi(q, "steady", (0.02, 0.005)).eta_pi), rel=1e-9)


@pytest.mark.parametrize("old, new, match", [
    ('contact = "ideal"', 'contact = "sticky"', r"\[stability\] contact"),
    ("walk_deg = { start = -30.0, stop = 30.0, num = 13 }", "walk_deg = [100.0]", r"\[stability\] walk_deg"),
    ('contact = "ideal"', 'contact = "ideal"\nn = 1', r"\[stability\] n"),
    ('contact = "ideal"', 'contact = "ideal"\nwobble = 1', r"\[stability\] wobble: unknown key"),
])
def test_bad_stability_tables_name_the_key(tmp_path, old, new, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenario(_edit(tmp_path, "benchmark_step.toml", old, new))


def test_error_messages_quote_the_value_written(tmp_path):
    # the CLI validates a scenario before switching JAX to float64: the message must
    # still show the number in the file, not its float32 rounding
    import subprocess
    import sys

    p = _edit(tmp_path, "benchmark_step.toml", "epsilon = 0.1", "epsilon = -0.1")
    proc = subprocess.run([sys.executable, "-m", "bpm_jax", "run", str(p)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2
    assert "epsilon ε = -0.1 must be > 0" in proc.stderr, proc.stderr
    import jax

    with jax.enable_x64(False):
        with pytest.raises(ValueError, match=r"walk = 1\.6 rad"):
            bpm.Params(segments=(1.0, 1.0), walk=1.6, clearance=0.0)
