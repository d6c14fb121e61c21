"""Survey files: LAS 2.0 and WITSML 2.x Trajectory in and out, azimuth references and datums,
and minimum curvature against welleng's (bpm_jax._formats, _survey).

The LAS and WITSML files read here are written by hand from the formats' specifications
(CWLS LAS 2.0: ~V, ~W, ~C, ~P and ~A sections; WITSML 2.0 Trajectory element names and
uom values), in feet with magnetic and grid north, so every conversion shows.
"""

import math
from pathlib import Path

import numpy as np
import pytest

import bpm_jax as bpm
from bpm_jax._formats import (
    WITSML_NS,
    SurveyReference,
    convert_azimuth,
    read_survey_las,
    read_survey_witsml,
    write_survey_las,
    write_survey_witsml,
)

FT = 0.3048

# a LAS 2.0 survey in feet, magnetic azimuths with a declination of −3.5° (west), TVD below MSL,
# the kelly bushing 82 ft above sea level
LAS_TEXT = """~VERSION INFORMATION
 VERS.                 2.0 : CWLS LOG ASCII STANDARD - VERSION 2.0
 WRAP.                  NO : ONE LINE PER DEPTH STEP
~WELL INFORMATION
 STRT.F             0.0000 : START DEPTH
 STOP.F          2000.0000 : STOP DEPTH
 STEP.F             0.0000 : STEP
 NULL.           -999.2500 : NULL VALUE
 WELL.           HAND-1    : WELL
~CURVE INFORMATION
 DEPT.F                    : measured depth
 INC .DEG                  : inclination
 AZI .DEG                  : azimuth
 TVD .F                    : true vertical depth
~PARAMETER INFORMATION
 AZIREF.          MAGNETIC : azimuth reference
 DECL  .DEG           -3.5 : magnetic declination
 DMF   .               RKB : drilling measured from
 TVDREF.               MSL : TVD datum
 EREF  .F             82.0 : elevation of the depth reference
~A  DEPT      INC      AZI      TVD
    0.0      0.0     93.5    -82.0
  500.0      0.0     93.5    418.0
 1000.0     10.0     93.5    -999.25
 2000.0     30.0    123.5    -999.25
"""

WITSML_TEXT = """<?xml version="1.0" encoding="utf-8"?>
<Trajectory xmlns="http://www.energistics.org/energyml/data/witsmlv2"
            xmlns:eml="http://www.energistics.org/energyml/data/commonv2" uuid="00000000-0000-0000-0000-000000000001"
            schemaVersion="2.0">
  <eml:Citation><eml:Title>hand-written</eml:Title><eml:Originator>test</eml:Originator></eml:Citation>
  <GridConUsed uom="dega">1.25</GridConUsed>
  <AziRef>grid north</AziRef>
  <TrajectoryStation uid="a">
    <Md uom="ft" datum="RKB">1000</Md>
    <Incl uom="dega">0</Incl>
    <Azi uom="dega">0</Azi>
    <Tvd uom="ft" datum="RKB">1000</Tvd>
    <DispNs uom="ft">0</DispNs>
    <DispEw uom="ft">0</DispEw>
  </TrajectoryStation>
  <TrajectoryStation uid="b">
    <Md uom="ft" datum="RKB">1100</Md>
    <Incl uom="rad">0.05</Incl>
    <Azi uom="dega">88.75</Azi>
  </TrajectoryStation>
  <TrajectoryStation uid="c">
    <Md uom="m" datum="RKB">365.76</Md>
    <Incl uom="dega">6</Incl>
    <Azi uom="dega">88.75</Azi>
  </TrajectoryStation>
</Trajectory>
"""


def test_azimuth_references_by_hand():
    # true = magnetic + D = grid + γ, D and γ east positive
    assert convert_azimuth(10.0, "magnetic", "true", declination_deg=-5.0) == pytest.approx(5.0)
    assert convert_azimuth(359.0, "magnetic", "true", declination_deg=3.0) == pytest.approx(2.0)  # wraps
    assert convert_azimuth(90.0, "true", "grid", grid_convergence_deg=1.5) == pytest.approx(88.5)
    # magnetic → grid: + D − γ
    assert convert_azimuth(45.0, "magnetic", "grid", declination_deg=2.0, grid_convergence_deg=-1.0) == pytest.approx(48.0)
    a = np.array([0.0, 12.5, 181.0, 359.9])
    for s in ("true", "grid", "magnetic"):
        for t in ("true", "grid", "magnetic"):
            back = convert_azimuth(convert_azimuth(a, s, t, declination_deg=7.3, grid_convergence_deg=-2.1), t, s,
                                   declination_deg=7.3, grid_convergence_deg=-2.1)
            np.testing.assert_allclose(np.mod(back - a + 180, 360) - 180, 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="azimuth reference 'compass'"):
        convert_azimuth(1.0, "compass", "true")


def test_hand_written_las_reads_back(tmp_path):
    path = tmp_path / "hand.las"
    path.write_text(LAS_TEXT)
    s, ref = read_survey_las(path)  # true north, TVD below the file's datum (MSL)
    assert ref == SurveyReference("magnetic", -3.5, 0.0, "RKB", "MSL", 82.0 * FT)
    np.testing.assert_allclose(s.md, np.array([0, 500, 1000, 2000]) * FT, rtol=1e-15)
    np.testing.assert_allclose(s.inclination, [0, 0, 10, 30])
    np.testing.assert_allclose(s.azimuth, [90.0, 90.0, 90.0, 120.0], atol=1e-12)  # 93.5 − 3.5
    # vertical to 500 ft: TVD below MSL = MD − 82 ft; due east once it inclines
    np.testing.assert_allclose(s.tvd[:2], np.array([-82.0, 418.0]) * FT, atol=1e-12)
    assert abs(float(s.north[2])) < 1e-12 and float(s.east[2]) > 0
    # a 10° build over 500 ft from vertical, east: arc radius 500 ft/(10° in rad)
    R = 500 * FT / math.radians(10)
    assert float(s.east[2]) == pytest.approx(R * (1 - math.cos(math.radians(10))), rel=1e-12)
    assert float(s.tvd[2]) == pytest.approx((418.0 * FT) + R * math.sin(math.radians(10)), rel=1e-12)
    # TVD below RKB instead: 82 ft deeper than below MSL
    s2, _ = read_survey_las(path, tvd_datum="RKB", azimuth="magnetic")
    np.testing.assert_allclose(np.asarray(s2.tvd) - np.asarray(s.tvd), 82.0 * FT, rtol=1e-12)
    np.testing.assert_allclose(s2.azimuth, [93.5, 93.5, 93.5, 123.5])


def test_hand_written_witsml_reads_back(tmp_path):
    path = tmp_path / "hand.xml"
    path.write_text(WITSML_TEXT)
    s, ref = read_survey_witsml(path)
    assert ref.azimuth == "grid" and ref.grid_convergence_deg == 1.25 and ref.tvd_datum == "RKB"
    np.testing.assert_allclose(s.md, [1000 * FT, 1100 * FT, 365.76], rtol=1e-15)  # 365.76 m = 1200 ft
    np.testing.assert_allclose(s.inclination, [0.0, math.degrees(0.05), 6.0], rtol=1e-14)
    np.testing.assert_allclose(s.azimuth[1:], [90.0, 90.0], atol=1e-12)  # grid 88.75 + 1.25
    assert float(s.tvd[0]) == pytest.approx(1000 * FT, rel=1e-15)
    s_grid, _ = read_survey_witsml(path, azimuth=None)
    np.testing.assert_allclose(s_grid.azimuth[1:], [88.75, 88.75], atol=1e-12)


@pytest.mark.parametrize("unit", ["m", "ft"])
def test_round_trips(tmp_path, unit):
    rng = np.random.default_rng(3)
    md = np.cumsum(np.r_[0.0, rng.uniform(20, 40, 30)])
    inc = np.clip(np.cumsum(rng.uniform(-0.5, 3.0, 31)), 0, 95)
    azi = np.mod(40 + np.cumsum(rng.uniform(-2, 2, 31)), 360)
    s = bpm.survey_from_stations(md, inc, azi, start=(10.0, -5.0, 100.0))
    ref = SurveyReference("grid", declination_deg=4.0, grid_convergence_deg=-0.7, tvd_datum="MSL", datum_elevation=30.0)
    for write, read, ext in ((write_survey_las, read_survey_las, "las"), (write_survey_witsml, read_survey_witsml, "xml")):
        path = write(tmp_path / f"s.{ext}", s, reference=ref, depth_unit=unit, dls_unit="°/100ft")
        kw = dict(datum_elevation=30.0) if ext == "xml" else {}
        back, got = read(path, azimuth=None, **kw)
        assert got._replace(datum_elevation=0.0) == ref._replace(datum_elevation=0.0)
        assert got.datum_elevation == pytest.approx(30.0, rel=1e-14)
        for f in ("md", "inclination", "azimuth", "tvd", "north", "east", "dls"):
            np.testing.assert_allclose(getattr(back, f), getattr(s, f), rtol=1e-12, atol=1e-9, err_msg=f"{ext} {f}")
        # re-referenced on reading: true north, TVD below RKB
        tr, _ = read(path, azimuth="true", tvd_datum="RKB", **kw)
        np.testing.assert_allclose(tr.azimuth, np.mod(np.asarray(s.azimuth) - 0.7, 360), atol=1e-9)
        np.testing.assert_allclose(np.asarray(tr.tvd) - np.asarray(s.tvd), 30.0, atol=1e-9)
    text = (tmp_path / "s.las").read_text()
    assert "AZIREF" in text and "GRID" in text and ("DEPT.F" in text) == (unit == "ft")


def test_written_files_follow_the_specifications(tmp_path):
    # an irregular survey (30 m, then 45 m): LAS 2.0 ~W STEP must then be 0; WITSML 2.0's
    # Trajectory and TrajectoryStation are xs:sequence, so the element order is the schema's
    s = bpm.survey_from_stations(np.array([0.0, 30.0, 75.0]), np.array([0.0, 2.0, 5.0]), np.array([0.0, 10.0, 12.0]))
    text = Path(write_survey_las(tmp_path / "s.las", s)).read_text()
    step = next(line for line in text.splitlines() if line.startswith("STEP"))
    assert float(step.split(":")[0].split()[-1]) == 0.0
    uniform = bpm.survey_from_stations(np.array([0.0, 30.0, 60.0]), np.zeros(3), np.zeros(3))
    text = Path(write_survey_las(tmp_path / "u.las", uniform, depth_unit="ft")).read_text()
    step = next(line for line in text.splitlines() if line.startswith("STEP"))
    assert float(step.split(":")[0].split()[-1]) == pytest.approx(30 / FT, rel=1e-12)
    import xml.etree.ElementTree as ET

    root = ET.parse(write_survey_witsml(tmp_path / "s.xml", s)).getroot()
    local = [c.tag.rsplit("}", 1)[-1] for c in root]
    trajectory = ["Citation", "GrowingStatus", "DTimTrajStart", "DTimTrajEnd", "MdMn", "MdMx", "ServiceCompany",
                  "MagDeclUsed", "GridConUsed", "AziVertSect", "DispNsVertSectOrig", "DispEwVertSectOrig",
                  "Definitive", "Memory", "FinalTraj", "AziRef", "TrajectoryStation", "Wellbore", "ParentTrajectory"]
    station = ["ManuallyEntered", "Target", "DTimStn", "TypeTrajStation", "TypeSurveyTool", "CalcAlgorithm", "Md",
               "Tvd", "Incl", "Azi", "Mtf", "Gtf", "DispNs", "DispEw", "VertSect", "Dls"]
    assert [trajectory.index(t) for t in local] == sorted(trajectory.index(t) for t in local)
    assert {"Citation", "GrowingStatus", "Wellbore"} <= set(local) and local.count("TrajectoryStation") == 3
    citation = [c.tag.rsplit("}", 1)[-1] for c in root[0]]
    assert citation[:4] == ["Title", "Originator", "Creation", "Format"]  # eml 2.1 AbstractCitation's required four
    for st in root.iter(f"{{{WITSML_NS}}}TrajectoryStation"):
        tags = [c.tag.rsplit("}", 1)[-1] for c in st]
        assert [station.index(t) for t in tags] == sorted(station.index(t) for t in tags)
        assert tags[0] == "TypeTrajStation"


@pytest.mark.parametrize("edit, match", [
    (lambda t: t.replace(" INC .DEG                  : inclination\n", "").replace(
        "DEPT      INC      AZI", "DEPT      AZI").replace("  500.0      0.0     93.5", "  500.0     93.5").replace(
        "    0.0      0.0     93.5", "    0.0     93.5").replace(" 1000.0     10.0     93.5", " 1000.0     93.5").replace(
        " 2000.0     30.0    123.5", " 2000.0    123.5"), "no inclination curve"),
    (lambda t: t.replace(" 1000.0     10.0", "  400.0     10.0"), r"line 24: measured depth .* does not increase"),
    (lambda t: t.replace(" 2000.0     30.0", " 2000.0    190.0"), r"line 25: inclination 190.0° is outside"),
    (lambda t: t.replace(" 2000.0     30.0", " 2000.0  -999.25"), r"line 25: inclination is missing"),
    (lambda t: t.replace("AZIREF.          MAGNETIC", "AZIREF.          COMPASS"), "azimuth reference 'COMPASS'"),
])
def test_bad_las_files_name_the_line_or_curve(tmp_path, edit, match):
    path = tmp_path / "bad.las"
    path.write_text(edit(LAS_TEXT))
    with pytest.raises(ValueError, match=match):
        read_survey_las(path)


@pytest.mark.parametrize("old, new, match", [
    ('<Incl uom="rad">0.05</Incl>', "", r"line 16: TrajectoryStation 2 has no Incl"),
    ('<Incl uom="rad">0.05</Incl>', '<Incl uom="furlong">0.05</Incl>', r"line 18: Incl uom 'furlong'"),
    ('<Incl uom="rad">0.05</Incl>', '<Incl uom="rad">abc</Incl>', r"line 18: Incl 'abc' is not a number"),
    ('<Md uom="m" datum="RKB">365.76</Md>', '<Md uom="m" datum="RKB">300</Md>', r"line 21: measured depth .* does not"),
    ("<AziRef>grid north</AziRef>", "<AziRef>compass</AziRef>", r"line 7: AziRef 'compass'"),
    ("</Trajectory>", "", r"not well-formed XML"),
])
def test_bad_witsml_files_name_the_line(tmp_path, old, new, match):
    assert old in WITSML_TEXT
    path = tmp_path / "bad.xml"
    path.write_text(WITSML_TEXT.replace(old, new))
    with pytest.raises(ValueError, match=match):
        read_survey_witsml(path)


def realistic_surveys():
    """A J-shaped well (vertical, build 3°/30 m to 60°, hold, turn) and a noisy 3D well."""
    md = np.arange(0.0, 3000.0 + 1, 30.0)
    inc = np.clip((md - 600.0) / 30.0 * 3.0, 0.0, 60.0)
    azi = np.where(md < 2000, 45.0, 45.0 + (md - 2000) / 30.0 * 1.5)
    rng = np.random.default_rng(7)
    md2 = np.cumsum(np.r_[0.0, rng.uniform(9, 31, 150)])
    inc2 = np.clip(np.cumsum(rng.normal(0.4, 1.0, 151)), 0.0, 92.0)
    azi2 = np.mod(200 + np.cumsum(rng.normal(0.0, 2.0, 151)), 360)
    return [(md, inc, azi), (md2, inc2, azi2)]


@pytest.mark.parametrize("case", [0, 1])
def test_minimum_curvature_agrees_with_welleng(case):
    ws = pytest.importorskip("welleng.survey")
    md, inc, azi = realistic_surveys()[case]
    theirs = ws.Survey(md=md, inc=inc, azi=azi, header=ws.SurveyHeader(azi_reference="true"), deg=True)
    ours = bpm.minimum_curvature(md, inc, azi)
    scale = float(np.max(np.abs(np.stack([theirs.n, theirs.e, theirs.tvd]))))
    for mine, their in ((ours.north, theirs.n), (ours.east, theirs.e), (ours.tvd, theirs.tvd)):
        np.testing.assert_allclose(mine, their, rtol=1e-6, atol=1e-6 * scale)
    # welleng's own dogleg severity is in °/30 m for metre depths
    np.testing.assert_allclose(ours.dls[1:], np.asarray(theirs.dls)[1:], rtol=1e-6, atol=1e-9)


WITSML_SUBSET = Path(__file__).parent / "data" / "witsml20_subset" / "witsml_trajectory_subset.xsd"


def test_written_witsml_validates_against_the_schema_subset(tmp_path):
    # NOT the official Energistics XSD (which could not be obtained, see docs/field.md): a
    # hand-written subset, tests/data/witsml20_subset/, of the WITSML 2.0 Trajectory and
    # common v2.1 sequences, required elements and enumerations, validated with lxml
    etree = pytest.importorskip("lxml.etree")
    schema = etree.XMLSchema(etree.parse(str(WITSML_SUBSET)))
    s = bpm.survey_from_stations(np.array([0.0, 30.0, 75.0, 120.0]), np.array([0.0, 2.0, 5.0, 9.0]),
                                 np.array([0.0, 10.0, 12.0, 20.0]))
    for kw in (dict(), dict(depth_unit="ft", dls_unit="°/100ft",
                            reference=SurveyReference("magnetic", declination_deg=-3.5, tvd_datum="MSL"))):
        doc = etree.parse(write_survey_witsml(tmp_path / "s.xml", s, **kw))
        assert schema.validate(doc), schema.error_log
    # the schema can fail: stations' elements out of order, an unknown azimuth reference,
    # a missing required uom
    text = (tmp_path / "s.xml").read_text()
    md = next(line for line in text.splitlines() if "<Md " in line)
    tvd = next(line for line in text.splitlines() if "<Tvd " in line)
    for bad in (text.replace(md + "\n" + tvd, tvd + "\n" + md, 1), text.replace("magnetic north", "compass north"),
                text.replace('<Incl uom="dega">', "<Incl>", 1)):
        assert bad != text
        assert not schema.validate(etree.fromstring(bad.encode())), bad[:200]
